"""The formula as a DAG of numbered IR nodes, and the one table of rules the analysis reads per node class.

A leaf is one node however often it occurs, and so is a let: that is what makes repeated leaves take the
intersection of their requirements and lets be analysed once. Every node keeps its `fplc.ir` node; there is no
second encoding of the formula.

Each IR class has one `Rule` (`RULES`):

* `forward(node)` builds the node's operator on its operands' values. It is the one interpreter: `value` runs
  it on numbers, `ranges` on the two ends of intervals (every FPL operator is increasing in each operand except
  ¬, whose rule says `decreasing`, so an interval's ends map to the ends of the result);
* `backward(node, L, H, kids, lo, hi)` passes the requirement "this node ∈ [L, H]" to its operands, each operator
  inverted exactly (`inversions.py`), the siblings within their current ranges;
* `decreasing` also gives polarity: the number of ¬ between a node and the utility.

A node class without a rule is a clear error when the graph is built, not a silent fallthrough.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Iterable, Mapping, Sequence

from .. import ir
from .inversions import INF, invert_offset, mean_operands, offset, power_mean, root

# Two requirements that miss each other by less than this are rounding, not a contradiction.
COLLAPSE = 1e-9

Operator = Callable[[Sequence[float]], float]
Requirements = Iterable[tuple[int, float, float]]


class Infeasible(Exception):
    """Raised inside the propagation when the requirements contradict each other (no input reaches y)."""


# ---------------------------------------------------------------------------------------------- the rules
def _const(node: ir.Const) -> Operator:
    value = float(node.value)
    return lambda xs: value


def _mean(node: ir.Mean) -> Operator:
    p = float(node.p)
    if node.kind == "and":
        return lambda xs: power_mean(p, xs)
    if node.kind == "or":
        return lambda xs: 1.0 - power_mean(p, [1.0 - x for x in xs])
    raise ValueError(f"unknown mean kind {node.kind!r}")


def _offset(node: ir.Offset) -> Operator:
    delta = float(node.delta)
    return lambda xs: offset(xs[0], delta)


def _emphasis(node: ir.Emphasis) -> Operator:
    k = float(node.k)
    return lambda xs: xs[0] ** k


def _mean_back(node: ir.Mean, L, H, kids, lo, hi) -> Requirements:
    for kid, (a, b) in zip(kids, mean_operands(node.kind, float(node.p), kids, L, H, lo, hi)):
        yield kid, a, b


def _none(node, L, H, kids, lo, hi) -> Requirements:
    return ()  # a leaf or a constant: the range checks are all there is


@dataclass(frozen=True, slots=True)
class Rule:
    forward: Callable[[object], Operator | None]  # None: a leaf, whose value is an input
    backward: Callable[..., Requirements]
    decreasing: bool = False


RULES: Mapping[type, Rule] = MappingProxyType({
    ir.Leaf: Rule(lambda node: None, _none),
    ir.Const: Rule(_const, _none),
    ir.Mean: Rule(_mean, _mean_back),
    ir.Not: Rule(lambda node: lambda xs: 1.0 - xs[0],
                 lambda node, L, H, kids, lo, hi: ((kids[0], 1.0 - H, 1.0 - L),), decreasing=True),
    ir.Offset: Rule(_offset, lambda node, L, H, kids, lo, hi: ((kids[0], *invert_offset(L, H, float(node.delta))),)),
    ir.Emphasis: Rule(_emphasis, lambda node, L, H, kids, lo, hi: ((kids[0], root(L, float(node.k)), root(H, float(node.k))),)),
    ir.Let: Rule(lambda node: lambda xs: xs[0], lambda node, L, H, kids, lo, hi: ((kids[0], L, H),)),
})


def _key(node):
    match node:
        case ir.Leaf(index=index):
            return ("leaf", index)
        case ir.Let(name=name):
            return ("let", name)
    return ("id", id(node))


# ---------------------------------------------------------------------------------------------- the graph
class FormulaGraph:
    """The utility (and every let) as a DAG of numbered nodes.

    `nodes[i]` is node i's IR node, `children[i]` its operands' numbers, `order` lists children before parents,
    `roots` the numbers of the formulas it was built from (the utility first), `leaf_node` maps a leaf index to
    its node and `let_node` a let's name to its node.
    """

    def __init__(self, roots: Sequence[ir.FormulaIR], n_leaves: int):
        self.nodes: list[ir.FormulaIR] = []
        self.children: list[tuple[int, ...]] = []
        self.order: list[int] = []
        self.leaf_node: dict[int, int] = {}
        self.let_node: dict[str, int] = {}
        self._ops: list[Operator | None] = []
        self._rules: list[Rule] = []
        memo: dict[object, int] = {}
        self.roots = [self._add(root, memo) for root in roots]
        self.n_leaves = n_leaves

    def _add(self, root, memo) -> int:
        # Iterative post-order: checked specs can be deep, and recursion would hit Python's limit first.
        stack = [(root, False)]
        while stack:
            node, expanded = stack.pop()
            key = _key(node)
            if key in memo:
                continue
            kids = node.children()
            if not expanded and kids:
                stack.append((node, True))
                stack.extend((kid, False) for kid in reversed(kids) if _key(kid) not in memo)
                continue
            rule = RULES.get(type(node))
            if rule is None:
                raise TypeError(f"bounds: no rule for formula node {type(node).__name__}")
            nid = len(self.nodes)
            memo[key] = nid
            self.nodes.append(node)
            self.children.append(tuple(memo[_key(kid)] for kid in kids))
            self._rules.append(rule)
            self._ops.append(rule.forward(node))
            match node:
                case ir.Leaf(index=index):
                    self.leaf_node[index] = nid
                case ir.Let(name=name):
                    self.let_node[name] = nid
            self.order.append(nid)
        return memo[_key(root)]

    @property
    def root(self) -> int:
        """The utility's node."""
        return self.roots[0]

    # ------------------------------------------------------------------ the interpreter
    def _up(self, low: Sequence[float], high: Sequence[float] | None) -> tuple[list[float], list[float]]:
        """Bottom-up: every node's value (high None: the leaves are the numbers `low`) or interval (leaf i in
        [low[i], high[i]])."""
        lo = [0.0] * len(self.nodes)
        hi = lo if high is None else [0.0] * len(self.nodes)
        ops, children, rules = self._ops, self.children, self._rules
        for nid in self.order:
            op = ops[nid]
            if op is None:  # a leaf
                index = self.nodes[nid].index
                lo[nid] = low[index]
                if high is not None:
                    hi[nid] = high[index]
                continue
            kids = children[nid]
            a = op([lo[k] for k in kids])
            if high is None:
                lo[nid] = a
                continue
            b = op([hi[k] for k in kids])
            lo[nid], hi[nid] = (b, a) if rules[nid].decreasing else (a, b)
        return lo, hi

    def value(self, x: Sequence[float]) -> float:
        """The utility at one input x (one value per leaf)."""
        return self._up(x, None)[0][self.roots[0]]

    def ranges(self, box: Sequence[tuple[float, float]]) -> tuple[list[float], list[float]]:
        """The interval (lo, hi per node) of every node when each leaf i ranges over box[i]: sound, and exact
        per node when no leaf below it occurs with both polarities."""
        return self._up([a for a, _ in box], [b for _, b in box])

    def upper(self, box: Sequence[tuple[float, float]]) -> float:
        return self.ranges(box)[1][self.roots[0]]

    # ------------------------------------------------------------------ polarity
    def polarities(self) -> list[set[int]]:
        """For every node, the signs (+1, −1) with which it reaches the utility (through how many ¬)."""
        pol: list[set[int]] = [set() for _ in self.nodes]
        pol[self.roots[0]].add(1)
        for nid in reversed(self.order):
            flip = self._rules[nid].decreasing
            for kid in self.children[nid]:
                pol[kid] |= {-s for s in pol[nid]} if flip else pol[nid]
        return pol

    # ------------------------------------------------------------------ top-down propagation
    def propagate(self, box, y: float, extra: Mapping[int, tuple[float, float]] = MappingProxyType({})):
        """One pass of the rules: returns (new leaf box, requirement per node, (range lo, range hi)).

        Raises `Infeasible` when the requirements cannot all hold.
        """
        lo, hi = self.ranges(box)
        n = len(self.nodes)
        req_lo = [-INF] * n
        req_hi = [INF] * n
        req_lo[self.roots[0]] = y
        for nid, (a, b) in extra.items():
            req_lo[nid] = max(req_lo[nid], a)
            req_hi[nid] = min(req_hi[nid], b)

        for nid in reversed(self.order):  # parents before children
            L, H = req_lo[nid], req_hi[nid]
            if L > hi[nid] + COLLAPSE or H < lo[nid] - COLLAPSE or L > H + COLLAPSE:
                raise Infeasible(nid)
            if L <= lo[nid] and H >= hi[nid]:
                continue  # already implied by the operands' ranges: nothing to pass down
            for kid, a, b in self._rules[nid].backward(self.nodes[nid], L, H, self.children[nid], lo, hi):
                if a > req_lo[kid]:
                    req_lo[kid] = a
                if b < req_hi[kid]:
                    req_hi[kid] = b

        new_box = list(box)
        for index, nid in self.leaf_node.items():
            a = max(box[index][0], req_lo[nid])
            b = min(box[index][1], req_hi[nid])
            if a > b:
                if a - b > COLLAPSE:
                    raise Infeasible(nid)
                a = b = (a + b) / 2  # rounding collapsed a point interval
            new_box[index] = (a, b)
        return new_box, (req_lo, req_hi), (lo, hi)
