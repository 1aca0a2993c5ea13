"""The propagation rules as straight-line array code: a `GuaranteePlan`, what compiled callables' `guarantees(u)`
computes for a whole batch of utility levels at once (`fplc.backends` renders it per library).

Why one pass is exact. With no leaf used both under ¬ and not, a node reached through an even number of ¬ only
ever gets a lower requirement and one reached through an odd number only an upper one; its siblings' relevant
ends (their largest for a lower requirement of an ∧, their smallest for an upper one) are their values at the
utility's best corner, which no requirement moves. So the requirement on every operand is a closed form of its
parent's requirement with constant siblings (`inversions.py`, the same formulas `spec.bound(y)` uses) and the
fixpoint is reached in one pass from the utility down. If moreover every leaf (and every let) is reached by one
path only, the input with one leaf at its bound and the others at the best corner attains each step's bound:
every bound is tight, and the plan gives the numbers of `spec.bound(y)` (to floating-point rounding, see
`MARGIN`). That is the case `exact` marks; every spec in specs/ and examples/ is one.

Otherwise (a leaf used both ways, or reached twice, as in `a ∨ a`) the same pass, run with the siblings' ranges
over the whole domain (lower and upper requirements both), is the first round of `spec.bound`'s fixpoint, and the
plan goes on with `ROUNDS − 1` further rounds of it: in each, every sibling's range is the interval evaluation of
its subtree (`mean`, `offset`, `emph` and `affine` steps: every operator is monotone in each operand, so a node's
ends are its operator at its operands' ends) over the previous round's leaf bounds widened by `MARGIN`, the
inverses take those ranges as arguments (the `_dyn` steps), and every leaf's new bounds are intersected with the
previous ones. Each round is one of `spec.bound`'s, on a box that contains its box (so by the rules'
monotonicity never stronger); what it lacks is the rounds after `ROUNDS` and the branch and bound that sees a
repeated leaf is one number, so it may still be weaker. A leaf's min above its max at some round proves the
level unreachable; the steps stay finite there (every value is clipped to [0, 1]).

A requirement is carried clipped to [0, 1] (0 for "no lower bound", 1 for "no upper bound", which is what −inf
and +inf mean for a value in [0, 1]), and levels above the utility's largest value `max_utility` are analysed at
that value (no input reaches them: any bound is true, and the one at the top is the most useful).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import ir
from .graph import FormulaGraph
from .inversions import INF, logaddexp, power_mean
from .results import ROUNDING, TOLERANCE
from .search import Analysis

# What a compiled guarantee gives away for rounding (on a bound computed in float64): far more than the
# arithmetic can differ from `spec.bound`'s (a few ulps, amplified at most by the steepest closed form), far less
# than the 1e-9 every soundness claim is made to.
MARGIN = TOLERANCE / 10
# The same where the array library computes in float32 (JAX without jax_enable_x64): 256 ulps of float32 at 1.
MARGIN_FLOAT32 = 2.0**-15
# Rounds of the fixpoint a non-exact plan runs (the first is the one pass of an exact plan). Four, measured by
# benchmarks/guarantee_rounds.py (80 random specs, 42 non-exact, 125 leaf bounds with a gap): of the one round's
# gap to spec.bound the second round closes 0.250 on average, the third and fourth 0.013 more, every later round
# under 0.001 (8 rounds: 0.264), while each round adds about as many steps as the first (evaluation 3.3x the
# one round's at four, 6.3x at eight); what is left is the branch and bound's.
ROUNDS = 4
# A mean with more operands than this (below which a leaf lies) keeps constant siblings in the further rounds.
MAX_DYNAMIC_OPERANDS = 8
# Further rounds are added only while the plan has at most this many steps: each round adds about as many steps
# as the first, so a large non-exact spec (tests/test_limits.py: 60 lets, each used twice) keeps fewer rounds —
# sound, possibly weaker — and its generated module stays a small multiple of its size. The random specs of
# benchmarks/guarantee_rounds.py have 5 steps in one round and 24 in four (means): never near it.
MAX_PLAN_STEPS = 1000

OPS = {
    "pow": "S^(1/p) for S = n·T^p − e^rest, log-scaled (∧^p with p < 0; the operand's bound given the rest)",
    "geo": "T^n / e^C (p = 0)",
    "least_min": "T if T ≤ m else 1 (least t with min(t, siblings ≥ m) ≥ T)",
    "greatest_min": "T if T < m else 1 (greatest t with min(t, siblings) ≤ T: none once a sibling is ≤ T)",
    "step": "1 if T > 0 else 0 (a sibling fixed at 0: no t reaches T > 0)",
    "affine": "a·T + b",
    "affine_below1": "a·T if T < 1 else 1",
    "root": "T^(1/k) (emphasis inverted)",
    "skip_below": "T if T > c else 0 (a requirement the operands' ranges already imply passes nothing)",
    "skip_above": "T if T < c else 1",
    "max": "the largest of the arguments (requirements from several uses intersect)",
    "min": "the smallest",
    # The further rounds of a non-exact plan: the same inverses with siblings that are earlier steps (arguments
    # after T) besides constant ones (folded into the parameters), and interval evaluation of the nodes.
    "least_min_dyn": "T if T ≤ min(siblings, m) else 1 (least_min, the siblings steps and m the constant ones)",
    "greatest_min_dyn": "T if T < min(siblings, m) else 1 (greatest_min with steps for siblings)",
    "geo_dyn": "T^n / (e^C · Π siblings) (geo with steps for siblings); a sibling at 0: step (least) or 1 (greatest)",
    "pow_dyn": "pow with steps for siblings besides the constant ones' log-sum-exp; a sibling at 0: as geo_dyn",
    "mean": "M_p of the arguments and of constant operands (their aggregate C: min, Σ log, or log-sum-exp of "
            "p·log), n operands in all (interval evaluation of an ∧)",
    "offset": "(T + s) / d, s = max(δ, 0), d = 1 + δ: the offset [T]_δ (interval evaluation)",
    "emph": "T^k: the emphasis (interval evaluation)",
}


@dataclass(frozen=True, slots=True)
class Step:
    """`out = op(args..., *params)`, then clipped to [0, 1]; `args` are earlier steps' `out` names (or "y")."""

    out: str
    op: str
    args: tuple[str, ...]
    params: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class GuaranteePlan:
    """Straight-line code from the level `y` (already clamped to [0, max_utility] and lowered by the analysis's
    rounding margin) to the least (`lower[i]`) and greatest (`upper[i]`) value of every leaf: a step name, or
    None for the domain's end (0 or 1)."""

    leaves: tuple[str, ...]
    steps: tuple[Step, ...]
    lower: tuple[str | None, ...]
    upper: tuple[str | None, ...]
    max_utility: float
    exact: bool
    rounding: float = ROUNDING


