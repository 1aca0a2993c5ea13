"""The reference interpreter: evaluates a checked `Spec` by walking its IR with numpy.

This is the semantics, written as plainly as possible (the compiled back ends are tested against it). It is
slow by design: one numpy operation per node per call.

Conventions that the compiled back ends share (see docs/language.md):
* inputs are clamped into [0, 1] (critics overshoot; the formula is only defined on [0, 1]);
* M_p with p ≤ 0 is exactly 0 when any operand is 0; M_0 is exp(mean(log x)); M_-inf is min;
* for p < 0 the mean is computed as m · (mean((x/m)^p))^(1/p), m = min(x), with (x/m)^p = exp(p·log(x/m)),
  so no power overflows, not even for a subnormal m, and through expm1/log1p, so a p near 0 does not cancel;
* [φ]_δ = min(1, (u + max(δ, 0)) / (1 + δ)): for δ < 0 the paper's formula exceeds 1 when u > 1 + δ, and a
  fulfillment above 1 has no meaning, so it saturates;
* a fulfillment computed from signals is clamped into [0, 1] (the range proof guarantees this for signals inside
  their declared ranges; the clamp makes out-of-range signals harmless).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from . import ir
from .builtins import NEGATION, OPERATORS, lookup


def power_mean(values: list[np.ndarray], p: float) -> np.ndarray:
    """M_p over a list of equally shaped arrays, p ≤ 0 or -inf, every value in [0, 1]."""
    stack = np.clip(np.stack(np.broadcast_arrays(*values)).astype(float), 0.0, 1.0)
    smallest = stack.min(axis=0)
    if p == -math.inf:
        return smallest
    zero = smallest <= 0.0
    safe = np.where(stack <= 0.0, 1.0, stack)
    if p == 0:
        result = np.exp(np.mean(np.log(safe), axis=0))
    else:
        scale = np.where(zero, 1.0, smallest)
        # (x/m)^p through logs: x/m itself overflows when m is subnormal, its logarithm never does.
        ratio_log = np.where(zero, 0.0, np.log(safe) - np.log(scale))  # rows with a zero are 0 anyway
        # expm1/log1p: for |p| small, every (x/m)^p is within a few ulps of 1 and the plain mean would cancel.
        result = scale * np.exp(np.log1p(np.mean(np.expm1(p * ratio_log), axis=0)) / p)
    return np.where(zero, 0.0, np.minimum(result, 1.0))


def formula_value(node: ir.FormulaIR, leaves: np.ndarray, lets: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """u(node) for leaves of shape (..., n). Records every let's value in `lets` when given.

    Each node is evaluated once per call, however often it is reached: a let used twice is one object used
    twice, and without the memo `let l{i} = l{i-1} ∧ ¬l{i-1}` would cost 2^i evaluations.
    """
    return _formula(node, leaves, lets, {})


def _formula(node, leaves: np.ndarray, lets, memo: dict[int, np.ndarray]) -> np.ndarray:
    key = id(node)  # the IR is alive for the whole call, so an id names one node
    if key not in memo:
        memo[key] = _formula_once(node, leaves, lets, memo)
    return memo[key]


def _formula_once(node, leaves: np.ndarray, lets, memo) -> np.ndarray:
    match node:
        case ir.Leaf(index=index):
            return np.clip(leaves[..., index], 0.0, 1.0)
        case ir.Const(value=value):
            return np.full(leaves.shape[:-1], value)
        case ir.Mean(kind=kind, p=p, operands=operands):
            values = [_formula(o, leaves, lets, memo) for o in operands]
            if kind == "and":
                return power_mean(values, p)
            return 1.0 - power_mean([1.0 - v for v in values], p)
        case ir.Not(operand=operand):
            return 1.0 - _formula(operand, leaves, lets, memo)
        case ir.Offset(operand=operand, delta=delta):
            u = _formula(operand, leaves, lets, memo)
            return np.minimum(1.0, (u + max(delta, 0.0)) / (1.0 + delta))
        case ir.Emphasis(operand=operand, k=k):
            return _formula(operand, leaves, lets, memo) ** k
        case ir.Let(name=name, body=body):
            value = _formula(body, leaves, lets, memo)
            if lets is not None:
                lets[name] = value
            return value
    raise TypeError(f"not a formula node: {node!r}")


def real_value(node: ir.RealIR, signals: Mapping[str, np.ndarray]) -> np.ndarray:
    """A real expression over signals; vector signals have a trailing axis of their size."""
    match node:
        case ir.Num(value=value):
            return np.asarray(value, dtype=float)
        case ir.Signal(name=name):
            return np.asarray(signals[name], dtype=float)
        case ir.SignalElement(name=name, index=index):
            return np.asarray(signals[name], dtype=float)[..., index]
        case ir.Unary(operand=operand):
            return NEGATION.reference(np, real_value(operand, signals))
        case ir.Binary(op=op, left=left, right=right, size=size):
            a, b = real_value(left, signals), real_value(right, signals)
            if size is not None:
                a, b = _align(a, left), _align(b, right)
            with np.errstate(all="ignore"):
                return OPERATORS[op].reference(np, a, b)
        case ir.Call(func=func, args=args, size=size):
            values = [real_value(a, signals) for a in args]
            if size is not None:
                values = [_align(value, a) for value, a in zip(values, args)]
            with np.errstate(all="ignore"):
                # The reference value of every built-in is its entry's (fplc.builtins): one definition for all.
                return lookup(func, len(values)).reference(np, *values)
    raise TypeError(f"not a real node: {node!r}")


def _align(value: np.ndarray, node) -> np.ndarray:
    # Inside a vector expression a scalar operand gets a trailing axis of 1, so it broadcasts along the element
    # axis rather than against the batch axes.
    return value[..., None] if node.size is None and value.ndim > 0 else value


def evaluate_spec(spec, fulfillments: Mapping[str, Any], signals: Mapping[str, Any]) -> dict[str, Any]:
    """Evaluate a spec from caller-supplied fulfillments and/or signals (see `Spec.evaluate`)."""
    signal_arrays = {name: np.asarray(value, dtype=float) for name, value in signals.items()}
    columns: list[np.ndarray | None] = [None] * len(spec.leaves)
    for name, info in spec.fulfillments.items():
        if name in fulfillments:
            value = np.asarray(fulfillments[name], dtype=float)
            parts = [value] if info.size is None else [value[..., i] for i in range(info.size)]
        elif info.definition is not None:
            missing = [s for s in _signals_of(info.definition) if s not in signal_arrays]
            if missing:
                raise KeyError(f"fulfillment `{name}` needs signal(s) {', '.join(missing)}")
            value = real_value(info.definition, signal_arrays)
            # NaN only arises from signals outside their declared ranges; it counts as no fulfillment.
            value = np.clip(np.nan_to_num(value, nan=0.0), 0.0, 1.0)
            if info.size is None:
                parts = [value]
            elif info.definition.size is None:  # a scalar definition broadcast to every element
                parts = [value] * info.size
            else:
                parts = [value[..., i] for i in range(info.size)]
        else:
            raise KeyError(f"fulfillment `{name}` is supplied by the caller; give a value for it")
        for i, part in enumerate(parts):
            columns[info.leaf_start + i] = part
    batch = np.broadcast_shapes(*(np.shape(c) for c in columns)) if columns else ()
    leaves = np.stack([np.broadcast_to(c, batch) for c in columns], axis=-1) if columns else np.zeros(batch + (0,))
    lets: dict[str, np.ndarray] = {}
    utility = formula_value(spec.utility, leaves, lets)
    result: dict[str, Any] = {"utility": utility}
    for name in spec.lets:
        if name not in lets:  # an unused let still has a value worth showing
            lets[name] = formula_value(spec.lets[name], leaves)
        result[name] = lets[name]
    result["fulfillments"] = {leaf: np.clip(leaves[..., i], 0.0, 1.0) for i, leaf in enumerate(spec.leaves)}
    return result


def _signals_of(node) -> list[str]:
    return sorted(ir.signal_names(node))
