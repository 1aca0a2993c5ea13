"""Compiled `guarantees(u)`: the numbers of `spec.bound(u)` for a batch of levels, in every backend's arrays,
rounded outwards and differentiable (docs/bounds.md, "Guarantees in compiled code")."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import fplc
from fplc import ir
from fplc.bounds import guarantee_plan
from fplc.bounds.plan import MARGIN

from strategies import specs

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LEVELS = np.array([1e-3, 0.05, 0.3, 0.5, 0.7, 0.9, 0.95, 0.99, 1.0])
SHIPPED = sorted(Path("specs").glob("*.fpl")) + sorted(Path("examples").glob("*.fpl")) + sorted(
    Path("docs/examples").glob("*.fpl"))


def _one_pass(spec) -> bool:
    """Every leaf occurs once in the utility with its lets written out (so also with one polarity)."""
    counts = {}

    def visit(node):
        if isinstance(node, ir.Leaf):
            counts[node.index] = counts.get(node.index, 0) + 1
        for kid in node.children():
            visit(kid)

    visit(spec.utility)
    return all(c == 1 for c in counts.values())


def _compare(spec, g, levels):
    """g (numpy) against spec.bound at every level: never stronger; equal to 1e-9 when no leaf is used both ways."""
    exact = guarantee_plan(spec).exact
    assert exact == _one_pass(spec)
    low, high = np.asarray(g["min"]), np.asarray(g["max"])
    assert low.shape == high.shape == (len(levels), len(spec.leaves))
    assert np.isfinite(low).all() and np.isfinite(high).all()
    assert ((0.0 <= low) & (high <= 1.0)).all()
    for k, y in enumerate(levels):
        result = spec.bound(float(y))
        if not result.feasible:
            # An empty interval (min > max) is a proof that no input reaches y; only a weaker (non-exact) plan,
            # whose MAX_UTILITY is an upper bound on the utility's largest value, analyses such a level.
            assert not exact or (low[k] <= high[k]).all(), (y, low[k], high[k])
            continue
        assert (low[k] <= high[k]).all(), (y, low[k], high[k])
        for i, leaf in enumerate(spec.leaves):
            b = result[leaf]
            assert low[k, i] <= b.min and high[k, i] >= b.max, (leaf, y, low[k, i], b.min, high[k, i], b.max)
            if exact:
                assert b.min - low[k, i] <= 1e-9 and high[k, i] - b.max <= 1e-9, (leaf, y)


@FAST
@given(specs(max_leaves=4), st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=4))
# f0 used both ways: MAX_UTILITY is 4e-10 above the utility's true largest value 1/2.1, and at it the lower and
# upper requirements cross (an empty interval; spec.bound says infeasible). A fresh clone's draw, session 6.
@example("fulfillment f0\nutility = ¬((¬(f0)) ∨^-inf ([f0]_0.1))", [1.0])
def test_numpy_guarantees_are_spec_bound_on_random_specs(text, levels):
    spec = fplc.loads(text)
    levels = np.array(levels)
    _compare(spec, spec.compile("numpy").guarantees(levels), levels)


@FAST
@given(specs(max_leaves=4))
def test_a_higher_level_never_guarantees_less(text):
    g = fplc.loads(text).compile("numpy").guarantees(np.linspace(0.0, 1.0, 41))
    assert (np.diff(g["min"], axis=0) >= 0).all() and (np.diff(g["max"], axis=0) <= 0).all()


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_specs(path):
    spec = fplc.load(path)
    _compare(spec, spec.compile("numpy").guarantees(LEVELS), LEVELS)
    # The environments' specs are all of the exact kind (docs/examples/both_ways.fpl is not, on purpose).
    assert guarantee_plan(spec).exact == (path.parts[0] != "docs" or path.stem != "both_ways")


def test_the_worked_example_and_its_gradient():
    # a ∧^-2 b ≥ u ⇒ a ≥ (2u^-2 − 1)^(-1/2); its derivative 2u^-3 (2u^-2 − 1)^(-3/2).
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-2 b")
    u = np.array([0.5, 0.9])
    g = spec.compile("numpy").guarantees(u)
    exact = (2 * u**-2 - 1) ** -0.5
    assert np.allclose(g["min"][:, 0], exact, rtol=0, atol=2 * MARGIN) and (g["min"][:, 0] < exact).all()
    assert (g["max"] == 1.0).all()
    torch = pytest.importorskip("torch")
    t = torch.tensor(u, requires_grad=True)
    spec.compile("torch").guarantees(t)["min"][:, 0].sum().backward()
    assert np.allclose(t.grad.numpy(), 2 * u**-3 * (2 * u**-2 - 1) ** -1.5, rtol=1e-9)


def test_negated_leaves_get_upper_bounds():
    spec = fplc.loads("fulfillment a, b\nutility = ¬a ∧^-inf b")
    g = spec.compile("numpy").guarantees(np.array(0.7))
    assert g["min"].shape == (2,)
    assert math.isclose(g["max"][0], 0.3, abs_tol=1e-9) and g["min"][0] == 0.0
    assert math.isclose(g["min"][1], 0.7, abs_tol=1e-9) and g["max"][1] == 1.0


def test_levels_outside_what_the_spec_reaches():
    spec = fplc.loads("fulfillment a\nutility = a ∧^-inf 0.5")
    c = spec.compile("numpy")
    g = c.guarantees(np.array([0.0, 0.5, 0.9, 1.0, 2.0, -1.0]))
    # Above the maximum 0.5 no input qualifies: the bounds are those at 0.5 (true, and the most one can say).
    assert np.allclose(g["min"][:, 0], [0.0, 0.5, 0.5, 0.5, 0.5, 0.0], atol=1e-9)
    assert (g["max"] == 1.0).all()
    assert np.isnan(c.guarantees(np.array([np.nan]))["min"]).all()  # no level, no bound


def test_mixed_polarity_is_sound_and_weaker():
    spec = fplc.loads("fulfillment a, b\nutility = a ∧ ¬a ∧ b")
    assert not guarantee_plan(spec).exact
    levels = np.array([0.2, 0.3, 0.45])
    _compare(spec, spec.compile("numpy").guarantees(levels), levels)


@pytest.mark.parametrize("backend", ["torch", "jax"])
@FAST
@given(text=specs(max_leaves=3))
def test_backends_agree_with_numpy(backend, text):
    library = pytest.importorskip(backend)
    spec = fplc.loads(text)
    want = spec.compile("numpy").guarantees(LEVELS)
    if backend == "jax":
        library.config.update("jax_enable_x64", True)
        u = library.numpy.asarray(LEVELS)
    else:
        u = library.tensor(LEVELS)
    got = spec.compile(backend).guarantees(u)
    for key in ("min", "max"):
        assert np.allclose(np.asarray(got[key]), want[key], rtol=0, atol=1e-12), key


@pytest.mark.parametrize("backend", ["torch", "jax"])
def test_gradients_are_finite_at_every_level(backend):
    library = pytest.importorskip(backend)
    u = np.array([0.0, 1e-300, 1e-12, 0.3, 0.9, 1.0 - 1e-16, 1.0, 1.5])
    for path in SHIPPED + [None]:
        spec = fplc.load(path) if path else fplc.loads("fulfillment a, b\nutility = [a^3]_-0.5 ∨^-1 ¬b")
        compiled = spec.compile(backend)
        if backend == "torch":
            t = library.tensor(u, requires_grad=True)
            g = compiled.guarantees(t)
            (g["min"].sum() + g["max"].sum()).backward()
            grad = t.grad.numpy()
        else:
            jax = library
            jax.config.update("jax_enable_x64", True)

            def total(v):
                g = compiled.guarantees(v)
                return g["min"].sum() + g["max"].sum()

            grad = np.asarray(jax.grad(total)(jax.numpy.asarray(u)))
            assert np.isfinite(np.asarray(jax.jit(compiled.guarantees)(jax.numpy.asarray(u))["min"])).all()
        assert np.isfinite(grad).all(), (path, grad)


# both_ways: a non-exact plan, its table included.
@pytest.mark.parametrize("path", ["specs/lunar_lander.fpl", "docs/examples/both_ways.fpl"])
@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_float32_levels_give_float32_bounds_rounded_outwards(backend, path):
    spec = fplc.load(path)
    wide = spec.compile("numpy").guarantees(LEVELS)
    if backend == "torch":
        torch = pytest.importorskip("torch")
        g = spec.compile("torch").guarantees(torch.tensor(LEVELS, dtype=torch.float32))
        assert g["min"].dtype == torch.float32
        low, high = g["min"].numpy(), g["max"].numpy()
    else:
        g = spec.compile("numpy").guarantees(LEVELS.astype(np.float32))
        assert g["min"].dtype == np.float32
        low, high = g["min"], g["max"]
    # The float32 levels are the float64 ones rounded, so compare with the float64 bounds at those levels.
    at = spec.compile("numpy").guarantees(LEVELS.astype(np.float32).astype(np.float64))
    assert (low.astype(np.float64) <= at["min"]).all() and (high.astype(np.float64) >= at["max"]).all()
    assert np.allclose(low, wide["min"], atol=1e-6) and np.allclose(high, wide["max"], atol=1e-6)


def test_batch_shapes():
    c = fplc.load("specs/hopper.fpl").compile("numpy")
    n = len(c.leaves)
    assert c.guarantees(0.9)["min"].shape == (n,)
    assert c.guarantees(np.full((3, 4), 0.9))["max"].shape == (3, 4, n)
    assert (c.guarantees(np.full((3, 4), 0.9))["min"] == c.guarantees(0.9)["min"]).all()


def test_standalone_module_carries_guarantees(tmp_path):
    out = tmp_path / "hopper_numpy.py"
    run = subprocess.run([sys.executable, "-m", "fplc", "compile", "specs/hopper.fpl", "--target", "numpy", "-o",
                          str(out)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "def guarantees(u):" in out.read_text()
    # The module runs without fplc: import it from a directory where fplc is not importable.
    code = ("import sys; sys.path = [p for p in sys.path if 'site-packages' in p or 'lib/python' in p];"
            "import importlib.util as u; s = u.spec_from_file_location('m', sys.argv[1]); m = u.module_from_spec(s);"
            "s.loader.exec_module(m); assert 'fplc' not in sys.modules; print(m.guarantees(0.9)['min'][0])")
    run = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    want = fplc.load("specs/hopper.fpl").bound(0.9)["speed[0]"].min
    assert want - 1e-9 <= float(run.stdout) <= want


def test_every_plan_operation_has_code_in_every_library():
    from fplc.backends import guarantees
    from fplc.bounds.plan import OPS

    assert guarantees.OPERATIONS == set(OPS)
    assert guarantees.LIBRARIES == {"numpy", "torch", "jax"}


# both_ways: a non-exact plan, whose table's levels are rounded up to float32 there.
@pytest.mark.parametrize("path", ["specs/lunar_lander.fpl", "docs/examples/both_ways.fpl"])
def test_jax_without_float64_computes_in_float32_with_the_wider_margin(path):
    pytest.importorskip("jax")
    # A fresh process: the other tests turn jax_enable_x64 on for the whole session.
    code = ("import json, sys, numpy as np, fplc, jax.numpy as jnp\n"
            f"spec = fplc.load({path!r})\n"
            "g = spec.compile('jax').guarantees(jnp.asarray(json.loads(sys.argv[1]), dtype=jnp.float32))\n"
            "print(json.dumps([str(g['min'].dtype), np.asarray(g['min'], float).tolist(),"
            " np.asarray(g['max'], float).tolist()]))\n")
    run = subprocess.run([sys.executable, "-c", code, json.dumps(LEVELS.tolist())], capture_output=True, text=True,
                         env={**os.environ, "JAX_ENABLE_X64": "0", "JAX_PLATFORMS": "cpu"})
    assert run.returncode == 0, run.stderr
    dtype, low, high = json.loads(run.stdout)
    at = fplc.load(path).compile("numpy").guarantees(LEVELS.astype(np.float32).astype(float))
    assert dtype == "float32"
    assert (np.array(low) <= at["min"]).all() and (np.array(high) >= at["max"]).all()
    assert np.allclose(low, at["min"], atol=1e-4)


# ---------------------------------------------------------------------------------------------- further rounds
# A non-exact plan runs plan.ROUNDS rounds of the fixpoint; with ROUNDS = 1 it is the single round it used to be.
ROUND_LEVELS = np.array([0.0, 1e-300, 1e-3, 0.3, 0.5, 0.7, 0.9, 1.0 - 1e-16, 1.0])


def _with_rounds(rounds, make, table=False):
    """make() with plan.ROUNDS = rounds and, unless `table`, no table: the rules' own rounds (see "the table")."""
    from fplc.bounds import plan

    shipped = plan.ROUNDS, plan.TABLE_RESOLUTION
    plan.ROUNDS = rounds
    if not table:
        plan.TABLE_RESOLUTION = 0
    try:
        return make()
    finally:
        plan.ROUNDS, plan.TABLE_RESOLUTION = shipped


