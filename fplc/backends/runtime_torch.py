# fplc runtime for PyTorch: the operations a compiled spec calls. This file is copied verbatim into every module
# that `fplc compile --target torch` writes, so it depends on torch alone. The rules are in docs/numerics.md:
#   * values are clamped into [0, 1]; the clamp's gradient passes straight through;
#   * forward values are exact (M_p = 0 exactly when an operand is 0);
#   * gradients are the exact derivatives, except at operands below ZERO_BELOW (√ of the smallest normal
#     number), which count as zero: each such operand of a mean whose row has one gets an equal share of the
#     incoming gradient, as min would give it, and the operand of φ^k gets the gradient unchanged.
import functools as _functools

import torch

_ZERO_BELOW = {dtype: torch.finfo(dtype).tiny ** 0.5 for dtype in (torch.float16, torch.bfloat16, torch.float32,
                                                                   torch.float64)}


def _leaves(F, n):
    """The fulfillment tensor (..., n) clamped into [0, 1], split into its n leaves (NaN stays NaN)."""
    if not isinstance(F, torch.Tensor):
        F = torch.as_tensor(F)
    if not F.is_floating_point():
        F = F.to(torch.get_default_dtype())
    if F.shape[-1:] != (n,):
        raise ValueError(f"expected fulfillments of shape (..., {n}), got {tuple(F.shape)}")
    return _Unit.apply(F)


class _Unit(torch.autograd.Function):
    """clamp(F, 0, 1) whose gradient is the identity: a critic that overshoots still learns which way is up."""

    @staticmethod
    def forward(F):
        return F.clamp(0.0, 1.0)

    @staticmethod
    def setup_context(ctx, inputs, output):
        pass

    @staticmethod
    def backward(ctx, grad):
        return grad


def _full(F, value):
    return F.new_full(F.shape[:-1], value)


def _zero_share(xs, grad, dtype):
    """The zero rule: (is this row's mean at a zero, each small operand's share of `grad`, the small masks)."""
    tau = _ZERO_BELOW[dtype]
    small = [x < tau for x in xs]
    count = _functools.reduce(torch.add, [s.to(dtype) for s in small])
    return count > 0, grad / count.clamp(min=1.0), small


class _AndMin(torch.autograd.Function):
    """M_-inf = min; the gradient is split evenly between tied minima (so between all zeros at a zero)."""

    @staticmethod
    def forward(*xs):
        return _functools.reduce(torch.minimum, xs)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(output, *inputs)

    @staticmethod
    def backward(ctx, grad):
        m, *xs = ctx.saved_tensors
        ties = [x == m for x in xs]
        count = _functools.reduce(torch.add, [t.to(grad.dtype) for t in ties])
        share = grad / count.clamp(min=1.0)
        return tuple(torch.where(t, share, 0.0) for t in ties)


class _AndGeo(torch.autograd.Function):
    """M_0 = exp(mean(log x)); ∂/∂x_i = M / (n x_i)."""

    @staticmethod
    def forward(*xs):
        total = _functools.reduce(torch.add, [torch.log(x) for x in xs])
        return torch.exp(total / len(xs))

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(output, *inputs)

    @staticmethod
    def backward(ctx, grad):
        mean, *xs = ctx.saved_tensors
        zero, share, small = _zero_share(xs, grad, mean.dtype)
        scaled = grad * mean / len(xs)
        return tuple(torch.where(zero, torch.where(s, share, 0.0), scaled / x) for s, x in zip(small, xs))


