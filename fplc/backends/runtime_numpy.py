# fplc runtime for numpy: the operations a compiled spec calls. This file is copied verbatim into every module
# that `fplc compile --target numpy` writes, so it depends on numpy alone. The rules are in docs/numerics.md.
import functools as _functools

import numpy as np


def _leaves(F, n):
    """The fulfillment array (..., n), clamped into [0, 1]; NaN stays NaN."""
    F = np.asarray(F)
    if not np.issubdtype(F.dtype, np.floating):
        F = F.astype(np.float64)
    if F.shape[-1:] != (n,):
        raise ValueError(f"expected fulfillments of shape (..., {n}), got {F.shape}")
    return np.clip(F, 0.0, 1.0)


def _full(F, value):
    return np.full(F.shape[:-1], value, dtype=F.dtype)


def _and_min(xs):
    return _functools.reduce(np.minimum, xs)


def _and_geo(xs):
    # Mean of logs: a product of many small operands underflows long before their geometric mean does.
    # log 0 = -inf, and exp(-inf) = 0 is the exact zero the semantics asks for.
    with np.errstate(divide="ignore"):
        total = sum(np.log(x) for x in xs)
    return np.exp(total / len(xs))


def _and_pow(xs, p):
    # Scale by the minimum m: every (x/m)^p lies in (0, 1], so nothing overflows even for p = -50 and x = 1e-30.
    # A row with a zero operand keeps scale 1; its 0^p = inf makes the mean inf^(1/p) = 0, exactly.
    m = _functools.reduce(np.minimum, xs)
    scale = np.where(m > 0, m, 1.0)
    with np.errstate(divide="ignore", over="ignore"):
        total = sum((x / scale) ** p for x in xs)
        mean = scale * (total / len(xs)) ** (1.0 / p)
    return np.minimum(mean, 1.0)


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
    if not np.issubdtype(value.dtype, np.floating):
        value = value.astype(np.float64)
    if size is not None and value.shape[-1:] != (size,):
        raise ValueError(f"signal `{name}` is a vector of {size}; expected shape (..., {size}), got {value.shape}")
    return value


def _given(signals, name, size):
    if name not in signals:
        raise KeyError(f"fulfillment `{name}` is supplied by the caller; pass its value under `{name}`")
    value = np.clip(_signal(signals, name, size), 0.0, 1.0)
    return value if size is not None else value[..., None]


def _computed(value):
    # A definition is NaN only for signals outside their declared ranges: it counts as not fulfilled.
    value = np.asarray(value)
    return np.clip(np.nan_to_num(value, nan=0.0), 0.0, 1.0)


def _column(value, width):
    """A scalar per batch entry as a (..., width) block (a scalar definition fills every element)."""
    value = np.asarray(value)
    return np.broadcast_to(value[..., None], value.shape + (width,))


def _join(blocks):
    batch = np.broadcast_shapes(*(b.shape[:-1] for b in blocks))
    return np.concatenate([np.broadcast_to(b, batch + b.shape[-1:]) for b in blocks], axis=-1)


def _minimum(a, b):
    return np.minimum(a, b)


def _maximum(a, b):
    return np.maximum(a, b)


def _ramp(x, lo, hi):
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _bump(x, center, width):
    return np.exp(-(((x - center) / width) ** 2))
