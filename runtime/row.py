"""One row of a spec in plain Python floats: the reward wrappers' case (one env, one step, one call).

The compiled numpy functions (`spec.compile("numpy")`) are built for batches; on one row every numpy call costs
0.5-3 µs whatever the size, and a typical spec's `fulfillments` and `utility` cost ~10 µs each — as much as a
MuJoCo step. `RowSpec` evaluates the same spec on one row with Python floats, from straight-line code generated
from the spec's IR (`fplc.ir`, the public form every back end reads), in about a tenth of that.

The values are those of the compiled numpy functions: the generated code repeats their sequence of operations
(the code generator's folding of constants, its ¬¬x = x, its offset forms and caps, the runtime's power-mean
formulas for each p). +, −, ×, ÷, √, abs, min, max, clip and ramp are correctly rounded in both, so they agree
bit for bit; `^` and the transcendental functions (exp, log, tanh, sin, cos, atan2) and the reductions (sum,
mean, norm) are computed by numpy itself on operands of the types the compiled code gives them (0-d arrays or
float64 scalars), so they use the same numpy loops. Whatever the numpy runtime treats as a special case — a zero
or non-finite operand of a power mean, a product below the smallest normal number, a division by zero, a domain
error — is not repeated here: the row is evaluated by the compiled numpy functions instead (`fallbacks` counts
those rows). A spec using something this module does not know (a built-in added later, a power mean with
−1/4 < p < 0, which the runtime computes in its scaled form) gets no `RowSpec`: `build` returns None and the
caller keeps the numpy functions.

This is not a back end: no array library beyond numpy, no batches, no gradients; its only job is the per-step
cost of `fplc.runtime.gym`'s wrappers (measured by benchmarks/wrapper_overhead.py). tests/test_row.py checks it
against the compiled numpy functions on random specs and random rows, edge values included.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fplc import ir
from fplc.evaluate import power_mean, real_value

__all__ = ["RowSpec", "build", "Unsupported"]

_TINY = float(np.finfo(np.float64).tiny)
_DIRECT_BELOW = -0.25  # the numpy runtime's power means with -1/4 < p < 0 use its scaled form (not repeated here)


class Unsupported(Exception):
    """A spec (or a node of it) this module does not evaluate; the caller keeps the compiled numpy functions."""


class _Fallback(Exception):
    """A row that meets one of the numpy runtime's special cases: evaluate it with the compiled functions."""


# ---------------------------------------------------------------------------------------------- helpers
# Called by the generated code (its globals). Each repeats one numpy operation on floats.
def _mn(a, b):
    return a if (a <= b or a != a) else b  # np.minimum: the first operand on ties, NaN from either


def _mx(a, b):
    return a if (a >= b or a != a) else b  # np.maximum


def _ramp(x, lo, hi):
    t = (x - lo) / (hi - lo)  # hi == lo: ZeroDivisionError, the numpy row
    return 0.0 if t < 0.0 else 1.0 if t > 1.0 else t  # the clip ufunc; NaN stays NaN


def _computed(v):
    # minimum(fmax(v, 0), 1) + 0.0: NaN and everything ≤ 0 give +0.0, everything ≥ 1 gives 1.
    return v if 0.0 < v < 1.0 else 1.0 if v >= 1.0 else 0.0


def _unit(x):
    # The clamp of `utility`'s input into [0, 1] (NaN and -0.0 kept, as the runtime's clip does).
    return 0.0 if x < 0.0 else 1.0 if x > 1.0 else x


def _operand(value, kind):
    """`value` as the type the compiled code holds it in: a 0-d array (a signal, a leaf, an element of a vector
    expression), a float64 scalar (what a ufunc returns for 0-d operands) or a Python float (a folded constant)."""
    if kind == "lit":
        return value
    if kind == "scalar":
        return np.float64(value)
    return np.asarray(value, dtype=np.float64)


