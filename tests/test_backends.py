"""The compiled backends against the reference interpreter and an independent scalar implementation.

Random specs are drawn as FPL source text together with a plain-Python function computing what the text means
(written here from the paper's definitions, with no fplc code), so the parser, checker, code generator and
every backend are checked at once. float64 agrees to 1e-12 relative, float32 to 1e-5 relative; both allow a
small absolute slack for values that pass through 1 − x (see docs/numerics.md, "Accuracy").
"""

from __future__ import annotations

import math
import os
import random
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import fplc

# Examples per hypothesis test; FPLC_TEST_EXAMPLES=10 multiplies them for a deeper run.
EXAMPLES = {"numpy": 50, "torch": 50, "jax": 8}
DEPTH = float(os.environ.get("FPLC_TEST_EXAMPLES", "1"))
BACKENDS = ["numpy", "torch", "jax"]
TOLERANCE = {np.float64: (1e-12, 1e-14), np.float32: (1e-5, 1e-6)}  # (relative, absolute)


# ---------------------------------------------------------------------------------------------- array libraries
class Library:
    """How a test hands arrays to a backend and gets numpy back."""

    def __init__(self, name: str):
        self.name = name
        self._jitted: dict = {}
        if name == "torch":
            self.torch = pytest.importorskip("torch")
            self.torch.set_num_threads(1)
        if name == "jax":
            jax = pytest.importorskip("jax")
            jax.config.update("jax_enable_x64", True)
            self.jax = jax

    def array(self, values: np.ndarray, requires_grad: bool = False):
        if self.name == "torch":
            return self.torch.tensor(values, requires_grad=requires_grad)
        if self.name == "jax":
            return self.jax.numpy.asarray(values)
        return np.asarray(values)

    def flushed(self, values: np.ndarray) -> np.ndarray:
        """The inputs as this library sees them: XLA runs with subnormals flushed to zero (FTZ/DAZ)."""
        if self.name != "jax":
            return values
        return np.where(np.abs(values) < np.finfo(values.dtype).tiny, 0.0, values).astype(values.dtype)

    @staticmethod
    def numpy(value) -> np.ndarray:
        if hasattr(value, "detach"):
            value = value.detach()
        return np.asarray(value)

    def utility_and_gradient(self, compiled, F: np.ndarray, repeated: bool = False):
        """utility(F) and d(sum utility)/dF, both as numpy. `repeated`: JAX jits it, for calls in a loop."""
        if self.name == "torch":
            tensor = self.torch.tensor(F, requires_grad=True)
            value = compiled.utility(tensor)
            value.sum().backward()
            return self.numpy(value), self.numpy(tensor.grad)
        jax = self.jax
        function = jax.value_and_grad(lambda f: compiled.utility(f).sum())
        if repeated:
            function = self._jitted.setdefault(compiled, jax.jit(function))
        _, gradient = function(jax.numpy.asarray(F))
        return self.numpy(compiled.utility(jax.numpy.asarray(F))), self.numpy(gradient)

    def node_gradients(self, compiled, F: np.ndarray) -> dict[str, np.ndarray]:
        """For every node (let or utility): d(sum node)/dF, as numpy."""
        if self.name == "torch":
            tensor = self.torch.tensor(F, requires_grad=True)
            nodes = compiled.nodes(tensor)
            return {name: self.numpy(self.torch.autograd.grad(value.sum(), tensor, retain_graph=True)[0])
                    for name, value in nodes.items()}
        jax, jnp = self.jax, self.jax.numpy
        names = list(compiled.nodes(jnp.asarray(F[:1])))
        stacked = jax.jit(jax.jacrev(lambda f: jnp.stack([v.sum() for v in compiled.nodes(f).values()])))
        jacobian = self.numpy(stacked(jnp.asarray(F)))
        return dict(zip(names, jacobian))


@pytest.fixture(scope="module", params=BACKENDS)
def library(request):
    return Library(request.param)


@pytest.fixture(scope="module", params=["torch", "jax"])
def autodiff(request):
    return Library(request.param)


# ---------------------------------------------------------------------------------------------- the semantics, in plain Python
def clamp01(x: float) -> float:
    return min(1.0, max(0.0, float(x)))


