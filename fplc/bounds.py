"""Guarantees implied by `utility ≥ y`: an interval for every fulfillment leaf, proved sound and checked for tightness.

The question: of all fulfillment vectors x ∈ [0, 1]^n with u(x) ≥ y, how small (and how large) can each leaf be?
The answer is computed in three steps (docs/bounds.md has the mathematics and the worked examples):

1. **Propagation** (the rules of the paper's minimum-fulfillment theorem, generalised to whole specs). The
   requirement [y, 1] on the utility flows down the formula; every operator is inverted exactly:
   ∧^p with n operands ≥ L ⇒ each operand ≥ the t that solves M_p(t, siblings at their largest) = L (with every
   sibling at 1 this is the paper's (n(L^p − 1) + 1)^(1/p), L^n for p = 0, L for p = −inf); an upper requirement
   uses the siblings at their smallest; ¬ swaps lower and upper; ∨ is ¬∧¬; offsets, emphasis and constants are
   inverted in closed form; a leaf that occurs several times keeps the intersection of its requirements. Sibling
   ranges come from interval evaluation over the current leaf box, and the two passes repeat to a fixpoint.
2. **Refinement.** A bound that step 1 leaves loose (a leaf repeated under both ¬ and not) is tightened by a
   branch and bound over that leaf and the leaves used both ways: a piece is excluded when the interval upper
   bound of the utility over it (every other leaf anywhere in its box) is below y.
3. **Witnesses.** For each bound, the point with this leaf at its bound and every other leaf at the value that
   maximises the utility (1 for a leaf only used positively, 0 under ¬, a searched value for a leaf used both
   ways). If that point reaches utility ≥ y (to 1e-9), the bound is attained — no larger lower bound is true — and
   the bound is marked *tight*; otherwise it is *conservative*: sound, possibly not the best.

Disjunctions give no single-operand bound when another operand can reach 1; they give a disjunctive guarantee,
"at least one of {φ, ψ} ≥ L", reported with, per alternative, the leaf bounds that alternative implies.

Numbers are IEEE doubles: the closed forms are evaluated in log space (no overflow for p = −50 and tiny inputs);
the bounds are proved for utility ≥ y − ROUNDING, so that a utility computed in floating point (a few ulps off)
can never show a leaf outside its interval; soundness is claimed and tested to 1e-9 on the leaf.

`need` is the inverse: the least level that guarantees one leaf a value, computed as the best utility of an input
that violates it (exact, not a search over y, when no leaf is used both ways).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from enum import Enum
from types import MappingProxyType
from typing import Iterable, Mapping, Sequence

from . import ir

INF = math.inf
# Two requirements that miss each other by less than this are rounding, not a contradiction.
_COLLAPSE = 1e-9
# Tolerance of the tightness certificate and of every soundness claim.
TOLERANCE = 1e-9
# The bounds hold for utility ≥ y − ROUNDING (see `analyse_formula`): floating-point utilities are that exact.
ROUNDING = 1e-14
# Resolution and budget of the branch-and-bound refinement (per leaf and direction).
_RESOLUTION = 1e-12
_BUDGET = 2000
# Mixed-polarity leaves are split down to this width in the refinement.
_MIXED_RESOLUTION = 1e-9
# How far inside its bound a witness may put the leaf when the utility is too steep there (see `witness`).
_NUDGE = 1e-9
# A piece is excluded only if the utility's upper bound misses y by more than rounding could explain.
_EXCLUDE_MARGIN = 1e-13
_MAX_ROUNDS = 50
# Disjunctive guarantees list what each alternative implies up to this many alternatives.
_MAX_BRANCHES = 32


class Relation(str, Enum):
    """Which side of a value a guarantee puts a fulfillment on. A `str` whose value is the printed sign, so it
    compares equal to "≥"/"≤", prints as one and goes into JSON as one (`need` also accepts the strings)."""

    AT_LEAST = "≥"
    AT_MOST = "≤"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @property
    def rounding(self) -> str:
        """The direction that rounds a bound of this relation without making it claim more: down for ≥."""
        return "down" if self is Relation.AT_LEAST else "up"


class Infeasible(Exception):
    """Raised inside the propagation when the requirements contradict each other (no input reaches y)."""


# ============================================================================================== results
@dataclass(frozen=True, slots=True)
class Witness:
    """A fulfillment vector that shows a bound is attained: `leaves` (name -> value) and the `utility` it gives."""

    leaves: Mapping[str, float]
    utility: float

    def to_json(self) -> dict:
        return {"leaves": dict(self.leaves), "utility": self.utility}


@dataclass(frozen=True, slots=True)
class LeafBound:
    """What `utility ≥ y` implies for one leaf: `min ≤ leaf ≤ max`.

    `tight_min` is True when a witness with the leaf at `min` reaches utility ≥ y (so no larger lower bound
    holds); False means the bound is conservative. `rule_min`/`rule_max` are what the propagation rules alone
    gave, before refinement.
    """

    name: str
    min: float
    max: float
    tight_min: bool
    tight_max: bool
    rule_min: float
    rule_max: float
    witness_min: Witness
    witness_max: Witness

    def to_json(self) -> dict:
        return {
            "min": self.min,
            "max": self.max,
            "tight_min": self.tight_min,
            "tight_max": self.tight_max,
            "rule_min": self.rule_min,
            "rule_max": self.rule_max,
        }


@dataclass(frozen=True, slots=True)
class Guarantee:
    """`at least one of operands relation value`, from the node `node`.

    `branches[i]` holds the leaf bounds (name -> (min, max)) that follow when alternative i is the one that
    holds, for the leaves where they are tighter than the overall bounds.
    """

    node: str
    operands: tuple[str, ...]
    relation: Relation
    value: float
    branches: tuple[Mapping[str, tuple[float, float]], ...]

    def to_json(self) -> dict:
        return {
            "node": self.node,
            "at_least_one_of": list(self.operands),
            "relation": self.relation.value,
            "value": self.value,
            "branches": [{k: {"min": lo, "max": hi} for k, (lo, hi) in b.items()} for b in self.branches],
        }

    def describe(self, digits: int = 2) -> str:
        value = round_out(self.value, self.relation.rounding, digits)
        return f"at least one of {{{', '.join(self.operands)}}} {self.relation} {value:.{digits}f}"


@dataclass(frozen=True, slots=True)
class BoundResult:
    """The guarantees of `utility ≥ y`. `leaves` and `nodes` keep the spec's order.

    When no input reaches utility y (`feasible` False) there is nothing to bound: `leaves` and `nodes` are empty.
    `max_utility` is an upper bound on the utility over the leaf domain (exact when no leaf is used both under ¬
    and not).
    """

    spec: str
    y: float
    feasible: bool
    max_utility: float
    leaves: Mapping[str, LeafBound]
    nodes: Mapping[str, tuple[float, float]]
    guarantees: tuple[Guarantee, ...]
    leaf_names: tuple[str, ...] = ()

    def __getitem__(self, leaf: str) -> LeafBound:
        return self.leaves[leaf]

    @property
    def tight(self) -> bool:
        """True when every reported leaf bound is attained by a witness."""
        return all(b.tight_min and b.tight_max for b in self.leaves.values())

    def to_json(self, witnesses: bool = False) -> dict:
        """The machine form: {"y", "leaves": {name: {"min", "max", ...}}, "guarantees": [...], ...}."""
        if self.feasible:
            leaves = {name: b.to_json() for name, b in self.leaves.items()}
        else:
            leaves = {name: {"min": None, "max": None} for name in self.leaf_names}
        out = {
            "y": self.y,
            "leaves": leaves,
            "guarantees": [g.to_json() for g in self.guarantees],
            "feasible": self.feasible,
            "max_utility": self.max_utility,
            "nodes": {name: {"min": lo, "max": hi} for name, (lo, hi) in self.nodes.items()},
            "spec": self.spec,
        }
        if witnesses and self.feasible:
            out["witnesses"] = {
                name: {"min": b.witness_min.to_json(), "max": b.witness_max.to_json()}
                for name, b in self.leaves.items()
            }
        return out


@dataclass(frozen=True, slots=True)
class NeedResult:
    """The smallest utility level y that guarantees `leaf relation value`.

    y is the largest utility any input violating the requirement can reach (the leaf at `value` included), plus
    the bounds' rounding margin ROUNDING, so utility ≥ y guarantees it — or, when `strict`, only utility > y does
    (the utility is flat in the leaf there).
    `method`: "exact" (no leaf used both under ¬ and not: the utility of the witness with the leaf at `value`),
    "search" (branch and bound; y is an upper bound within `gap` of the true level), "top" (only the largest
    utility the spec reaches guarantees it), "trivial" (every level does: y = 0) or "impossible" (no level
    does: y is None). `bound_at_y` is what the forward analysis reports for the leaf at level y.
    """

    leaf: str
    relation: Relation
    value: float
    y: float | None
    method: str
    gap: float = 0.0
    strict: bool = False
    bound_at_y: float | None = None

    def to_json(self) -> dict:
        return {
            "leaf": self.leaf,
            "relation": self.relation.value,
            "value": self.value,
            "y": self.y,
            "method": self.method,
            "gap": self.gap,
            "strict": self.strict,
            "bound_at_y": self.bound_at_y,
        }


# ============================================================================================== power means
def power_mean(p: float, xs: Sequence[float]) -> float:
    """M_p(xs) for p ≤ 0 with FPL's exact zeros (any operand 0 gives 0), computed without overflow."""
    m = min(xs)
    if p == -INF:
        return m
    if m <= 0.0:
        return 0.0
    n = len(xs)
    if p == 0:
        return math.exp(math.fsum(math.log(x) for x in xs) / n)
    # Scaling by the minimum keeps every (x/m)^p in (0, 1]: no overflow for very negative p.
    return min(1.0, m * (math.fsum((x / m) ** p for x in xs) / n) ** (1.0 / p))