def _pow(a, b, ka, kb):
    """`a ** b` with numpy's dispatch for the compiled operands' types (ndarray.__pow__'s fast exponents, the
    power ufunc, or float64 scalar arithmetic)."""
    if kb == "lit" and b == 2.0 and ka in ("arr", "arr0"):
        return a * a  # ndarray ** 2 is np.square
    if ka == "scalar" and kb in ("scalar", "lit"):
        return math.pow(a, b)  # float64 scalar ** scalar is C pow, as math.pow; its domain errors raise
    with np.errstate(all="ignore"):  # as in the compiled functions: 0^-1 = inf is intended
        value = float(_operand(a, ka) ** _operand(b, kb))
    if value != value:
        raise _Fallback  # NaN: the numpy row says what it is
    return value


def _ufunc(function):
    def call(*args):
        with np.errstate(all="ignore"):
            value = float(function(*args))
        if value != value:
            raise _Fallback
        return value

    return call


_arctan2 = _ufunc(np.arctan2)


def _angle(y: float, x: float) -> float:
    """The built-in atan2 (fplc.builtins' rule, which the compiled numpy code applies with np.where): π on the
    negative x axis whatever the sign bit of y, 0 at the origin."""
    r = _arctan2(y, x)
    if y == 0:
        if x == 0:
            return 0.0
        if r < 0:
            return r + 2 * math.pi
    return r


def _sqrt(x):
    return math.sqrt(x)  # correctly rounded, as np.sqrt; x < 0 raises ValueError: the numpy row (NaN)


def _reduce(function):
    def call(values):
        with np.errstate(all="ignore"):
            return float(function(np.array(values, dtype=np.float64)))

    return call


def _and_min(values):
    result = values[0]
    for v in values[1:]:
        result = _mn(result, v)
    return result


def _np_power(x, k):
    """np.power(x, k) as a float: the numpy runtime's powers (its power means' and emphasis) all go through
    np.power, so one row and a batch run numpy's own power loop (a float64 scalar's `**` is C pow, which differs
    from that loop by an ulp in a few per cent of cases). Exponents 2, 1/2 and 1 are that loop's own fast paths,
    x·x, √x and x (equal on 800,000 test values), computed here without a numpy call (≈ 1.5 µs each)."""
    if k == 2.0:
        return x * x
    if k == 1.0:
        return x
    if k == 0.5 and x >= 0.0:
        return math.sqrt(x)
    with np.errstate(all="ignore"):
        value = float(np.power(x, k))
    if value != value:
        raise _Fallback  # NaN: the numpy row says what it is
    return value


def _power(x, p):
    if p == -1.0:
        return 1.0 / x
    if p == -2.0:
        return 1.0 / (x * x)
    if p == -0.5:
        return 1.0 / math.sqrt(x)
    return _np_power(x, p)


def _and_pow(values, p):
    """The numpy runtime's M_p for p = 0 (the product's root) and p ≤ -1/4 (the mean of powers), and its repair
    of rows with a zero operand (M_p = 0); the other rows it repairs (an underflow, an overflow, NaN) raise
    _Fallback."""
    n = len(values)
    if 0.0 in values:  # (-0.0 too) the runtime's repair of such a row: exactly 0, or NaN where an operand is NaN
        if any(v != v for v in values):
            raise _Fallback
        return 0.0
    if p == 0:
        product = values[0] * values[1]
        for v in values[2:]:
            product *= v
        if not product >= _TINY:
            raise _Fallback
        return math.sqrt(product) if n == 2 else _np_power(product, 1.0 / n)
    total = _power(values[0], p)  # 1/0 raises ZeroDivisionError: the numpy row
    for v in values[1:]:
        total += _power(v, p)
    if not math.isfinite(total):
        raise _Fallback
    v = total / n
    if p == -1.0:
        return 1.0 / v
    if p == -2.0:
        return 1.0 / math.sqrt(v)
    if p == -0.5:
        r = 1.0 / v
        return r * r  # np.square
    return _np_power(v, 1.0 / p)


def _flat(value) -> list[float]:
    """A vector signal's elements as floats (the adapters give flat float64 arrays)."""
    if type(value) is not np.ndarray or value.dtype != np.float64:
        value = np.asarray(value, dtype=np.float64)
    return value.reshape(-1).tolist()


def _scalar(value) -> float:
    if np.ndim(value) != 0:
        raise _Fallback  # an array for a scalar signal: the numpy functions say what they make of it
    return float(value)