def guarantee_plan(spec) -> GuaranteePlan:
    """The plan of `spec.compile(...).guarantees(u)` for a `fplc.Spec` (every leaf over [0, 1], as `spec.bound`)."""
    return plan_formula(spec.utility, spec.leaves)


def plan_formula(utility: ir.FormulaIR, leaves) -> GuaranteePlan:
    n_leaves = len(leaves)
    graph = FormulaGraph([utility], n_leaves)
    box = [(0.0, 1.0)] * n_leaves
    lo, hi = graph.ranges(box)
    has_leaf = [False] * len(graph.nodes)
    for nid in graph.order:
        has_leaf[nid] = isinstance(graph.nodes[nid], ir.Leaf) or any(has_leaf[k] for k in graph.children[nid])
    # How many paths lead from the utility to each node (2 stands for "more than one").
    paths = [0] * len(graph.nodes)
    paths[graph.root] = 1
    for nid in reversed(graph.order):
        for kid in graph.children[nid]:
            paths[kid] = min(2, paths[kid] + paths[nid])
    # One path to every leaf also means one polarity.
    exact = all(paths[nid] < 2 for nid in graph.leaf_node.values())
    max_utility = min(1.0, Analysis(utility, leaves, {}, {}).maximise(box)[0])

    steps: list[Step] = []
    seen: dict[tuple, str] = {}  # equal steps (symmetric operands) are computed once

    def emit(op: str, args: tuple[str, ...], params: tuple[float, ...] = ()) -> str:
        key = (op, args, tuple(float(p) for p in params))
        if key not in seen:
            seen[key] = f"r{len(steps)}"
            steps.append(Step(seen[key], op, args, key[2]))
        return seen[key]

    def combine(names: list[str], op: str) -> str | None:
        names = list(dict.fromkeys(names))
        if not names:
            return None
        return names[0] if len(names) == 1 else emit(op, tuple(names))

    def skip(nid: int, L: str | None, H: str | None) -> tuple[str | None, str | None]:
        # The analysis passes nothing down from a node whose requirement its operands' ranges already imply.
        if L is not None and H is None and lo[nid] > 0.0:
            L = emit("skip_below", (L,), (lo[nid],))
        if H is not None and L is None and hi[nid] < 1.0:
            H = emit("skip_above", (H,), (hi[nid],))
        return L, H

    requirement = _requirements(graph, has_leaf, emit, combine, lambda nid: (lo.__getitem__, hi.__getitem__), skip)
    lower, upper = [], []
    for index in range(n_leaves):
        nid = graph.leaf_node.get(index)
        L, H = requirement.get(nid, (None, None)) if nid is not None else (None, None)
        lower.append(L)
        upper.append(H)
    if not exact:
        for _ in range(ROUNDS - 1):
            if len(steps) > MAX_PLAN_STEPS:
                break
            lower, upper = _further_round(graph, has_leaf, lo, hi, lower, upper, emit, combine)
    return GuaranteePlan(tuple(leaves), tuple(steps), tuple(lower), tuple(upper), max_utility, exact)