def _exp(x: float) -> float:
    return INF if x > 709.0 else math.exp(x)


def _power_gap(p: float, target: float, sibs: Sequence[float]) -> float | None:
    """S^(1/p) for S = n·target^p − Σ sibs^p (p < 0, all values > 0), or None when S ≤ 0. Log-scaled."""
    n = len(sibs) + 1
    a0 = p * math.log(target)
    exps = [p * math.log(s) for s in sibs]
    top = max([a0, *exps])
    inner = n * math.exp(a0 - top) - math.fsum(math.exp(a - top) for a in exps)
    if inner <= 0.0:
        return None
    return _exp((top + math.log(inner)) / p)


def least_reaching(p: float, target: float, sibs: Sequence[float]) -> float:
    """The least t with M_p(t, *sibs) ≥ target. −inf: every t does; > 1 (or inf): no t in [0, 1] does.

    With every sibling 1 this is the paper's minimum-fulfillment bound (n(target^p − 1) + 1)^(1/p).
    """
    if target <= 0.0:
        return -INF
    if p == -INF:
        return target if all(s >= target for s in sibs) else INF
    if any(s <= 0.0 for s in sibs):
        return INF  # a sibling fixed at 0 makes the mean 0
    if p == 0:
        n = len(sibs) + 1
        return _exp(n * math.log(target) - math.fsum(math.log(s) for s in sibs))
    t = _power_gap(p, target, sibs)
    return INF if t is None else t


def greatest_within(p: float, target: float, sibs: Sequence[float]) -> float:
    """The greatest t with M_p(t, *sibs) ≤ target. inf: every t does."""
    if target >= 1.0:
        return INF
    if p == -INF:
        return INF if any(s <= target for s in sibs) else target
    if any(s <= 0.0 for s in sibs):
        return INF  # a sibling that can be 0 can hold the mean at 0 on its own
    if target <= 0.0:
        return 0.0
    if p == 0:
        n = len(sibs) + 1
        return _exp(n * math.log(target) - math.fsum(math.log(s) for s in sibs))
    t = _power_gap(p, target, sibs)
    return INF if t is None else t


