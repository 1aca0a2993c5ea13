"""The one code generator: `fplc.ir` -> the source of a standalone Python module for a `Target`.

The module it writes is the prelude of the target (copied verbatim, then the built-ins' helpers) followed by
three functions:

    utility(F)            (..., n) fulfillments -> (...) utility
    nodes(F)              -> {let name: (...), ..., "utility": (...)}
    fulfillments(signals) {signal name: (..., *shape)} -> (..., n) in `LEAVES` order

Each IR node becomes one line (SSA style), so the module reads like the spec. Equal subtrees are computed once
(the IR is hashable data, so a dict finds them), lets keep their names, constant subtrees are folded here with
the reference interpreter's own arithmetic, and a constant that meets an array is materialised once.
"""

from __future__ import annotations

import functools
import math
import re

from .. import ir
from ..builtins import NEGATION, OPERATORS, lookup
from .targets import Target

# The first line of every generated module: `fplc compile -o` replaces an existing file only if it starts so
# (its own earlier output), unless given --force (see `is_generated`).
MARK = '"""An FPL spec compiled for '
HEADER = MARK + '''{target} by fplc {version}: generated code, depends on {library} only.

    utility(F)             F: (..., {n}) fulfillments in LEAVES order -> (...) utility
    nodes(F)               -> dict of every let and "utility"
    fulfillments(signals)  dict of signal arrays (..., *shape) -> (..., {n}) fulfillments
    guarantees(u)          (...) utility levels -> {{"min", "max"}}: (..., {n}) leaf bounds implied by utility ≥ u

Regenerate it with `fplc compile` rather than editing it. Numerical rules: fplc's docs/numerics.md.
"""
'''


def is_generated(head: str) -> bool:
    """True if `head`, the start of a file, is the first line of a module this code generator wrote."""
    first = head.split("\n", 1)[0]
    return first.startswith(MARK) and " by fplc " in first


def _comment(text: str) -> list[str]:
    """`text` as `#` comment lines, one per "\\n"-separated line, with nothing in them that can end a comment.

    The spec and its file name are user text: Python ends a line at `\\r` as well as `\\n`, and `splitlines()`
    (linecache, editors, tracebacks) also at \\v \\f \\x1c-\\x1e \\x85 U+2028 U+2029. A file named `a\\rimport os`
    would otherwise put a statement into the generated module. Every character that is not printable (those,
    NUL, lone surrogates, other controls; a tab is kept) is written as its escape, so a comment is one line.
    """
    return [("# " + escape_comment(line)).rstrip() for line in text.split("\n")]


def escape_comment(text: str) -> str:
    """`text` with every non-printable character but the tab (every line ending among them) as a `\\x..` escape."""
    if text.replace("\t", " ").isprintable():  # the common case: nothing to escape
        return text
    return "".join(c if c == "\t" or c.isprintable() else _escape_char(ord(c)) for c in text)


def _escape_char(code: int) -> str:
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def _literal(value: float) -> str:
    if math.isinf(value) or math.isnan(value):
        return f'float("{value}")'
    return repr(float(value))


def _indent(lines: list[str], depth: int = 1) -> list[str]:
    return ["    " * depth + line if line else line for line in lines]