def _one_round(text, backend="numpy"):
    from fplc.backends import compile_spec

    return _with_rounds(1, lambda: compile_spec(fplc.loads(text), backend))


def _rounds_only(text, backend="numpy"):
    """The shipped rounds without the table."""
    from fplc.backends import compile_spec
    from fplc.bounds import plan

    return _with_rounds(plan.ROUNDS, lambda: compile_spec(fplc.loads(text), backend))


def test_exact_plans_are_unchanged_and_round_one_comes_first():
    from fplc.bounds import plan

    assert plan.ROUNDS > 1
    for path in SHIPPED:
        spec = fplc.load(path)
        once = _with_rounds(1, lambda: guarantee_plan(spec))
        more = guarantee_plan(spec)
        if more.exact:
            assert more == once, path  # the very same steps: nothing changes for an exact plan
        else:
            assert more.steps[:len(once.steps)] == once.steps and len(more.steps) > len(once.steps), path


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(specs(max_leaves=3), st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=3))
@example("fulfillment a, b\nutility = a ∧ ¬a ∧ b", [0.3, 0.5])
@example("fulfillment f0\nutility = ¬((¬(f0)) ∨^-inf ([f0]_0.1))", [1.0])
def test_further_rounds_are_sound_and_at_least_as_strong_as_one(text, levels):
    spec = fplc.loads(text)
    if guarantee_plan(spec).exact:
        return  # nothing to compare: an exact plan is one round (test_exact_plans_are_unchanged_...)
    levels = np.concatenate([ROUND_LEVELS, levels])
    g, once = spec.compile("numpy").guarantees(levels), _one_round(text).guarantees(levels)
    assert np.isfinite(g["min"]).all() and np.isfinite(g["max"]).all()
    assert (g["min"] >= once["min"]).all() and (g["max"] <= once["max"]).all()
    # Sound against spec.bound (never more than it, beyond the rounding margin), and empty only where it says
    # infeasible: _compare checks both at every level it can ask spec.bound about (0 < y ≤ 1).
    inside = levels > 0.0
    _compare(spec, {k: v[inside] for k, v in g.items()}, levels[inside])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(specs(max_leaves=3))