def minimum_fulfillment_bound(p: float, n: int, y: float) -> float:
    """The paper's theorem: if M_p of n values in [0, 1] is ≥ y, every value is ≥ this (p ≤ 0)."""
    return max(0.0, least_reaching(p, y, [1.0] * (n - 1)))


# ============================================================================================== the formula graph
class _Graph:
    """The utility (and every let) as a DAG of numbered nodes; `order` lists children before parents.

    A leaf is one node however often it occurs, and so is a let: that is what makes repeated leaves take the
    intersection of their requirements and lets be analysed once.
    """

    def __init__(self, roots: Sequence[ir.FormulaIR], n_leaves: int):
        self.kind: list[str] = []
        self.param: list[float] = []
        self.children: list[tuple[int, ...]] = []
        self.ir: list[ir.FormulaIR] = []
        self.leaf_node: dict[int, int] = {}
        self.let_node: dict[str, int] = {}
        self.order: list[int] = []
        memo: dict[object, int] = {}
        self.roots = [self._add(root, memo) for root in roots]
        self.n_leaves = n_leaves

    @staticmethod
    def _key(node):
        if isinstance(node, ir.Leaf):
            return ("leaf", node.index)
        if isinstance(node, ir.Let):
            return ("let", node.name)
        return ("id", id(node))

    def _add(self, root, memo) -> int:
        # Iterative post-order: checked specs can be deep, and recursion would hit Python's limit first.
        stack = [(root, False)]
        while stack:
            node, expanded = stack.pop()
            key = self._key(node)
            if key in memo:
                continue
            kids = node.children()
            if not expanded and kids:
                stack.append((node, True))
                stack.extend((kid, False) for kid in reversed(kids) if self._key(kid) not in memo)
                continue
            nid = len(self.kind)
            memo[key] = nid
            self.ir.append(node)
            self.children.append(tuple(memo[self._key(kid)] for kid in kids))
            if isinstance(node, ir.Leaf):
                self.kind.append("leaf")
                self.param.append(float(node.index))
                self.leaf_node[node.index] = nid
            elif isinstance(node, ir.Const):
                self.kind.append("const")
                self.param.append(float(node.value))
            elif isinstance(node, ir.Mean):
                if node.kind not in ("and", "or"):
                    raise ValueError(f"unknown mean kind {node.kind!r}")
                self.kind.append(node.kind)
                self.param.append(float(node.p))
            elif isinstance(node, ir.Not):
                self.kind.append("not")
                self.param.append(0.0)
            elif isinstance(node, ir.Offset):
                self.kind.append("offset")
                self.param.append(float(node.delta))
            elif isinstance(node, ir.Emphasis):
                self.kind.append("emph")
                self.param.append(float(node.k))
            elif isinstance(node, ir.Let):
                self.kind.append("let")
                self.param.append(0.0)
                self.let_node[node.name] = nid
            else:
                raise TypeError(f"bounds: no rule for formula node {type(node).__name__}")
            self.order.append(nid)
        return memo[self._key(root)]

    # ------------------------------------------------------------------ interval evaluation
    def ranges(self, box: Sequence[tuple[float, float]]) -> tuple[list[float], list[float]]:
        """Bottom-up interval of every node when each leaf i ranges over box[i] (sound; exact per node
        when no leaf below it occurs with both polarities)."""
        lo = [0.0] * len(self.kind)
        hi = [0.0] * len(self.kind)
        for nid in self.order:
            kind, param, kids = self.kind[nid], self.param[nid], self.children[nid]
            if kind == "leaf":
                lo[nid], hi[nid] = box[int(param)]
            elif kind == "const":
                lo[nid] = hi[nid] = param
            elif kind == "and":
                lo[nid] = power_mean(param, [lo[k] for k in kids])
                hi[nid] = power_mean(param, [hi[k] for k in kids])
            elif kind == "or":
                lo[nid] = 1.0 - power_mean(param, [1.0 - lo[k] for k in kids])
                hi[nid] = 1.0 - power_mean(param, [1.0 - hi[k] for k in kids])
            elif kind == "not":
                lo[nid], hi[nid] = 1.0 - hi[kids[0]], 1.0 - lo[kids[0]]
            elif kind == "offset":
                lo[nid], hi[nid] = _offset(lo[kids[0]], param), _offset(hi[kids[0]], param)
            elif kind == "emph":
                lo[nid], hi[nid] = lo[kids[0]] ** param, hi[kids[0]] ** param
            else:  # let
                lo[nid], hi[nid] = lo[kids[0]], hi[kids[0]]
        return lo, hi

    def value(self, x: Sequence[float]) -> float:
        """The utility at one input (the same arithmetic as `ranges`, one value per node)."""
        val = [0.0] * len(self.kind)
        for nid in self.order:
            kind, param, kids = self.kind[nid], self.param[nid], self.children[nid]
            if kind == "leaf":
                val[nid] = x[int(param)]
            elif kind == "const":
                val[nid] = param
            elif kind == "and":
                val[nid] = power_mean(param, [val[k] for k in kids])
            elif kind == "or":
                val[nid] = 1.0 - power_mean(param, [1.0 - val[k] for k in kids])
            elif kind == "not":
                val[nid] = 1.0 - val[kids[0]]
            elif kind == "offset":
                val[nid] = _offset(val[kids[0]], param)
            elif kind == "emph":
                val[nid] = val[kids[0]] ** param
            else:
                val[nid] = val[kids[0]]
        return val[self.roots[0]]

    def upper(self, box: Sequence[tuple[float, float]]) -> float:
        return self.ranges(box)[1][self.roots[0]]

    # ------------------------------------------------------------------ polarity
    def polarities(self) -> list[set[int]]:
        """For every node, the signs (+1, −1) with which it reaches the utility (through how many ¬)."""
        pol: list[set[int]] = [set() for _ in self.kind]
        pol[self.roots[0]].add(1)
        for nid in reversed(self.order):
            flip = self.kind[nid] == "not"
            for kid in self.children[nid]:
                pol[kid] |= {-s for s in pol[nid]} if flip else pol[nid]
        return pol

    # ------------------------------------------------------------------ top-down propagation
    def propagate(self, box, y: float, extra: Mapping[int, tuple[float, float]] = MappingProxyType({})):
        """One pass of the rules: returns (new leaf box, requirement per node, (range lo, range hi)).

        Raises `Infeasible` when the requirements cannot all hold.
        """
        lo, hi = self.ranges(box)
        n = len(self.kind)
        req_lo = [-INF] * n
        req_hi = [INF] * n
        root = self.roots[0]
        req_lo[root] = y
        for nid, (a, b) in extra.items():
            req_lo[nid] = max(req_lo[nid], a)
            req_hi[nid] = min(req_hi[nid], b)

        def require(kid: int, a: float, b: float) -> None:
            if a > req_lo[kid]:
                req_lo[kid] = a
            if b < req_hi[kid]:
                req_hi[kid] = b

        for nid in reversed(self.order):  # parents before children
            L, H = req_lo[nid], req_hi[nid]
            if L > hi[nid] + _COLLAPSE or H < lo[nid] - _COLLAPSE or L > H + _COLLAPSE:
                raise Infeasible(nid)
            if L <= lo[nid] and H >= hi[nid]:
                continue  # already implied by the operands' ranges: nothing to pass down
            kind, param, kids = self.kind[nid], self.param[nid], self.children[nid]
            if kind in ("and", "or"):
                for kid, (a, b) in zip(kids, _mean_operands(kind, param, kids, L, H, lo, hi)):
                    require(kid, a, b)
            elif kind == "not":
                require(kids[0], 1.0 - H, 1.0 - L)
            elif kind == "offset":
                require(kids[0], *_invert_offset(L, H, param))
            elif kind == "emph":
                require(kids[0], _root(L, param), _root(H, param))
            elif kind == "let":
                require(kids[0], L, H)
            # leaf and const: the checks above are all there is

        new_box = list(box)
        for index, nid in self.leaf_node.items():
            a = max(box[index][0], req_lo[nid])
            b = min(box[index][1], req_hi[nid])
            if a > b:
                if a - b > _COLLAPSE:
                    raise Infeasible(nid)
                a = b = (a + b) / 2  # rounding collapsed a point interval
            new_box[index] = (a, b)
        return new_box, (req_lo, req_hi), (lo, hi)



