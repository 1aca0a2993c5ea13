"""Interval arithmetic for real expressions: the range proof that every fulfillment lies in [0, 1].

Each function takes the intervals of its arguments (and, where a result depends on a known constant, the
constant) and returns the interval of the result, or raises `DomainIssue` when some argument values make the
operation undefined (log of a non-positive value, division by an interval containing 0, ...).

Interval arithmetic is sound but conservative: it ignores that two occurrences of a signal are the same value,
so `x - x` over x ∈ [0, 1] is [-1, 1]. The checker's message says so and suggests `clip` or a tighter range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

INF = math.inf


@dataclass(frozen=True, slots=True)
class Interval:
    lo: float
    hi: float

    @property
    def constant(self) -> float | None:
        return self.lo if self.lo == self.hi else None

    def within(self, lo: float, hi: float, tolerance: float = 1e-12) -> bool:
        return self.lo >= lo - tolerance and self.hi <= hi + tolerance

    def __str__(self) -> str:
        return f"[{_fmt(self.lo)}, {_fmt(self.hi)}]"


def _fmt(value: float) -> str:
    if math.isinf(value):
        return "-inf" if value < 0 else "inf"
    return f"{value + 0.0:.6g}"  # + 0.0: -0.0 prints as 0 (an interval [-1, -0] reads as a typo)


class DomainIssue(Exception):
    """An operation is undefined for some values in its argument intervals."""


class Overflow(DomainIssue):
    """A value overflows float64 for some values in the argument intervals (its interval reaches ±inf).

    Signal ranges are finite, so an infinite end is always an overflow, and an overflowed value poisons what is
    computed from it (0 · inf is NaN, (x - lo) / inf is 0): `check` refuses it rather than prove a wrong range.
    """


def finite(x: Interval, what: str = "this expression") -> Interval:
    """`x`, or `Overflow` if an end is infinite or NaN."""
    if not (math.isfinite(x.lo) and math.isfinite(x.hi)):
        raise Overflow(f"{what} overflows for some signal values: its range reaches {x}")
    return x


def point(value: float) -> Interval:
    return Interval(value, value)


def _hull(values) -> Interval:
    values = [v for v in values if not math.isnan(v)]
    return Interval(min(values), max(values))


def _mul(a: float, b: float) -> float:
    # 0 · inf is 0 here: the zero is exact, the infinity is only an unbounded end of an interval.
    if a == 0 or b == 0:
        return 0.0
    return a * b


def neg(x: Interval) -> Interval:
    return Interval(-x.hi, -x.lo)


def add(a: Interval, b: Interval) -> Interval:
    return Interval(a.lo + b.lo, a.hi + b.hi)


def sub(a: Interval, b: Interval) -> Interval:
    return Interval(a.lo - b.hi, a.hi - b.lo)


def mul(a: Interval, b: Interval) -> Interval:
    return _hull([_mul(a.lo, b.lo), _mul(a.lo, b.hi), _mul(a.hi, b.lo), _mul(a.hi, b.hi)])


def div(a: Interval, b: Interval) -> Interval:
    if b.lo <= 0 <= b.hi:
        raise DomainIssue(f"the divisor may be zero (its range is {b})")
    return mul(a, Interval(1 / b.hi, 1 / b.lo))


def power(base: Interval, exponent: Interval) -> Interval:
    k = exponent.constant
    if k is not None and float(k).is_integer():
        n = int(k)
        if n == 0:
            return point(1.0)
        if n < 0:
            if base.lo <= 0 <= base.hi:
                raise DomainIssue(f"a negative power of a value that may be zero (its range is {base})")
            return power(div(point(1.0), base), point(-n))
        lo, hi = base.lo, base.hi
        if n % 2 == 1:
            return Interval(lo**n, hi**n)
        if lo >= 0:
            return Interval(lo**n, hi**n)
        if hi <= 0:
            return Interval(hi**n, lo**n)
        return Interval(0.0, max(lo**n, hi**n))
    if k is not None:  # a fractional constant power: needs a non-negative base
        if base.lo < 0:
            raise DomainIssue(f"a fractional power of a value that may be negative (its range is {base})")
        if k < 0 and base.lo == 0:
            raise DomainIssue(f"a negative power of a value that may be zero (its range is {base})")
        ends = [base.lo**k, base.hi**k] if not math.isinf(base.hi) else [base.lo**k, INF if k > 0 else 0.0]
        return _hull(ends)
    if base.lo <= 0:
        raise DomainIssue(f"a variable power needs a positive base (its range is {base})")
    return exp(mul(exponent, log(base)))


def absolute(x: Interval) -> Interval:
    if x.lo >= 0:
        return x
    if x.hi <= 0:
        return neg(x)
    return Interval(0.0, max(-x.lo, x.hi))


def exp(x: Interval) -> Interval:
    return Interval(_safe_exp(x.lo), _safe_exp(x.hi))


def _safe_exp(value: float) -> float:
    try:
        return math.exp(value)
    except OverflowError:
        return INF


def log(x: Interval) -> Interval:
    if x.lo <= 0:
        raise DomainIssue(f"log of a value that may be ≤ 0 (its range is {x})")
    return Interval(math.log(x.lo), math.log(x.hi) if not math.isinf(x.hi) else INF)


def sqrt(x: Interval) -> Interval:
    if x.lo < 0:
        raise DomainIssue(f"sqrt of a value that may be negative (its range is {x})")
    return Interval(math.sqrt(x.lo), math.sqrt(x.hi))


def tanh(x: Interval) -> Interval:
    return Interval(math.tanh(x.lo), math.tanh(x.hi))


def _periodic(x: Interval, f, peaks: float) -> Interval:
    """sin or cos: extremes are at the ends or at the critical points kπ + peaks inside the interval."""
    if math.isinf(x.lo) or math.isinf(x.hi) or x.hi - x.lo >= 2 * math.pi:
        return Interval(-1.0, 1.0)
    values = [f(x.lo), f(x.hi)]
    k = math.ceil((x.lo - peaks) / math.pi)
    while k * math.pi + peaks <= x.hi:
        values.append(f(k * math.pi + peaks))
        k += 1
    return _hull(values)


def sin(x: Interval) -> Interval:
    return _periodic(x, math.sin, math.pi / 2)


def cos(x: Interval) -> Interval:
    return _periodic(x, math.cos, 0.0)


def atan2(y: Interval, x: Interval) -> Interval:
    if x.lo > 0:  # right half-plane: atan2 is continuous, extremes at the corners
        return _hull([math.atan2(a, b) for a in (y.lo, y.hi) for b in (x.lo, x.hi)])
    return Interval(-math.pi, math.pi)


def minimum(*xs: Interval) -> Interval:
    return Interval(min(x.lo for x in xs), min(x.hi for x in xs))


def maximum(*xs: Interval) -> Interval:
    return Interval(max(x.lo for x in xs), max(x.hi for x in xs))


def clip(x: Interval, lo: Interval, hi: Interval) -> Interval:
    return minimum(maximum(x, lo), hi)


def ramp(x: Interval, lo: Interval, hi: Interval) -> Interval:
    """(x - lo) / (hi - lo) clipped to [0, 1]. lo and hi may depend on signals: then lo ≠ hi (lo < hi, or lo > hi
    for a falling ramp) must hold for every signal value, or the ramp divides 0 by 0 somewhere."""
    a, b = lo.constant, hi.constant
    if a is not None and b is not None and a == b:
        raise DomainIssue("ramp needs lo ≠ hi (the ramp would divide by zero)")
    width = finite(sub(hi, lo), "the ramp's width hi - lo")
    if width.lo <= 0 <= width.hi:
        raise DomainIssue(f"ramp needs lo < hi for every signal value, but hi - lo may be zero (its range is {width})")
    t = div(finite(sub(x, lo), "the ramp's x - lo"), width)
    return clip(t, point(0.0), point(1.0))


def bump(x: Interval, center: Interval, width: Interval) -> Interval:
    if width.lo <= 0 <= width.hi:
        raise DomainIssue(f"bump needs a non-zero width (its range is {width})")
    distance = absolute(finite(div(finite(sub(x, center), "the bump's x - center"), width), "the bump's (x - center) / width"))
    return Interval(_safe_exp(-(distance.hi**2)) if not math.isinf(distance.hi) else 0.0, math.exp(-(distance.lo**2)))


def norm(x: Interval, size: int) -> Interval:
    magnitude = absolute(x)
    return Interval(magnitude.lo * math.sqrt(size), magnitude.hi * math.sqrt(size))


def total(x: Interval, size: int) -> Interval:
    return Interval(x.lo * size, x.hi * size)


def mean(x: Interval, size: int) -> Interval:
    return x