def power_mean(xs: list[float], p: float, r: Callable[[float], float] = lambda v: v) -> float:
    """M_p by its definition: min for -inf, 0 at any zero, exp(mean log) for 0, else scaled by the minimum.
    `r` rounds the inner mean, the one intermediate whose rounding M_p amplifies (see `spread`)."""
    xs = [clamp01(x) for x in xs]
    smallest = min(xs)
    if p == -math.inf:
        return smallest
    if smallest == 0.0:
        return 0.0
    if p == 0:
        return math.exp(r(math.fsum(math.log(x) for x in xs) / len(xs)))
    # (x/m)^p through logs: x/m itself overflows when m is subnormal.
    terms = [math.exp(p * (math.log(x) - math.log(smallest))) for x in xs]
    return min(1.0, smallest * r(math.fsum(terms) / len(xs)) ** (1.0 / p))


NOISE = "rounding"  # env key: a function applied to every computed value, to model rounding (see `spread`)


def _r(env: dict, value: float, clamp: bool = True) -> float:
    """`value` rounded by the env's noise, if any; a fulfillment-valued one stays in [0, 1] (`clamp`)."""
    noise = env.get(NOISE)
    if not noise:
        return value
    return clamp01(noise(value)) if clamp else noise(value)


@dataclass(frozen=True)
class Formula:
    text: str
    value: Callable[[dict], float]  # leaf name -> value  ->  u


@st.composite
def parameters(draw) -> tuple[str, float]:
    """A power-mean parameter as written after ∧ (text) and its value."""
    choice = draw(st.sampled_from(["", "0", "-1", "-0.5", "-2", "-inf", "-10", "-50", "-0.01", "random"]))
    if choice == "":
        return "", 0.0
    if choice == "random":
        p = -draw(st.floats(0.001, 20.0))
        return f"^{p!r}", p
    return f"^{choice}", float(choice)


@st.composite
def formulas(draw, atoms: list[Formula], vectors: dict[str, int], depth: int) -> Formula:
    if depth == 0 or draw(st.integers(0, 4)) == 0:
        if draw(st.integers(0, 7)) == 0:
            c = draw(st.sampled_from([0.0, 1.0, 0.5, 0.25, 0.9]))
            return Formula(repr(c), lambda env, c=c: c)
        return draw(st.sampled_from(atoms))
    kind = draw(st.sampled_from(["and", "or", "call", "not", "offset", "emphasis"]))
    if kind in ("and", "or", "call"):
        ptext, p = draw(parameters())
        disjunction = draw(st.booleans()) if kind == "call" else kind == "or"
        symbol = draw(st.sampled_from(["∨", "|", "or"] if disjunction else ["∧", "&", "and"]))
        parts = draw(st.lists(formulas(atoms, vectors, depth - 1), min_size=1 if kind == "call" else 2, max_size=4))
        args: list[Callable] = [part.value for part in parts]
        texts = [part.text for part in parts]
        if kind == "call" and vectors and draw(st.booleans()):
            name = draw(st.sampled_from(sorted(vectors)))
            texts.append(name)
            args += [lambda env, name=name, i=i: env[f"{name}[{i}]"] for i in range(vectors[name])]
        if kind == "call":
            text = f"{symbol}{ptext}({', '.join(texts)})"
        else:
            text = f" {symbol}{ptext} ".join(f"({t})" for t in texts)

        def value(env, args=args, p=p, disjunction=disjunction):
            xs = [f(env) for f in args]
            inner = lambda v, env=env: _r(env, v, clamp=False)  # noqa: E731
            if disjunction:
                return _r(env, 1.0 - _r(env, power_mean([_r(env, 1.0 - x) for x in xs], p, inner)))
            return _r(env, power_mean(xs, p, inner))

        return Formula(text, value)
    inner = draw(formulas(atoms, vectors, depth - 1))
    if kind == "not":
        return Formula(f"¬({inner.text})", lambda env: _r(env, 1.0 - inner.value(env)))
    if kind == "offset":
        delta = draw(st.one_of(st.sampled_from([0.0, 1.0, 0.1, 0.5, -0.5, -0.9]), st.floats(-0.95, 1.0)))
        return Formula(f"[{inner.text}]_{delta!r}",
                       lambda env: _r(env, min(1.0, (inner.value(env) + max(delta, 0.0)) / (1.0 + delta))))
    k = draw(st.one_of(st.sampled_from([2.0, 0.5, 1.0, 3.0, 0.1]), st.floats(0.05, 4.0)))
    return Formula(f"({inner.text})^{k!r}", lambda env: _r(env, inner.value(env) ** k))