def _mean_operands(kind, p, kids, L, H, lo, hi) -> list[tuple[float, float]]:
    """The interval each operand must lie in for the mean to lie in [L, H], its siblings within their ranges."""
    if kind == "and":
        # Lower: the siblings at their largest leave an operand the least to do; upper: at their smallest.
        lows = solve_each(p, L, [hi[k] for k in kids], "least")
        highs = solve_each(p, H, [lo[k] for k in kids], "greatest")
        return list(zip(lows, highs))
    # ∨ = ¬(∧ of ¬): on z = 1 − operand the mean must lie in [1 − H, 1 − L]; sibling z ∈ [1 − hi, 1 − lo].
    z_lows = solve_each(p, 1.0 - H, [1.0 - lo[k] for k in kids], "least")
    z_highs = solve_each(p, 1.0 - L, [1.0 - hi[k] for k in kids], "greatest")
    return [(1.0 - zb, 1.0 - za) for za, zb in zip(z_lows, z_highs)]


def _logaddexp(a: float, b: float) -> float:
    if a == -INF:
        return b
    if b == -INF:
        return a
    top = max(a, b)
    return top + math.log1p(math.exp(-abs(a - b)))


def solve_each(p: float, target: float, values: Sequence[float], mode: str) -> list[float]:
    """For every i, `least_reaching` (mode "least") or `greatest_within` ("greatest") of p and target with the
    siblings `values` without values[i] — in O(n), so a 1000-element vector costs no more than it must."""
    n = len(values)
    if mode == "least" and target <= 0.0:
        return [-INF] * n
    if mode == "greatest" and target >= 1.0:
        return [INF] * n
    if p == -INF:
        pre, suf = [INF] * (n + 1), [INF] * (n + 1)
        for i, v in enumerate(values):
            pre[i + 1] = min(pre[i], v)
        for i in range(n - 1, -1, -1):
            suf[i] = min(suf[i + 1], values[i])
        others = [min(pre[i], suf[i + 1]) for i in range(n)]
        if mode == "least":
            return [target if m >= target else INF for m in others]
        return [INF if m <= target else target for m in others]
    zeros = sum(1 for v in values if v <= 0.0)
    out = []
    if p == 0:
        logs = [math.log(v) if v > 0.0 else 0.0 for v in values]
        total = math.fsum(logs)
        for v, log_v in zip(values, logs):
            if zeros - (v <= 0.0) > 0:
                out.append(INF)  # a sibling at 0 holds the mean at 0 (least: unreachable; greatest: no bound)
            elif mode == "greatest" and target <= 0.0:
                out.append(0.0)
            else:
                out.append(_exp(n * math.log(target) - (total - log_v)))
        return out
    # p < 0: Σ_{j≠i} v_j^p as a log-sum-exp of p·log v_j from both ends, so no power overflows.
    exps = [p * math.log(v) if v > 0.0 else INF for v in values]
    pre, suf = [-INF] * (n + 1), [-INF] * (n + 1)
    for i, a in enumerate(exps):
        pre[i + 1] = _logaddexp(pre[i], a)
    for i in range(n - 1, -1, -1):
        suf[i] = _logaddexp(suf[i + 1], exps[i])
    for i, v in enumerate(values):
        if zeros - (v <= 0.0) > 0:
            out.append(INF)
            continue
        if mode == "greatest" and target <= 0.0:
            out.append(0.0)
            continue
        rest = _logaddexp(pre[i], suf[i + 1])
        a0 = p * math.log(target)
        top = max(a0, rest)
        inner = n * math.exp(a0 - top) - (math.exp(rest - top) if rest > -INF else 0.0)
        out.append(INF if inner <= 0.0 else _exp((top + math.log(inner)) / p))
    return out


