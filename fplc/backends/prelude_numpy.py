# fplc prelude for numpy: the operations a compiled spec calls. This file is copied verbatim into every module
# that `fplc compile --target numpy` writes, so it depends on numpy alone. The rules are in docs/numerics.md.
# The generated functions run these under np.errstate(all="ignore"): 0^p = inf and log 0 = -inf are intended.
import functools as _functools

import numpy as np

# The ufunc that np.clip ends in, called directly: np.clip's Python layers (fromnumeric, the method, the
# dispatch in _methods) cost 2 µs a call, four times the clip itself on one row. Same values, bit for bit.
try:
    from numpy._core.umath import clip as _clip  # numpy 2
except ImportError:  # pragma: no cover
    try:
        from numpy.core.umath import clip as _clip  # numpy 1.17+
    except ImportError:
        _clip = np.clip

# Per-call costs matter as much as per-element ones: a wrapper calls `fulfillments` and `utility` on one row per
# env step, where each numpy call costs ~0.5-3 µs whatever the size. The small-batch paths below avoid calls
# that only matter for large arrays (blocking, broadcasts, nan_to_num), with the same values.


def _leaves(F, n):
    """The fulfillment array (..., n), clamped into [0, 1]; NaN stays NaN."""
    if type(F) is not np.ndarray:
        F = np.asarray(F)
    if F.dtype.kind != "f":
        F = F.astype(np.float64)
    if F.shape[-1:] != (n,):
        raise ValueError(f"expected fulfillments of shape (..., {n}), got {F.shape}")
    if F.size and not _in_unit_cube(F):
        F = _clip(F, 0.0, 1.0)  # keeps NaN, and -0.0: only a sum of powers minds that, and _and_pow repairs it
    return F


_ONE_BITS = {np.dtype(t): (np.dtype(u), np.array(1, t).view(u)[()])
             for t, u in [(np.float16, np.uint16), (np.float32, np.uint32), (np.float64, np.uint64)]}


def _in_unit_cube(F):
    # One read-only pass instead of a clip that writes a copy. Read as unsigned integers, the floats +0 … 1 are
    # exactly the bit patterns 0 … bits(1.0); negative numbers (-0.0 included) and NaN lie above, so a single
    # integer maximum tests the whole range.
    bits = _ONE_BITS.get(F.dtype)
    if bits is None:
        return bool(F.min() >= 0.0 and F.max() <= 1.0)
    unsigned, one = bits
    if F.size <= 64:  # a few rows: Python's max over the integers costs less than a numpy reduction's set-up
        return max(F.view(unsigned).ravel().tolist()) <= one
    return bool(F.view(unsigned).max() <= one)


def _by_blocks(rows_function, F):
    """rows_function(F) for a (..., n) array, evaluated on blocks of rows when the batch is large.

    numpy reads and writes a whole array per operation; a formula of k operations over a million rows streams
    k arrays through memory, and columns of a wide F are read with a stride of a cache line per element. On
    blocks of about a mebibyte of F the operands and temporaries stay in the cache (2-2.5x faster on the
    benchmarks in docs/performance.md). Every operation is row-wise, so blocks give the same values.
    """
    if F.ndim < 2 or F.size < 1 << 14:  # one row, or far below the smallest block (4096 rows) twice
        return rows_function(F)
    block = _block_rows(F)
    batch = F.shape[:-1]
    if F.size < 2 * block * F.shape[-1]:
        return rows_function(F)
    rows = F.reshape(-1, F.shape[-1])
    total = rows.shape[0]
    first = rows_function(rows[:block])
    single = not isinstance(first, dict)
    parts = {"": first} if single else first
    out = {k: np.empty((total,) + np.shape(v)[1:], dtype=np.result_type(v)) for k, v in parts.items()}
    for k, v in parts.items():
        out[k][:block] = v
    for start in range(block, total, block):
        part = rows_function(rows[start:start + block])
        for k, v in ({"": part} if single else part).items():
            out[k][start:start + block] = v
    out = {k: v.reshape(batch + v.shape[1:]) for k, v in out.items()}
    return out[""] if single else out


