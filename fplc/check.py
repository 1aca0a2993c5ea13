"""The checker: `ast.Module` -> `Spec`, reporting every rule the language imposes.

One pass over the statements in source order (a name must be defined before it is used):

* declarations: no duplicates, no reserved names, vector sizes ≥ 1, signal ranges constant with lo < hi;
* real expressions (fulfillment definitions) are lowered to `ir` with their vector size, and their interval is
  computed over the signal ranges (`fplc.ranges`): a definition must provably lie in [0, 1];
* formulas (lets, the utility) are lowered to `ir`: names resolved to leaves and lets, vector fulfillments
  flattened into n-ary calls, p ≤ 0, −1 < δ ≤ 1, k > 0, constants in [0, 1];
* parameters (`param p = -1`) are constants a run may override (`params=`, `fplc check -P p=-2`): every use is
  resolved to the value in effect, and every rule above is checked for that value, so a bad override is an error
  at the use it breaks, naming the parameter;
* exactly one utility; warnings for what nothing uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import ast, ir, ranges
from .ast import Span
from .builtins import BUILTINS, CONNECTIVES, CONSTANTS, NEGATION, OPERATORS, lookup
from .diagnostics import Diagnostics, source_lines
from .ranges import DomainIssue, Interval
from .spec import FulfillmentInfo, SignalInfo, Spec

# The functions, their arities, usage texts and interval rules are entries of `fplc.builtins`; these views keep
# the names other modules and tools read: name -> (fewest arguments, most or None, usage).
FUNCTIONS: dict[str, tuple[int, int | None, str]] = {b.name: (b.fewest, b.most, b.usage) for b in BUILTINS.values()}
REDUCTIONS = {b.name for b in BUILTINS.values() if b.reduces}

_SYMBOL = {kind: c.unicode for kind, c in CONNECTIVES.items()}

# The deepest formula, counted through the lets it uses (a let's body is as deep as if written in place). The
# parser bounds one line's nesting (fplc.parser.MAX_DEPTH); this bounds a chain of lets, each using the one
# above: the evaluator, the code generator and the bounds recurse over the formula, and 200 levels stay far
# below Python's default recursion limit in each of them (tests/test_limits.py runs every pass at the limit).
MAX_FORMULA_DEPTH = 200

# Vector sizes: checking and compiling cost time and memory per element (a fulfillment element is a leaf with a
# name; a signal's size enters interval arithmetic), so an absurd size is an error rather than an allocation.
MAX_VECTOR_SIZE = 100_000  # elements of one signal or fulfillment vector
MAX_LEAVES = 10_000  # fulfillment elements in one spec (the columns of F)

# Ranges are finite because the range proof needs them to be; an unbounded observation gets the range it takes.
_FINITE_RANGE_HINT = ("signal ranges are finite: declare the range the values take in practice, e.g. `in [-10, 10]`; "
                      "the trainer clips each signal to its declared range, so the range proof stays true")


@dataclass(frozen=True, slots=True)
class _Typed:
    """A lowered real expression with its size and interval."""

    node: ir.RealIR
    size: int | None
    interval: Interval


@dataclass
class _Declared:
    kind: str  # "signal" | "fulfillment" | "let" | "param"
    span: Span
    used: bool = False


@dataclass(frozen=True, slots=True)
class _Param:
    """A declared parameter: the value in effect, its default, and the overridden parameters it comes from."""

    name: str
    value: float
    default: float | None  # None when the default expression did not check (an override still gives a value)
    overridden: bool
    span: Span
    sources: frozenset[str]  # overridden parameters its value depends on (itself when overridden)


@dataclass(frozen=True, slots=True)
class _ConstantContext:
    """What must be a constant (a signal range bound, a parameter's value), for the message when it is not."""

    code: str
    what: str
    hint: str


_RANGE_BOUND = _ConstantContext("FPL031", "a signal range bound", "use numbers, `pi`, `e`, parameters and arithmetic, "
                                "e.g. `[-2*pi, 2*pi]`")
_PARAM_VALUE = _ConstantContext("FPL033", "a parameter's value", "use numbers, `pi`, `e`, other parameters and "
                                "arithmetic, e.g. `param p = -1` or `param w = 2*pi`; `-inf` for a minimum")


def check(module: ast.Module, source: str, filename: str, diagnostics: Diagnostics,
          params: dict[str, float] | None = None) -> Spec | None:
    """Check a parsed module. Returns the Spec if no errors were reported (warnings allowed), else None.

    `params` overrides declared parameters by name (`param p = -1`); a name the module does not declare as a
    parameter is an error (FPL016) that lists the declared ones."""
    return _Checker(diagnostics, source, params).run(module, filename)


class _Checker:
    def __init__(self, diagnostics: Diagnostics, source: str, params: dict[str, float] | None = None):
        self.d = diagnostics
        self.source = source
        self.overrides: dict[str, float] = dict(params or {})
        self.params: dict[str, _Param] = {}
        self.touched: set[str] = set()  # overridden parameters the expression being lowered depends on
        self.declared: dict[str, _Declared] = {}
        self.signals: dict[str, SignalInfo] = {}
        self.fulfillments: dict[str, FulfillmentInfo] = {}
        self.lets: dict[str, ir.Let] = {}
        self.leaves: list[str] = []
        self.later: dict[str, tuple[str, Span]] = {}  # every name declared anywhere, for "used before" messages
        self.depths: dict[int, tuple[int, str | None]] = {}  # id(IR node) -> (depth, deepest let on the way)

    # ------------------------------------------------------------------ statements
    def run(self, module: ast.Module, filename: str) -> Spec | None:
        for statement in module.statements:
            name = getattr(statement, "name", None)
            if name is not None and name not in self.later:
                self.later[name] = (type(statement).__name__, statement.name_span)
        self.unknown_overrides(module)
        utility: ir.FormulaIR | None = None
        utility_seen: ast.UtilityDecl | None = None
        for statement in module.statements:
            match statement:
                case ast.SignalDecl():
                    self.signal(statement)
                case ast.FulfillmentDecl():
                    self.fulfillment(statement)
                case ast.LetDecl():
                    self.let(statement)
                case ast.ParamDecl():
                    self.param(statement)
                case ast.UtilityDecl():  # the one statement whose result the run keeps
                    if utility_seen is not None:
                        self.d.error(
                            "FPL014",
                            statement.span,
                            "a spec has exactly one utility; this is a second one",
                            label="second utility",
                            hint=f"the first is on line {utility_seen.span.line}; name alternatives with `let` "
                            "and choose one for the utility",
                        )
                        continue
                    utility_seen = statement
                    utility = self.formula(statement.formula)
                    if utility is not None and not self.shallow(utility, statement.span, "the utility"):
                        utility = None
        if utility_seen is None:
            last_line = max(1, len(source_lines(self.source.rstrip("\n"))))
            self.d.error(
                "FPL013",
                Span(last_line, 1, last_line, 1),
                "this spec has no utility",
                hint="add a line `utility = …` composing the fulfillments, e.g. `utility = a ∧^-1 b`",
            )
        if not self.d.errors:  # with errors, "never used" is mostly an echo of a use that failed to check
            self.unused()
        if self.d.errors or utility is None:
            return None
        return Spec(
            name=_stem(filename),
            source=self.source,
            filename=filename,
            module=module,
            signals=dict(self.signals),
            fulfillments=dict(self.fulfillments),
            leaves=tuple(self.leaves),
            lets=dict(self.lets),
            utility=utility,
            warnings=tuple(self.d.warnings),
            params={name: info.value for name, info in self.params.items()},
            overrides=dict(self.overrides),
        )

    def declare(self, name: str, kind: str, span: Span) -> bool:
        if kind == "param" and name == "inf":
            self.d.error("FPL015", span, "`inf` cannot name a parameter: `∧^-inf` and `φ^inf` read it as infinity",
                         hint="choose another name, e.g. `p_min`; a parameter's value may be `-inf`")
            return False
        if name in CONSTANTS:
            self.d.error(
                "FPL015",
                span,
                f"`{name}` is a built-in constant and cannot be redefined",
                hint="choose another name",
            )
            return False
        if name in self.declared:
            first = self.declared[name]
            self.d.error(
                "FPL010",
                span,
                f"`{name}` is already defined",
                label=f"second definition of `{name}`",
                hint="rename one of them",
                notes=(f"`{name}` was first defined as a {first.kind} on line {first.span.line}",),
            )
            return False
        self.declared[name] = _Declared(kind, span)
        return True

    def size_ok(self, size: int | None, span: Span, leaves: bool = False) -> bool:
        if size is not None and size < 1:
            self.d.error("FPL028", span, f"a vector needs at least one element, found size {size}",
                         hint="write `name[n]` with n ≥ 1, or drop `[…]` for a scalar")
            return False
        if size is not None and size > MAX_VECTOR_SIZE:
            self.d.error("FPL028", span, f"a vector has at most {MAX_VECTOR_SIZE} elements, found size "
                         + (f"{size}" if size < 10**15 else "of 16 digits or more"),
                         hint="split the vector, or reduce the signal before it reaches the spec")
            return False
        if leaves and len(self.leaves) + (size or 1) > MAX_LEAVES:
            self.d.error("FPL028", span, f"a spec has at most {MAX_LEAVES} fulfillments (counting every element of "
                         f"a vector); this one brings it to {len(self.leaves) + (size or 1)}",
                         hint="compose fewer, larger fulfillments")
            return False
        return True

    def signal(self, decl: ast.SignalDecl) -> None:
        fresh = self.declare(decl.name, "signal", decl.name_span)
        sized = self.size_ok(decl.size, decl.name_span)
        self.touched = set()
        lo, hi = self.constant(decl.lo), self.constant(decl.hi)
        if lo is None or hi is None:
            return
        if not lo < hi:
            self.d.error(
                "FPL030",
                Span.merge(_span(decl.lo), _span(decl.hi)),
                f"a signal range needs lo < hi, found [{lo:g}, {hi:g}]",
                hint="write the smaller bound first, e.g. `in [-2, 2]`",
                notes=self.override_notes(),
            )
            return
        if fresh and sized:
            self.signals[decl.name] = SignalInfo(decl.name, decl.size, lo, hi)

    def constant(self, expr: ast.RealExpr, context: _ConstantContext = _RANGE_BOUND) -> float | None:
        typed = self.real(expr, constant_only=context)
        if typed is None:
            return None
        if typed.size is not None or typed.interval.constant is None:
            self.d.error(context.code, _span(expr), f"{context.what} must be a constant number", hint=context.hint)
            return None
        value = typed.interval.constant
        if math.isnan(value) or math.isinf(value):
            self.d.error(context.code, _span(expr), f"{context.what} must be finite",
                         hint=_FINITE_RANGE_HINT if context is _RANGE_BOUND else
                         "a finite number, or `inf` / `-inf` written as such (a power mean's minimum)",
                         notes=self.override_notes())
            return None
        return value

    # ------------------------------------------------------------------ parameters
    def unknown_overrides(self, module: ast.Module) -> None:
        """An override of a name the module does not declare as a parameter is an error listing the declared ones."""
        declared = [s.name for s in module.statements if isinstance(s, ast.ParamDecl)]
        for name in self.overrides:
            if name in declared:
                continue
            close = _closest(name, declared)
            listed = ("the spec declares " + ", ".join(f"`{n}`" for n in dict.fromkeys(declared))) if declared else \
                "the spec declares no parameters; declare one with `param name = value`"
            kind = self.later.get(name, ("",))[0]
            notes = (f"`{name}` is a {_KIND_OF.get(kind, 'name')} of the spec, not a parameter: only `param` "
                     "declarations can be overridden",) if kind else ()
            self.d.error("FPL016", Span(0, 0, 0, 0), f"cannot set `{name}`: the spec declares no parameter `{name}`",
                         label=f"the override `{name}={_number(self.overrides[name])}`",
                         hint=(f"did you mean `{close}`? " if close else "") + listed, notes=notes)

    def param(self, decl: ast.ParamDecl) -> None:
        fresh = self.declare(decl.name, "param", decl.name_span)
        self.touched = set()
        default = self.param_value(decl.value)
        sources = frozenset(self.touched)
        value = default
        overridden = decl.name in self.overrides
        if overridden:
            value, sources = self.overrides[decl.name], frozenset({decl.name})
            if math.isnan(value):
                self.d.error("FPL033", decl.name_span, f"the override of `{decl.name}` is NaN, not a number",
                             label="set by an override", hint=f"give `{decl.name}` a number, e.g. "
                             f"`-P {decl.name}={_number(default) if default is not None else '1'}`")
                return
        if value is None or not fresh:
            return
        self.params[decl.name] = _Param(decl.name, float(value), default, overridden, decl.name_span, sources)

    def param_value(self, expr: ast.RealExpr) -> float | None:
        """A parameter's default: a constant expression, or `inf` / `-inf` (the power mean's minimum) as written."""
        sign, inner = 1.0, expr
        while isinstance(inner, ast.Unary):
            sign, inner = -sign, inner.operand
        match inner:
            case ast.Name(id="inf") if "inf" not in self.declared:
                return sign * math.inf
        return self.constant(expr, _PARAM_VALUE)

    def use_param(self, name: str, span: Span, what: str) -> _Param | None:
        """The parameter `name` where `what` (e.g. "a power mean's p") is needed; an error if it is not one."""
        declared = self.lookup(name, span)
        if declared is None:
            return None
        declared.used = True
        if declared.kind != "param":
            self.d.error("FPL034", span, f"`{name}` is a {declared.kind}, but {what} is a number or a parameter",
                         label=f"a {declared.kind}, not a number",
                         hint=f"write a number, or declare a parameter (`param {name}_value = …`) and use it here")
            return None
        info = self.params.get(name)
        if info is not None:
            self.touched |= info.sources
        return info

    def number(self, value: float, text: str, param: str | None, span: Span, what: str):
        """(value, its text for a message, the parameter or None) of a number the syntax gives as a literal or a
        parameter's name (a p, a δ, a k); None when the name is not a usable parameter (already reported)."""
        if param is None:
            return value, text, None
        info = self.use_param(param, span, what)
        return None if info is None else (info.value, self.param_text(info), info)

    def param_text(self, info: _Param) -> str:
        """`p_speed` = 0.5, for a message that names the parameter and its value."""
        return f"`{info.name}` = {_number(info.value)}"

    def param_notes(self, info: _Param | None) -> tuple[str, ...]:
        if info is None:
            return ()
        where = f"`{info.name}` is declared on line {info.span.line}"
        if info.overridden:
            default = f" (its default is {_number(info.default)})" if info.default is not None else ""
            return (f"{where}; {_number(info.value)} is an override{default}",)
        if info.sources:
            return (f"{where}; its value follows from the override of " +
                    ", ".join(f"`{n}` = {_number(self.overrides[n])}" for n in sorted(info.sources)),)
        return (f"{where} with the value {_number(info.value)}",)

    def override_notes(self) -> tuple[str, ...]:
        """Which overrides the expression just checked depends on: a failure there may be the override's."""
        if not self.touched:
            return ()
        parts = []
        for name in sorted(self.touched):
            info = self.params.get(name)
            default = f" (default {_number(info.default)})" if info is not None and info.default is not None else ""
            parts.append(f"`{name}` = {_number(self.overrides[name])}{default}")
        return ("with the overridden parameter" + ("s " if len(parts) > 1 else " ") + ", ".join(parts),)

    def fulfillment(self, decl: ast.FulfillmentDecl) -> None:
        fresh = self.declare(decl.name, "fulfillment", decl.name_span)
        sized = self.size_ok(decl.size, decl.name_span, leaves=True)
        definition = None
        interval = Interval(0.0, 1.0)
        if decl.definition is not None:
            self.touched = set()
            typed = self.real(decl.definition)
            if typed is None:
                return
            if typed.size is not None and typed.size != decl.size:
                where = f"`{decl.name}[{typed.size}]`"
                self.d.error(
                    "FPL029",
                    _span(decl.definition),
                    f"this definition computes {typed.size} values, but `{decl.name}` is declared "
                    + ("as a scalar" if decl.size is None else f"with {decl.size}"),
                    label=f"a vector of {typed.size}",
                    hint=f"declare it as {where}, or reduce the vector (e.g. `mean(…)`, `min(…)`)",
                )
                return
            if not typed.interval.within(0.0, 1.0):
                self.d.error(
                    "FPL040",
                    _span(decl.definition),
                    f"cannot prove `{decl.name}` lies in [0, 1]: interval arithmetic over the signal ranges "
                    f"gives {typed.interval}",
                    label=f"may be {typed.interval}",
                    hint="wrap it in `clip(…, 0, 1)`, normalise it with `ramp(x, lo, hi)`, or declare tighter signal "
                    "ranges",
                    notes=self.override_notes() + (
                        "interval arithmetic treats each occurrence of a signal independently, so it can be "
                        "pessimistic (x - x is not proved to be 0)",),
                )
                return
            definition = typed.node
            interval = Interval(max(0.0, typed.interval.lo), min(1.0, typed.interval.hi))
        if not (fresh and sized):
            return
        info = FulfillmentInfo(decl.name, decl.size, definition, len(self.leaves), (interval.lo, interval.hi))
        self.fulfillments[decl.name] = info
        self.leaves.extend(info.leaf_names)

    def let(self, decl: ast.LetDecl) -> None:
        body = self.formula(decl.formula)
        if body is not None and not self.shallow(ir.Let(decl.name, body), decl.span, f"`{decl.name}`"):
            body = None
        if self.declare(decl.name, "let", decl.name_span) and body is not None:
            self.lets[decl.name] = ir.Let(decl.name, body)

    def depth(self, node) -> tuple[int, str | None]:
        """(levels of `node` counted through lets, the outermost let on its deepest path). Memoised per node,
        so a let is measured once; the recursion is bounded by one line's nesting (earlier lets are known)."""
        key = id(node)
        if key not in self.depths:
            deepest, via = 0, None
            for kid in node.children():
                d, v = self.depth(kid)
                if d > deepest:
                    deepest, via = d, v
            self.depths[key] = (deepest + 1, node.name if isinstance(node, ir.Let) else via)
        return self.depths[key]

    def shallow(self, node, span: Span, what: str) -> bool:
        levels, _ = self.depth(node)
        if levels <= MAX_FORMULA_DEPTH:
            return True
        inner = node.body if isinstance(node, ir.Let) else node
        _, via = max((self.depth(k) for k in inner.children()), default=(0, None))
        self.d.error(
            "FPL003",
            span,
            f"{what} nests {levels} levels deep counting the lets it uses; at most {MAX_FORMULA_DEPTH} are allowed",
            hint="a chain of lets each built on the one before nests like one long formula: combine operands in "
            "one n-ary mean (`∧^p(a, b, c, …)`) instead of a chain of two-operand ones",
            notes=(f"its deepest path goes through `{via}`",) if via else (),
        )
        return False

    def unused(self) -> None:
        kinds = {"signal": ("FPL200", "no fulfillment is computed from it"),
                 "fulfillment": ("FPL201", "the utility does not depend on it"),
                 "let": ("FPL202", "the utility does not depend on it"),
                 "param": ("FPL203", "nothing uses its value")}
        for name, declared in self.declared.items():
            if declared.used:
                continue
            code, why = kinds[declared.kind]
            kind = "parameter" if declared.kind == "param" else declared.kind
            self.d.warning(code, declared.span, f"{kind} `{name}` is never used", label=why)

    # ------------------------------------------------------------------ names
    def lookup(self, name: str, span: Span) -> _Declared | None:
        declared = self.declared.get(name)
        if declared is not None:
            return declared
        if name in self.later:
            kind, where = self.later[name]
            if where.line == span.line:
                self.d.error("FPL012", span, f"`{name}` refers to itself",
                             hint="a definition can only use names defined on the lines above it")
            else:
                self.d.error("FPL012", span, f"`{name}` is used before its definition on line {where.line}",
                             hint="move the definition above this line")
        else:
            close = _closest(name, list(self.declared) + list(CONSTANTS))
            self.d.error("FPL011", span, f"unknown name `{name}`",
                         hint=f"did you mean `{close}`?" if close else "declare it first with `signal`, "
                         "`fulfillment` or `let`")
        return None

    # ------------------------------------------------------------------ real expressions
    def real(self, expr: ast.RealExpr, constant_only: _ConstantContext | None = None) -> _Typed | None:
        """Lower a real expression with its size and interval. With `constant_only` (a signal range bound, a
        parameter's value) only numbers, constants, parameters and arithmetic are allowed."""
        match expr:
            case ast.Number(value=value):
                if math.isinf(value) and not constant_only:
                    self.d.error("FPL004", expr.span, f"the number {expr.text} is too large: it does not fit a "
                                 "64-bit float", hint="write a smaller number, or rescale the expression")
                    return None
                return _Typed(ir.Num(value), None, ranges.point(value))
            case ast.Name():
                return self.real_name(expr, constant_only)
            case ast.Index():
                return self.real_index(expr, constant_only)
            case ast.Unary(operand=operand):
                typed = self.real(operand, constant_only)
                if typed is None:
                    return None
                return _Typed(ir.Unary("neg", typed.node, typed.size), typed.size, NEGATION.interval(typed.interval))
            case ast.Binary():
                return self.binary(expr, constant_only)
            case ast.Call():
                return self.call(expr, constant_only)
        raise AssertionError(f"unhandled real expression {expr!r}")  # pragma: no cover

    def real_name(self, expr: ast.Name, constant_only: _ConstantContext | None) -> _Typed | None:
        """A constant (`pi`, `e`), a parameter, or a whole signal."""
        if expr.id in CONSTANTS and expr.id not in self.declared:
            value = CONSTANTS[expr.id]
            return _Typed(ir.Num(value), None, ranges.point(value))
        if self.is_param(expr.id):
            return self.real_param(expr)
        if constant_only:
            unbounded = expr.id.lower() in ("inf", "infinity", "oo")
            self.d.error(constant_only.code, expr.span,
                         f"`{expr.id}` is not a constant; {constant_only.what} must be one",
                         hint=_FINITE_RANGE_HINT if unbounded and constant_only is _RANGE_BOUND else
                         constant_only.hint)
            return None
        info = self.signal_info(expr.id, expr.span)
        if info is None:
            return None
        return _Typed(ir.Signal(info.name, info.size), info.size, Interval(info.lo, info.hi))

    def real_index(self, expr: ast.Index, constant_only: _ConstantContext | None) -> _Typed | None:
        """`v[i]`: one element of a vector signal."""
        if self.is_param(expr.id) and self.declared.get(expr.id) is not None:
            self.declared[expr.id].used = True
            self.d.error("FPL024", expr.span, f"`{expr.id}` is a parameter (one number) and cannot be indexed",
                         hint=f"write `{expr.id}`")
            return None
        if constant_only:
            self.d.error(constant_only.code, expr.span, f"{constant_only.what} must be a constant number",
                         hint=constant_only.hint)
            return None
        info = self.signal_info(expr.id, expr.span)
        if info is None or not self.index_ok(expr.id, info.size, expr.index, expr.index_span, expr.span):
            return None
        return _Typed(ir.SignalElement(info.name, expr.index), None, Interval(info.lo, info.hi))

    def binary(self, expr: ast.Binary, constant_only: _ConstantContext | None) -> _Typed | None:
        """An arithmetic operator: both operands, their broadcast size, and the operator's interval rule."""
        left, right = self.real(expr.left, constant_only), self.real(expr.right, constant_only)
        if left is None or right is None:
            return None
        size = self.broadcast([left, right], [expr.left, expr.right], expr.span)
        if size is False:
            return None
        rule = OPERATORS[expr.op].interval
        interval = self.domain(lambda: rule(left.interval, right.interval), expr.span)
        if interval is None:
            return None
        return _Typed(ir.Binary(expr.op, left.node, right.node, size), size, interval)

    def is_param(self, name: str) -> bool:
        """`name` is declared as a parameter (here or, for a use-before-definition message, on a later line)."""
        declared = self.declared.get(name)
        if declared is not None:
            return declared.kind == "param"
        return self.later.get(name, ("",))[0] == "ParamDecl"

    def real_param(self, expr: ast.Name) -> _Typed | None:
        info = self.use_param(expr.id, expr.span, "a real expression")
        if info is None:
            return None
        if not math.isfinite(info.value):
            self.d.error("FPL004", expr.span, f"{self.param_text(info)} is not a finite number, and a real "
                         "expression needs one", label="infinite", hint="give the parameter a finite value here, or "
                         "use a separate parameter for the power mean's -inf", notes=self.param_notes(info))
            return None
        return _Typed(ir.Num(info.value), None, ranges.point(info.value))

    def signal_info(self, name: str, span: Span) -> SignalInfo | None:
        """The declared signal `name` used in a real expression; None (reported) if it is not a usable signal."""
        declared = self.lookup(name, span)
        if declared is None or not self.is_signal(name, declared, span):
            return None
        return self.signals.get(name)

    def is_signal(self, name: str, declared: _Declared, span: Span) -> bool:
        declared.used = True
        if declared.kind == "signal":
            return True
        self.d.error(
            "FPL021",
            span,
            f"`{name}` is a {declared.kind}, but a fulfillment definition computes from signals",
            label=f"a {declared.kind} (a formula value), not a real number",
            hint=f"compose fulfillments in a formula instead, e.g. `let x = ¬{name}` or in the utility",
        )
        return False

    def index_ok(self, name: str, size: int | None, index: int, index_span: Span, span: Span) -> bool:
        if size is None:
            self.d.error("FPL024", span, f"`{name}` is a scalar and cannot be indexed",
                         hint=f"write `{name}`, or declare it as a vector `{name}[n]`")
            return False
        if not 0 <= index < size:
            self.d.error("FPL023", index_span, f"index {index} is out of range for `{name}[{size}]`",
                         label=f"valid indices are 0 to {size - 1}", hint="indices start at 0")
            return False
        return True

    def broadcast(self, parts: list[_Typed], exprs: list, span: Span):
        sizes = {p.size for p in parts if p.size is not None}
        if len(sizes) > 1:
            described = ", ".join(f"{p.size}" for p in parts if p.size is not None)
            self.d.error("FPL025", span, f"vectors of different sizes ({described}) cannot be combined elementwise",
                         hint="index the elements you mean, e.g. `v[0]`, or reduce with `sum`, `mean`, `norm`")
            return False
        return sizes.pop() if sizes else None

    def domain(self, compute, span: Span, what: str = "") -> Interval | None:
        try:
            # Every intermediate value must be finite: signal ranges are, so an infinite end is an overflow.
            return ranges.finite(compute())
        except ranges.Overflow as issue:
            self.d.error("FPL041", span, str(issue).capitalize(), label="overflows float64",
                         hint="rescale the expression or tighten the signal ranges", notes=self.override_notes())
            return None
        except DomainIssue as issue:
            self.d.error("FPL041", span, f"{what}{issue}" if what else str(issue).capitalize(),
                         label="undefined for some signal values",
                         hint="keep the argument inside the function's domain, e.g. with `clip(…)`, a tighter "
                         "signal range, or a small offset", notes=self.override_notes())
            return None
        except (OverflowError, ValueError, ZeroDivisionError):
            self.d.error("FPL041", span, "this expression overflows for some signal values",
                         hint="rescale the expression or tighten the signal ranges", notes=self.override_notes())
            return None

    def call(self, expr: ast.Call, constant_only: _ConstantContext | None) -> _Typed | None:
        if expr.func not in BUILTINS:
            close = _closest(expr.func, list(BUILTINS))
            self.d.error("FPL027", expr.func_span, f"unknown function `{expr.func}`",
                         hint=(f"did you mean `{close}`? " if close else "") + "functions: " + ", ".join(BUILTINS))
            return None
        known = BUILTINS[expr.func]
        count = len(expr.args)
        if count < known.fewest or (known.most is not None and count > known.most):
            self.d.error("FPL026", expr.span, f"`{expr.func}` takes {_count(known.fewest, known.most)}, found "
                         f"{count}", hint=f"write `{known.usage}`")
            return None
        args = [self.real(a, constant_only) for a in expr.args]
        if any(a is None for a in args):
            return None
        func = expr.func
        entry = lookup(func, count)
        if entry.reduces:
            (arg,) = args
            if arg.size is None:
                if entry is not BUILTINS[func]:  # min/max of one argument: a reduction only of a vector
                    self.d.error("FPL026", expr.span, f"`{func}` of one scalar is that scalar",
                                 hint=f"write `{func}(x, y)` for two values, or `{func}(v)` for a vector v")
                    return None
                self.d.error("FPL022", expr.span, f"`{func}` reduces a vector, but its argument is a scalar",
                             hint="drop the call, or pass a vector signal")
                return None
            interval = self.domain(lambda: entry.interval(arg.interval, arg.size), expr.span)
            if interval is None:
                return None
            # min/max with a single vector argument keep their name: one argument means "reduce".
            return _Typed(ir.Call(func, (arg.node,), None), None, interval)
        size = self.broadcast(args, list(expr.args), expr.span)
        if size is False:
            return None
        interval = self.domain(lambda: entry.interval(*(a.interval for a in args)), expr.span)
        if interval is None:
            return None
        return _Typed(ir.Call(func, tuple(a.node for a in args), size), size, interval)

    # ------------------------------------------------------------------ formulas
    def formula(self, node: ast.Formula, operand_of_call: bool = False):
        """Lower a formula. With `operand_of_call`, a vector fulfillment becomes a list of its leaves."""
        match node:
            case ast.Constant(value=value):
                if not 0.0 <= value <= 1.0:
                    self.d.error("FPL032", node.span, f"a constant fulfillment must lie in [0, 1], found {node.text}",
                                 hint="fulfillments are degrees in [0, 1]; scale the number into that range")
                    return None
                return ir.Const(value)
            case ast.Ref():
                return self.ref(node, operand_of_call)
            case ast.Element():
                return self.element(node)
            case ast.Not(operand=operand):
                lowered = self.formula(operand)
                return None if lowered is None else ir.Not(lowered)
            case ast.Emphasis():
                return self.emphasis(node)
            case ast.Offset():
                return self.offset(node)
            case ast.PowerMean():
                return self.power_mean(node)
        raise AssertionError(f"unhandled formula {node!r}")  # pragma: no cover

    def ref(self, node: ast.Ref, operand_of_call: bool):
        """A name in a formula: a fulfillment (a vector one only as a call's operand), a let or a parameter."""
        declared = self.lookup(node.id, node.span)
        if declared is None:
            return None
        declared.used = True
        if declared.kind == "param":
            return self.constant_param(node)
        if declared.kind == "signal":
            self.signal_in_formula(node.id, node.span)
            return None
        if declared.kind == "let":
            return self.lets.get(node.id)
        info = self.fulfillments.get(node.id)
        if info is None:
            return None
        if info.size is None:
            return ir.Leaf(info.leaf_start, node.id)
        leaves = [ir.Leaf(info.leaf_start + i, name) for i, name in enumerate(info.leaf_names)]
        if operand_of_call:
            return leaves
        self.d.error(
            "FPL022",
            node.span,
            f"`{node.id}` is a vector of {info.size} fulfillments, but one fulfillment is needed here",
            label=f"a vector of {info.size}",
            hint=f"compose it with `∧^p({node.id})` (or `∨^p({node.id})`), or pick one element `{node.id}[i]`",
        )
        return None

    def element(self, node: ast.Element):
        """`f[i]`: one element of a vector fulfillment."""
        declared = self.lookup(node.id, node.span)
        if declared is None:
            return None
        declared.used = True
        if declared.kind == "signal":
            self.signal_in_formula(f"{node.id}[{node.index}]", node.span)
            return None
        if declared.kind in ("let", "param"):
            what = "a let (one fulfillment)" if declared.kind == "let" else "a parameter (one number)"
            self.d.error("FPL024", node.span, f"`{node.id}` is {what} and cannot be indexed",
                         hint=f"write `{node.id}`")
            return None
        info = self.fulfillments.get(node.id)
        if info is None or not self.index_ok(node.id, info.size, node.index, node.index_span, node.span):
            return None
        return ir.Leaf(info.leaf_start + node.index, f"{node.id}[{node.index}]")

    def emphasis(self, node: ast.Emphasis):
        """`φ^k`, k a finite number > 0 (written, or a parameter's value)."""
        operand = self.formula(node.operand)
        resolved = self.number(node.k, node.k_text, node.k_param, node.k_span, "an emphasis exponent k")
        if resolved is None:
            return None
        k, k_text, info = resolved
        if not k > 0 or math.isinf(k):
            self.d.error("FPL103", node.k_span, f"emphasis needs a finite k > 0, found k = {k_text}",
                         label="φ^k raises a fulfillment to the power k",
                         hint="use k > 1 to emphasise, 0 < k < 1 to soften; for negation write `¬φ`",
                         notes=self.param_notes(info))
            return None
        return None if operand is None else ir.Emphasis(operand, k)

    def offset(self, node: ast.Offset):
        """`[φ]_δ`, −1 < δ ≤ 1 (written, or a parameter's value)."""
        operand = self.formula(node.operand)
        resolved = self.number(node.delta, node.delta_text, node.delta_param, node.delta_span, "an offset's δ")
        if resolved is None:
            return None
        delta, delta_text, info = resolved
        if not -1.0 < delta <= 1.0:
            reason = ("δ = -1 divides by zero (1 + δ = 0)" if delta == -1.0
                      else "[φ]_δ = (u + max(δ,0)) / (1+δ) is defined for -1 < δ ≤ 1")
            self.d.error("FPL102", node.delta_span, f"offset needs -1 < δ ≤ 1, found δ = {delta_text}",
                         label=reason,
                         hint="a positive δ lowers the priority of φ (it is fulfilled sooner); a negative δ "
                         "raises it", notes=self.param_notes(info))
            return None
        return None if operand is None else ir.Offset(operand, delta)

    def constant_param(self, node: ast.Ref):
        """A parameter used as a formula's operand: a constant fulfillment, so its value must lie in [0, 1]."""
        info = self.params.get(node.id)
        if info is None:
            return None
        self.touched |= info.sources
        if not 0.0 <= info.value <= 1.0:
            self.d.error("FPL032", node.span, f"a constant fulfillment must lie in [0, 1], found "
                         f"{self.param_text(info)}", label="a parameter used as a constant fulfillment",
                         hint="fulfillments are degrees in [0, 1]; give the parameter a value in that range",
                         notes=self.param_notes(info))
            return None
        return ir.Const(info.value)

    def signal_in_formula(self, name: str, span: Span) -> None:
        self.d.error(
            "FPL020",
            span,
            f"`{name}` is a signal (a real number), but formulas compose fulfillments",
            label="a signal, not a fulfillment",
            hint=f"define a fulfillment from it first, e.g. `fulfillment f = ramp({name}, lo, hi)`, and use `f`",
        )

    def power_mean(self, node: ast.PowerMean):
        resolved = self.number(node.p, node.p_text, node.p_param, node.op_spans[0], "a power mean's p")
        ok = resolved is not None
        p, p_text, info = resolved or (node.p, node.p_text, None)
        if ok and (p > 0 or math.isnan(p)):
            ok = False
            symbol = _SYMBOL[node.kind]
            word = "conjunction" if node.kind == "and" else "disjunction"
            if node.kind == "and":
                label = "a positive p makes ∧ optimistic (an OR); use ∨, or p ≤ 0"
            else:
                label = "a positive p makes ∨ pessimistic (an AND); use ∧, or p ≤ 0"
            for span in node.op_spans[:1]:
                self.d.error("FPL100", span, f"{word} needs p ≤ 0, found p = {p_text}", label=label,
                             hint=f"p = 0 is the geometric mean, p = -1 harmonic, `{symbol}^-inf` the "
                             f"{'minimum' if node.kind == 'and' else 'maximum'}", notes=self.param_notes(info))
        operands: list[ir.FormulaIR] = []
        for operand in node.operands:
            lowered = self.formula(operand, operand_of_call=node.form == "call")
            if lowered is None:
                ok = False
            elif isinstance(lowered, list):
                operands.extend(lowered)
            else:
                operands.append(lowered)
        if not ok:
            return None
        return ir.Mean(node.kind, float(p), tuple(operands))


# ---------------------------------------------------------------------------------------------- helpers
def _span(expr) -> Span:
    return expr.span


_KIND_OF = {"SignalDecl": "signal", "FulfillmentDecl": "fulfillment", "LetDecl": "let"}


def _number(value: float | None) -> str:
    """A value as a message shows it: `-1`, `0.25`, `-inf` (repr's digits: every digit that matters)."""
    if value is None:
        return "?"
    if math.isinf(value):
        return "-inf" if value < 0 else "inf"
    return f"{value:g}" if float(f"{value:g}") == value else repr(float(value))


def _count(fewest: int, most: int | None) -> str:
    if most == fewest:
        return f"{fewest} argument{'s' if fewest != 1 else ''}"
    if most is None:
        return f"at least {fewest} argument{'s' if fewest != 1 else ''}"
    return f"{fewest} to {most} arguments"


def _stem(filename: str) -> str:
    base = filename.replace("\\", "/").rsplit("/", 1)[-1]
    return base[:-4] if base.endswith(".fpl") else base


def _closest(name: str, candidates: list[str]) -> str | None:
    import difflib

    matches = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    return matches[0] if matches else None