@dataclass(frozen=True)
class RandomSpec:
    text: str
    leaves: tuple[str, ...]
    utility: Callable[[dict], float]
    lets: dict[str, Callable[[dict], float]]


@st.composite
def random_specs(draw, max_leaves: int = 6, depth: int = 3) -> RandomSpec:
    """A spec over caller-supplied fulfillments (scalars f0.. and maybe a vector w[k]) with lets."""
    n = draw(st.integers(1, max_leaves))
    names = [f"f{i}" for i in range(n)]
    lines = [f"fulfillment {', '.join(names)}"]
    leaves = list(names)
    vectors = {}
    if draw(st.booleans()):
        size = draw(st.integers(1, 4))
        vectors["w"] = size
        lines.append(f"fulfillment w[{size}]")
        leaves += [f"w[{i}]" for i in range(size)]
    atoms = [Formula(name, lambda env, name=name: env[name]) for name in leaves]
    lets = {}
    for i in range(draw(st.integers(0, 2))):
        body = draw(formulas(atoms, vectors, depth - 1))
        lines.append(f"let g{i} = {body.text}")
        lets[f"g{i}"] = body.value
        atoms = atoms + [Formula(f"g{i}", body.value)]
    utility = draw(formulas(atoms, vectors, depth))
    lines.append(f"utility = {utility.text}")
    return RandomSpec("\n".join(lines) + "\n", tuple(leaves), utility.value, lets)


EDGES = [0.0, 1.0, 0.5, 1e-300, 1e-30, 5e-324, 2.2250738585072014e-308, 1 - 1e-16, 1e-12, 0.999]


def leaf_rows(n: int, rows: int = 4):
    # A fixed number of rows keeps array shapes repeating across examples, so JAX reuses its compiled kernels.
    value = st.one_of(st.sampled_from(EDGES), st.floats(0.0, 1.0))
    return st.lists(st.lists(value, min_size=n, max_size=n), min_size=rows, max_size=rows).map(np.array)


def load(random_spec: RandomSpec):
    spec, diagnostics = fplc.check_text(random_spec.text)
    assert spec is not None, "\n".join(d.message for d in diagnostics) + "\n" + random_spec.text
    assert spec.leaves == random_spec.leaves
    return spec


UNIT = {np.float64: 2.0**-53, np.float32: 2.0**-24}


def spread(value: Callable[[dict], float], env: dict, dtype, samples: int = 12) -> tuple[float, float]:
    """(exact value, how far rounding every intermediate by a few units of `dtype` can move it).

    A formula like (1 - (1 - x))^0.1 at x = 1e-30 is 1e-3 exactly but 0 in any floating point evaluation: the
    error comes from the formula's conditioning, not from the backend. Comparing to exact ± this spread
    asks the backends to be as accurate as the formula allows, and to 1e-12 / 1e-5 relative otherwise.
    """
    exact = value(env)
    worst = 0.0
    unit = 4 * UNIT[dtype]
    for seed in range(samples):
        rng = random.Random(seed)
        noisy = value({**env, NOISE: lambda v: v * (1.0 + unit * rng.choice((-1.0, 1.0)))})
        worst = max(worst, abs(noisy - exact))
    return exact, worst


def close(actual, expected, dtype, slack=0.0) -> None:
    rtol, atol = TOLERANCE[dtype]
    np.testing.assert_allclose(np.asarray(actual, dtype=np.float64), expected, rtol=rtol, atol=atol + 4 * slack)


def reference_of(spec, F: np.ndarray) -> dict:
    values = {}
    for name, info in spec.fulfillments.items():
        block = F[..., info.leaf_start:info.leaf_start + info.count]
        values[name] = block[..., 0] if info.size is None else block
    return spec.evaluate(values)


def explore(library: Library, check: Callable, scale: float = 1.0) -> None:
    """Run `check(data)` as a hypothesis test with this backend's example budget (JAX traces eagerly: fewer)."""
    examples = max(5, int(scale * DEPTH * EXAMPLES[library.name]))
    settings(max_examples=examples, deadline=None, database=None,
             suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])(given(data=st.data())(check))()


DTYPES = st.sampled_from([np.float64, np.float32])