@example("fulfillment a, b\nutility = a ∧ ¬a ∧ b")
@example("fulfillment a, b\nlet part = a ∨^-2 ¬b\nutility = (part ∧^-inf [a]_-0.5) ∨^0 ¬(part^0.5)")
def test_further_rounds_have_finite_gradients_and_agree_across_backends(text):
    torch = pytest.importorskip("torch")
    spec = fplc.loads(text)
    if guarantee_plan(spec).exact:
        return
    levels = np.concatenate([ROUND_LEVELS, [1.5]])
    want = spec.compile("numpy").guarantees(levels)
    t = torch.tensor(levels, requires_grad=True)
    g = spec.compile("torch").guarantees(t)
    (g["min"].sum() + g["max"].sum()).backward()
    assert np.isfinite(t.grad.numpy()).all(), t.grad
    for key in ("min", "max"):
        assert np.allclose(g[key].detach().numpy(), want[key], rtol=0, atol=1e-12), key


def test_both_ways_gets_the_fixpoints_bound():
    spec = fplc.load("docs/examples/both_ways.fpl")
    u = 0.5
    b = _rounds_only(spec.source).guarantees(np.array([u]))["min"][0, 1]  # the rounds' part (the table's: below)
    once = _one_round(spec.source)
    assert abs(once.guarantees(np.array([u]))["min"][0, 1] - 0.125) < 1e-9  # one round: b ≥ y³
    # The fixpoint of the rules: a ∈ [l, 1 − l] with l(1 − l) = y³, so b ≥ y³/(1 − l)² = 0.171573 at y = 0.5;
    # plan.ROUNDS = 4 rounds give b ≥ 0.1713266 (measured). The rest of the way to spec.bound's 0.4996 (= 4y³,
    # the largest a(1 − a) being 1/4) is the branch and bound's, which sees that a is one number.
    limit = u**3 / (1 - (1 - math.sqrt(1 - 4 * u**3)) / 2) ** 2
    assert 0.1713 <= b <= limit
    assert b <= spec.bound(u)["b"].min


