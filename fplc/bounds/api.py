"""The entry points: `analyse` (what `utility ≥ y` implies for every leaf), its disjunctive guarantees, and the
leaf domains a spec already proves (`proven_domain`)."""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Iterable, Mapping, Sequence

from .. import ir
from .graph import COLLAPSE, FormulaGraph, Infeasible
from .inversions import INF
from .results import ROUNDING, TOLERANCE, BoundResult, Guarantee, LeafBound, Relation, Witness
from .search import Analysis
from .text import formula_text

# Disjunctive guarantees list what each alternative implies up to this many alternatives.
_MAX_BRANCHES = 32


def leaf_polarities(spec) -> tuple[frozenset[int], ...]:
    """Per leaf of `spec` (in `spec.leaves` order), the signs with which it reaches the utility: {1} only
    positively, {-1} only under ¬ (an odd number of them), both for a leaf used both ways (whose bounds the
    refinement searches for), none for a leaf the utility does not use."""
    graph = FormulaGraph([spec.utility], len(spec.leaves))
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
    analysis = Analysis(utility, leaves, dict(lets or {}), domain)
    max_utility = analysis.maximise(analysis.domain)[0]
    return analyse_level(analysis, max_utility, y, only=only, name=name, with_guarantees=with_guarantees)


def analyse_level(
    analysis: Analysis,
    max_utility: float,
    y: float,
    only: Iterable[str] | None = None,
    name: str = "",
    with_guarantees: bool = True,
) -> BoundResult:
    """`analyse_formula` at level y on an `Analysis` already built, `max_utility` its `maximise` over its domain:
    what a table of many levels (`fplc.bounds.plan`) calls, so that it builds and maximises once."""
    leaves, graph = analysis.leaves, analysis.graph
    # The bounds are proved for utility ≥ y − η rather than ≥ y: a utility computed in floating point can exceed
    # its exact value by a few ulps, and where the inverse is steep (1 − f³ ≥ 1 ⇒ f = 0, yet 1 − (1e-7)³ rounds
    # to 1) that would put a leaf outside an exact interval.
    level = y - min(ROUNDING, y / 2)
    try:
        if level > max_utility + COLLAPSE:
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


def _guarantees(analysis: Analysis, box, y, req, rng) -> list[Guarantee]:
    """Disjunctive guarantees: an ∨ required ≥ L has an operand ≥ L; an ∧ required ≤ H has an operand ≤ H."""
    graph = analysis.graph
    req_lo, req_hi = req
    lo, hi = rng
    let_of = {graph.children[nid][0]: name for name, nid in graph.let_node.items()}
    out = []
    for nid in reversed(graph.order):
        node, kids = graph.nodes[nid], graph.children[nid]
        kind = node.kind if isinstance(node, ir.Mean) else None
        if kind == "or" and len(kids) > 1 and req_lo[nid] > 0.0:
            value, relation = req_lo[nid], Relation.AT_LEAST
            if any(lo[k] >= value for k in kids):
                continue  # some operand is ≥ value whatever the input: nothing to say
            alive = [k for k in kids if hi[k] >= value - COLLAPSE]
            extra = lambda k: {k: (value, INF)}  # noqa: E731
        elif kind == "and" and len(kids) > 1 and req_hi[nid] < 1.0:
            value, relation = req_hi[nid], Relation.AT_MOST
            if any(hi[k] <= value for k in kids):
                continue
            alive = [k for k in kids if lo[k] <= value + COLLAPSE]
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
        label = "utility" if nid == graph.roots[0] else let_of.get(nid, formula_text(node))
        out.append(
            Guarantee(label, tuple(formula_text(graph.nodes[k]) for k in alive), relation, value, tuple(branches))
        )
    return out