def _block_rows(F):
    # About 1 MiB of F per block (measured best at 8k rows of 32 float32 leaves and 16k-64k rows of 5), so that
    # a block's temporaries (a few tens of KiB each) stay in the core's cache.
    return 1 << max(12, min(16, ((1 << 20) // max(1, F.shape[-1] * F.itemsize)).bit_length() - 1))


def _nonnegative_zero(x):
    # clip keeps -0.0, and (-0.0)^p = -inf for odd negative p: a mean of (+0, -0) would be inf - inf = NaN.
    # Adding +0.0 maps -0.0 to +0.0 and changes nothing else.
    x += 0.0
    return x


def _full(F, value):
    return np.full(F.shape[:-1], value, dtype=F.dtype)


def _and_min(xs):
    return _functools.reduce(np.minimum, xs)


def _and_pow(xs, p, lower=None):
    """M_p for finite p ≤ 0. (`lower`, static lower bounds of the operands, is used by the JAX prelude.)"""
    if p == 0:
        return _geometric_mean(xs)
    if p > _DIRECT_BELOW:
        return _scaled_mean(xs, p)
    # For p ≤ -1/4 the mean as written, (Σ x^p / n)^(1/p), is accurate (its rounding error grows like 1/|p|, four
    # ulps at most here) and exact at zeros (0^p = inf gives inf^(1/p) = 0). It is wrong only where the sum is
    # not finite: a power overflowed without a zero operand (none, in practice, unless p is steep and operands
    # tiny), or +0 and -0 met (inf - inf), or an operand is NaN. Only those rows are looked at again.
    total = _power(xs[0], p)
    for x in xs[1:]:
        y = _power(x, p)
        if y.shape == total.shape and y.dtype == total.dtype:
            total += y  # in place: the powers are fresh arrays, and a new one per sum costs an allocation
        else:
            total = total + y
    mean = _root(total / len(xs), p)
    return _repair(mean, ~np.isfinite(total), xs, p)


def _geometric_mean(xs):
    # The product's n-th root: a product of floats in [0, 1] is exact to n - 1 roundings while it stays a
    # normal number, and the root divides that relative error by n (more accurate than a mean of logs, and
    # n - 1 multiplications instead of n logarithms). Rows whose product falls below the smallest normal
    # number (exact zeros, or an underflow of many small operands) are looked at again.
    product = xs[0] * xs[1] if len(xs) > 1 else np.array(xs[0], copy=True)
    for x in xs[2:]:
        if x.shape == product.shape:
            product *= x
        else:
            product = product * x
    mean = np.sqrt(product) if len(xs) == 2 else np.power(product, 1.0 / len(xs))
    return _repair(mean, ~(product >= _tiny(product)), xs, 0.0)


_TINY = {np.dtype(t): np.finfo(t).tiny for t in (np.float16, np.float32, np.float64)}


def _tiny(x):
    """The smallest normal number of x's dtype (np.finfo, which costs a dict look-up and more per call)."""
    dtype = x.dtype
    tiny = _TINY.get(dtype)
    return tiny if tiny is not None else np.finfo(dtype).tiny


def _repair(mean, suspect, xs, p):
    """`mean` with its `suspect` rows recomputed: 0 where an operand is ±0, NaN where one is NaN, and the
    scaled form (which neither overflows nor underflows) elsewhere. Only the suspect rows are looked at, so a
    batch with a few zeros costs a few rows' work, not the batch's."""
    if not suspect.any():
        return mean
    if not suspect.ndim:  # one row (every operand 0-d): the values below without the masks and broadcasts
        m = _functools.reduce(np.minimum, xs)  # NaN if an operand is
        if not m > 0:
            return np.array(0.0 if m == 0 else np.nan, dtype=mean.dtype)
        # On arrays of one element, as below: numpy's scalar arithmetic can differ from its array loops by an ulp.
        return np.array(_scaled_mean([np.reshape(x, 1) for x in xs], p)[0], dtype=mean.dtype)
    if not (isinstance(mean, np.ndarray) and mean.ndim and mean.flags.writeable):
        mean = np.array(mean)  # a scalar (no batch dimensions); otherwise mean is a fresh array of our own
    where = np.nonzero(suspect) if suspect.ndim else suspect  # once, rather than a scan of the mask per operand
    sub = [np.broadcast_to(x, mean.shape)[where] for x in xs]
    m = _functools.reduce(np.minimum, sub)  # NaN if an operand is
    fixed = np.where(m == 0, 0.0, np.nan).astype(mean.dtype)
    positive = m > 0
    if positive.any():
        fixed[positive] = _scaled_mean([x[positive] for x in sub], p)
    mean[where] = fixed
    return mean


_DIRECT_BELOW = -0.25


def _power(x, p):
    if p == -1.0:
        return 1.0 / x
    if p == -2.0:
        return 1.0 / (x * x)
    return 1.0 / np.sqrt(x) if p == -0.5 else np.power(x, p)


def _root(v, p):
    if p == -1.0:
        return 1.0 / v  # not n / total: the same rounding as the formula written out, (Σ x^p / n)^(1/p)
    if p == -2.0:
        return 1.0 / np.sqrt(v)
    return np.square(1.0 / v) if p == -0.5 else np.power(v, 1.0 / p)  # 1/v first: v·v can overflow, 1/v² not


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
    # np.power, not `**`: on a numpy scalar (one row) `**` is Python's float pow, which differs from numpy's
    # array loop by an ulp in about 4 % of cases (an ulp that a geometric mean near 0 can blow up to 1e-8);
    # np.power runs the same loop for one row and for a batch. The same for every power in this prelude.
    return np.power(u, k)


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
    value = _nonnegative_zero(_clip(_signal(signals, name, size), 0.0, 1.0))
    return value if size is not None else value[..., None]


def _computed(value):
    # A definition is NaN only for signals outside their declared ranges: it counts as not fulfilled. fmax
    # (which returns the number where one operand is NaN) maps NaN and -inf to 0, minimum +inf to 1: the values of
    # nan_to_num and a clip, in two ufunc calls where nan_to_num alone costs 12 µs on one row.
    return _nonnegative_zero(np.minimum(np.fmax(value, 0.0), 1.0))  # fmax(-0.0, 0) may be -0.0: made +0


def _column(value, width):
    """A scalar per batch entry as a (..., width) block (a scalar definition fills every element)."""
    if width == 1:
        return value[..., None]  # a view; np.broadcast_to costs 3.5 µs
    return np.broadcast_to(value[..., None], value.shape + (width,))


def _join(blocks):
    if not any(type(b) is tuple for b in blocks):
        # No constants: where the batch shapes agree, concatenate (which promotes dtypes as result_type does)
        # gives the values below without a broadcast per block; it refuses different batch shapes.
        try:
            return np.concatenate(blocks, axis=-1)
        except ValueError:
            pass
    arrays = [b for b in blocks if not isinstance(b, tuple)]
    batch = np.broadcast_shapes(*(b.shape[:-1] for b in arrays))
    dtype = np.result_type(*arrays) if arrays else np.float64
    return np.concatenate([np.full(batch + (b[1],), b[0], dtype) if isinstance(b, tuple)
                           else np.broadcast_to(b, batch + b.shape[-1:]) for b in blocks], axis=-1)