# ---------------------------------------------------------------------------------------------- formulas
class _Formulas:
    """Emits the statements of one function over the leaf variables x0 … x{n-1}."""

    def __init__(self, spec, target: Target):
        self.spec = spec
        self.target = target
        self.lines: list[str] = []
        self.values: dict[object, str | float] = {}  # node -> variable name, or a folded constant
        self.constants: dict[float, str] = {}
        self.negations: dict[str, str] = {}  # variable -> the variable it is 1 - of
        # Variables that may lie an ulp above 1 ((u + δ)/(1 + δ) at u = 1, and what is computed from it). They are
        # capped only where that matters: before a ¬ (1 - x must not go negative) and where a value is returned.
        self.loose: set[str] = set()
        self.temporaries = 0

    def temp(self, expression: str, comment: str = "", loose: bool = False) -> str:
        name = f"t{self.temporaries}"
        self.temporaries += 1
        self.lines.append(f"{name} = {expression}" + (f"  # {comment}" if comment else ""))
        if loose:
            self.loose.add(name)
        return name

    def capped(self, value: str | float) -> str | float:
        """`value`, capped at 1 if it may round above it (for a value that is returned)."""
        if isinstance(value, str) and value in self.loose:
            return self.temp(self.target.cap.format(value))
        return value

    def negate(self, value: str | float) -> str | float:
        """1 - value; ¬¬x is x itself, which is also closer to the exact value than 1 - (1 - x)."""
        if isinstance(value, float):
            return 1.0 - value
        if value in self.negations:
            return self.negations[value]
        operand = self.target.cap.format(value) if value in self.loose else value
        name = self.temp(f"1.0 - {operand}")
        self.negations[name] = value
        return name

    def array(self, value: str | float) -> str:
        """An operand that must be an array: a folded constant becomes one (once per distinct value)."""
        if isinstance(value, str):
            return value
        if value not in self.constants:
            name = f"c{len(self.constants)}"
            self.lines.append(f"{name} = _full(F, {_literal(value)})")
            self.constants[value] = name
        return self.constants[value]

    def value(self, node) -> str | float:
        if node in self.values:
            return self.values[node]
        result = self._value(node)
        self.values[node] = result
        return result

    def _value(self, node) -> str | float:
        match node:
            case ir.Leaf(index=index):
                return f"x{index}"
            case ir.Const(value=value):
                return float(value)
            case ir.Let():
                return self.let(node)
            case ir.Not(operand=operand):
                return self.negate(self.value(operand))
            case ir.Offset():
                return self.offset(node)
            case ir.Emphasis(operand=operand, k=k):
                value = self.value(operand)
                if isinstance(value, float):
                    return value**k
                return self.temp(f"_emph({value}, {_literal(k)})", loose=value in self.loose)
            case ir.Mean():
                return self.mean(node)
        raise TypeError(f"the code generator has no rule for {type(node).__name__}")  # pragma: no cover

    def let(self, node: ir.Let) -> str | float:
        start = len(self.lines)
        body = self.capped(self.value(node.body))  # a let is reported as a node: in [0, 1]
        if isinstance(body, float):
            return body
        name = f"let_{node.name}"
        if (body.startswith("t") and len(self.lines) > start and self.lines[-1].startswith(f"{body} = ")):
            # The let names the line that computes its body, rather than copying it — only a line written for
            # this let: a temporary computed before (the same subformula elsewhere, shared through
            # `self.values`) may already be held by a caller that is still building its operands.
            self.lines[-1] = name + self.lines[-1][len(body):]
            self.values = {k: name if v == body else v for k, v in self.values.items()}
            self.negations = {(name if k == body else k): (name if v == body else v)
                              for k, v in self.negations.items()}
        else:
            self.lines.append(f"{name} = {body}")
        return name

    def offset(self, node: ir.Offset) -> str | float:
        operand, delta = self.value(node.operand), node.delta
        if isinstance(operand, float):
            return min(1.0, (operand + max(delta, 0.0)) / (1.0 + delta))
        if delta == 0:
            return operand
        if delta > 0:
            # (u + δ)/(1 + δ) is accurate for small u (1 − (1 − u)/(1 + δ) is not) but may round an ulp above 1 at
            # u = 1, unless 1 + δ is computed exactly as the constant it is divided by (see _offset_is_tight).
            # A loose value is capped where that matters.
            return self.temp(f"({operand} + {_literal(delta)}) / {_literal(1.0 + delta)}", f"[·]_{delta:g}",
                             loose=operand in self.loose or not _offset_is_tight(delta))
        return self.temp(self.target.cap.format(f"{operand} / {_literal(1.0 + delta)}"), f"[·]_{delta:g}")

    def mean(self, node: ir.Mean) -> str | float:
        operands = [self.value(o) for o in node.operands]
        negate = node.kind == "or"
        if negate:  # φ ∨^p ψ = ¬(¬φ ∧^p ¬ψ)
            operands = [self.negate(o) for o in operands]
        if all(isinstance(o, float) for o in operands):
            from ..evaluate import power_mean
            import numpy as np

            folded = float(power_mean([np.asarray(o) for o in operands], node.p))
            return 1.0 - folded if negate else folded
        if len(operands) == 1:
            result = operands[0]
        else:
            args = "[" + ", ".join(self.array(o) for o in operands) + "]"
            if node.p == -math.inf:
                call = f"_and_min({args})"
            else:
                # Static lower bounds of the ∧'s operands let a prelude drop guards that cannot fire (an
                # operand bounded away from 0 is never below τ, and powers of bounded operands cannot overflow).
                lows = [1.0 - _bounds(o)[1] if negate else _bounds(o)[0] for o in node.operands]
                lower = "(" + ", ".join(_literal(_round_down(lo)) for lo in lows) + ("," if len(lows) == 1 else "") + ")"
                call = f"_and_pow({args}, {_literal(node.p)}, {lower})"
            # A mean lies between its operands' min and max, so it is loose only if an operand is.
            result = self.temp(call, _describe(node), loose=any(o in self.loose for o in operands))
        return self.negate(result) if negate else result


