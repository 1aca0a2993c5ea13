# fplc runtime for JAX: the operations a compiled spec calls. This file is copied verbatim into every module
# that `fplc compile --target jax` writes, so it depends on jax alone. The rules are in docs/numerics.md:
#   * values are clamped into [0, 1]; the clamp's derivative passes straight through;
#   * forward values are exact (M_p = 0 exactly when an operand is 0);
#   * derivatives are exact, except at operands below ZERO_BELOW (√ of the smallest normal number), which count
#     as zero: each such operand of a mean whose row has one gets an equal share, as min would give it, and the
#     operand of φ^k passes its tangent unchanged.
# Every rule is a jax.custom_jvp, so jit, grad, vmap and forward mode all see the same derivatives.
import functools as _functools

import jax
import jax.numpy as jnp


def _zero_below(dtype):
    return float(jnp.finfo(dtype).tiny) ** 0.5


def _leaves(F, n):
    """The fulfillment array (..., n) clamped into [0, 1], split into its n leaves (NaN stays NaN)."""
    F = jnp.asarray(F)
    if not jnp.issubdtype(F.dtype, jnp.floating):
        F = F.astype(jnp.result_type(float))
    if F.shape[-1:] != (n,):
        raise ValueError(f"expected fulfillments of shape (..., {n}), got {F.shape}")
    return _unit(F)


@jax.custom_jvp
def _unit(F):
    return jnp.clip(F, 0.0, 1.0)


@_unit.defjvp
def _unit_jvp(primals, tangents):
    # Straight through: a critic that overshoots [0, 1] still learns which way is up.
    return _unit(primals[0]), tangents[0]


def _full(F, value):
    return jnp.full(F.shape[:-1], value, dtype=F.dtype)


def _zero_weights(xs):
    """The zero rule: (is this row's mean at a zero, each operand's share of the derivative there)."""
    tau = _zero_below(xs[0].dtype)
    small = [(x < tau).astype(xs[0].dtype) for x in xs]
    count = sum(small)
    return count > 0, [s / jnp.maximum(count, 1.0) for s in small]


@jax.custom_jvp
def _and_min(xs):
    return _functools.reduce(jnp.minimum, xs)


@_and_min.defjvp
def _and_min_jvp(primals, tangents):
    # The derivative is split evenly between tied minima (so between all zeros at a zero).
    (xs,), (dxs,) = primals, tangents
    m = _and_min(xs)
    ties = [(x == m).astype(m.dtype) for x in xs]
    count = jnp.maximum(sum(ties), 1.0)
    return m, sum(t * dx for t, dx in zip(ties, dxs)) / count


@jax.custom_jvp
def _and_geo(xs):
    # Mean of logs: a product of many small operands underflows long before their geometric mean does.
    return jnp.exp(sum(jnp.log(x) for x in xs) / len(xs))


@_and_geo.defjvp
def _and_geo_jvp(primals, tangents):
    (xs,), (dxs,) = primals, tangents
    mean = _and_geo(xs)
    zero, shares = _zero_weights(xs)
    scaled = mean / len(xs)
    weights = [jnp.where(zero, w, scaled / jnp.where(zero, 1.0, x)) for w, x in zip(shares, xs)]
    return mean, sum(w * dx for w, dx in zip(weights, dxs))


@_functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _and_pow(xs, p):
    # Scale by the minimum m: every (x/m)^p lies in (0, 1], so nothing overflows even for p = -50 and x = 1e-30.
    # A row with a zero operand keeps scale 1; its 0^p = inf makes the mean inf^(1/p) = 0, exactly.
    m = _functools.reduce(jnp.minimum, xs)
    scale = jnp.where(m > 0, m, 1.0)
    total = sum((x / scale) ** p for x in xs)
    return jnp.minimum(scale * (total / len(xs)) ** (1.0 / p), 1.0)


@_and_pow.defjvp
def _and_pow_jvp(p, primals, tangents):
    (xs,), (dxs,) = primals, tangents
    mean = _and_pow(xs, p)
    zero, shares = _zero_weights(xs)
    safe = jnp.where(zero, 1.0, mean)
    weights = [jnp.where(zero, w, (x / safe) ** (p - 1.0) / len(xs)) for w, x in zip(shares, xs)]
    return mean, sum(w * dx for w, dx in zip(weights, dxs))


@_functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _emph(u, k):
    return u**k


@_emph.defjvp
def _emph_jvp(k, primals, tangents):
    (u,), (du,) = primals, tangents
    y = _emph(u, k)
    small = u < _zero_below(u.dtype)
    return y, jnp.where(small, 1.0, k * y / jnp.where(small, 1.0, u)) * du


def _cap1(x):
    return jnp.minimum(x, 1.0)


# ---------------------------------------------------------------------------------------------- signals
def _signal(signals, name, size):
    try:
        value = signals[name]
    except KeyError:
        raise KeyError(f"missing signal `{name}`") from None
    value = jnp.asarray(value)
    if not jnp.issubdtype(value.dtype, jnp.floating):
        value = value.astype(jnp.result_type(float))
    if size is not None and value.shape[-1:] != (size,):
        raise ValueError(f"signal `{name}` is a vector of {size}; expected shape (..., {size}), got {value.shape}")
    return value


def _given(signals, name, size):
    if name not in signals:
        raise KeyError(f"fulfillment `{name}` is supplied by the caller; pass its value under `{name}`")
    value = jnp.clip(_signal(signals, name, size), 0.0, 1.0)
    return value if size is not None else value[..., None]


def _computed(value):
    # A definition is NaN only for signals outside their declared ranges: it counts as not fulfilled.
    return jnp.clip(jnp.nan_to_num(jnp.asarray(value), nan=0.0), 0.0, 1.0)


def _column(value, width):
    value = jnp.asarray(value)
    return jnp.broadcast_to(value[..., None], value.shape + (width,))


def _join(blocks):
    batch = jnp.broadcast_shapes(*(b.shape[:-1] for b in blocks))
    return jnp.concatenate([jnp.broadcast_to(b, batch + b.shape[-1:]) for b in blocks], axis=-1)


def _minimum(a, b):
    return jnp.minimum(a, b)


def _maximum(a, b):
    return jnp.maximum(a, b)


def _ramp(x, lo, hi):
    return jnp.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _bump(x, center, width):
    return jnp.exp(-(((x - center) / width) ** 2))