# ---------------------------------------------------------------------------------------------- utility and nodes
def test_utility_and_nodes_match_reference_and_plain_python(library):
    def check(data):
        random_spec = data.draw(random_specs())
        spec = load(random_spec)
        dtype = data.draw(DTYPES)
        F = data.draw(leaf_rows(len(spec.leaves))).astype(dtype)
        exact = library.flushed(F).astype(np.float64)  # what the float32 inputs are, exactly
        envs = [dict(zip(spec.leaves, row.tolist())) for row in exact]
        functions = {**random_spec.lets, "utility": random_spec.utility}
        reference = reference_of(spec, exact)
        compiled = spec.compile(library.name)
        nodes = compiled.nodes(library.array(F))
        assert set(nodes) == set(functions)
        nodes["utility (utility())"] = compiled.utility(library.array(F))
        for name, value in nodes.items():
            plain = functions[name.split()[0]]
            actual = library.numpy(value)
            assert actual.dtype == dtype and actual.shape == (len(F),)
            for row, env in enumerate(envs):
                expected, slack64 = spread(plain, env, np.float64)
                close(np.asarray(reference[name.split()[0]])[row], expected, np.float64, slack64)
                close(actual[row], expected, dtype, spread(plain, env, dtype)[1])

    explore(library, check)


def test_the_spread_covers_the_rounding_of_a_power_means_inner_mean():
    """A draw that failed once (seed-dependent): (∨^-0.01(0, 0, 0, 1e-12))^0.5 is 5.0e-7; the plain formula gives
    4.950e-7, 1% off, because M_-0.01 raises its inner mean 1 + 2.5e-15 to the power -100 and that mean's rounding
    (1.1e-16) is 4% of what it carries. `spread` now rounds that mean too, so it bounds the plain value's error
    (it did not: 3.6e-9 allowed, 4.9e-9 off), and fplc's own value (4.9991e-7) lies within it."""
    def value(env):
        inner = lambda v: _r(env, v, clamp=False)  # noqa: E731
        negated = power_mean([_r(env, 1.0 - x) for x in (0.0, 0.0, 0.0, env["x"])], -0.01, inner)
        return _r(env, _r(env, 1.0 - negated) ** 0.5)

    exact, slack = spread(value, {"x": 1e-12}, np.float64)
    assert abs(exact - 5.0e-7) <= 4 * slack  # the plain value's own error is within its spread
    spec = fplc.loads("fulfillment f, w[3]\nutility = (∨^-0.01(f, w))^0.5\n")
    got = spec.compile("numpy").utility(np.array([[0.0, 0.0, 0.0, 1e-12]]))
    close(got[0], exact, np.float64, slack)
    assert abs(float(got[0]) - 5.0e-7) <= 1e-10  # and far closer to the true value than the plain formula


def test_one_row_and_batch_shapes(library):
    def check(data):
        spec = load(data.draw(random_specs(max_leaves=4, depth=2)))
        compiled = spec.compile(library.name)
        F = data.draw(leaf_rows(len(spec.leaves)))
        batched = library.numpy(compiled.utility(library.array(F)))
        assert batched.shape == (len(F),)
        single = library.numpy(compiled.utility(library.array(F[0])))
        assert single.shape == ()
        np.testing.assert_allclose(single, batched[0], rtol=1e-14)
        grid = np.broadcast_to(F, (2,) + F.shape)
        assert library.numpy(compiled.utility(library.array(grid.copy()))).shape == (2, len(F))

    explore(library, check, scale=0.4)


# ---------------------------------------------------------------------------------------------- gradients at the edges
def test_gradients_are_finite_everywhere_in_the_unit_cube(autodiff):
    def check(data):
        spec = load(data.draw(random_specs()))
        F = data.draw(leaf_rows(len(spec.leaves))).astype(data.draw(DTYPES))
        value, gradient = autodiff.utility_and_gradient(spec.compile(autodiff.name), F)
        assert np.isfinite(value).all()
        assert np.isfinite(gradient).all(), (spec.source, F, gradient)

    explore(autodiff, check, scale=1.5)