@functools.lru_cache(maxsize=4096)
def _bounds(node) -> tuple[float, float]:
    """An interval [lo, hi] ⊆ [0, 1] that holds the value of a formula node for every input in [0, 1].
    (Cached: every mean asks for its operands' bounds, and the IR nodes are frozen, hashable data.)"""
    match node:
        case ir.Const(value=value):
            return float(value), float(value)
        case ir.Let(body=body):
            return _bounds(body)
        case ir.Not(operand=operand):
            lo, hi = _bounds(operand)
            return 1.0 - hi, 1.0 - lo
        case ir.Offset(operand=operand, delta=d):
            lo, hi = _bounds(operand)
            return min(1.0, (lo + max(d, 0.0)) / (1.0 + d)), min(1.0, (hi + max(d, 0.0)) / (1.0 + d))
        case ir.Emphasis(operand=operand, k=k):
            lo, hi = _bounds(operand)
            return lo**k, hi**k
        case ir.Mean(operands=operands):  # a power mean lies between its operands' min and max; so does ∨'s
            bounds = [_bounds(o) for o in operands]
            return min(b[0] for b in bounds), max(b[1] for b in bounds)
    return 0.0, 1.0  # a leaf: anything in [0, 1]


def _round_down(lo: float) -> float:
    # The bound is computed in float64 from the exact parameters, the value in the array's dtype: leave a
    # margin far larger than any rounding (a bound is only used to rule out zeros and overflow).
    return 0.0 if lo <= 0.0 else float(f"{lo * 0.5:.2g}")


def _offset_is_tight(delta: float) -> bool:
    """True if (u + δ)/(1 + δ) cannot exceed 1 for u ≤ 1 in float16, float32 and float64.

    Rounding is monotonic, so u ≤ 1 gives fl(u + δ) ≤ fl(1 + δ); if that equals the divisor, the constant 1 + δ
    rounded to the array's dtype, the correctly rounded quotient is at most 1. Where some dtype rounds the two
    differently (about one δ in six for float32), the offset is loose and capped where that matters. (Half
    precision in torch computes in float32 and rounds the result, which keeps it ≤ 1.)
    """
    import numpy as np

    return all(t(1.0) + t(delta) == t(1.0 + delta) for t in (np.float16, np.float32, np.float64))


def _describe(node: ir.Mean) -> str:
    p = "-inf" if node.p == -math.inf else f"{node.p:g}"
    return f"{'∧' if node.kind == 'and' else '∨'}^{p} of {len(node.operands)}"


# ---------------------------------------------------------------------------------------------- real expressions
class _Reals:
    """Real expressions over signals, as nested expressions (they are small); constants folded."""

    def __init__(self, target: Target, declared):
        self.target = target
        self.declared = declared  # Spec.signals
        self.signals: dict[str, str] = {}  # signal name -> variable
        self.lines: list[str] = []

    def signal(self, name: str) -> str:
        if name not in self.signals:
            variable = f"s_{name}"
            self.lines.append(f"{variable} = _signal(signals, {name!r}, {self.declared[name].size!r})")
            self.signals[name] = variable
        return self.signals[name]

    def expression(self, node) -> str | float:
        if _is_constant(node):
            from ..evaluate import real_value

            return float(real_value(node, {}))
        match node:
            case ir.Signal(name=name):
                return self.signal(name)
            case ir.SignalElement(name=name, index=index):
                return f"{self.signal(name)}[..., {index}]"
            case ir.Unary(operand=operand, size=size):
                return NEGATION.code.format(self.operand(operand, size))
            case ir.Binary(op=op, left=left, right=right, size=size):
                return OPERATORS[op].code.format(self.operand(left, size), self.operand(right, size))
            case ir.Call():
                return self.call(node)
        raise TypeError(f"the code generator has no rule for {type(node).__name__}")  # pragma: no cover

    def operand(self, node, size: int | None) -> str:
        value = self.expression(node)
        if isinstance(value, float):
            return _literal(value)
        # Inside a vector expression a scalar operand gets a trailing axis, so it broadcasts along the elements
        # rather than against the batch axes.
        if size is not None and node.size is None:
            return f"{value}[..., None]"
        return value

    def call(self, node: ir.Call) -> str:
        args = [self.operand(a, node.size) for a in node.args]
        return self.target.call(lookup(node.func, len(args)), args)


def _live(lines: list[str], tail: str) -> list[str]:
    """Drop assignments nothing reads (a ¬ that a ∨ undid, say), scanning backwards from `tail`."""
    needed = set(re.findall(r"[A-Za-z_]\w*", tail))
    kept = []
    for line in reversed(lines):
        target, _, expression = line.partition(" = ")
        if target in needed:
            kept.append(line)
            needed |= set(re.findall(r"[A-Za-z_]\w*", expression.split("  #")[0]))
    return kept[::-1]


