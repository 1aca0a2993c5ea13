"""An independent, deliberately naive evaluator of FPL semantics, straight from the paper's definitions.

Scalars only, pure Python `math`, no numerical tricks: the power mean is computed as written,
(1/n Σ x_i^p)^(1/p), with the limits p = 0 (geometric mean) and p = -inf (minimum) as separate cases and the
exact-zero rule (any operand 0 with p ≤ 0 gives 0). fplc's own interpreter and compiled back ends are tested
against this.
"""

from __future__ import annotations

import math

from fplc import ir


def power_mean(xs: list[float], p: float) -> float:
    xs = [min(1.0, max(0.0, x)) for x in xs]
    if p == -math.inf:
        return min(xs)
    if any(x == 0.0 for x in xs):
        return 0.0
    if p == 0:
        return math.prod(xs) ** (1.0 / len(xs))
    try:
        return (sum(x**p for x in xs) / len(xs)) ** (1.0 / p)
    except OverflowError:  # x^p beyond float range: the mean is below ~1e-30, zero to any tolerance used here
        return 0.0


def formula(node, leaves: list[float]) -> float:
    if isinstance(node, ir.Leaf):
        return min(1.0, max(0.0, leaves[node.index]))
    if isinstance(node, ir.Const):
        return node.value
    if isinstance(node, ir.Mean):
        values = [formula(o, leaves) for o in node.operands]
        if node.kind == "and":
            return power_mean(values, node.p)
        return 1.0 - power_mean([1.0 - v for v in values], node.p)
    if isinstance(node, ir.Not):
        return 1.0 - formula(node.operand, leaves)
    if isinstance(node, ir.Offset):
        u = formula(node.operand, leaves)
        return min(1.0, (u + max(node.delta, 0.0)) / (1.0 + node.delta))
    if isinstance(node, ir.Emphasis):
        return formula(node.operand, leaves) ** node.k
    if isinstance(node, ir.Let):
        return formula(node.body, leaves)
    raise TypeError(node)


def utility(spec, leaves: list[float]) -> float:
    return formula(spec.utility, leaves)