def _nudged(t: float, direction: float) -> float:
    """t moved by _NUDGE in `direction`, rounded so that it stays within _NUDGE of t (t + 1e-9 can round to
    1.0000000000000751e-9 away, and the certificate promises 1e-9)."""
    v = t + direction * _NUDGE
    while abs(v - t) > _NUDGE:
        v = math.nextafter(v, t)
    return v


def _offset(u: float, delta: float) -> float:
    return min(1.0, (u + max(delta, 0.0)) / (1.0 + delta))


def _invert_offset(L: float, H: float, delta: float) -> tuple[float, float]:
    """The interval of u that puts [u]_δ in [L, H]."""
    if delta >= 0:
        # (u + δ)/(1 + δ) is strictly increasing and never clamps for u ≤ 1.
        return L * (1.0 + delta) - delta, H * (1.0 + delta) - delta
    # u/(1 + δ) clamped at 1: a lower requirement inverts; an upper one only below the clamp.
    return L * (1.0 + delta), (H * (1.0 + delta) if H < 1.0 else INF)


def _root(v: float, k: float) -> float:
    if v <= 0.0:
        return -INF if v == -INF else v
    if v == INF:
        return INF
    return v ** (1.0 / k)


def round_out(value: float, direction: str, digits: int) -> float:
    """Round a bound to `digits` decimals without making it claim more than it does."""
    scale = 10**digits
    # A value within 1e-12 of a printed number is that number (0.5999999999999736 prints as 0.60): the bounds
    # themselves carry a rounding margin of that order (see ROUNDING), which is no claim to print.
    snapped = round(value * scale)
    if abs(value - snapped / scale) < 1e-12:
        return snapped / scale
    return (math.floor(value * scale) if direction == "down" else math.ceil(value * scale)) / scale


# ============================================================================================== formula text
_FMT_P = {-INF: "-inf"}


def formula_text(node: ir.FormulaIR) -> str:
    """The formula in FPL's surface syntax (lets by name), for messages and guarantees."""
    return _text(node, top=True)


def _num(v: float) -> str:
    return _FMT_P.get(v, f"{v:g}")


def _text(node, top=False) -> str:
    if isinstance(node, ir.Leaf):
        return node.name
    if isinstance(node, ir.Let):
        return node.name
    if isinstance(node, ir.Const):
        return _num(node.value)
    if isinstance(node, ir.Mean):
        sym = "∧" if node.kind == "and" else "∨"
        op = sym if node.p == 0 else f"{sym}^{_num(node.p)}"
        if len(node.operands) == 1:
            return f"{op}({_text(node.operands[0], top=True)})"
        text = f" {op} ".join(_text(o) for o in node.operands)
        return text if top else f"({text})"
    if isinstance(node, ir.Not):
        return "¬" + _text(node.operand)
    if isinstance(node, ir.Offset):
        return f"[{_text(node.operand, top=True)}]_{_num(node.delta)}"
    if isinstance(node, ir.Emphasis):
        inner = _text(node.operand)
        if isinstance(node.operand, ir.Not):
            inner = f"({inner})"
        return f"{inner}^{_num(node.k)}"
    raise TypeError(f"no text for {type(node).__name__}")