_GLOBALS: dict[str, Any] = {
    "_mn": _mn, "_mx": _mx, "_ramp": _ramp, "_computed": _computed, "_unit": _unit, "_pow": _pow,
    "_sqrt": _sqrt, "_and_min": _and_min, "_and_pow": _and_pow, "_Fallback": _Fallback, "_np_power": _np_power,
    "_exp": _ufunc(np.exp), "_log": _ufunc(np.log), "_tanh": _ufunc(np.tanh), "_sin": _ufunc(np.sin),
    "_cos": _ufunc(np.cos), "_atan2": _angle,
    "_sum": _reduce(np.sum), "_mean": _reduce(np.mean), "_min1": _reduce(np.min), "_max1": _reduce(np.max),
    "_flat": _flat, "_scalar": _scalar, "_float": float, "_INF": math.inf, "_NAN": math.nan,
}


def _literal(value: float) -> str:
    if math.isnan(value):
        return "_NAN"
    if math.isinf(value):
        return "_INF" if value > 0 else "(-_INF)"
    return repr(float(value))


# ---------------------------------------------------------------------------------------------- code
class _Code:
    """Straight-line code; each expression a (text, kind) pair, kind as `_operand` names them."""

    def __init__(self):
        self.lines: list[str] = []
        self.count = 0

    def temp(self, text: str) -> str:
        name = f"t{self.count}"
        self.count += 1
        self.lines.append(f"{name} = {text}")
        return name


class _Reals(_Code):
    """Real expressions, unrolled into their elements: a node gives a list of (text, kind), one per element."""

    def __init__(self, spec, clip: Mapping[str, tuple[list[float], list[float]]]):
        super().__init__()
        self.spec = spec
        self.clip = clip
        self.elements: dict[tuple[str, int | None], str] = {}  # (signal, index) -> the variable of its value
        self.memo: dict[object, list[tuple[str, str]]] = {}

    def element(self, name: str, index: int | None) -> str:
        key = (name, index)
        if key not in self.elements:
            variable = f"s_{len(self.elements)}"
            lo, hi = self.clip[name]
            i = 0 if index is None else index
            source = f"v_{name}" if index is None else f"v_{name}[{index}]"
            self.lines.append(f"{variable} = {source}")
            # The wrapper's clip, np.minimum(np.maximum(x, lo), hi): NaN passes through.
            self.lines.append(f"if {variable} < {_literal(lo[i])}: {variable} = {_literal(lo[i])}")
            self.lines.append(f"elif {variable} > {_literal(hi[i])}: {variable} = {_literal(hi[i])}")
            self.elements[key] = variable
        return self.elements[key]

    def values(self, node) -> list[tuple[str, str]]:
        if node not in self.memo:
            self.memo[node] = self._values(node)
        return self.memo[node]

    def _values(self, node) -> list[tuple[str, str]]:
        if not any(isinstance(n, (ir.Signal, ir.SignalElement)) for n in ir.walk(node)):
            return [(_literal(float(real_value(node, {}))), "lit")]  # folded as the code generator folds it
        if isinstance(node, ir.Signal):
            if node.size is None:
                return [(self.element(node.name, None), "arr0")]
            return [(self.element(node.name, i), "arr") for i in range(node.size)]
        if isinstance(node, ir.SignalElement):
            return [(self.element(node.name, node.index), "arr0")]
        vector = node.size is not None
        if isinstance(node, ir.Unary):
            if node.op != "neg":
                raise Unsupported(f"unary {node.op}")
            return [self.named(f"(-{text})", vector) for text, _ in self.values(node.operand)]
        if isinstance(node, ir.Binary):
            return [self.binary(node.op, a, b, vector) for a, b in self.pairs(node, node.left, node.right)]
        if isinstance(node, ir.Call):
            return self.call(node, vector)
        raise Unsupported(type(node).__name__)

    def named(self, text: str, vector: bool) -> tuple[str, str]:
        return self.temp(text), "arr" if vector else "scalar"

    def pairs(self, node, *operands):
        """The operands' elements, side by side, a scalar repeated along a vector node's elements."""
        columns = [self.values(o) for o in operands]
        width = 1 if node.size is None else node.size
        out = []
        for i in range(width):
            row = []
            for column in columns:
                text, kind = column[i] if len(column) > 1 else column[0]
                # In a vector expression a scalar is an array of 1 (`x[..., None]`); a constant stays a float.
                row.append((text, "arr" if node.size is not None and kind != "lit" else kind))
            out.append(row)
        return out

    def binary(self, op: str, a, b, vector: bool) -> tuple[str, str]:
        (ta, ka), (tb, kb) = a, b
        if op in ("+", "-", "*", "/"):
            return self.named(f"({ta} {op} {tb})", vector)
        if op == "^":
            return self.named(f"_pow({ta}, {tb}, {ka!r}, {kb!r})", vector)
        raise Unsupported(f"operator {op}")

    def call(self, node: ir.Call, vector: bool) -> list[tuple[str, str]]:
        func = node.func
        if func in ("sum", "mean", "norm") or (func in ("min", "max") and len(node.args) == 1):
            elements = self.values(node.args[0])
            if func == "norm":
                texts = [self.temp(f"({t} * {t})") for t, _ in elements]  # the array's ** 2, np.square
                return [self.named(f"_sqrt(_sum([{', '.join(texts)}]))", False)]
            name = {"sum": "_sum", "mean": "_mean", "min": "_min1", "max": "_max1"}[func]
            return [self.named(f"{name}([{', '.join(t for t, _ in elements)}])", False)]
        out = []
        for row in self.pairs(node, *node.args):
            texts = [t for t, _ in row]
            if func == "abs":
                text = f"abs({texts[0]})"
            elif func == "sqrt":
                text = f"_sqrt({texts[0]})"
            elif func in ("exp", "log", "tanh", "sin", "cos"):
                text = f"_{func}({texts[0]})"
            elif func == "atan2":
                text = f"_atan2({texts[0]}, {texts[1]})"
            elif func in ("min", "max"):
                text = texts[0]
                for other in texts[1:]:
                    text = f"_{'mn' if func == 'min' else 'mx'}({text}, {other})"
            elif func == "clip":
                text = f"_mn(_mx({texts[0]}, {texts[1]}), {texts[2]})"
            elif func == "ramp":
                text = f"_ramp({texts[0]}, {texts[1]}, {texts[2]})"
            elif func == "bump":
                # np.exp(-(((x - c) / w) ** 2)): the quotient is a float64 scalar, or an array in a vector.
                q = self.temp(f"(({texts[0]} - {texts[1]}) / {texts[2]})")
                square = self.temp(f"({q} * {q})" if vector else f"_pow({q}, 2.0, 'scalar', 'lit')")
                text = f"_exp(-{square})"
            else:
                raise Unsupported(f"function {func}")
            out.append(self.named(text, vector))
        return out


