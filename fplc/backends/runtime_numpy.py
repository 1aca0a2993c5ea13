# fplc runtime for numpy: the operations a compiled spec calls. This file is copied verbatim into every module
# that `fplc compile --target numpy` writes, so it depends on numpy alone. The rules are in docs/numerics.md.
# The generated functions run these under np.errstate(all="ignore"): 0^p = inf and log 0 = -inf are intended.
import functools as _functools

import numpy as np


def _leaves(F, n):
    """The fulfillment array (..., n), clamped into [0, 1]; NaN stays NaN."""
    F = np.asarray(F)
    if F.dtype.kind != "f":
        F = F.astype(np.float64)
    if F.shape[-1:] != (n,):
        raise ValueError(f"expected fulfillments of shape (..., {n}), got {F.shape}")
    return _nonnegative_zero(np.clip(F, 0.0, 1.0))


def _nonnegative_zero(x):
    # clip keeps -0.0, and (-0.0)^p = -inf for odd negative p: a mean of (+0, -0) would be inf - inf = NaN.
    # Adding +0.0 maps -0.0 to +0.0 and changes nothing else.
    x += 0.0
    return x


def _full(F, value):
    return np.full(F.shape[:-1], value, dtype=F.dtype)


def _and_min(xs):
    return _functools.reduce(np.minimum, xs)


def _and_pow(xs, p):
    """M_p for finite p ≤ 0."""
    if p > _DIRECT_BELOW:
        return _scaled_mean(xs, p)
    # For p ≤ -1/4 the mean as written, (Σ x^p / n)^(1/p), is accurate (its rounding error grows like 1/|p|, four
    # ulps at most here) and exact at zeros (0^p = inf gives inf^(1/p) = 0). It is wrong only where some x^p
    # overflows without a zero operand; those rows (none, in practice, unless p is steep and operands tiny) are
    # recomputed in the scaled form.
    total = _power(xs[0], p)
    for x in xs[1:]:
        y = _power(x, p)
        if y.shape == total.shape and y.dtype == total.dtype:
            total += y  # in place: the powers are fresh arrays, and a new one per sum costs an allocation
        else:
            total = total + y
    mean = _root(total / len(xs), p)
    inf = np.isinf(total)
    if not inf.any():
        return mean
    # Rows with a zero are inf too, and right; only the others need the scaled form. Both are looked at on the
    # inf rows alone, so a batch with a few zeros costs a few rows' work, not the batch's.
    mean = np.asarray(mean)
    where = np.nonzero(inf) if inf.ndim else inf  # once, rather than a scan of the mask per operand
    sub = [np.broadcast_to(x, mean.shape)[where] for x in xs]
    fix = _functools.reduce(np.minimum, sub) > 0
    if fix.any():
        rows = np.zeros(mean.shape, dtype=bool)
        rows[inf] = fix
        mean[rows] = _scaled_mean([x[fix] for x in sub], p)
    return mean


_DIRECT_BELOW = -0.25


def _power(x, p):
    if p == -1.0:
        return 1.0 / x
    if p == -2.0:
        return 1.0 / (x * x)
    return 1.0 / np.sqrt(x) if p == -0.5 else x**p


def _root(v, p):
    if p == -1.0:
        return 1.0 / v  # not n / total: the same rounding as the formula written out, (Σ x^p / n)^(1/p)
    if p == -2.0:
        return 1.0 / np.sqrt(v)
    return (1.0 / v) ** 2 if p == -0.5 else v ** (1.0 / p)  # 1/v first: v·v can overflow where 1/v² does not


def _scaled_mean(xs, p):
    # M_p = m·exp(c) with m = min(x) and c = log(mean((x/m)^p)) / p, or c = mean(log(x/m)) for p = 0 (the
    # geometric mean as a mean of logs: a product of many small operands would underflow). Every (x/m)^p lies in
    # (0, 1], so nothing overflows even for p = -50 and x = 1e-30, and scaling by m keeps the logs small, so
    # float32 keeps its digits for tiny operands. For -1 < p < 0 the mean is taken of expm1 and its log with
    # log1p: (x/m)^p is then close to 1 and the plain form would lose digits in proportion to 1/|p|.
    # A row with a zero gets log 0 = -inf, which carries through to exp(-inf) = 0, the exact zero.
    # A subnormal m is the one case where x/m can overflow; the logs are then taken relative to the smallest
    # normal number and shifted by log(m / that), and exp(c) = M/m is applied as two halves.
    m = _functools.reduce(np.minimum, xs)
    s = np.maximum(m, np.finfo(np.result_type(m)).tiny)
    shift = np.where(m > 0, np.log(m / s), 0.0)  # exactly 0 unless m is subnormal
    logs = [np.log(x / s) - shift for x in xs]
    if p == 0:
        c = sum(logs) / len(xs)
    elif p > -1.0:
        c = np.log1p(sum(np.expm1(p * l) for l in logs) / len(xs)) / p
    else:
        c = np.log(sum(np.exp(p * l) for l in logs) / len(xs)) / p
    half = np.exp(0.5 * c)
    return np.minimum(m * half * half, 1.0)


def _emph(u, k):
    return u**k


def _cap1(x):
    return np.minimum(x, 1.0)


# ---------------------------------------------------------------------------------------------- signals
def _signal(signals, name, size):
    try:
        value = signals[name]
    except KeyError:
        raise KeyError(f"missing signal `{name}`") from None
    value = np.asarray(value)
    if value.dtype.kind != "f":
        value = value.astype(np.float64)
    if size is not None and value.shape[-1:] != (size,):
        raise ValueError(f"signal `{name}` is a vector of {size}; expected shape (..., {size}), got {value.shape}")
    return value


def _given(signals, name, size):
    if name not in signals:
        raise KeyError(f"fulfillment `{name}` is supplied by the caller; pass its value under `{name}`")
    value = _nonnegative_zero(np.clip(_signal(signals, name, size), 0.0, 1.0))
    return value if size is not None else value[..., None]


def _computed(value):
    # A definition is NaN only for signals outside their declared ranges: it counts as not fulfilled.
    return _nonnegative_zero(np.clip(np.nan_to_num(value, nan=0.0), 0.0, 1.0))


def _column(value, width):
    """A scalar per batch entry as a (..., width) block (a scalar definition fills every element)."""
    return np.broadcast_to(value[..., None], value.shape + (width,))


def _constant(value, width):
    return (value, width)  # made an array by _join, in the dtype and batch shape of the other blocks


def _join(blocks):
    arrays = [b for b in blocks if not isinstance(b, tuple)]
    batch = np.broadcast_shapes(*(b.shape[:-1] for b in arrays))
    dtype = np.result_type(*arrays) if arrays else np.float64
    return np.concatenate([np.full(batch + (b[1],), b[0], dtype) if isinstance(b, tuple)
                           else np.broadcast_to(b, batch + b.shape[-1:]) for b in blocks], axis=-1)


def _minimum(a, b):
    return np.minimum(a, b)


def _maximum(a, b):
    return np.maximum(a, b)


def _ramp(x, lo, hi):
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _bump(x, center, width):
    return np.exp(-(((x - center) / width) ** 2))