def test_gradients_match_finite_differences_inside_the_cube(autodiff):
    # Away from the edges (where the zero rule applies) the custom gradients are the true derivatives.
    def check(data):
        spec = load(data.draw(random_specs(max_leaves=4, depth=2)))
        n = len(spec.leaves)
        F = np.array(data.draw(st.lists(st.floats(0.05, 0.95), min_size=n, max_size=n)))[None, :]
        _, gradient = autodiff.utility_and_gradient(spec.compile(autodiff.name), F)
        h = 1e-6
        for i in range(n):
            up, down = F.copy(), F.copy()
            up[0, i] += h
            down[0, i] -= h
            u_up, u_mid, u_down = (float(reference_of(spec, x)["utility"][0]) for x in (up, F, down))
            # Kinks (min ties, the cap of a negative offset) have one-sided slopes; test smooth points only.
            if abs((u_up - u_mid) - (u_mid - u_down)) > 1e-4 * h:
                continue
            np.testing.assert_allclose(gradient[0, i], (u_up - u_down) / (2 * h), rtol=1e-5, atol=1e-7)

    explore(autodiff, check, scale=0.5)


# ---------------------------------------------------------------------------------------------- fulfillments from signals
@dataclass(frozen=True)
class Real:
    text: str
    value: Callable[[dict], object]  # signal name -> float or list  ->  float or list
    size: int | None
    lo: float = -math.inf  # what the test knows about the range, for choosing ramp bounds
    hi: float = math.inf


def angle(y, x):
    """The language's atan2: the angle of real numbers, whatever a zero's sign bit (π on the negative x axis, 0
    at the origin); math.atan2 follows the sign bits (−π for y = −0, ±π or ±0 at the origin)."""
    if y == 0:
        return 0.0 if x == 0 else math.atan2(0.0, x)
    return math.atan2(y, x)


def _map(f, *args):
    sizes = {len(a) for a in args if isinstance(a, list)}
    if not sizes:
        return f(*args)
    (size,) = sizes
    return [f(*(a[i] if isinstance(a, list) else a for a in args)) for i in range(size)]


UNARY = {"abs": abs, "tanh": math.tanh, "sin": math.sin, "cos": math.cos}


@st.composite
def reals(draw, scalars: list[str], vectors: dict[str, int], depth: int) -> Real:
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        choice = draw(st.integers(0, 5))
        if choice == 0:
            c = draw(st.sampled_from([0.5, 2.0, 3.0, 0.25]))
            return Real(repr(c), lambda env: c, None)
        if choice == 1 and vectors:
            name = draw(st.sampled_from(sorted(vectors)))
            i = draw(st.integers(0, vectors[name] - 1))
            return Real(f"{name}[{i}]", lambda env: env[name][i], None)
        if choice == 2 and vectors:
            name = draw(st.sampled_from(sorted(vectors)))
            return Real(name, lambda env: list(env[name]), vectors[name])
        name = draw(st.sampled_from(scalars))
        return Real(name, lambda env: env[name], None)
    kind = draw(st.sampled_from(["+", "-", "*", "neg", "unary", "minmax", "clip", "atan2", "sqrt", "log", "div",
                                 "square", "reduce", "exp"]))
    a = draw(reals(scalars, vectors, depth - 1))
    if kind == "reduce":
        if a.size is None:
            return a
        func = draw(st.sampled_from(["sum", "mean", "norm", "min", "max"]))
        impl = {"sum": math.fsum, "mean": lambda v: math.fsum(v) / len(v), "min": min, "max": max,
                "norm": lambda v: math.sqrt(math.fsum(x * x for x in v))}[func]
        return Real(f"{func}({a.text})", lambda env: impl(a.value(env)), None)
    if kind == "neg":
        return Real(f"-({a.text})", lambda env: _map(lambda x: -x, a.value(env)), a.size)
    if kind == "unary":
        func = draw(st.sampled_from(sorted(UNARY)))
        return Real(f"{func}({a.text})", lambda env: _map(UNARY[func], a.value(env)), a.size)
    if kind == "sqrt":
        return Real(f"sqrt(abs({a.text}))", lambda env: _map(lambda x: math.sqrt(abs(x)), a.value(env)), a.size)
    if kind == "log":
        return Real(f"log(1 + abs({a.text}))", lambda env: _map(lambda x: math.log(1 + abs(x)), a.value(env)), a.size)
    if kind == "exp":
        return Real(f"exp(tanh({a.text}))", lambda env: _map(lambda x: math.exp(math.tanh(x)), a.value(env)), a.size)
    if kind == "square":
        return Real(f"({a.text})^2", lambda env: _map(lambda x: x**2, a.value(env)), a.size)
    if kind == "clip":
        return Real(f"clip({a.text}, -1, 0.5)", lambda env: _map(lambda x: min(max(x, -1.0), 0.5), a.value(env)),
                    a.size)
    b = draw(reals(scalars, vectors, depth - 1))
    if a.size is not None and b.size is not None and a.size != b.size:
        return a
    size = a.size if a.size is not None else b.size
    if kind == "div":
        return Real(f"({a.text}) / (1 + abs({b.text}))",
                    lambda env: _map(lambda x, y: x / (1 + abs(y)), a.value(env), b.value(env)), size)
    if kind == "atan2":
        return Real(f"atan2({a.text}, {b.text})", lambda env: _map(angle, a.value(env), b.value(env)), size)
    if kind == "minmax":
        func = draw(st.sampled_from(["min", "max"]))
        impl = min if func == "min" else max
        return Real(f"{func}({a.text}, {b.text})", lambda env: _map(impl, a.value(env), b.value(env)), size)
    op = {"+": lambda x, y: x + y, "-": lambda x, y: x - y, "*": lambda x, y: x * y}[kind]
    return Real(f"({a.text}) {kind} ({b.text})", lambda env: _map(op, a.value(env), b.value(env)), size)