class _AndPow(torch.autograd.Function):
    """M_p for finite p < 0, scaled by the minimum; ∂/∂x_i = (1/n)(x_i / M)^(p-1)."""

    @staticmethod
    def forward(p, *xs):
        m = _functools.reduce(torch.minimum, xs)
        scale = torch.where(m > 0, m, 1.0)
        total = _functools.reduce(torch.add, [(x / scale) ** p for x in xs])
        return (scale * (total / len(xs)) ** (1.0 / p)).clamp(max=1.0)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.p = inputs[0]
        ctx.save_for_backward(output, *inputs[1:])

    @staticmethod
    def backward(ctx, grad):
        mean, *xs = ctx.saved_tensors
        p = ctx.p
        zero, share, small = _zero_share(xs, grad, mean.dtype)
        scaled = grad / len(xs)
        return (None,) + tuple(
            torch.where(zero, torch.where(s, share, 0.0), scaled * (x / mean) ** (p - 1.0)) for s, x in zip(small, xs)
        )


def _and_min(xs):
    return _AndMin.apply(*xs)


def _and_geo(xs):
    return _AndGeo.apply(*xs)


def _and_pow(xs, p):
    return _AndPow.apply(p, *xs)


class _Emph(torch.autograd.Function):
    """u^k; at u = 0 (below ZERO_BELOW) the gradient passes unchanged, elsewhere it is k u^(k-1)."""

    @staticmethod
    def forward(u, k):
        return u**k

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.k = inputs[1]
        ctx.save_for_backward(inputs[0], output)

    @staticmethod
    def backward(ctx, grad):
        u, y = ctx.saved_tensors
        return torch.where(u < _ZERO_BELOW[u.dtype], grad, grad * ctx.k * y / u), None


def _emph(u, k):
    return _Emph.apply(u, k)


def _cap1(x):
    return x.clamp(max=1.0)


# ---------------------------------------------------------------------------------------------- signals
def _signal(signals, name, size):
    try:
        value = signals[name]
    except KeyError:
        raise KeyError(f"missing signal `{name}`") from None
    if not isinstance(value, torch.Tensor):
        value = torch.as_tensor(value)
    if not value.is_floating_point():
        value = value.to(torch.get_default_dtype())
    if size is not None and value.shape[-1:] != (size,):
        raise ValueError(
            f"signal `{name}` is a vector of {size}; expected shape (..., {size}), got {tuple(value.shape)}"
        )
    return value


def _given(signals, name, size):
    if name not in signals:
        raise KeyError(f"fulfillment `{name}` is supplied by the caller; pass its value under `{name}`")
    value = _signal(signals, name, size).clamp(0.0, 1.0)
    return value if size is not None else value[..., None]


def _tensor(value):
    return value if isinstance(value, torch.Tensor) else torch.tensor(value, dtype=torch.get_default_dtype())


def _computed(value):
    # A definition is NaN only for signals outside their declared ranges: it counts as not fulfilled.
    return torch.nan_to_num(_tensor(value), nan=0.0).clamp(0.0, 1.0)


def _column(value, width):
    value = _tensor(value)
    return value[..., None].expand(value.shape + (width,))


def _join(blocks):
    batch = torch.broadcast_shapes(*(b.shape[:-1] for b in blocks))
    dtype = _functools.reduce(torch.promote_types, [b.dtype for b in blocks])
    return torch.cat([b.to(dtype).expand(batch + b.shape[-1:]) for b in blocks], dim=-1)


def _minimum(a, b):
    if not isinstance(a, torch.Tensor):
        a, b = b, a
    return a.clamp(max=b) if not isinstance(b, torch.Tensor) else torch.minimum(a, b)


def _maximum(a, b):
    if not isinstance(a, torch.Tensor):
        a, b = b, a
    return a.clamp(min=b) if not isinstance(b, torch.Tensor) else torch.maximum(a, b)


def _atan2(y, x):
    if not isinstance(y, torch.Tensor):
        y = torch.full_like(x, y)
    if not isinstance(x, torch.Tensor):
        x = torch.full_like(y, x)
    return torch.atan2(y, x)


def _ramp(x, lo, hi):
    return ((x - lo) / (hi - lo)).clamp(0.0, 1.0)


def _bump(x, center, width):
    return torch.exp(-(((x - center) / width) ** 2))
