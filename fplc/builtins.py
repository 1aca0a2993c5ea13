"""The built-in functions and operators of FPL, each defined once: one entry per function and per operator.

An entry holds everything a pass needs to know about it:

* `name`, its arity (`fewest`, `most`) and `usage`, the text diagnostics and the language server show;
* `interval`, the rule of the range proof (over `fplc.ranges.Interval`s; raising `ranges.DomainIssue` where some
  argument values leave the function undefined);
* `reference`, its value in the reference interpreter, a function of the numpy module and the arguments (numpy
  is passed in, so that importing this module — and `fplc check` — loads no array library);
* `code`, the expression the code generator writes, a template over the arguments `{0}`, `{1}`, … and the
  per-library names of `fplc.backends.targets.Target.names` (`{lib}`, `{axis}`, `{minimum}`, …); and `helper`,
  a function of the generated module's prelude that `code` calls, written once for every library in the same
  vocabulary (a helper takes each argument once, where an inline template would repeat an argument's text);
* its printed form is its name (`fmt`, the Pygments lexer and the TextMate grammar read `NAMES`).

`check`, `evaluate`, `backends`, `fmt`, `pygments` and `lsp` read this table; adding a function is one entry here
, its tests and its line in docs/language.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from . import ranges
from .ranges import Interval


@dataclass(frozen=True, slots=True)
class Builtin:
    """One built-in function of real expressions."""

    name: str
    fewest: int
    most: int | None  # None: any number of arguments (min, max)
    usage: str  # how a call is written, for "wrong number of arguments" and hover
    doc: str  # one line: what it computes
    interval: Callable[..., Interval]  # elementwise: (*argument intervals); a reduction: (interval, size)
    reference: Callable  # (np, *argument arrays) -> array; a reduction reduces the last axis
    code: str  # the generated expression, a template over {0}, {1}, ... and the target's names
    helper: str = ""  # a prelude function `code` calls, in the same template language ({{ }} for braces)
    reduces: bool = False  # a vector -> a scalar (norm, sum, mean)
    # min and max: with one (vector) argument they reduce it, with several they are elementwise and fold
    # `code` pairwise over the arguments.
    one_vector: "Builtin | None" = None


def _unary(name: str, doc: str, interval, numpy_name: str | None = None) -> Builtin:
    """A function of one argument that every library spells `<lib>.<name>`."""
    ufunc = numpy_name or name
    return Builtin(name, 1, 1, f"{name}(x)", doc, interval, lambda np, x: getattr(np, ufunc)(x),
                   f"{{lib}}.{name}({{0}})")


def _angle(np, y, x):
    """atan2 of real numbers: one angle whatever the sign bit of a zero. IEEE atan2 gives −π on the negative x axis
    for y = −0 (π for +0), and ±0 or ±π at the origin by the zeros' signs, while the libraries disagree on those
    signs (min(0, −0) is −0 in numpy and JAX, +0 in torch), so the same spec gave angles 2π apart. Here: π on the
    negative x axis (the angle lies in (−π, π]) and 0 at the origin, as for +0 operands, in every library."""
    r = np.arctan2(y, x)
    r = np.where((r < 0) & (y == 0), r + 2 * np.pi, r)
    return np.where((y == 0) & (x == 0), 0.0, r)


def _smoothstep_interval(x: Interval, lo: Interval, hi: Interval) -> Interval:
    # smoothstep(x, a, b) = s(ramp(x, a, b)) with s(t) = t²(3 - 2t) non-decreasing on [0, 1]: the ramp's interval
    # (which also carries ramp's rule that a ≠ b) mapped through s at its ends.
    t = ranges.ramp(x, lo, hi)
    return Interval(_smooth(t.lo), _smooth(t.hi))


def _smooth(t: float) -> float:
    return t * t * (3.0 - 2.0 * t)


def _norm_interval(x: Interval, size: int) -> Interval:
    # Computed as sqrt(sum(v ** 2)): the squares and their sum must not overflow either.
    ranges.finite(ranges.total(ranges.power(x, ranges.point(2.0)), size))
    return ranges.norm(x, size)


def _element(x: Interval, size: int) -> Interval:
    return x  # an element of a vector lies in the vector's interval


_MIN_OF_VECTOR = Builtin("min", 1, 1, "min(v)", "the least element of a vector", _element,
                         lambda np, v: np.min(v, axis=-1), "{amin}({0}, {axis})", reduces=True)
_MAX_OF_VECTOR = Builtin("max", 1, 1, "max(v)", "the greatest element of a vector", _element,
                         lambda np, v: np.max(v, axis=-1), "{amax}({0}, {axis})", reduces=True)

_ENTRIES = (
    _unary("abs", "|x|", ranges.absolute),
    _unary("exp", "e^x", ranges.exp),
    _unary("log", "the natural logarithm, for x > 0", ranges.log),
    _unary("sqrt", "the square root, for x ≥ 0", ranges.sqrt),
    _unary("tanh", "the hyperbolic tangent, in (-1, 1)", ranges.tanh),
    _unary("sin", "the sine (radians)", ranges.sin),
    _unary("cos", "the cosine (radians)", ranges.cos),
    Builtin("atan2", 2, 2, "atan2(y, x)", "the angle of the point (x, y), in (-pi, pi]; 0 at the origin",
            ranges.atan2, _angle, "_angle({0}, {1})",
            helper=("def _angle(y, x):\n    # atan2 of real numbers, whatever the sign bit of a zero (fplc.builtins._angle)\n"
                    "    r = {atan2}(y, x)\n    r = {lib}.where((r < 0) & (y == 0), r + 2 * {lib}.pi, r)\n"
                    "    return {lib}.where((y == 0) & (x == 0), 0.0, r)\n")),
    Builtin("min", 1, None, "min(x, y, …) or min(v)", "the least argument (or element of one vector)",
            ranges.minimum, lambda np, *xs: np.min(np.stack(np.broadcast_arrays(*xs)), axis=0), "{minimum}({0}, {1})",
            one_vector=_MIN_OF_VECTOR),
    Builtin("max", 1, None, "max(x, y, …) or max(v)", "the greatest argument (or element of one vector)",
            ranges.maximum, lambda np, *xs: np.max(np.stack(np.broadcast_arrays(*xs)), axis=0), "{maximum}({0}, {1})",
            one_vector=_MAX_OF_VECTOR),
    Builtin("clip", 3, 3, "clip(x, lo, hi)", "x limited to [lo, hi]", ranges.clip,
            lambda np, x, lo, hi: np.minimum(np.maximum(x, lo), hi), "{minimum}({maximum}({0}, {1}), {2})"),
    Builtin("ramp", 3, 3, "ramp(x, lo, hi)", "(x - lo) / (hi - lo) clipped to [0, 1]: 0 at lo, 1 at hi",
            ranges.ramp, lambda np, x, lo, hi: np.clip((x - lo) / (hi - lo), 0.0, 1.0), "_ramp({0}, {1}, {2})",
            helper="def _ramp(x, lo, hi):\n    return {clip}((x - lo) / (hi - lo), 0.0, 1.0)\n"),
    Builtin("bump", 3, 3, "bump(x, center, width)", "exp(-((x - center) / width)²): 1 at center",
            ranges.bump, lambda np, x, c, w: np.exp(-(((x - c) / w) ** 2)), "_bump({0}, {1}, {2})",
            helper="def _bump(x, center, width):\n    return {lib}.exp(-(((x - center) / width) ** 2))\n"),
    Builtin("smoothstep", 3, 3, "smoothstep(x, lo, hi)",
            "a ramp with zero slope at both ends: t²(3 - 2t), t = ramp(x, lo, hi)", _smoothstep_interval,
            lambda np, x, lo, hi: (lambda t: t * t * (3.0 - 2.0 * t))(np.clip((x - lo) / (hi - lo), 0.0, 1.0)),
            "_smoothstep({0}, {1}, {2})",
            helper=("def _smoothstep(x, lo, hi):\n    t = {clip}((x - lo) / (hi - lo), 0.0, 1.0)\n"
                    "    return t * t * (3.0 - 2.0 * t)\n")),
    Builtin("norm", 1, 1, "norm(v)", "the Euclidean length of a vector", _norm_interval,
            lambda np, v: np.sqrt(np.sum(v**2, axis=-1)), "{lib}.sqrt({lib}.sum({0} ** 2, {axis}))", reduces=True),
    Builtin("sum", 1, 1, "sum(v)", "the sum of a vector's elements", ranges.total,
            lambda np, v: np.sum(v, axis=-1), "{lib}.sum({0}, {axis})", reduces=True),
    Builtin("mean", 1, 1, "mean(v)", "the mean of a vector's elements", ranges.mean,
            lambda np, v: np.mean(v, axis=-1), "{lib}.mean({0}, {axis})", reduces=True),
)

BUILTINS: dict[str, Builtin] = {b.name: b for b in _ENTRIES}
NAMES: tuple[str, ...] = tuple(BUILTINS)  # every function's printed form, in the order of the docs


def lookup(name: str, count: int) -> Builtin:
    """The entry a call `name(…count arguments…)` uses: min and max of one argument reduce a vector."""
    entry = BUILTINS[name]
    return entry.one_vector if count == 1 and entry.one_vector is not None else entry


# ---------------------------------------------------------------------------------------------- constants
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}


# ---------------------------------------------------------------------------------------------- operators
@dataclass(frozen=True, slots=True)
class Operator:
    """An arithmetic operator of real expressions: `op` as written, its binding level (the formatter's and the
    grammar's: + - loosest, then * /, then unary -, then ^), its interval rule, reference and generated code."""

    op: str
    level: int
    interval: Callable[..., Interval]
    reference: Callable  # (np, *operands) -> array
    code: str  # a template over the operands


SUM, PRODUCT, UNARY, POWER = range(4)

OPERATORS: dict[str, Operator] = {o.op: o for o in (
    Operator("+", SUM, ranges.add, lambda np, a, b: np.add(a, b), "({0} + {1})"),
    Operator("-", SUM, ranges.sub, lambda np, a, b: np.subtract(a, b), "({0} - {1})"),
    Operator("*", PRODUCT, ranges.mul, lambda np, a, b: np.multiply(a, b), "({0} * {1})"),
    Operator("/", PRODUCT, ranges.div, lambda np, a, b: np.divide(a, b), "({0} / {1})"),
    Operator("^", POWER, ranges.power, lambda np, a, b: np.power(a, b), "({0} ** {1})"),
)}
NEGATION = Operator("neg", UNARY, ranges.neg, lambda np, a: np.negative(a), "(-{0})")


@dataclass(frozen=True, slots=True)
class Connective:
    """A formula operator's spellings: `unicode` (what `fplc fmt` writes), `ascii` (`fmt --ascii`) and `word`."""

    kind: str
    unicode: str
    ascii: str
    word: str
    meaning: str


CONNECTIVES: dict[str, Connective] = {c.kind: c for c in (
    Connective("and", "∧", "&", "and", "conjunction: the power mean M_p of the operands, p ≤ 0"),
    Connective("or", "∨", "|", "or", "disjunction: 1 − M_p(1 − operands), p ≤ 0"),
    Connective("not", "¬", "!", "not", "negation: 1 − φ"),
)}
