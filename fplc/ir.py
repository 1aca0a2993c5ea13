"""The checked, resolved program that every back end consumes: plain frozen data, no source details.

The checker lowers the syntax tree (`fplc.ast`) into this form:

* names are resolved: a fulfillment leaf is `Leaf(index)` into `Spec.leaves`, a let is `Let(name, body)`, a
  signal is `Signal(name)` (whole, possibly a vector) or `SignalElement(name, i)`;
* vector arguments of n-ary calls are flattened into their elements;
* infix chains and calls are the same `Mean` node.

Every node lists its sub-nodes with `children()` (in evaluation order; a leaf has none) and rebuilds itself
with new ones with `map_children(fn)`: the one child traversal that `walk` and every pass use.

Formula nodes (`FormulaIR`) evaluate to one fulfillment in [0, 1]. Real nodes (`RealIR`) carry their `size`:
None for a scalar, n for a vector of n elements (vectors and scalars broadcast elementwise).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Union

class _Shared:
    """Hashing for composite nodes, computed once per node.

    A let used twice is one object referenced twice, so the IR is a DAG: `let l1 = l0 ∧ ¬l0` twenty times over
    is 2^20 paths but 60 nodes. The generated dataclass hash would walk every path on every lookup (seconds at
    20 lets, unbounded after); a node caches its hash in `_hash` on first use, so hashing a DAG costs its size.
    The cache is dropped on pickling (string hashes differ between processes) and ignored by `==` and repr.
    """

    __slots__ = ()

    def __hash__(self) -> int:
        cached = self._hash
        if cached is None:
            cached = hash((type(self).__name__,) + tuple(getattr(self, f.name) for f in _fields(type(self))))
            object.__setattr__(self, "_hash", cached)
        return cached

    def __eq__(self, other) -> bool:
        if self is other:
            return True
        if type(other) is not type(self):
            return NotImplemented
        return _same(self, other)

    def __ne__(self, other) -> bool:
        equal = self.__eq__(other)
        return equal if equal is NotImplemented else not equal

    def __reduce__(self):
        return type(self), tuple(getattr(self, f.name) for f in _fields(type(self)))


def _same(a: _Shared, b: _Shared) -> bool:
    """Structural equality of two composite nodes, in time linear in the size of the DAGs.

    The dataclass `__eq__` compares field tuples recursively; Python's shortcut for identical objects keeps that
    cheap inside one tree, but two equal trees built apart (the same spec parsed twice, as a cache keyed by nodes
    sees) share no objects, and each shared let doubles the paths compared: 0.1 s at 18 lets, ~1.8x per level.
    Here every pair of nodes is compared once, and the cached hashes reject most unequal pairs without a walk.
    """
    proven: set[tuple[int, int]] = set()
    pending = [(a, b)]
    while pending:
        x, y = pending.pop()
        if hash(x) != hash(y):
            return False
        for name in (f.name for f in _fields(type(x))):
            left, right = getattr(x, name), getattr(y, name)
            pairs = zip(left, right) if isinstance(left, tuple) else ((left, right),)
            if isinstance(left, tuple) and (not isinstance(right, tuple) or len(left) != len(right)):
                return False
            for u, v in pairs:
                if u is v:
                    continue
                if isinstance(u, _Shared):
                    if type(u) is not type(v):
                        return False
                    if (id(u), id(v)) not in proven:
                        proven.add((id(u), id(v)))
                        pending.append((u, v))
                elif u != v:
                    return False
    return True


class _Atom:
    """A node without sub-nodes."""

    __slots__ = ()

    def children(self) -> tuple:
        return ()

    def map_children(self, fn):
        return self


_FIELDS: dict[type, tuple] = {}


def _fields(cls) -> tuple:
    if cls not in _FIELDS:
        _FIELDS[cls] = tuple(f for f in fields(cls) if f.init)
    return _FIELDS[cls]


def _cache() -> object:
    return field(default=None, init=False, repr=False, compare=False)


# ---------------------------------------------------------------------------------------------- formulas
@dataclass(frozen=True, slots=True)
class Leaf(_Atom):
    """Fulfillment number `index` of `Spec.leaves` (named `name`, e.g. "speed[2]")."""

    index: int
    name: str


@dataclass(frozen=True, slots=True)
class Const(_Atom):
    value: float


@dataclass(frozen=True, slots=True)
class Mean(_Shared):
    """kind "and": the power mean M_p of the operands; kind "or": 1 − M_p(1 − operands). p ≤ 0 or −inf."""

    kind: str
    p: float
    operands: tuple["FormulaIR", ...]
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return self.operands

    def map_children(self, fn):
        return Mean(self.kind, self.p, tuple(fn(x) for x in self.operands))


@dataclass(frozen=True, slots=True)
class Not(_Shared):
    operand: "FormulaIR"
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return (self.operand,)

    def map_children(self, fn):
        return Not(fn(self.operand))


@dataclass(frozen=True, slots=True)
class Offset(_Shared):
    """[φ]_δ = min(1, (u + max(δ, 0)) / (1 + δ)), −1 < δ ≤ 1."""

    operand: "FormulaIR"
    delta: float
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return (self.operand,)

    def map_children(self, fn):
        return Offset(fn(self.operand), self.delta)


@dataclass(frozen=True, slots=True)
class Emphasis(_Shared):
    """φ^k = u^k, k > 0."""

    operand: "FormulaIR"
    k: float
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return (self.operand,)

    def map_children(self, fn):
        return Emphasis(fn(self.operand), self.k)


@dataclass(frozen=True, slots=True)
class Let(_Shared):
    """A named sub-formula; back ends report its value as a node and may compute it once."""

    name: str
    body: "FormulaIR"
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return (self.body,)

    def map_children(self, fn):
        return Let(self.name, fn(self.body))


FormulaIR = Union[Leaf, Const, Mean, Not, Offset, Emphasis, Let]


# ---------------------------------------------------------------------------------------------- real expressions
@dataclass(frozen=True, slots=True)
class Num(_Atom):
    value: float
    size: None = None


@dataclass(frozen=True, slots=True)
class Signal(_Atom):
    """A whole signal: a scalar (size None) or a vector of `size` elements."""

    name: str
    size: int | None


@dataclass(frozen=True, slots=True)
class SignalElement(_Atom):
    name: str
    index: int
    size: None = None


@dataclass(frozen=True, slots=True)
class Unary(_Shared):
    op: str  # "neg"
    operand: "RealIR"
    size: int | None
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return (self.operand,)

    def map_children(self, fn):
        return Unary(self.op, fn(self.operand), self.size)


@dataclass(frozen=True, slots=True)
class Binary(_Shared):
    op: str  # "+", "-", "*", "/", "^"
    left: "RealIR"
    right: "RealIR"
    size: int | None
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return (self.left, self.right)

    def map_children(self, fn):
        return Binary(self.op, fn(self.left), fn(self.right), self.size)


@dataclass(frozen=True, slots=True)
class Call(_Shared):
    """A built-in function (see `fplc.check.FUNCTIONS`); reductions (norm, sum, mean) have size None."""

    func: str
    args: tuple["RealIR", ...]
    size: int | None
    _hash: int | None = _cache()

    def children(self) -> tuple:
        return self.args

    def map_children(self, fn):
        return Call(self.func, tuple(fn(x) for x in self.args), self.size)


RealIR = Union[Num, Signal, SignalElement, Unary, Binary, Call]


def walk(node):
    """Yield `node` and every node below it (formula or real), depth first, parents before children."""
    stack = [node]
    while stack:
        current = stack.pop()
        yield current
        stack.extend(reversed(current.children()))


def signal_names(node) -> frozenset[str]:
    """The signals a real expression reads (whole, or one element); empty for a constant one."""
    names = set()
    for current in walk(node):
        match current:
            case Signal(name=name) | SignalElement(name=name):
                names.add(name)
    return frozenset(names)


# A dataclass that compares by value generates its own (uncached) __hash__ over the inherited one; put the
# cached one back on every composite node.
# The same for equality: the generated __eq__ walks every path of a DAG (see `_same`).
for _cls in (Mean, Not, Offset, Emphasis, Let, Unary, Binary, Call):
    _cls.__hash__ = _Shared.__hash__  # type: ignore[method-assign]
    _cls.__eq__ = _Shared.__eq__  # type: ignore[method-assign]
    _cls.__ne__ = _Shared.__ne__  # type: ignore[method-assign]