# ============================================================================================== the analysis
class _Analysis:
    def __init__(self, utility: ir.FormulaIR, leaves: Sequence[str], lets: Mapping[str, ir.Let], domain):
        self.leaves = tuple(leaves)
        self.let_names = tuple(lets)
        self.graph = _Graph([utility, *lets.values()], len(self.leaves))
        self.domain = [tuple(map(float, domain.get(name, (0.0, 1.0)))) for name in self.leaves]
        for name, (a, b) in zip(self.leaves, self.domain):
            if not 0.0 <= a <= b <= 1.0:
                raise ValueError(f"domain of {name} must satisfy 0 ≤ lo ≤ hi ≤ 1, got [{a}, {b}]")
        pol = self.graph.polarities()
        self.polarity = [
            frozenset(pol[self.graph.leaf_node[i]]) if i in self.graph.leaf_node else frozenset()
            for i in range(len(self.leaves))
        ]
        self._start = None
        if any(len(p) == 2 for p in self.polarity):
            self._start = self.best_point(-1, 0.0)

    # ------------------------------------------------------------------ fixpoint
    def fixpoint(self, box, y, extra=MappingProxyType({})):
        for _ in range(_MAX_ROUNDS):
            new_box, req, rng = self.graph.propagate(box, y, extra)
            change = max((abs(a - c) + abs(b - d) for (a, b), (c, d) in zip(new_box, box)), default=0.0)
            box = new_box
            if change <= 1e-15:
                break
        return box, req, rng

    # ------------------------------------------------------------------ witnesses
    def best_point(self, i: int, t: float, enough: float = INF) -> list[float]:
        """Leaf i at t, every other leaf where it maximises the utility (i = −1: no leaf fixed).

        The search for leaves used both ways stops early when the best input overall, with leaf i at t, already
        reaches utility `enough`.
        """
        x = [a if pol == {-1} else b for (a, b), pol in zip(self.domain, self.polarity)]
        mixed = [j for j, pol in enumerate(self.polarity) if len(pol) == 2 and j != i]
        if mixed and self._start is not None:
            x = list(self._start)  # the best input overall: usually the best for the mixed leaves here too
        if i >= 0:
            x[i] = t
        if mixed and i >= 0 and self.graph.value(x) >= enough:
            return x
        # A leaf used both under ¬ and not has no best corner: coordinate ascent, each step a grid then a
        # golden-section search around the best grid point.
        for _ in range(2 if len(mixed) > 1 else 1):
            for j in mixed:
                a, b = self.domain[j]

                def f(v, j=j):
                    x[j] = v
                    return self.graph.value(x)

                x[j] = _maximise(f, a, b)
        return x

    def witness(self, i: int, t: float, y: float, side: str, hint: Sequence[float] | None = None) -> Witness:
        """The best input found with leaf i at its bound t; if that misses y, leaf i moved 1e-9 inwards.

        (At a bound where the utility is infinitely steep, a point within rounding of the bound can miss y by
        more than the tolerance; the nudge keeps the certificate honest: within 1e-9 of the bound, and ≥ y.)
        """
        candidates = [t, _nudged(t, 1.0 if side == "min" else -1.0)]
        best = None
        for k, v in enumerate(candidates):
            lo, hi = self.domain[i]
            v = min(max(v, lo), hi)
            points = [self.best_point(i, v, enough=y - TOLERANCE)]
            if hint is not None:
                hinted = list(hint)
                hinted[i] = v
                points.append(hinted)
            for x in points:
                u = self.graph.value(x)
                if best is None or u > best[1]:
                    best = (x, u)
            if best[1] >= y - (TOLERANCE if k == 0 else 0.0):
                break
        x, u = best
        return Witness(MappingProxyType(dict(zip(self.leaves, x))), u)

    # ------------------------------------------------------------------ refinement
    def refine(self, box, i: int, y: float, side: str) -> tuple[float, list[float] | None]:
        """Branch and bound: the least (side "min") or greatest ("max") value of leaf i not excluded.

        A piece is a box over leaf i and every leaf used both under ¬ and not (the only leaves whose best
        value interval evaluation cannot see); it is excluded when the utility's interval upper bound over it is
        below y. Pieces are searched in order of leaf i's edge, so whenever the search stops, every value beyond
        the current edge is excluded: the result is sound at any budget. Returns the bound and, if one was met,
        an input with leaf i at the bound and utility ≥ y (the certificate that the bound is attained).
        """
        graph = self.graph
        n = len(box)
        mixed = [j for j in range(n) if j != i and len(self.polarity[j]) == 2]
        dims = [i, *mixed]
        corner = self.best_point(i, box[i][0])
        work = list(box)
        heap = [(self._edge_key(box[i], side), 0, tuple(box[d] for d in dims))]
        counter = 1
        evals = 0
        while heap:
            _, _, piece = heapq.heappop(heap)
            edge = piece[0][0] if side == "min" else piece[0][1]
            if evals >= _BUDGET:
                return edge, None
            for d, interval in zip(dims, piece):
                work[d] = interval
            evals += 1
            if graph.upper(work) < y - _EXCLUDE_MARGIN:
                continue
            point = list(corner)
            point[i] = edge
            for d, (a, b) in zip(mixed, piece[1:]):
                point[d] = (a + b) / 2
            evals += 1
            if graph.value(point) >= y:
                return edge, point
            widths = [piece[0][1] - piece[0][0]] + [b - a for a, b in piece[1:]]
            limits = [_RESOLUTION] + [_MIXED_RESOLUTION] * len(mixed)
            splittable = [k for k, (w, lim) in enumerate(zip(widths, limits)) if w > lim]
            if not splittable:
                return edge, None
            k = max(splittable, key=lambda k: widths[k])
            a, b = piece[k]
            m = (a + b) / 2
            for half in ((a, m), (m, b)):
                child = piece[:k] + (half,) + piece[k + 1 :]
                heapq.heappush(heap, (self._edge_key(child[0], side), counter, child))
                counter += 1
        raise Infeasible(i)

    def maximise(self, box) -> tuple[float, float, list[float]]:
        """(upper, lower, point): the utility's maximum over `box` lies in [lower, upper]; `point` reaches lower.

        Exact with no mixed-polarity leaf (the best corner); otherwise branch and bound over the mixed leaves.
        """
        graph = self.graph
        mixed = [j for j in range(len(box)) if len(self.polarity[j]) == 2]
        corner = [a if pol == {-1} else b for (a, b), pol in zip(box, self.polarity)]
        work = list(box)

        def upper(piece):
            for d, interval in zip(mixed, piece):
                work[d] = interval
            return graph.upper(work)

        def point_of(piece):
            point = list(corner)
            for d, (a, b) in zip(mixed, piece):
                point[d] = (a + b) / 2
            return point

        root = tuple(box[d] for d in mixed)
        best_point = point_of(root)
        best = graph.value(best_point)
        if not mixed:
            return max(best, upper(root)), best, best_point
        heap = [(-upper(root), 0, root)]
        final = []  # pieces too small to split: their upper bounds stand
        counter, evals = 1, 0
        while heap and -heap[0][0] - best > 1e-12 and evals < _BUDGET:
            _, _, piece = heapq.heappop(heap)
            widths = [b - a for a, b in piece]
            k = max(range(len(piece)), key=widths.__getitem__)
            if widths[k] <= _MIXED_RESOLUTION:
                final.append(upper(piece))
                continue
            a, b = piece[k]
            m = (a + b) / 2
            for half in ((a, m), (m, b)):
                child = piece[:k] + (half,) + piece[k + 1 :]
                evals += 2
                bound = upper(child)
                point = point_of(child)
                value = graph.value(point)
                if value > best:
                    best, best_point = value, point
                if bound > best:
                    heapq.heappush(heap, (-bound, counter, child))
                    counter += 1
        top = max([best] + final + ([-heap[0][0]] if heap else []))
        return top, best, best_point

    @staticmethod
    def _edge_key(interval, side):
        return interval[0] if side == "min" else -interval[1]