class _Formulas(_Code):
    """The formula part, as fplc.backends' code generator emits it for numpy (same folding and forms)."""

    def __init__(self):
        super().__init__()
        self.memo: dict[object, tuple[str, str] | float] = {}
        self.negations: dict[str, tuple[str, str]] = {}
        self.loose: set[str] = set()

    def value(self, node):
        if node not in self.memo:
            self.memo[node] = self._value(node)
        return self.memo[node]

    def new(self, text: str, loose: bool = False) -> tuple[str, str]:
        name = self.temp(text)
        if loose:
            self.loose.add(name)
        return name, "scalar"

    def capped(self, value):
        if isinstance(value, tuple) and value[0] in self.loose:
            return self.new(f"_mn({value[0]}, 1.0)")
        return value

    def negate(self, value):
        if isinstance(value, float):
            return 1.0 - value
        if value[0] in self.negations:
            return self.negations[value[0]]
        operand = f"_mn({value[0]}, 1.0)" if value[0] in self.loose else value[0]
        result = self.new(f"1.0 - {operand}")
        self.negations[result[0]] = value
        return result

    def _value(self, node):
        if isinstance(node, ir.Leaf):
            return f"x{node.index}", "arr0"
        if isinstance(node, ir.Const):
            return float(node.value)
        if isinstance(node, ir.Let):
            return self.capped(self.value(node.body))
        if isinstance(node, ir.Not):
            return self.negate(self.value(node.operand))
        if isinstance(node, ir.Offset):
            operand, delta = self.value(node.operand), node.delta
            if isinstance(operand, float):
                return min(1.0, (operand + max(delta, 0.0)) / (1.0 + delta))
            if delta == 0:
                return operand
            if delta > 0:
                return self.new(f"({operand[0]} + {_literal(delta)}) / {_literal(1.0 + delta)}",
                                loose=operand[0] in self.loose or not _offset_is_tight(delta))
            return self.new(f"_mn({operand[0]} / {_literal(1.0 + delta)}, 1.0)")
        if isinstance(node, ir.Emphasis):
            operand = self.value(node.operand)
            if isinstance(operand, float):
                return operand**node.k
            return self.new(f"_np_power({operand[0]}, {_literal(node.k)})",  # the runtime's _emph: np.power
                            loose=operand[0] in self.loose)
        if isinstance(node, ir.Mean):
            return self.mean(node)
        raise Unsupported(type(node).__name__)

    def mean(self, node: ir.Mean):
        operands = [self.value(o) for o in node.operands]
        negate = node.kind == "or"
        if negate:
            operands = [self.negate(o) for o in operands]
        if all(isinstance(o, float) for o in operands):
            folded = float(power_mean([np.asarray(o) for o in operands], node.p))
            return 1.0 - folded if negate else folded
        if len(operands) == 1:
            result = operands[0]
        else:
            # A constant operand is an array the code generator materialises (`_full`): a 0-d array here.
            texts = [_literal(o) if isinstance(o, float) else o[0] for o in operands]
            loose = any(not isinstance(o, float) and o[0] in self.loose for o in operands)
            if node.p == -math.inf:
                result = self.new(f"_and_min([{', '.join(texts)}])", loose)
            elif node.p == 0 or node.p <= _DIRECT_BELOW:
                result = self.new(f"_and_pow([{', '.join(texts)}], {_literal(node.p)})", loose)
            else:
                raise Unsupported(f"a power mean with p = {node.p:g} (the runtime's scaled form)")
        return self.negate(result) if negate else result