# ---------------------------------------------------------------------------------------------- the table
# A non-exact plan also carries spec.bound's own numbers at tabulated levels (plan.table_levels); guarantees(u)
# takes the stronger of the rounds' bound and the table's row at the largest tabulated level ≤ u.
def _strongest_below(spec, levels):
    """Per tabulated level, the strongest of spec.bound's bounds at it and every lower one (what the row holds:
    utility ≥ y_k implies utility ≥ every lower level); None from the first infeasible level on."""
    n = len(spec.leaves)
    low, high, rows = np.zeros(n), np.ones(n), []
    for y in levels:
        result = spec.bound(float(y))
        if not result.feasible or rows and rows[-1] is None:
            rows.append(None)
            continue
        low = np.maximum(low, [result[leaf].min for leaf in spec.leaves])
        high = np.minimum(high, [result[leaf].max for leaf in spec.leaves])
        rows.append((low.copy(), high.copy()))
    return rows


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(specs(max_leaves=3), st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=4))
@example("fulfillment a, b\nutility = a ∧ ¬a ∧ b", [0.3, 0.5, 0.51])
@example("fulfillment f0\nutility = ¬((¬(f0)) ∨^-inf ([f0]_0.1))", [1.0])
def test_the_table_gives_spec_bound_at_its_levels_and_never_more_between(text, levels):
    spec = fplc.loads(text)
    plan = guarantee_plan(spec)
    if plan.exact or not plan.table_levels:
        return
    compiled = spec.compile("numpy")
    grid = np.array(plan.table_levels)
    g = compiled.guarantees(grid)
    for k, row in enumerate(_strongest_below(spec, grid)):
        if row is None:  # no input reaches the level: the row is the empty interval that proves it
            assert (g["min"][k] > g["max"][k]).all(), (grid[k], g["min"][k], g["max"][k])
            continue
        low, high = row
        assert (g["min"][k] <= low).all() and (g["max"][k] >= high).all(), (grid[k], g["min"][k], low)
        assert (low - g["min"][k] <= 1e-9).all() and (g["max"][k] - high <= 1e-9).all(), (grid[k], g["min"][k], low)
    # Between the levels: never more than spec.bound (beyond the margin), and at least what the rounds give alone.
    levels = np.concatenate([ROUND_LEVELS, levels, (grid[:-1] + grid[1:]) / 2, np.nextafter(grid, 0.0)])
    g, rounds = compiled.guarantees(levels), _rounds_only(text).guarantees(levels)
    assert (g["min"] >= rounds["min"]).all() and (g["max"] <= rounds["max"]).all()
    inside = levels > 0.0
    _compare(spec, {k: v[inside] for k, v in g.items()}, levels[inside])