def _requirements(graph, has_leaf, emit, combine, operand_ranges, skip=None) -> dict:
    """The rules from the utility down, one pass: node id -> (lower, upper) requirement step names (None: none).
    `operand_ranges(nid)` gives the (lo, hi) functions of an operand's range its inverses use; `skip(nid, L, H)`
    may drop a requirement the node's range already implies."""
    lows: list[list[str]] = [[] for _ in graph.nodes]  # lower requirements passed to each node
    highs: list[list[str]] = [[] for _ in graph.nodes]
    lows[graph.root].append("y")
    requirement: dict[int, tuple[str | None, str | None]] = {}
    for nid in reversed(graph.order):  # parents before children
        if not has_leaf[nid]:
            continue
        L, H = combine(lows[nid], "max"), combine(highs[nid], "min")
        requirement[nid] = (L, H)
        node, kids = graph.nodes[nid], graph.children[nid]
        if isinstance(node, ir.Leaf):
            continue
        if skip is not None:
            L, H = skip(nid, L, H)
        lo_of, hi_of = operand_ranges(nid)
        for kid, low, high in _operands(node, kids, L, H, lo_of, hi_of, emit, has_leaf):
            if low is not None:
                lows[kid].append(low)
            if high is not None:
                highs[kid].append(high)
    return requirement