def _offset_is_tight(delta: float) -> bool:
    # The code generator's rule (fplc.backends.codegen): (u + δ)/(1 + δ) ≤ 1 for u ≤ 1 in every float dtype.
    return all(t(1.0) + t(delta) == t(1.0 + delta) for t in (np.float16, np.float32, np.float64))


# ---------------------------------------------------------------------------------------------- the spec
# What sends a row to the numpy functions: the special cases above, Python's float errors where numpy returns
# inf or NaN (1/0, a domain error, an overflow), and inputs of another shape or type than the spec declares
# (the numpy functions then raise their own, clear error).
_FALLBACK = (_Fallback, ArithmeticError, ValueError, LookupError, TypeError)


class RowSpec:
    """`fulfillments(values)` and `utility(r)` of one row, in Python floats (see the module docstring).

    `values` maps each declared signal to its value before clipping (a float, a float64 scalar or a flat array,
    as an adapter's `step_values` gives them); it is clipped elementwise to `clip[name]` = (low, high) (scalars
    or per-element arrays; default: the spec's declared range). `r`, the fulfillments, is a sequence of floats
    in `spec.leaves` order.
    """

    def __init__(self, spec, compiled, clip: Mapping[str, tuple[Any, Any]] | None = None):
        self.spec = spec
        self.compiled = compiled
        self.leaves = tuple(spec.leaves)
        # As given (default: the spec's ranges), for the rows the numpy functions evaluate; and per element.
        self._bounds = {name: (clip or {}).get(name, (info.lo, info.hi)) for name, info in spec.signals.items()}
        self.clip = {}
        for name, (lo, hi) in self._bounds.items():
            width = spec.signals[name].size or 1
            lows, highs = (np.broadcast_to(np.asarray(b, dtype=np.float64).reshape(-1), (width,)).tolist()
                           for b in (lo, hi))
            self.clip[name] = (lows, highs)
        self.fallbacks = 0
        self.source = _source(spec, self.clip)
        namespace = dict(_GLOBALS)
        exec(compile(self.source, f"<fplc row {spec.name}>", "exec"), namespace)
        self._fulfillments: Callable | None = namespace.get("fulfillments")
        self._fulfillments_packed: Callable | None = namespace.get("fulfillments_packed")
        self.layout = tuple((name, info.size) for name, info in spec.signals.items())
        self._utility: Callable = namespace["utility"]

    def fulfillments(self, values: Mapping[str, Any]) -> list[float]:
        if self._fulfillments is None:
            raise ValueError(f"{self.spec.filename}: some fulfillments are supplied by the caller, so they cannot be "
                             "computed from signals")
        try:
            return self._fulfillments(values)
        except _FALLBACK:
            self.fallbacks += 1
            inputs = {name: np.minimum(np.maximum(np.asarray(values[name], dtype=np.float64), lo), hi)
                      for name, (lo, hi) in self._bounds.items()}
            return np.asarray(self.compiled.fulfillments(inputs), dtype=np.float64).reshape(-1).tolist()

    def fulfillments_packed(self, row: Sequence[float]) -> list[float]:
        """`fulfillments` from one packed row: every signal's elements, in `layout` order ((name, size) pairs as
        `spec.signals` lists them), as a list of floats."""
        if self._fulfillments_packed is None:
            return self.fulfillments({})  # the error of a spec without computed fulfillments
        try:
            return self._fulfillments_packed(row)
        except _FALLBACK:
            values, start = {}, 0
            for name, size in self.layout:
                values[name] = row[start] if size is None else np.asarray(row[start:start + size], dtype=np.float64)
                start += 1 if size is None else size
            return self.fulfillments(values)

    def utility(self, r: Sequence[float]) -> float:
        try:
            return self._utility(r)
        except _FALLBACK:
            self.fallbacks += 1
            return float(self.compiled.utility(np.asarray(r, dtype=np.float64)))