@dataclass(frozen=True)
class SignalSpec:
    text: str
    signals: dict[str, tuple[int | None, float, float]]
    fulfillments: list[tuple[str, int | None, Callable[[dict], object]]]  # name, size, value


@st.composite
def signal_specs(draw) -> SignalSpec:
    signals: dict[str, tuple[int | None, float, float]] = {}
    lines = []
    for i in range(draw(st.integers(1, 3))):
        lo = draw(st.sampled_from([-2.0, -1.0, 0.0, -3.5]))
        hi = lo + draw(st.sampled_from([1.0, 2.0, 4.0]))
        size = draw(st.one_of(st.none(), st.integers(1, 3))) if i else None
        name = f"s{i}"
        signals[name] = (size, lo, hi)
        lines.append(f"signal {name}{'' if size is None else f'[{size}]'} in [{lo!r}, {hi!r}]")
    scalars = [n for n, (size, _, _) in signals.items() if size is None]
    vectors = {n: size for n, (size, _, _) in signals.items() if size is not None}
    fulfillments = []
    for j in range(draw(st.integers(1, 3))):
        expression = draw(reals(scalars, vectors, 3))
        wrap = draw(st.sampled_from(["ramp", "bump", "clip"]))
        if wrap == "ramp":
            lo, hi = sorted(draw(st.lists(st.floats(-3, 3), min_size=2, max_size=2, unique=True)))
            assume(hi - lo > 0.1)
            text = f"ramp({expression.text}, {lo!r}, {hi!r})"
            scalar = lambda x, lo=lo, hi=hi: min(1.0, max(0.0, (x - lo) / (hi - lo)))
        elif wrap == "bump":
            text = f"bump({expression.text}, 0.5, 2)"
            scalar = lambda x: math.exp(-(((x - 0.5) / 2.0) ** 2))
        else:
            text = f"clip({expression.text}, 0, 1)"
            scalar = lambda x: min(max(x, 0.0), 1.0)
        size = expression.size
        name = f"g{j}"
        lines.append(f"fulfillment {name}{'' if size is None else f'[{size}]'} = {text}")
        fulfillments.append((name, size, lambda env, e=expression, s=scalar: _map(s, e.value(env))))
    names = [f"g{j}" if size is None else f"∧^-1(g{j})" for j, (_, size, _) in enumerate(fulfillments)]
    lines.append(f"utility = {' ∧^0 '.join(names)}" if len(names) > 1 else f"utility = {names[0]}")
    return SignalSpec("\n".join(lines) + "\n", signals, fulfillments)


def test_fulfillments_match_reference_and_plain_python(library):
    explore(library, lambda data: _check_fulfillments(library, data))