def _maximise(f, a: float, b: float) -> float:
    """A good maximiser of f on [a, b]: a 21-point grid, then golden-section search next to the best point."""
    grid = [a + (b - a) * k / 20 for k in range(21)]
    values = [f(v) for v in grid]
    k = max(range(21), key=values.__getitem__)
    best_v, best_f = grid[k], values[k]
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, 20)]
    ratio = (math.sqrt(5) - 1) / 2
    c, d = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fc, fd = f(c), f(d)
    for _ in range(36):  # each step keeps 0.618 of the bracket: 36 steps reach 3e-9 of the grid's 0.1
        if fc > best_f:
            best_v, best_f = c, fc
        if fd > best_f:
            best_v, best_f = d, fd
        if fc >= fd:
            hi, d, fd = d, c, fc
            c = hi - ratio * (hi - lo)
            fc = f(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + ratio * (hi - lo)
            fd = f(d)
    return best_v


def leaf_polarities(spec) -> tuple[frozenset[int], ...]:
    """Per leaf of `spec` (in `spec.leaves` order), the signs with which it reaches the utility: {1} only
    positively, {-1} only under ¬ (an odd number of them), both for a leaf used both ways (whose bounds the
    refinement searches for), none for a leaf the utility does not use."""
    graph = _Graph([spec.utility], len(spec.leaves))
    pol = graph.polarities()
    return tuple(frozenset(pol[graph.leaf_node[i]]) if i in graph.leaf_node else frozenset()
                 for i in range(len(spec.leaves)))


def proven_domain(spec) -> dict[str, tuple[float, float]]:
    """The checker's proven interval of every defined fulfillment, per leaf: `analyse`'s `domain=` for a spec whose
    fulfillments are computed from signals (what `fplc bound` passes by default).

    Leaves with no definition, or whose proof gives nothing beyond [0, 1], are left out (they range over [0, 1]).
    The box is the range proof's over-approximation: a bound taken from it is true of every input, but a witness
    inside it is a fulfillment vector, not necessarily one that some signals produce.
    """
    out = {}
    for info in spec.fulfillments.values():
        if info.definition is None:
            continue
        lo, hi = max(0.0, float(info.interval[0])), min(1.0, float(info.interval[1]))
        if (lo, hi) != (0.0, 1.0) and lo <= hi:
            out.update({leaf: (lo, hi) for leaf in info.leaf_names})
    return out


def analyse(
    spec,
    y: float,
    domain: Mapping[str, tuple[float, float]] | None = None,
    only: Iterable[str] | None = None,
) -> BoundResult:
    """What `utility ≥ y` implies for every leaf of `spec` (a `fplc.Spec`), 0 < y ≤ 1.

    `domain` restricts leaves (name -> (lo, hi) within [0, 1]); by default every leaf ranges over [0, 1], the
    space the utility is defined on (fulfillments, or FQ-values in training). `only` limits refinement and
    witnesses to the named leaves (the others keep their propagated bounds); `need` uses it.
    """
    return analyse_formula(spec.utility, spec.leaves, y, lets=spec.lets, domain=domain, only=only, name=spec.name)


def analyse_formula(
    utility: ir.FormulaIR,
    leaves: Sequence[str],
    y: float,
    lets: Mapping[str, ir.Let] | None = None,
    domain: Mapping[str, tuple[float, float]] | None = None,
    only: Iterable[str] | None = None,
    name: str = "",
    with_guarantees: bool = True,
) -> BoundResult:
    """`analyse` on a bare formula whose `Leaf.index` values index `leaves`."""
    y = float(y)
    if not (0.0 < y <= 1.0):
        raise ValueError(f"y must lie in (0, 1], got {y}")
    domain = dict(domain or {})
    unknown = set(domain) - set(leaves)
    if unknown:
        raise ValueError(f"domain names unknown leaves: {', '.join(sorted(unknown))}")
    analysis = _Analysis(utility, leaves, dict(lets or {}), domain)
    graph = analysis.graph
    max_utility = analysis.maximise(analysis.domain)[0]
    # The bounds are proved for utility ≥ y − η rather than ≥ y: a utility computed in floating point can exceed
    # its exact value by a few ulps, and where the inverse is steep (1 − f³ ≥ 1 ⇒ f = 0, yet 1 − (1e-7)³ rounds
    # to 1) that would put a leaf outside an exact interval.
    level = y - min(ROUNDING, y / 2)
    try:
        if level > max_utility + _COLLAPSE:
            raise Infeasible(graph.roots[0])
        rule_box, _, _ = analysis.fixpoint(list(analysis.domain), level)
        box = list(rule_box)
        selected = list(range(len(leaves))) if only is None else [list(leaves).index(n) for n in only]
        hints: dict[tuple[int, str], list[float]] = {}
        for i in selected:
            for side in ("min", "max"):
                t = box[i][0] if side == "min" else box[i][1]
                if analysis.witness(i, t, y, side).utility >= y - TOLERANCE:
                    continue
                found, certificate = analysis.refine(box, i, level, side)
                if certificate is not None:
                    hints[(i, side)] = certificate
                box[i] = (max(box[i][0], found), box[i][1]) if side == "min" else (box[i][0], min(box[i][1], found))
        box, (req_lo, req_hi), (lo, hi) = analysis.fixpoint(box, level)
    except Infeasible:
        return BoundResult(name, y, False, max_utility, MappingProxyType({}), MappingProxyType({}), (), tuple(leaves))

    selected_set = set(selected)
    bounds = {}
    for i, leaf in enumerate(leaves):
        a, b = box[i]
        if i in selected_set:
            w_min = analysis.witness(i, a, y, "min", hints.get((i, "min")))
            w_max = analysis.witness(i, b, y, "max", hints.get((i, "max")))
            tight_min, tight_max = w_min.utility >= y - TOLERANCE, w_max.utility >= y - TOLERANCE
        else:
            w_min = w_max = Witness(MappingProxyType({}), math.nan)
            tight_min = tight_max = False
        bounds[leaf] = LeafBound(leaf, a, b, tight_min, tight_max, rule_box[i][0], rule_box[i][1], w_min, w_max)

    nodes = {"utility": (max(y, lo[graph.roots[0]]), min(1.0, hi[graph.roots[0]]))}
    for let in analysis.let_names:
        nid = graph.let_node[let]
        nodes[let] = (max(lo[nid], req_lo[nid], 0.0), min(hi[nid], req_hi[nid], 1.0))

    guarantees = _guarantees(analysis, box, level, (req_lo, req_hi), (lo, hi)) if with_guarantees else []
    return BoundResult(
        name,
        y,
        True,
        max_utility,
        MappingProxyType(bounds),
        MappingProxyType(nodes),
        tuple(guarantees),
        tuple(leaves),
    )


def _guarantees(analysis: _Analysis, box, y, req, rng) -> list[Guarantee]:
    """Disjunctive guarantees: an ∨ required ≥ L has an operand ≥ L; an ∧ required ≤ H has an operand ≤ H."""
    graph = analysis.graph
    req_lo, req_hi = req
    lo, hi = rng
    let_of = {graph.children[nid][0]: name for name, nid in graph.let_node.items()}
    out = []
    for nid in reversed(graph.order):
        kind, kids = graph.kind[nid], graph.children[nid]
        if kind == "or" and len(kids) > 1 and req_lo[nid] > 0.0:
            value, relation = req_lo[nid], Relation.AT_LEAST
            if any(lo[k] >= value for k in kids):
                continue  # some operand is ≥ value whatever the input: nothing to say
            alive = [k for k in kids if hi[k] >= value - _COLLAPSE]
            extra = lambda k: {k: (value, INF)}  # noqa: E731
        elif kind == "and" and len(kids) > 1 and req_hi[nid] < 1.0:
            value, relation = req_hi[nid], Relation.AT_MOST
            if any(hi[k] <= value for k in kids):
                continue
            alive = [k for k in kids if lo[k] <= value + _COLLAPSE]
            extra = lambda k: {k: (-INF, value)}  # noqa: E731
        else:
            continue
        alive = list(dict.fromkeys(alive))
        if len(alive) < 2:
            continue  # a single alternative is a plain bound, and the leaf bounds already carry it
        branches = []
        # Past a few dozen alternatives, what each implies is more noise than help (and a fixpoint each).
        for k in alive if len(alive) <= _MAX_BRANCHES else ():
            try:
                branch_box, _, _ = analysis.fixpoint(list(box), y, extra(k))
            except Infeasible:
                branch_box = None
            if branch_box is None:
                branches.append(MappingProxyType({}))
                continue
            tighter = {
                analysis.leaves[i]: branch_box[i]
                for i in range(len(box))
                if branch_box[i][0] > box[i][0] + 1e-12 or branch_box[i][1] < box[i][1] - 1e-12
            }
            branches.append(MappingProxyType(tighter))
        label = "utility" if nid == graph.roots[0] else let_of.get(nid, formula_text(graph.ir[nid]))
        out.append(
            Guarantee(label, tuple(formula_text(graph.ir[k]) for k in alive), relation, value, tuple(branches))
        )
    return out


# ============================================================================================== the inverse
def need(spec, leaf: str, value: float, relation: Relation | str = Relation.AT_LEAST, domain=None) -> NeedResult:
    """The smallest utility level y such that `utility ≥ y` guarantees `leaf relation value` ("≥" or "≤").

    Not a search over y: the answer is the largest utility of an input that violates the requirement, because
    exactly the levels above it force the leaf across. With no leaf used both under ¬ and not, that is the
    witness with this leaf at `value` and every other leaf at its best — the paper's bound read backwards
    (n = 2, p = −2: a ≥ 0.8250 needs M_-2(0.8250, 1) = 0.9). Otherwise a branch and bound gives it to within
    `gap`, rounded up (so the answer still guarantees the requirement).
    """
    return need_formula(spec.utility, spec.leaves, leaf, value, relation, lets=spec.lets, domain=domain)


def need_formula(utility, leaves, leaf, value, relation=Relation.AT_LEAST, lets=None, domain=None) -> NeedResult:
    """`need` on a bare formula (see `analyse_formula`)."""
    if leaf not in leaves:
        raise KeyError(leaf)
    try:
        relation = Relation(relation)
    except ValueError:
        raise ValueError(f"relation must be ≥ or ≤, got {relation!r}") from None
    at_least = relation is Relation.AT_LEAST
    value = float(value)
    i = list(leaves).index(leaf)
    analysis = _Analysis(utility, leaves, dict(lets or {}), dict(domain or {}))
    lo_dom, hi_dom = analysis.domain[i]
    ok = _holds(relation, value)

    def bound(y: float) -> float | None:
        if not 0.0 < y <= 1.0:
            return None
        result = analyse_formula(utility, leaves, y, lets=lets, domain=domain, only=[leaf], with_guarantees=False)
        if not result.feasible:
            return None
        b = result.leaves[leaf]
        return b.min if at_least else b.max

    if (at_least and value <= lo_dom) or (not at_least and value >= hi_dom):
        return NeedResult(leaf, relation, value, 0.0, "trivial", bound_at_y=lo_dom if at_least else hi_dom)
    # The inverse, directly: the best utility among inputs that violate the requirement (the leaf on the wrong
    # side of `value`, or at it). Any level above that forces the leaf across.
    region = list(analysis.domain)
    region[i] = (lo_dom, min(value, hi_dom)) if at_least else (max(value, lo_dom), hi_dom)
    y, y_low, point = analysis.maximise(region)
    top, top_low, _ = analysis.maximise(analysis.domain)
    if y >= top_low - 1e-12:
        # The violating region holds (nearly) the best input: only the very top level can still guarantee it,
        # when the best inputs sit exactly at `value` ([a]_-0.5 needs a ≥ 0.5 only at utility 1).
        at = bound(min(top, 1.0))
        if at is not None and ok(at):
            return NeedResult(leaf, relation, value, min(top, 1.0), "top", bound_at_y=at)
        return NeedResult(leaf, relation, value, None, "impossible", bound_at_y=at)
    exact = not any(len(pol) == 2 for pol in analysis.polarity)
    # Flat: an input strictly inside the violating region reaches y, so y itself does not force the leaf.
    inside = list(point)
    inside[i] = point[i] - 1e-7 if at_least else point[i] + 1e-7
    strict = abs(point[i] - value) > 1e-7 or (
        region[i][0] <= inside[i] <= region[i][1] and analysis.graph.value(inside) >= y
    )
    # The forward bounds are proved for utility ≥ y − ROUNDING; the level that makes them show the requirement
    # is the violators' best plus that margin.
    level = min(1.0, y + ROUNDING)
    return NeedResult(
        leaf, relation, value, level, "exact" if exact else "search", gap=y - y_low, strict=strict,
        bound_at_y=bound(level),
    )


def _holds(relation: Relation, value: float, tolerance: float = TOLERANCE):
    if relation is Relation.AT_LEAST:
        return lambda b: b >= value - tolerance
    return lambda b: b <= value + tolerance