def _source(spec, clip) -> str:
    lines = _fulfillments_source(spec, clip) if spec.computed else []
    formulas = _Formulas()
    result = formulas.capped(formulas.value(spec.utility))
    n = len(spec.leaves)
    lines.append("def utility(F):")
    lines.append(f"    {', '.join(f'x{i}' for i in range(n))}{',' if n == 1 else ''} = F")
    lines += [f"    x{i} = _unit(x{i})" for i in range(n)]
    lines += ["    " + line for line in formulas.lines]
    lines.append(f"    return {_literal(result) if isinstance(result, float) else result[0]}")
    return "\n".join(lines) + "\n"


def _fulfillments_source(spec, clip) -> list[str]:
    reals = _Reals(spec, clip)
    blocks = []
    for info in spec.fulfillments.values():
        elements = reals.values(info.definition)
        if len(elements) == 1 and elements[0][1] == "lit":
            value = float(real_value(info.definition, {}))
            blocks += [_literal(min(1.0, max(0.0, 0.0 if math.isnan(value) else value)))] * info.count
        elif info.definition.size is None:
            blocks += [reals.temp(f"_computed({elements[0][0]})")] * info.count
        else:
            blocks += [reals.temp(f"_computed({t})") for t, _ in elements]
    used = [name for name in spec.signals if any(key[0] == name for key in reals.elements)]
    body = ["    " + line for line in reals.lines] + [f"    return [{', '.join(blocks)}]", ""]
    lines = ["def fulfillments(values):"]
    for name in used:
        # A flat float array as the adapters give it; a float64 scalar or float for a scalar signal.
        if spec.signals[name].size is None:
            lines.append(f"    v_{name} = values[{name!r}]")
            lines.append(f"    if type(v_{name}) is not _float: v_{name} = _scalar(v_{name})")
        else:
            lines.append(f"    v_{name} = _flat(values[{name!r}])")
    lines += body
    # The same from one packed row of floats, every signal's elements in spec.signals order.
    lines.append("def fulfillments_packed(row):")
    start = 0
    for name, info in spec.signals.items():
        width = 1 if info.size is None else info.size
        if name in used:
            lines.append(f"    v_{name} = " + (f"row[{start}]" if info.size is None else f"row[{start}:{start + width}]"))
        start += width
    lines += body
    return lines


def build(spec, compiled, clip: Mapping[str, tuple[Any, Any]] | None = None) -> RowSpec | None:
    """A `RowSpec` for `spec` (with its compiled numpy functions, for the rows that need them), or None when the
    spec uses something this module does not evaluate."""
    try:
        return RowSpec(spec, compiled, clip)
    except Unsupported:
        return None