def test_both_ways_gets_spec_bound_from_the_table():
    spec = fplc.load("docs/examples/both_ways.fpl")
    plan = guarantee_plan(spec)
    assert 0.5 in plan.table_levels  # a multiple of 1/32
    g = spec.compile("numpy").guarantees(np.array([0.5, 0.51, 0.49]))
    want = spec.bound(0.5)["b"].min  # 4·0.5³ = 0.5, less the analysis's own rounding: 0.499627
    assert want - 1e-9 <= g["min"][0, 1] <= want and g["min"][0, 1] > 0.4996  # the rounds alone: 0.1713
    assert want - 1e-9 <= g["min"][1, 1] <= spec.bound(0.51)["b"].min  # 0.51: the row at 0.5
    assert g["min"][2, 1] <= spec.bound(0.49)["b"].min  # 0.49: the row at 15/32


def test_the_tables_part_has_gradient_zero_and_the_rounds_part_keeps_its_own():
    torch = pytest.importorskip("torch")
    spec = fplc.load("docs/examples/both_ways.fpl")
    u = np.array([0.5, 0.52, 1e-3, 0.0, 1.0, 1.5])
    t = torch.tensor(u, requires_grad=True)
    g = spec.compile("torch").guarantees(t)
    want = spec.compile("numpy").guarantees(u)
    assert np.allclose(g["min"].detach().numpy(), want["min"], rtol=0, atol=1e-12)
    (g["min"].sum() + g["max"].sum()).backward()
    grad = t.grad.numpy()
    assert np.isfinite(grad).all(), grad
    # Where the table's row is the stronger (0.5 and 0.52; the empty interval above MAX_UTILITY) b's lower bound is a
    # constant, gradient 0; elsewhere (no tabulated level ≤ 1e-3) it is the rounds' own, with their gradient.
    t2 = torch.tensor(u, requires_grad=True)
    rounds = _rounds_only(spec.source, "torch").guarantees(t2)
    rounds["min"][:, 1].sum().backward()
    t3 = torch.tensor(u, requires_grad=True)
    spec.compile("torch").guarantees(t3)["min"][:, 1].sum().backward()
    table_wins = g["min"][:, 1].detach().numpy() > rounds["min"][:, 1].detach().numpy()
    assert table_wins[:2].all() and (t3.grad.numpy()[table_wins] == 0.0).all()
    assert np.allclose(t3.grad.numpy()[~table_wins], t2.grad.numpy()[~table_wins])


def test_the_table_is_capped_by_size_not_time():
    from fplc.bounds import plan

    from test_limits import doubling_lets

    large = guarantee_plan(fplc.loads(doubling_lets(60)))  # 60 lets, each used twice: no table
    assert not large.exact and large.table_levels == ()
    assert plan.table_levels(0.6, 16) == tuple(k / 32 for k in range(1, 20)) + (0.6,)
    # A larger spec gets a coarser table (levels of the finer one), then none; the same spec, the same table.
    size = plan.TABLE_WORK // 10
    coarse = plan.table_levels(1.0, size)
    assert 0 < len(coarse) <= 10 and set(coarse) <= set(plan.table_levels(1.0, 1))
    assert plan.table_levels(1.0, plan.TABLE_WORK) == ()
    assert guarantee_plan(fplc.load("docs/examples/both_ways.fpl")).table_levels == plan.table_levels(
        guarantee_plan(fplc.load("docs/examples/both_ways.fpl")).max_utility, 4 * 2 * (1 + 1))  # a: both ways