def _further_round(graph, has_leaf, lo, hi, lower, upper, emit, combine):
    """One more round of the fixpoint: the rules again, every sibling's range now the interval evaluation of its
    subtree over the previous round's leaf box (widened by `MARGIN`, so that the rounding of one round cannot
    make the next claim more than `spec.bound`'s would), each leaf's bounds intersected with the previous ones.
    Returns the new (lower, upper) step names per leaf."""
    box = []
    for L, H in zip(lower, upper):
        box.append((0.0 if L is None else emit("affine", (L,), (1.0, -MARGIN)),
                    1.0 if H is None else emit("affine", (H,), (1.0, MARGIN))))
    memo: dict[tuple[int, bool], str | float] = {}

    def end(nid: int, top: bool) -> str | float:
        """The lower (top False) or upper end of node nid's range over the box: a step name, or a float where it
        does not depend on the box."""
        key = (nid, top)
        if key not in memo:
            memo[key] = _evaluate(graph, nid, top, end, box, lo, hi, has_leaf, emit)
        return memo[key]

    def ranges(nid: int):
        # A mean with many operands below which a leaf lies keeps the first round's constant siblings: each
        # operand's dynamic bound names every sibling, so its code would grow with the square of their number.
        kids = [k for k in graph.children[nid] if has_leaf[k]]
        if len(kids) > MAX_DYNAMIC_OPERANDS:
            return lo.__getitem__, hi.__getitem__
        return (lambda k: end(k, False)), (lambda k: end(k, True))

    # No skip here: a requirement the operands' ranges already imply passes down requirements each implied by
    # its operand's range (the inverses are exact), so the leaves gain nothing from it, and lose nothing.
    requirement = _requirements(graph, has_leaf, emit, combine,
                                lambda nid: ranges(nid) if isinstance(graph.nodes[nid], ir.Mean) else (None, None))
    new_lower, new_upper = [], []
    for index, (L, H) in enumerate(zip(lower, upper)):
        nid = graph.leaf_node.get(index)
        a, b = requirement.get(nid, (None, None)) if nid is not None else (None, None)
        new_lower.append(combine([v for v in (L, a) if v is not None], "max"))
        new_upper.append(combine([v for v in (H, b) if v is not None], "min"))
    return new_lower, new_upper


def _complement(emit, v: str | float) -> str | float:
    return 1.0 - v if isinstance(v, float) else emit("affine", (v,), (-1.0, 1.0))


def _evaluate(graph, nid, top, end, box, lo, hi, has_leaf, emit) -> str | float:
    """Interval evaluation of one node (the end `top` of its range), its operands' ends given by `end`: every
    operator is increasing in each operand except ¬, so an end is the operator at the operands' same ends (the
    other end under ¬). Where every operand's end is a number, so is the result (graph's own interpreter)."""
    node, kids = graph.nodes[nid], graph.children[nid]
    if not has_leaf[nid]:
        return hi[nid] if top else lo[nid]
    match node:
        case ir.Leaf(index=index):
            return box[index][1 if top else 0]
        case ir.Let():
            return end(kids[0], top)
        case ir.Not():
            return _complement(emit, end(kids[0], not top))
        case ir.Offset(delta=delta):
            v, delta = end(kids[0], top), float(delta)
            if isinstance(v, float):
                return min(1.0, (v + max(delta, 0.0)) / (1.0 + delta))
            return emit("offset", (v,), (max(delta, 0.0), 1.0 + delta))
        case ir.Emphasis(k=k):
            v = end(kids[0], top)
            return v ** float(k) if isinstance(v, float) else emit("emph", (v,), (float(k),))
        case ir.Mean(kind=kind, p=p):
            p = float(p)
            values = [end(k, top) for k in kids]
            if kind == "or":  # ∨ = ¬∧¬
                values = [_complement(emit, v) for v in values]
            m = _mean(emit, p, values)
            return _complement(emit, m) if kind == "or" else m
    raise TypeError(f"bounds: no plan rule for formula node {type(node).__name__}")


def _mean(emit, p: float, values: list) -> str | float:
    """M_p of `values` (step names and floats), the floats folded into the step's parameters."""
    consts = [v for v in values if isinstance(v, float)]
    names = tuple(v for v in values if not isinstance(v, float))
    if not names:
        return power_mean(p, consts)
    n = len(values)
    if p == -INF:
        return emit("mean", names, (p, n, 0.0, min(consts, default=INF)))
    if any(c <= 0.0 for c in consts):
        return 0.0  # FPL's exact zero: one operand at 0 makes the mean 0
    if p == 0:
        return emit("mean", names, (p, n, math.log(n), math.fsum(math.log(c) for c in consts)))
    rest = -INF
    for c in consts:
        rest = logaddexp(rest, p * math.log(c))
    return emit("mean", names, (p, n, math.log(n), rest))