def _check_fulfillments(library, data):
    random_spec = data.draw(signal_specs())
    spec, diagnostics = fplc.check_text(random_spec.text)
    assume(spec is not None)  # the range proof is conservative and may refuse a drawn definition
    rows = 3
    values = {}
    for name, (size, lo, hi) in random_spec.signals.items():
        point = st.one_of(st.sampled_from([lo, hi, (lo + hi) / 2]), st.floats(lo, hi))
        shape = (rows,) if size is None else (rows, size)
        values[name] = np.array(data.draw(st.lists(point, min_size=math.prod(shape), max_size=math.prod(shape))))
        values[name] = values[name].reshape(shape)
        if library.name == "jax":  # XLA on CPU flushes subnormals to zero (docs/numerics.md): so does the reference
            values[name] = np.where(np.abs(values[name]) < np.finfo(np.float64).tiny, 0.0, values[name])
    compiled = spec.compile(library.name)
    result = library.numpy(compiled.fulfillments({k: library.array(v) for k, v in values.items()}))
    reference = spec.evaluate(signals=values)
    expected = np.stack(np.broadcast_arrays(*(reference["fulfillments"][leaf] for leaf in spec.leaves)), axis=-1)
    assert result.shape == expected.shape  # (rows, n), or (n,) when no definition reads a signal
    # float32 only where no signal sets the dtype (a constant definition takes the library's default)
    tolerance = 1e-12 if result.dtype == np.float64 else 1e-6
    np.testing.assert_allclose(result, expected, rtol=tolerance, atol=tolerance)
    result = np.broadcast_to(result, (rows, len(spec.leaves)))
    for r in range(rows):
        env = {k: (v[r].tolist() if v.ndim > 1 else float(v[r])) for k, v in values.items()}
        plain = []
        for name, size, value in random_spec.fulfillments:
            computed = value(env)
            plain += computed if isinstance(computed, list) else [computed]
        np.testing.assert_allclose(result[r], plain, rtol=max(tolerance, 1e-9), atol=max(tolerance, 1e-9))
    _check_utility_on_the_librarys_fulfillments(spec, library, compiled, result, tolerance)


def _check_utility_on_the_librarys_fulfillments(spec, library, compiled, result, tolerance):
    """The compiled utility against the reference's, both given the library's own fulfillments. Not against the
    reference's utility of the reference's fulfillments: a fulfillment that is 1 ulp above 0 in one library and
    exactly 0 in another (torch's sin(π/4) is 1 ulp above numpy's) is a difference of 1e-16, which ∧^0 (a square
    root at 0) turns into 1e-8; that is the utility's conditioning, not a wrong result."""
    rows = result.shape[0]
    supplied = {name: result[:, f.leaf_start] if f.size is None else result[:, f.leaf_start:f.leaf_start + f.size]
                for name, f in spec.fulfillments.items()}
    expected = spec.evaluate(fulfillments=supplied)["utility"]
    utility = library.numpy(compiled.utility(library.array(np.ascontiguousarray(result))))
    np.testing.assert_allclose(np.broadcast_to(utility, (rows,)), np.broadcast_to(expected, (rows,)),
                               rtol=max(tolerance, 1e-12), atol=max(tolerance, 1e-14))


def test_a_subnormal_signal_is_a_zero_under_jax_and_itself_elsewhere(library):
    """A fresh clone's draw: atan2(s0, 0) at s0 = 5e-324 is π/2 (bump: 0.7508); JAX (XLA on CPU) flushes the
    subnormal to zero and gives atan2(0, 0) = 0, the origin's value (bump: 0.9394). numpy and torch keep it."""
    spec, _ = fplc.check_text("signal s0 in [-2.0, 2.0]\nfulfillment g0 = bump(atan2(s0, (0.5) - (0.5)), 0.5, 2)\n"
                              "utility = g0\n")
    compiled = spec.compile(library.name)
    tiny = np.array([5e-324, 0.0])
    result = library.numpy(compiled.fulfillments({"s0": library.array(tiny)}))[:, 0]
    at_zero = spec.evaluate(signals={"s0": np.array([0.0])})["fulfillments"]["g0"][0]
    if library.name == "jax":
        np.testing.assert_allclose(result, [at_zero, at_zero], rtol=1e-12)
    else:
        np.testing.assert_allclose(result, spec.evaluate(signals={"s0": tiny})["fulfillments"]["g0"], rtol=1e-12)
        assert abs(result[0] - at_zero) > 0.1


