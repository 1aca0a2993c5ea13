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

That branch and bound has no closed form, so a non-exact plan also carries a table: `spec.bound(y)`'s own numbers
(one `Analysis`, built as `spec.bound` builds its own, for all the levels) at the levels `table_levels` picks —
the multiples of 1/32 below `max_utility` and `max_utility` itself, coarser and then none for a larger spec, by
its size (never by a clock). Utility ≥ u implies utility ≥ every tabulated level y_k ≤ u, so what the analysis
proved at the largest such level holds at u too, and `guarantees(u)` takes per leaf the stronger of the rounds'
bound and that row's: at least as strong as either, `spec.bound(u)` itself at the tabulated levels, a step
function (gradient 0) between them. Each row is the strongest of those at or below its level, so the table is
monotone even where the search's budget is not; a level the analysis proves unreachable gets the empty interval
(min 1, max 0), the proof the rounds give where they find it.

A requirement is carried clipped to [0, 1] (0 for "no lower bound", 1 for "no upper bound", which is what −inf
and +inf mean for a value in [0, 1]), and levels above the utility's largest value `max_utility` are analysed at
that value (no input reaches them: any bound is true, and the one at the top is the most useful).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from .. import ir
from .api import analyse_level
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
# The table of a non-exact plan: `spec.bound`'s own numbers (its branch and bound included) at the multiples of
# 1/TABLE_RESOLUTION below max_utility and at max_utility, which `guarantees(u)` takes at the largest tabulated
# level ≤ u. A power of two, so that every coarser table's levels are among a finer one's and 1/2, 1/4, 3/4 are
# levels of all. Each level's analysis runs, per leaf and side, a witness search (coordinate ascent over the leaves
# used both ways) and a branch and bound (over pieces of the leaf and of those leaves) of at most a fixed number of
# evaluations of the whole graph, so a table costs at most a constant times its size, levels × nodes × leaves ×
# (1 + leaves used both ways): the resolution is halved until that is at most TABLE_WORK, and a spec that needs a
# resolution below TABLE_MIN_RESOLUTION gets no table (tests/test_limits.py's 60 lets). Measured
# (benchmarks/guarantee_table.py) at up to about 2 ms of CPU per unit of size, so at most about a second per spec
# per machine like ours, and most far less. Sizes, not seconds: the same spec always gets the same table.
TABLE_RESOLUTION = 32
TABLE_MIN_RESOLUTION = 8
TABLE_WORK = 512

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
    # The table (non-exact plans; empty otherwise): levels y_1 < ... < y_K, and per level the analysis's least and
    # greatest value of every leaf given utility ≥ y_k — monotone in k (each row the strongest of those at or
    # below it), (1, 0) for every leaf where it proves no input reaches y_k.
    table_levels: tuple[float, ...] = ()
    table_min: tuple[tuple[float, ...], ...] = ()
    table_max: tuple[tuple[float, ...], ...] = ()


def guarantee_plan(spec) -> GuaranteePlan:
    """The plan of `spec.compile(...).guarantees(u)` for a `fplc.Spec` (every leaf over [0, 1], as `spec.bound`)."""
    return plan_formula(spec.utility, spec.leaves, spec.lets)


def plan_formula(utility: ir.FormulaIR, leaves, lets=None) -> GuaranteePlan:
    """The plan for a bare formula whose `Leaf.index` values index `leaves`; `lets` (name -> `ir.Let`) are only
    passed on to the analysis that a non-exact plan's table runs, as `spec.bound` passes them."""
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
    top = Analysis(utility, leaves, {}, {}).maximise(box)[0]
    max_utility = min(1.0, top)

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
    table = ((), (), ())
    levels = ()
    if not exact:
        polarity = graph.polarities()
        both_ways = sum(len(polarity[nid]) == 2 for nid in graph.leaf_node.values())
        levels = table_levels(max_utility, len(graph.nodes) * len(graph.leaf_node) * (1 + both_ways))
    if levels:
        table = _table(utility, tuple(leaves), tuple((lets or {}).items()), top, levels)
    return GuaranteePlan(tuple(leaves), tuple(steps), tuple(lower), tuple(upper), max_utility, exact, ROUNDING,
                         *table)


def table_levels(max_utility: float, size: int) -> tuple[float, ...]:
    """The levels a non-exact plan tabulates for a utility whose largest value is at most `max_utility`, `size`
    its graph's nodes × leaves × (1 + leaves used both ways): the multiples of 1/r below max_utility and
    max_utility itself, r the largest power of two ≤ TABLE_RESOLUTION with levels × size ≤ TABLE_WORK; none if
    that r is below TABLE_MIN_RESOLUTION."""
    resolution = TABLE_RESOLUTION
    while resolution >= max(TABLE_MIN_RESOLUTION, 1) and max_utility > 0.0:
        levels = tuple(k / resolution for k in range(1, resolution + 1) if k / resolution < max_utility)
        levels += (max_utility,)
        if len(levels) * size <= TABLE_WORK:
            return levels
        resolution //= 2
    return ()


@lru_cache(maxsize=64)  # one spec compiled for several libraries, or again, analyses once
def _table(utility, leaves, lets, top, levels):
    """(levels, min rows, max rows): `spec.bound(y)`'s numbers at every level (one analysis, as `spec.bound`'s:
    the lets passed on, every leaf over [0, 1]; `top` the plan's maximum of the utility, the same where there
    are no lets), each row made the strongest of those at or below its level."""
    analysis = Analysis(utility, leaves, dict(lets), {})
    if lets:
        top = analysis.maximise(analysis.domain)[0]
    mins, maxs = [], []
    low, high = [0.0] * len(leaves), [1.0] * len(leaves)
    for y in levels:
        result = analyse_level(analysis, top, y, with_guarantees=False)
        if result.feasible:
            # utility ≥ u ≥ y also means utility ≥ every lower level: what those imply holds as well.
            low = [max(a, result.leaves[name].min) for a, name in zip(low, leaves)]
            high = [min(b, result.leaves[name].max) for b, name in zip(high, leaves)]
        else:  # no input reaches y: every bound is true, and the empty interval says so (as the rounds' would)
            low, high = [1.0] * len(leaves), [0.0] * len(leaves)
        mins.append(tuple(low))
        maxs.append(tuple(high))
    return levels, tuple(mins), tuple(maxs)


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