def _operands(node, kids, L, H, lo_of, hi_of, emit, has_leaf):
    """(kid, lower requirement name or None, upper or None) for every operand with a leaf below it: the backward
    rules of `graph.RULES`, as steps; `lo_of(k)`, `hi_of(k)` are a sibling's range (floats, or step names in the
    further rounds)."""
    match node:
        case ir.Let():
            yield kids[0], L, H
        case ir.Not():
            yield kids[0], (None if H is None else emit("affine", (H,), (-1.0, 1.0))), (
                None if L is None else emit("affine", (L,), (-1.0, 1.0)))
        case ir.Offset(delta=delta):
            delta = float(delta)
            if delta >= 0:
                low = None if L is None else emit("affine", (L,), (1.0 + delta, -delta))
                high = None if H is None else emit("affine", (H,), (1.0 + delta, -delta))
            else:
                low = None if L is None else emit("affine", (L,), (1.0 + delta, 0.0))
                high = None if H is None else emit("affine_below1", (H,), (1.0 + delta,))
            yield kids[0], low, high
        case ir.Emphasis(k=k):
            yield kids[0], (None if L is None else emit("root", (L,), (float(k),))), (
                None if H is None else emit("root", (H,), (float(k),)))
        case ir.Mean(kind=kind, p=p, operands=_):
            p = float(p)
            for i, kid in enumerate(kids):
                if not has_leaf[kid]:
                    continue  # a constant operand is only ever a sibling
                others = kids[:i] + kids[i + 1:]
                low = high = None
                if kind == "and":
                    if L is not None:
                        low = _solve(emit, "least", p, L, [hi_of(k) for k in others])
                    if H is not None:
                        high = _solve(emit, "greatest", p, H, [lo_of(k) for k in others])
                else:  # ∨ = ¬∧¬: on z = 1 − operand; a lower requirement on the ∨ is an upper one on z
                    if L is not None:
                        z = _solve(emit, "greatest", p, emit("affine", (L,), (-1.0, 1.0)),
                                   [_complement(emit, hi_of(k)) for k in others])
                        low = None if z is None else emit("affine", (z,), (-1.0, 1.0))
                    if H is not None:
                        z = _solve(emit, "least", p, emit("affine", (H,), (-1.0, 1.0)),
                                   [_complement(emit, lo_of(k)) for k in others])
                        high = None if z is None else emit("affine", (z,), (-1.0, 1.0))
                yield kid, low, high
        case _:
            raise TypeError(f"bounds: no plan rule for formula node {type(node).__name__}")


def _solve(emit, mode: str, p: float, T: str, sibs: list) -> str | None:
    """The step for `solve_each(p, T, siblings + [operand], mode)`'s answer for the operand; None when it is no
    bound for every T ("greatest" with a sibling that can be 0: it holds the mean at 0 alone). Siblings that are
    step names (the further rounds) make it a `_dyn` step, the constant ones folded into its parameters."""
    n = len(sibs) + 1
    names = tuple(s for s in sibs if not isinstance(s, float))
    if names:
        return _solve_dynamic(emit, mode, p, T, names, [s for s in sibs if isinstance(s, float)], n)
    if p == -INF:
        m = min(sibs, default=INF)
        return emit("least_min" if mode == "least" else "greatest_min", (T,), (m,))
    if any(s <= 0.0 for s in sibs):
        return emit("step", (T,)) if mode == "least" else None
    if p == 0:
        # As solve_each: the log of every sibling, summed with fsum (the constant is the same float).
        total = math.fsum(math.log(s) for s in sibs)
        return emit("geo", (T,), (n, total))
    rest = -INF
    for s in sibs:
        rest = logaddexp(rest, p * math.log(s))
    return emit("pow", (T,), (p, n, rest))



def _solve_dynamic(emit, mode, p, T, names, consts, n) -> str | None:
    if p == -INF:
        m = min(consts, default=INF)
        return emit("least_min_dyn" if mode == "least" else "greatest_min_dyn", (T, *names), (m,))
    if any(c <= 0.0 for c in consts):
        return emit("step", (T,)) if mode == "least" else None
    least = 1.0 if mode == "least" else 0.0
    if p == 0:
        return emit("geo_dyn", (T, *names), (least, n, math.fsum(math.log(c) for c in consts)))
    rest = -INF
    for c in consts:
        rest = logaddexp(rest, p * math.log(c))
    return emit("pow_dyn", (T, *names), (least, p, n, rest))
