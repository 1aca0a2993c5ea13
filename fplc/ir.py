"""The checked, resolved program that every back end consumes: plain frozen data, no source details.

The checker lowers the syntax tree (`fplc.ast`) into this form:

* names are resolved: a fulfillment leaf is `Leaf(index)` into `Spec.leaves`, a let is `Let(name, body)`, a
  signal is `Signal(name)` (whole, possibly a vector) or `SignalElement(name, i)`;
* vector arguments of n-ary calls are flattened into their elements;
* infix chains and calls are the same `Mean` node.

Formula nodes (`FormulaIR`) evaluate to one fulfillment in [0, 1]. Real nodes (`RealIR`) carry their `size`:
None for a scalar, n for a vector of n elements (vectors and scalars broadcast elementwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

NEG_INF = -math.inf


# ---------------------------------------------------------------------------------------------- formulas
@dataclass(frozen=True, slots=True)
class Leaf:
    """Fulfillment number `index` of `Spec.leaves` (named `name`, e.g. "speed[2]")."""

    index: int
    name: str


@dataclass(frozen=True, slots=True)
class Const:
    value: float


@dataclass(frozen=True, slots=True)
class Mean:
    """kind "and": the power mean M_p of the operands; kind "or": 1 − M_p(1 − operands). p ≤ 0 or −inf."""

    kind: str
    p: float
    operands: tuple["FormulaIR", ...]


@dataclass(frozen=True, slots=True)
class Not:
    operand: "FormulaIR"


@dataclass(frozen=True, slots=True)
class Offset:
    """[φ]_δ = min(1, (u + max(δ, 0)) / (1 + δ)), −1 < δ ≤ 1."""

    operand: "FormulaIR"
    delta: float


@dataclass(frozen=True, slots=True)
class Emphasis:
    """φ^k = u^k, k > 0."""

    operand: "FormulaIR"
    k: float


@dataclass(frozen=True, slots=True)
class Let:
    """A named sub-formula; back ends report its value as a node and may compute it once."""

    name: str
    body: "FormulaIR"


FormulaIR = Union[Leaf, Const, Mean, Not, Offset, Emphasis, Let]


# ---------------------------------------------------------------------------------------------- real expressions
@dataclass(frozen=True, slots=True)
class Num:
    value: float
    size: None = None


@dataclass(frozen=True, slots=True)
class Signal:
    """A whole signal: a scalar (size None) or a vector of `size` elements."""

    name: str
    size: int | None


@dataclass(frozen=True, slots=True)
class SignalElement:
    name: str
    index: int
    size: None = None


@dataclass(frozen=True, slots=True)
class Unary:
    op: str  # "neg"
    operand: "RealIR"
    size: int | None


@dataclass(frozen=True, slots=True)
class Binary:
    op: str  # "+", "-", "*", "/", "^"
    left: "RealIR"
    right: "RealIR"
    size: int | None


@dataclass(frozen=True, slots=True)
class Call:
    """A built-in function (see `fplc.check.FUNCTIONS`); reductions (norm, sum, mean) have size None."""

    func: str
    args: tuple["RealIR", ...]
    size: int | None


RealIR = Union[Num, Signal, SignalElement, Unary, Binary, Call]


def walk(node):
    """Yield `node` and every node below it (formula or real), depth first, parents before children."""
    stack = [node]
    while stack:
        current = stack.pop()
        yield current
        if isinstance(current, Mean):
            stack.extend(reversed(current.operands))
        elif isinstance(current, (Not, Offset, Emphasis)):
            stack.append(current.operand)
        elif isinstance(current, Let):
            stack.append(current.body)
        elif isinstance(current, Unary):
            stack.append(current.operand)
        elif isinstance(current, Binary):
            stack.extend((current.right, current.left))
        elif isinstance(current, Call):
            stack.extend(reversed(current.args))
