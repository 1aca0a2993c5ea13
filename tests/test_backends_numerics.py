"""Each numerical rule of docs/numerics.md, tested directly on every backend that it concerns."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fplc
from fplc.backends import BackendUnavailable

from test_backends import Library, random_specs

P_VALUES = [-math.inf, -50.0, -10.0, -2.0, -1.0, -0.5, -0.01, 0.0]
DELTAS = [-0.99, -0.5, 0.0, 0.1, 1.0]
KS = [0.01, 0.5, 1.0, 2.0, 100.0]
FAST = settings(max_examples=30, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


def p_text(p: float) -> str:
    return "-inf" if p == -math.inf else repr(p)


def mean_spec(n: int, p: float, kind: str = "∧") -> fplc.Spec:
    return fplc.loads(f"fulfillment v[{n}]\nutility = {kind}^{p_text(p)}(v)")


@pytest.fixture(scope="module", params=["numpy", "torch", "jax"])
def library(request):
    return Library(request.param)


@pytest.fixture(scope="module", params=["torch", "jax"])
def autodiff(request):
    return Library(request.param)


def utility(library, spec, F):
    return library.numpy(spec.compile(library.name).utility(library.array(np.asarray(F))))


# ---------------------------------------------------------------------------------------------- forward values
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_exact_zeros_and_ones(library, dtype):
    for p in P_VALUES:
        F = np.array([[0.0, 0.7, 1.0], [0.3, 0.0, 0.0], [1e-30, 0.0, 1.0]], dtype=dtype)
        assert (utility(library, mean_spec(3, p), F) == 0.0).all(), p
        assert (utility(library, mean_spec(3, p, "∨"), 1 - F) == 1.0).all(), p
        assert utility(library, mean_spec(3, p), np.ones((1, 3), dtype))[0] == 1.0


def test_min_and_geometric_mean_are_exact(library):
    rng = np.random.default_rng(1)
    F = rng.uniform(size=(50, 4))
    np.testing.assert_array_equal(utility(library, mean_spec(4, -math.inf), F), F.min(axis=1))
    np.testing.assert_allclose(utility(library, mean_spec(4, 0.0), F), np.prod(F, axis=1) ** 0.25, rtol=1e-13)
    # 32 operands of 1e-20: their product (1e-640) underflows, their geometric mean does not.
    tiny = np.full((1, 32), 1e-20)
    np.testing.assert_allclose(utility(library, mean_spec(32, 0.0), tiny), [1e-20], rtol=1e-13)
    np.testing.assert_allclose(utility(library, mean_spec(32, 0.0), tiny.astype(np.float32)), [1e-20], rtol=1e-5)


def _steep_mean(xs: list[float], p: float) -> float:
    # M_p by hand, in the scaled form that cannot overflow, with math.fsum for the sum.
    m = min(xs)
    return m * (math.fsum((x / m) ** p for x in xs) / len(xs)) ** (1.0 / p)


@pytest.mark.parametrize("dtype,rtol", [(np.float64, 1e-12), (np.float32, 1e-5)])
def test_no_overflow_for_steep_means_on_tiny_inputs(library, dtype, rtol):
    rows = [[1e-30, 1.0, 0.5], [1e-30, 2e-30, 1e-29], [1e-20, 1e-30, 1.0], [1e-25, 1e-25, 1e-25]]
    for p in [-50.0, -20.0, -3.0]:
        F = np.array(rows, dtype=dtype)
        expected = [_steep_mean([float(x) for x in row], p) for row in F]
        np.testing.assert_allclose(utility(library, mean_spec(3, p), F), expected, rtol=rtol)


def test_negative_zero_is_a_zero(library):
    # (-0.0)^-1 = -inf: a negative zero (e.g. clip of 0 · -2) next to a +0 once gave inf - inf = NaN.
    F = np.array([[0.0, -0.0], [0.5, -0.0], [-0.0, -0.0]])
    np.testing.assert_array_equal(utility(library, mean_spec(2, -1.0), F), [0.0, 0.0, 0.0])


def test_no_overflow_just_past_the_float32_power_limit(library):
    # 0.125^-50 = 2^150 overflows float32 although 0.125 is not tiny: the rescaling limit must cover it
    # (JAX once computed a mean of 0 here, and a NaN gradient through a ¬ above it).
    rows = [[0.125, 1.0], [0.16, 1.0], [0.17, 1.0], [0.2, 1.0], [0.09, 0.5]]
    F = np.array(rows, dtype=np.float32)
    expected = [_steep_mean([float(x) for x in row], -50.0) for row in F]
    np.testing.assert_allclose(utility(library, mean_spec(2, -50.0), F), expected, rtol=1e-5)


def test_steep_mean_gradients_on_tiny_inputs(autodiff):
    # The rows whose x^p overflow take the scaled form's gradient: (1/n)(x_i/M)^(p-1), by hand in logs.
    # (float32 operands below τ = 1e-19 follow the zero rule instead, so its rows are 1e-15: still x^-50 = inf)
    for dtype, rtol, tiny in [(np.float64, 1e-10, 1e-30), (np.float32, 1e-4, 1e-15)]:
        F = np.array([[tiny, 2 * tiny, 10 * tiny], [tiny, 1.0, 0.5]], dtype=dtype)
        _, gradient = autodiff.utility_and_gradient(mean_spec(3, -50.0).compile(autodiff.name), F)
        for row, g in zip(F, gradient):
            xs = [float(x) for x in row]
            M = _steep_mean(xs, -50.0)
            expected = [math.exp(-51.0 * (math.log(x) - math.log(M))) / 3 for x in xs]
            np.testing.assert_allclose(g, expected, rtol=rtol, atol=1e-30)


def test_mild_means_keep_float32_digits(library):
    rng = np.random.default_rng(2)
    F = rng.uniform(0.01, 1.0, size=(200, 3)).astype(np.float32)
    for p in [-0.01, -0.001, -0.5]:
        expected = [_steep_mean([float(x) for x in row], p) for row in F]
        np.testing.assert_allclose(utility(library, mean_spec(3, p), F), expected, rtol=1e-6)


def test_subnormal_minimum(library):
    # x/m = 1/5e-324 overflows float64 and M/m = 1e133 is near the edge; neither may spoil the value.
    if library.name == "jax":  # XLA flushes subnormals to zero: 5e-324 is an exact zero there
        assert utility(library, mean_spec(2, -0.001), np.array([[5e-324, 1.0]]))[0] == 0.0
        return
    for p in [-0.001, -0.5, -2.0, 0.0]:
        expected = math.exp(math.log(5e-324) + (math.log(0.5 * (1 + math.exp(-p * math.log(5e-324)))) / p
                                                if p else -0.5 * math.log(5e-324)))
        np.testing.assert_allclose(utility(library, mean_spec(2, p), np.array([[5e-324, 1.0]])), [expected],
                                   rtol=1e-9, err_msg=p)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_outputs_stay_in_the_cube(library, dtype):
    values = [0.0, 1.0, 1 - 1e-16, 1 - 2**-24, 1e-30, 5e-324, 0.5]
    grid = np.array(list(itertools.product(values, repeat=3)), dtype=dtype)
    for p, delta, k in itertools.product([-math.inf, -2.0, -0.01, 0.0], DELTAS, [0.5, 3.0]):
        pt = p_text(p)
        spec = fplc.loads(f"fulfillment a, b, c\n"
                          f"utility = ¬((a ∨^{pt} [b]_{delta!r})^{k!r} ∧^{pt} ¬c) ∨^{pt} (a ∧^{pt} b ∧^{pt} c)")
        value = utility(library, spec, grid)
        assert ((value >= 0.0) & (value <= 1.0)).all(), (p, delta, k)


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64])
def test_offsets_of_one_never_exceed_one(library, dtype):
    # The code generator leaves (u + δ)/(1 + δ) uncapped where 1 + δ rounds to its own divisor in every dtype;
    # the other δ are capped. Either way [1]_δ must be at most 1, so that ¬ of it is not negative.
    rng = np.random.default_rng(5)
    if library.name != "numpy" and dtype == np.float16:
        pytest.skip("half precision is tested on numpy")
    for delta in [float(d) for d in rng.uniform(1e-6, 1.0, size=40)] + [0.1, 0.5, 0.3, 1e-3]:
        spec = fplc.loads(f"fulfillment a, b\nutility = ¬[a]_{delta!r} ∨^-1 [b]_{delta!r}")
        nodes = fplc.loads(f"fulfillment a\nlet o = [a]_{delta!r}\nutility = o").compile(library.name)
        F = np.array([[1.0, 1.0], [1 - 1e-7, 0.0]], dtype=dtype)
        value = utility(library, spec, F)
        assert ((value >= 0.0) & (value <= 1.0)).all(), delta
        assert library.numpy(nodes.nodes(library.array(F[:, :1]))["o"]).max() <= 1.0, delta


def test_large_batches_match_small_ones(library):
    # numpy evaluates a large batch in blocks of rows; every value must be the one a small batch gives, for any
    # batch shape, for nodes too, and with zeros, -0.0, NaN and values outside [0, 1] in some of the blocks.
    spec = fplc.loads("fulfillment a, b, c, d\nlet both = a ∧^0 [b]_0.1\n"
                      "utility = (both ∧^-1 ¬c) ∧^-2 (d ∨^-0.5 a)")
    compiled = spec.compile(library.name)
    rng = np.random.default_rng(6)
    F = rng.uniform(size=(3, 50_000, 4)).astype(np.float32)
    F[0, 10] = [0.0, -0.0, 0.5, 1.0]
    F[1, 70] = [np.nan, 0.5, 0.5, 0.5]
    F[2, 49_999] = [1.5, -0.5, 0.5, 0.0]
    F[1, 123:200, 0] = 0.0
    whole = library.numpy(compiled.utility(library.array(F)))
    assert whole.shape == (3, 50_000)
    pieces = np.stack([np.concatenate([library.numpy(compiled.utility(library.array(F[i, j:j + 1000])))
                                       for j in range(0, 50_000, 1000)]) for i in range(3)])
    np.testing.assert_array_equal(whole, pieces)
    nodes = compiled.nodes(library.array(F[2]))
    np.testing.assert_array_equal(library.numpy(nodes["utility"]), whole[2])
    np.testing.assert_array_equal(library.numpy(nodes["both"])[:1000],
                                  library.numpy(compiled.nodes(library.array(F[2, :1000]))["both"]))


def _subtrees(node):
    yield node
    for child in getattr(node, "operands", ()) or ([node.operand] if hasattr(node, "operand") else
                                                   [node.body] if hasattr(node, "body") else []):
        yield from _subtrees(child)


@settings(max_examples=60, deadline=None, database=None)
@given(random_specs(), st.integers(0, 2**32 - 1))
def test_static_bounds_hold_for_every_node(random_spec, seed):
    # The code generator passes lower bounds of a mean's operands to the runtime, which (JAX) drops the
    # overflow guard and the zero rule's counting where the bounds rule them out: the bounds must be sound.
    from fplc.backends.codegen import _bounds
    from fplc.evaluate import formula_value

    spec = fplc.loads(random_spec.text)
    rng = np.random.default_rng(seed)
    F = rng.choice([0.0, 1.0, 1e-30, 0.5, rng.uniform()], size=(64, len(spec.leaves)))
    F[:32] = rng.uniform(size=(32, len(spec.leaves)))
    for node in _subtrees(spec.utility):
        lo, hi = _bounds(node)
        value = formula_value(node, F)
        assert (value >= lo - 1e-12).all() and (value <= hi + 1e-12).all(), (node, lo, hi)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_large_batch_paths_handle_rare_rows_like_small_batches(library, dtype):
    # numpy and torch take other paths on batches of at least 2^14 rows (the rare rows are picked out by
    # index); the values, and torch's and JAX's gradients, must be those of the same rows in a small batch.
    # The rare rows: zeros, steep means of tiny operands (overflow repair), subnormals, underflowing products.
    spec = fplc.loads("fulfillment a, b, c\n"
                      "utility = ((a ∧^-50 b) ∧^-1 [c]_0.2) ∧^0 ((a ∧^0 b ∧^0 c) ∨^-2 (b ∧^-0.5 c))")
    compiled = spec.compile(library.name)
    rng = np.random.default_rng(7)
    F = rng.uniform(0.2, 1.0, size=(20_000, 3))
    rare = np.array([[0.0, 0.5, 0.5], [1e-30, 0.5, 1.0], [1e-30, 1e-30, 1e-30], [5e-324, 1.0, 0.5],
                     [1e-15, 1e-20, 1e-12], [0.3, 0.0, 0.0], [1.0, 1.0, 1.0]])
    at = rng.choice(len(F), size=len(rare), replace=False)
    F[at] = rare
    F = library.flushed(F.astype(dtype))
    if library.name == "numpy":
        whole, small = utility(library, spec, F), np.concatenate([utility(library, spec, F[i:i + 100])
                                                                  for i in range(0, len(F), 100)])
        np.testing.assert_array_equal(whole, small)
        return
    value, gradient = library.utility_and_gradient(compiled, F)
    pieces = [library.utility_and_gradient(compiled, F[i:i + 1000], repeated=True) for i in range(0, len(F), 1000)]
    np.testing.assert_allclose(value, np.concatenate([v for v, _ in pieces]), rtol=1e-6 if dtype == np.float32 else 1e-13)
    np.testing.assert_allclose(gradient, np.concatenate([g for _, g in pieces]), rtol=1e-5 if dtype == np.float32 else 1e-12,
                               atol=1e-30)
    assert np.isfinite(gradient).all()


def test_inputs_outside_the_cube_are_clamped(library):
    spec = fplc.loads("fulfillment a, b\nutility = [a]_0.2 ∧^-1 b^0.5")
    F = np.array([[1.3, -0.2], [-5.0, 0.5], [0.4, 7.0], [np.inf, -np.inf]])
    np.testing.assert_array_equal(utility(library, spec, F), utility(library, spec, np.clip(F, 0, 1)))


def test_jax_infinite_leaves_are_nan_only_under_differentiation():
    # docs/numerics.md, "Clamp of inputs": JAX's straight-through clamp is (x + -x) + clamp(x) under
    # differentiation, exact for every finite x; ±inf there gives NaN, the plain forward value stays clamped.
    jax = pytest.importorskip("jax")
    compiled = fplc.loads("fulfillment a, b\nutility = [a]_0.2 ∧^-1 b^0.5").compile("jax")
    F = np.array([[1e30, 0.5], [-1e30, 0.5], [np.inf, 0.5], [-np.inf, 0.5], [0.3, 0.5]], np.float32)
    forward = np.asarray(compiled.utility(F))
    np.testing.assert_array_equal(forward, np.asarray(compiled.utility(np.clip(F, 0, 1))))
    rows, grads = (np.asarray(a) for a in jax.vmap(jax.value_and_grad(compiled.utility))(F))
    np.testing.assert_allclose(rows[[0, 1, 4]], forward[[0, 1, 4]], rtol=1e-6)  # huge but finite: clamped
    assert np.isfinite(grads[[0, 1, 4]]).all()
    assert np.isnan(rows[[2, 3]]).all()


def test_nan_propagates(library):
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-1 b")
    assert np.isnan(utility(library, spec, np.array([[np.nan, 0.5]]))).all()


# ---------------------------------------------------------------------------------------------- gradients
def test_inputs_outside_the_cube_have_straight_through_gradients(autodiff):
    compiled = fplc.loads("fulfillment a, b\nutility = [a]_0.2 ∧^-1 b^0.5").compile(autodiff.name)
    F = np.array([[1.3, 0.4], [0.6, -0.2], [0.2, 1.5]])
    _, outside = autodiff.utility_and_gradient(compiled, F)
    _, clamped = autodiff.utility_and_gradient(compiled, np.clip(F, 0, 1))
    np.testing.assert_allclose(outside, clamped)
    # An overshooting objective still says "up"; an undershooting one is a zero, which takes the whole gradient.
    assert (outside[[0, 2]] > 0).all() and outside[1, 1] > 0


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_gradients_are_finite_on_the_edge_grid(autodiff, dtype):
    # Every operator, p from the edges of its range, δ and k paired edge to edge, every input from the edges of
    # [0, 1] (subnormals included).
    values = [0.0, 1.0, 5e-324, 1e-300, 1e-30, 1e-19, 1 - 1e-16, 0.5]
    grid = np.array(list(itertools.product(values, repeat=3)), dtype=dtype)
    forms = []
    for i, p in enumerate(P_VALUES):
        pt = p_text(p)
        both = [f"a ∧^{pt} b ∧^{pt} c", f"¬(a ∧^{pt} b) ∨^{pt} c"]
        # eager JAX traces every custom rule on each call, so it takes one of the two forms per p, alternating
        forms += [both[i % 2]] if autodiff.name == "jax" else both
    pairs = list(zip(DELTAS, KS)) + list(zip(DELTAS, reversed(KS)))
    forms += [f"([a]_{d!r} ∧^-1 b)^{k!r} ∧^0 [c^{k!r}]_{d!r}" for d, k in pairs]
    for form in forms:
        compiled = fplc.loads(f"fulfillment a, b, c\nutility = {form}").compile(autodiff.name)
        _, gradient = autodiff.utility_and_gradient(compiled, grid)
        assert np.isfinite(gradient).all(), form


def test_zero_rule_gradients(autodiff):
    for p in P_VALUES:
        compiled = mean_spec(4, p).compile(autodiff.name)
        F = np.array([[0.0, 0.5, 0.0, 1.0], [0.0, 0.3, 0.9, 0.2], [1e-200, 0.5, 0.0, 0.0]])  # 1e-200 < τ
        _, gradient = autodiff.utility_and_gradient(compiled, F)
        # min splits between its tied minima (the two exact zeros); the others between all operands below τ.
        last = [0, 0, 0.5, 0.5] if p == -math.inf else [1 / 3, 0, 1 / 3, 1 / 3]
        np.testing.assert_allclose(gradient, [[0.5, 0, 0.5, 0], [1, 0, 0, 0], last], err_msg=p)
    for k in KS:
        compiled = fplc.loads(f"fulfillment a\nutility = a^{k!r}").compile(autodiff.name)
        _, gradient = autodiff.utility_and_gradient(compiled, np.array([[0.0], [1e-200]]))
        np.testing.assert_allclose(gradient, [[1.0], [1.0]], err_msg=k)


@FAST
@given(xs=st.lists(st.one_of(st.just(0.0), st.floats(0.05, 1.0)), min_size=2, max_size=6),
       p=st.sampled_from(P_VALUES), eta=st.floats(1e-6, 1e-2))
def test_a_gradient_step_raises_a_zero_mean_as_promised(xs, p, eta):
    # At a zero, one step along the zero rule's gradient raises M_p by at least what the gradient predicts.
    torch = pytest.importorskip("torch")
    if 0.0 not in xs:
        xs[0] = 0.0
    compiled = mean_spec(len(xs), p).compile("torch")
    F = torch.tensor([xs], dtype=torch.float64, requires_grad=True)
    before = compiled.utility(F)
    before.sum().backward()
    g = F.grad
    after = compiled.utility(F.detach() + eta * g)
    assert float(before.detach()) == 0.0
    assert float(after.detach()) >= eta * float((g * g).sum()) * (1 - 1e-12)


SPECS_FROM_ZERO = [  # (spec, the utility 100 projected ascent steps must reach)
    ("fulfillment a, b, c\nutility = a ∧^0 b ∧^0 c", 0.5),
    ("fulfillment a, b, c\nutility = [a]_-0.5 ∧^-inf [b]_0.1 ∧^-inf c", 0.5),
    ("fulfillment a, b, c\nutility = (a ∨^0 b) ∧^-10 c", 0.5),
    # u^3 is flat near 0 (its true slope is tiny there, not only at 0): leaving the zero is what is asked.
    ("fulfillment a, b, c\nutility = (a ∧^-2 b)^3 ∧^-1 c^0.5", 1e-6),
]


@pytest.mark.parametrize("text,reach", SPECS_FROM_ZERO)
def test_gradient_ascent_escapes_all_zero_fulfillments(autodiff, text, reach):
    # With the true derivatives each starts at a stationary point: every partial derivative is 0 (or infinite).
    compiled = fplc.loads(text).compile(autodiff.name)
    F = np.zeros((1, 3))
    for _ in range(100):
        value, gradient = autodiff.utility_and_gradient(compiled, F, repeated=True)
        F = np.clip(F + 0.05 * gradient, 0.0, 1.0)
    assert (F > 0).all()
    assert float(value[0]) > reach


# ---------------------------------------------------------------------------------------------- compilation
SMALL = "fulfillment a, b, c\nlet q = (a ∧^-2 [b]_0.1)^0.5\nutility = q ∨^0 ¬c ∧^0 [a]_-0.3"


def _edge_batch():
    rng = np.random.default_rng(3)
    F = rng.uniform(size=(16, 3))
    F[:4, 0] = 0.0
    F[4:8] = 1.0
    F[8, :] = 0.0
    return F


def test_torch_compile_fullgraph():
    torch = pytest.importorskip("torch")
    if not hasattr(torch, "compile"):
        pytest.skip("this torch has no torch.compile")
    torch.set_num_threads(1)
    compiled = fplc.loads(SMALL).compile("torch")
    # aot_eager runs dynamo's capture and AOT autograd (what matters for the custom rules) without compiling
    # C++ kernels, which takes a minute on CI's cores; FPLC_TEST_INDUCTOR=1 runs the default backend too.
    import os

    backends = ["aot_eager"] + (["inductor"] if os.environ.get("FPLC_TEST_INDUCTOR") else [])
    for backend in backends:
        fast = torch.compile(compiled.utility, fullgraph=True, backend=backend)
        F1 = torch.tensor(_edge_batch(), requires_grad=True)
        F2 = torch.tensor(_edge_batch(), requires_grad=True)
        fast(F1).sum().backward()
        compiled.utility(F2).sum().backward()
        np.testing.assert_allclose(fast(F1).detach().numpy(), compiled.utility(F2).detach().numpy(), rtol=1e-12)
        np.testing.assert_allclose(F1.grad.numpy(), F2.grad.numpy(), rtol=1e-12)
        assert torch.isfinite(F1.grad).all()


def test_jax_transformations():
    jax = Library("jax").jax
    jnp = jax.numpy
    compiled = fplc.loads(SMALL).compile("jax")
    F = jnp.asarray(_edge_batch())
    eager = np.asarray(compiled.utility(F))
    np.testing.assert_allclose(np.asarray(jax.jit(compiled.utility)(F)), eager, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.vmap(compiled.utility)(F)), eager, rtol=1e-12)
    per_row = jax.jit(jax.vmap(jax.grad(compiled.utility)))(F)
    whole = jax.grad(lambda f: compiled.utility(f).sum())(F)
    np.testing.assert_allclose(np.asarray(per_row), np.asarray(whole), rtol=1e-12)
    assert np.isfinite(np.asarray(whole)).all()
    # forward mode sees the same rules
    tangent = jnp.zeros_like(F).at[:, 0].set(1.0)
    _, jvp = jax.jvp(lambda f: compiled.utility(f), (F,), (tangent,))
    np.testing.assert_allclose(np.asarray(jvp), np.asarray(whole[:, 0]), rtol=1e-12)


@pytest.mark.parametrize("dtype,rtol", [(np.float64, 1e-13), (np.float32, 1e-5)])
def test_jax_geometric_mean_forward_and_gradient_values_agree(dtype, rtol):
    # JAX's forward pass takes M_0 from mantissas and exponents, its derivative rule from the scaled logs: the
    # value that value_and_grad returns must be the forward pass's within the documented accuracy, at the edges
    # too. (In float32 the logs are the less accurate: 3e-6 off for (0.5, 1e-30, 0.5, 0.5), the product 1e-7.)
    jax = Library("jax").jax
    jnp = jax.numpy
    compiled = mean_spec(4, 0.0).compile("jax")
    rng = np.random.default_rng(8)
    F = rng.uniform(size=(200, 4))
    F[:20] = rng.choice([0.0, 1.0, 1e-30, 1e-300, 0.5], size=(20, 4))
    F = jnp.asarray(F.astype(dtype))
    forward = np.asarray(jax.jit(compiled.utility)(F))
    value, _ = jax.jit(jax.value_and_grad(lambda f: compiled.utility(f).sum()))(F)
    np.testing.assert_allclose(float(value), forward.astype(np.float64).sum(), rtol=rtol * 10)
    per_row, _ = jax.vmap(jax.value_and_grad(compiled.utility))(F)
    np.testing.assert_allclose(np.asarray(per_row), forward, rtol=rtol, atol=0)


def test_torch_and_jax_agree_on_gradients():
    torch_side, jax_side = Library("torch"), Library("jax")
    spec = fplc.loads(SMALL)
    F = _edge_batch()
    _, g_torch = torch_side.utility_and_gradient(spec.compile("torch"), F)
    _, g_jax = jax_side.utility_and_gradient(spec.compile("jax"), F)
    np.testing.assert_allclose(g_torch, g_jax, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------------------------------- signals
SIGNALS = """\
signal x in [-1, 1]
signal v[2] in [0, 2]
fulfillment near = 1 - abs(x)
fulfillment logv[2] = clip(log(v + 1) / log(3), 0, 1)
fulfillment given
utility = near ∧^0 ∧^-1(logv) ∧^0 given
"""


def test_fulfillments_outside_the_declared_ranges(library):
    spec = fplc.loads(SIGNALS)
    compiled = spec.compile(library.name)
    signals = {"x": np.array([3.0, 0.5]), "v": np.array([[-2.0, 1.0], [np.inf, 0.0]]), "given": np.array([1.5, 0.2])}
    result = library.numpy(compiled.fulfillments({k: library.array(v) for k, v in signals.items()}))
    # near = 1 - |3| = -2 -> 0; log(-1) = NaN -> 0 (not fulfilled); log(inf) -> 1; given 1.5 -> 1
    np.testing.assert_allclose(result, [[0.0, 0.0, 0.630929753571, 1.0], [0.5, 1.0, 0.0, 0.2]], rtol=1e-9)
    expected = spec.evaluate(signals={k: v for k, v in signals.items() if k != "given"},
                             fulfillments={"given": signals["given"]})["fulfillments"]
    np.testing.assert_allclose(result, np.stack([expected[leaf] for leaf in spec.leaves], -1), rtol=1e-12)


def test_fulfillments_errors_name_the_signal(library):
    compiled = fplc.loads(SIGNALS).compile(library.name)
    with pytest.raises(KeyError, match="signal `v`"):
        compiled.fulfillments({"x": library.array(np.zeros(3)), "given": library.array(np.zeros(3))})
    with pytest.raises(ValueError, match=r"signal `v` is a vector of 2"):
        compiled.fulfillments({"x": library.array(np.zeros(3)), "v": library.array(np.zeros((3, 5))),
                               "given": library.array(np.zeros(3))})
    with pytest.raises(KeyError, match="`given` is supplied by the caller"):
        compiled.fulfillments({"x": library.array(np.zeros(3)), "v": library.array(np.zeros((3, 2)))})
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\)"):
        compiled.utility(library.array(np.zeros((3, 5))))


def test_float32_signals_give_float32_fulfillments(library):
    compiled = fplc.loads(SIGNALS).compile(library.name)
    signals = {"x": np.zeros(4, np.float32), "v": np.ones((4, 2), np.float32), "given": np.ones(4, np.float32)}
    result = library.numpy(compiled.fulfillments({k: library.array(v) for k, v in signals.items()}))
    assert result.dtype == np.float32 and result.shape == (4, 4)


# ---------------------------------------------------------------------------------------------- loading
def test_compile_is_cached_and_checks_its_argument():
    spec = fplc.loads(SMALL)
    assert spec.compile("numpy") is spec.compile("numpy")
    assert spec.compile("numpy").leaves == spec.leaves
    with pytest.raises(ValueError, match="choose one of numpy, torch, jax"):
        spec.compile("tensorflow")


def test_a_missing_library_names_the_extra(monkeypatch):
    import importlib

    real = importlib.import_module

    def without_torch(name, *args):
        if name == "torch":
            raise ImportError("No module named 'torch'")
        return real(name, *args)

    monkeypatch.setattr(importlib, "import_module", without_torch)
    with pytest.raises(BackendUnavailable, match=r"pip install 'fplc\[torch\]'"):
        fplc.loads(SMALL).compile("torch")


def test_numpy_backend_imports_no_other_framework():
    code = ("import sys, fplc\n"
            "c = fplc.loads('fulfillment a, b\\nutility = a ∧^-1 b').compile('numpy')\n"
            "print(float(c.utility([0.5, 0.5])))\n"
            "print([m for m in ('torch', 'jax') if m in sys.modules])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[:2] == ["0.5", "[]"]


# ---------------------------------------------------------------------------------------------- one row
# A reward wrapper calls `fulfillments` and `utility` on one row per env step; numpy's runtime skips the blocking,
# masks and broadcasts there. Those paths must give the values of the same row inside a batch: exact zeros, ones
# and NaN exactly, the rest to the last digits (numpy's arithmetic on 0-d values is its scalar code, which can
# differ from its array loops by an ulp; that was so before the one-row paths too).
def _same(a, b, exact=True):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    if exact:
        np.testing.assert_array_equal(a, b)  # NaN where NaN
        assert (np.signbit(a) == np.signbit(b)).all()
    else:  # an ulp of 1 under a ¬ is 1e-16 next to 0: an absolute slack too
        tol = 1e-14 if a.dtype == np.float64 else 1e-6
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol)


@settings(max_examples=80, deadline=None, database=None)
@given(random_specs(), st.integers(0, 2**32 - 1), st.sampled_from([np.float64, np.float32]))
def test_one_row_gives_the_values_of_that_row_in_a_batch(random_spec, seed, dtype):
    spec = fplc.loads(random_spec.text)
    compiled = spec.compile("numpy")
    rng = np.random.default_rng(seed)
    edges = [0.0, -0.0, 1.0, 0.5, 1e-30, 5e-324, 1e-300, 1 - 1e-16, np.nan, 1.5, -0.25]
    F = rng.choice(np.array(edges), size=(12, len(spec.leaves)))
    F[:4] = rng.uniform(size=(4, len(spec.leaves)))
    F = F.astype(dtype)
    whole, nodes = compiled.utility(F), compiled.nodes(F)
    for i in range(len(F)):
        _same(compiled.utility(F[i]), whole[i], exact=False)
        for name, value in compiled.nodes(F[i]).items():
            _same(value, nodes[name][i], exact=False)


def test_fulfillments_of_one_row_at_the_edges():
    # NaN and -inf are 0 (not fulfilled), +inf is 1, -0.0 becomes +0, in one row as in a batch, and as the
    # reference interpreter says.
    spec = fplc.loads("signal x in [0, 1]\nsignal v[2] in [-1, 1]\nfulfillment given\n"
                      "fulfillment a = ramp(x, 0, 0.5)\nfulfillment b = 1 - abs(v[0])\n"
                      "fulfillment c = x * ramp(v[1], -1, 1)\nfulfillment d[2] = min(1, max(0, v))\n"
                      "fulfillment s = sqrt(x)\nfulfillment l = log(1 + x) / log(2)\n"
                      "utility = a ∧^0 b ∧^0 c ∧^0 ∧^0(d) ∧^0 s ∧^0 l ∧^0 given")
    compiled = spec.compile("numpy")
    values = np.array([0.0, -0.0, 1.0, 0.25, 2.0, -3.0, np.nan, np.inf, -np.inf])
    rows = np.array(list(itertools.product(values, repeat=3)))
    for dtype in (np.float64, np.float32):
        signals = {"x": rows[:, 0].astype(dtype), "v": rows[:, 1:].astype(dtype),
                   "given": np.resize(values[~np.isnan(values)], len(rows)).astype(dtype)}  # NaN given stays NaN
        batch = compiled.fulfillments(signals)
        assert batch.dtype == dtype and not np.signbit(batch).any() and ((batch >= 0) & (batch <= 1)).all()
        for i in range(0, len(rows), 7):
            _same(compiled.fulfillments({k: v[i] for k, v in signals.items()}), batch[i])
        with np.errstate(all="ignore"):
            expected = spec.evaluate(signals={k: signals[k].astype(np.float64) for k in ("x", "v")},
                                     fulfillments={"given": signals["given"].astype(np.float64)})["fulfillments"]
        np.testing.assert_allclose(batch, np.stack([expected[leaf] for leaf in spec.leaves], -1),
                                   rtol=1e-6 if dtype == np.float32 else 1e-12)