def _is_constant(node) -> bool:
    return not ir.signal_names(node)


def _overrides(spec) -> str:
    """` -P p=-2 -P d=0.1`: the parameter overrides the spec was checked with (its source shows the defaults)."""
    overrides = getattr(spec, "overrides", None) or {}
    return "".join(f" -P {name}={value!r}" for name, value in overrides.items())


# ---------------------------------------------------------------------------------------------- the module
def generate(spec, target: Target, version: str = "") -> str:
    n = len(spec.leaves)
    parts = [
        HEADER.format(target=target.name, version=version, n=n, library=target.library).rstrip("\n"),
        *_comment(f"Compiled from {spec.filename} (`fplc compile {spec.filename} --target {target.name}"
                  f"{_overrides(spec)}`):"),
        *_comment("\n".join("    " + line for line in spec.source.rstrip("\n").split("\n"))),
        "",
        target.prelude_source().rstrip("\n"),
        "",
        "",
        "# " + "-" * 94 + " the spec",
        f"LEAVES = {tuple(spec.leaves)!r}",
        "",
        "",
    ]
    parts += _formula_function(spec, target, "utility", [spec.utility], "The utility of fulfillments F: (..., n) -> (...).")
    parts += ["", ""]
    lets = list(spec.lets.values())
    parts += _formula_function(spec, target, "nodes", lets + [spec.utility],
                               "Every let and the utility of fulfillments F, by name.",
                               names=[let.name for let in lets] + ["utility"])
    parts += ["", ""]
    parts += _fulfillments_function(spec, target)
    from .guarantees import guarantees_source  # the bounds analysis's plan, spelled for this target

    parts += ["", "", *guarantees_source(spec, target.name)]
    return "\n".join(parts) + "\n"


def _formula_function(spec, target: Target, name: str, roots: list, doc: str, names: list[str] | None = None):
    n = len(spec.leaves)
    emitter = _Formulas(spec, target)
    results = [emitter.capped(emitter.value(root)) for root in roots]
    results = [emitter.array(r) for r in results]
    used = sorted({int(v[1:]) for v in emitter.values.values() if isinstance(v, str) and v[:1] == "x"})
    body = [] if target.blocked else [f"F = _leaves(F, {n})"]
    if used and target.split:
        leaves = [f"x{i}" if i in used else "_" for i in range(n)]
        body.append(f"{', '.join(leaves)}{',' if n == 1 else ''} = {target.split.format('F')}")
    elif used:
        body += [f"x{i} = {target.leaf.format(i)}" for i in used]
    if names is None:
        ret = f"return {results[0]}"
    else:
        ret = "return {" + ", ".join(f"{k!r}: {v}" for k, v in zip(names, results)) + "}"
    body += _live(emitter.lines, ret) + [ret]
    if target.context:
        body = [f"with {target.context}:"] + _indent(body)
    if target.blocked:
        # The formula is a function of rows; the entry point clamps once and runs it block by block.
        return ([f"def {name}(F):", f'    """{doc}"""', f"    return _by_blocks(_{name}_rows, _leaves(F, {n}))",
                 "", "", f"def _{name}_rows(F):"] + _indent(body))
    return [f"def {name}(F):", f'    """{doc}"""'] + _indent(body)


def _fulfillments_function(spec, target: Target) -> list[str]:
    reals = _Reals(target, spec.signals)
    blocks = []
    for info in spec.fulfillments.values():
        width = 1 if info.size is None else info.size
        if info.definition is None:
            blocks.append(f"_given(signals, {info.name!r}, {info.size!r})")
            continue
        value = reals.expression(info.definition)
        if isinstance(value, float):  # a constant takes the dtype and batch shape of the other blocks
            blocks.append(f"_constant({_literal(min(1.0, max(0.0, 0.0 if math.isnan(value) else value)))}, {width})")
        elif info.definition.size is None:
            blocks.append(f"_column(_computed({value}), {width})")
        else:
            blocks.append(f"_computed({value})")
    body = reals.lines + [f"v{i} = {block}  # {name}" for i, (block, name) in enumerate(zip(blocks, spec.fulfillments))]
    body.append("return _join([" + ", ".join(f"v{i}" for i in range(len(blocks))) + "])" if blocks
                else "raise ValueError('this spec has no fulfillments')")
    if target.context:
        body = [f"with {target.context}:"] + _indent(body)
    return ["def fulfillments(signals):",
            '    """Fulfillments from signals (a mapping of name -> array), (..., n) in LEAVES order."""'] + _indent(body)