def test_a_one_ulp_difference_in_a_fulfillment_at_zero_is_the_utilitys_conditioning(library):
    """A fresh clone's draw: at s0 = 2, g1 = sqrt(0.5) − sin(π/4) is 1.1e-16 in numpy and 0 in torch and JAX (their
    sin is 1 ulp higher), and g0 ∧^0 g1 = sqrt(g1) is 1.05e-8 against 0. Each library's fulfillments are within
    1e-12 of the reference's, and each library's utility is the reference's on its own fulfillments."""
    spec, _ = fplc.check_text("signal s0 in [-2.0, 2.0]\nfulfillment g0 = ramp(s0, 0.0, 1.0)\n"
                              "fulfillment g1 = clip((sqrt(abs(clip(s0, -1, 0.5)))) - (sin(atan2(s0, s0))), 0, 1)\n"
                              "utility = g0 ∧^0 g1\n")
    compiled = spec.compile(library.name)
    values = np.array([-2.0, -2.0, 2.0])
    result = library.numpy(compiled.fulfillments({"s0": library.array(values)}))
    reference = spec.evaluate(signals={"s0": values})
    np.testing.assert_allclose(result, np.stack([reference["fulfillments"]["g0"], reference["fulfillments"]["g1"]],
                                                axis=-1), rtol=1e-12, atol=1e-12)
    assert 0.0 <= result[2, 1] <= 2.3e-16
    _check_utility_on_the_librarys_fulfillments(spec, library, compiled, result, 1e-12)


@pytest.mark.parametrize("backend", ["numpy", "torch", "jax"])
def test_a_let_whose_body_was_already_computed_elsewhere_keeps_that_value(backend):
    """The subformula ¬([f2]_0.1) appears first bare and then as a let's body: the let must not rename the
    temporary the utility's first operand already holds (regression: NameError 't1' in the generated code, found
    by tests/test_row.py's random formulas)."""
    pytest.importorskip(backend)
    spec = fplc.loads("fulfillment f0, f1, f2\nlet part = ¬([f2]_0.1)\n"
                      "utility = (¬([f2]_0.1)) ∧ ((f1) ∨ ((0.5) ∧ (f0) ∧ (part)))\n")
    rows = np.array([[0.1, 0.2, 0.3], [0.9, 0.5, 0.0], [1.0, 1.0, 1.0]])
    got = np.asarray(spec.compile(backend).utility(rows), dtype=np.float64)
    want = [float(spec.evaluate(fulfillments=dict(zip(spec.leaves, row)))["utility"]) for row in rows]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12)
    assert got[0] > 0


def test_atan2_is_one_angle_whatever_the_sign_of_a_zero(library):
    """Regression (found by the property test above): atan2(s, min(s, -s)) at s = 0 is atan2(0, min(0, −0)), and
    min(0, −0) is −0 in numpy and JAX but +0 in torch, so IEEE atan2 gave π in one library and 0 in another. The
    language's atan2 is a function of real numbers: π on the negative x axis, 0 at the origin, in every library,
    the reference, the one-row evaluator and float32."""
    spec = fplc.loads("signal y in [-1, 1]\nsignal x in [-1, 1]\n"
                      "fulfillment a = (atan2(y, x) + pi) / (2 * pi)\n"
                      "fulfillment b = (atan2(y, min(y, -y)) + pi) / (2 * pi)\nutility = a ∧ b\n")
    y = np.array([0.0, -0.0, 0.0, -0.0, -0.0, 0.0, -0.0, 1e-30, -1e-30, 0.0])
    x = np.array([-1.0, -1.0, 0.0, 0.0, -0.0, -0.0, 1.0, -1.0, -1.0, 1.0])
    # the angle of (x, y): π on the negative x axis, 0 at the origin and on the positive axis; b's x is −|y|
    angle = np.array([math.pi, math.pi, 0, 0, 0, 0, 0, math.pi, -math.pi, 0])
    want = np.stack([(angle + math.pi) / (2 * math.pi), np.full(10, 0.5)], axis=-1)
    want[7:9, 1] = [0.875, 0.125]  # atan2(±tiny, −tiny) = ±3π/4: away from zero, IEEE's own
    reference = spec.evaluate(signals={"y": y, "x": x})["fulfillments"]
    np.testing.assert_allclose(np.stack([reference["a"], reference["b"]], axis=-1), want, atol=1e-12)
    compiled = spec.compile(library.name)
    for dtype in (np.float64, np.float32):
        got = library.numpy(compiled.fulfillments({"y": library.array(y.astype(dtype)),
                                                    "x": library.array(x.astype(dtype))}))
        tolerance = 1e-12 if got.dtype == np.float64 else 1e-6
        np.testing.assert_allclose(got.astype(np.float64), want, atol=tolerance)
    from fplc.runtime import row

    one_row = row.build(spec, spec.compile("numpy"))
    for k in range(len(y)):
        assert one_row.fulfillments({"y": float(y[k]), "x": float(x[k])}) == pytest.approx(want[k], abs=1e-12)
