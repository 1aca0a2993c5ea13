"""fplc.runtime.row: one row in Python floats gives the compiled numpy functions' values, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fplc
from fplc.runtime import row

from strategies import leaf_values, specs

SIGNALS = "signal x in [-2, 2]\nsignal y in [0, 3]\nsignal v[3] in [-2, 2]\n"
# Inside the ranges, at and beyond their ends, signed zeros, NaN and infinities (the wrapper clips to the ranges).
EDGES = [0.0, -0.0, 2.0, -2.0, 3.0, 5.0, -7.0, 1e-300, -1e-300, 0.5, 1.0, math.nan, math.inf, -math.inf]


@st.composite
def scalars(draw, depth: int = 3) -> str:
    """A real expression the checker accepts anywhere: every function is used where its domain allows."""
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from(["x", "y", "v[0]", "v[2]", "0.5", "2", "pi"]))
    a, b = draw(scalars(depth - 1)), draw(scalars(depth - 1))
    form = draw(st.sampled_from([
        "({a} + {b})", "({a} - {b})", "({a} * {b})", "({a} / (1 + abs({b})))", "-({a})", "abs({a})", "({a})^2",
        "({a})^3", "abs({a})^0.5", "abs({a})^1.7", "2^tanh({a})", "sqrt(abs({a}))", "log(1 + abs({a}))",
        "exp(tanh({a}))", "tanh({a})", "sin({a})", "cos({a})", "atan2({a}, 1 + abs({b}))", "min({a}, {b})",
        "max({a}, {b}, 0.1)", "clip({a}, -1, {b})", "ramp({a}, -1, 1)", "bump({a}, 0.5, 2)", "sum(v) * {a}",
        "mean(v * {a})", "norm(v - {a})", "min(v)", "max(abs(v) ^ 2)", "sum(bump(v, {a}, 1.5))",
    ]))
    return form.format(a=a, b=b)


@st.composite
def signal_specs(draw) -> str:
    lines = [SIGNALS]
    names = []
    for i in range(draw(st.integers(1, 4))):
        inner = draw(scalars())
        if draw(st.booleans()):
            outer = draw(st.sampled_from(["ramp({e}, -3, 3)", "1 - ramp(abs({e}), 0, 2)", "bump({e}, 0, 1.5)",
                                          "clip({e}, 0, 1)"]))
            lines.append(f"fulfillment f{i} = {outer.format(e=inner)}")
        else:  # a vector fulfillment, from a vector expression or a scalar broadcast to every element
            vector = draw(st.sampled_from(["ramp(v * {e}, -2, 2)", "bump(v - {e}, 0, 1)", "clip(abs(v) / 2, 0, 1)",
                                           "ramp({e}, -1, 1)"]))
            lines.append(f"fulfillment f{i}[3] = {vector.format(e=inner)}")
        names.append(f"f{i}")
    combine = draw(st.sampled_from(["∧", "∧^0", "∧^-1", "∧^-2", "∧^-0.5", "∧^-inf", "∨^-1", "∧^-10"]))
    lines.append(f"utility = {combine}({', '.join(names)})")
    return "\n".join(lines) + "\n"


def values_draw():
    element = st.one_of(st.sampled_from(EDGES), st.floats(-3.0, 3.0))
    return st.fixed_dictionaries({"x": element, "y": element, "v": st.lists(element, min_size=3, max_size=3)})


def numpy_row(spec, values):
    compiled = spec.compile("numpy")
    inputs = {name: np.minimum(np.maximum(np.asarray(values[name], dtype=np.float64), info.lo), info.hi)
              for name, info in spec.signals.items()}
    r = np.asarray(compiled.fulfillments(inputs), dtype=np.float64).reshape(-1)
    return r, float(compiled.utility(r))


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(signal_specs(), st.lists(values_draw(), min_size=1, max_size=4))
def test_fulfillments_and_utility_from_signals_are_the_numpy_values(text, rows):
    spec = fplc.loads(text, name="random.fpl")
    evaluator = row.build(spec, spec.compile("numpy"))
    if evaluator is None:  # only the runtime's scaled power means are left to numpy
        return
    for values in rows:
        values = {"x": values["x"], "y": values["y"], "v": np.array(values["v"])}
        expected_r, expected_u = numpy_row(spec, values)
        r = evaluator.fulfillments(values)
        assert all(type(f) is float for f in r)
        assert len(r) == len(expected_r) and all(same(a, b) for a, b in zip(r, expected_r.tolist())), (text, values)
        assert same(evaluator.utility(r), expected_u), (text, values)
        packed = [values["x"], values["y"], *values["v"].tolist()]  # spec.signals order: x, y, v[3]
        assert evaluator.layout == (("x", None), ("y", None), ("v", 3))
        assert all(same(a, b) for a, b in zip(evaluator.fulfillments_packed(packed), expected_r.tolist()))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_utility_of_random_formulas_is_the_numpy_value(data):
    spec = fplc.loads(data.draw(specs()), name="random.fpl")
    evaluator = row.build(spec, spec.compile("numpy"))
    rows = data.draw(st.lists(leaf_values(len(spec.leaves)), min_size=1, max_size=4))
    if evaluator is None:
        assert any(isinstance(n, fplc.ir.Mean) and -0.25 < n.p < 0 for n in fplc.ir.walk(spec.utility))
        return
    for F in rows:
        expected = float(spec.compile("numpy").utility(np.array(F, dtype=np.float64)))
        assert same(evaluator.utility([float(f) for f in F]), expected), (spec.source, F)


def test_the_special_cases_go_to_numpy_and_are_counted():
    spec = fplc.loads("signal x in [0, 1]\nfulfillment a = x\nfulfillment b = 1 - x\nutility = a ∧^0 b\n")
    evaluator = row.build(spec, spec.compile("numpy"))
    assert evaluator.utility([0.25, 0.25]) == 0.25 and evaluator.fallbacks == 0
    assert evaluator.utility([0.0, 0.5]) == 0.0 and evaluator.fallbacks == 0  # a zero operand: the repair's 0
    # The product underflows: the runtime's scaled form, computed by the numpy functions.
    assert evaluator.utility([1e-200, 1e-200]) == pytest.approx(1e-200) and evaluator.fallbacks == 1
    assert evaluator.fulfillments({"x": 1.0}) == [1.0, 0.0]


def test_a_spec_it_cannot_evaluate_gets_none():
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-0.1 b\n")  # the runtime's scaled form
    assert row.build(spec, spec.compile("numpy")) is None


def test_caller_supplied_fulfillments_have_a_utility_but_no_fulfillments():
    spec = fplc.loads("fulfillment a, b\nutility = a ∧ b\n")
    evaluator = row.build(spec, spec.compile("numpy"))
    assert evaluator.utility([0.25, 1.0]) == 0.5
    with pytest.raises(ValueError, match="supplied by the caller"):
        evaluator.fulfillments({})


def test_a_signal_of_the_wrong_shape_gets_the_numpy_error():
    spec = fplc.loads("signal v[3] in [-1, 1]\nfulfillment a = ramp(sum(v), -3, 3)\nutility = a\n")
    evaluator = row.build(spec, spec.compile("numpy"))
    with pytest.raises(ValueError, match="signal `v` is a vector of 3"):
        evaluator.fulfillments({"v": np.zeros(2)})


def test_a_power_near_one_is_the_same_on_one_row_in_a_batch_and_in_the_row_evaluator():
    """sqrt(1 − 2⁻⁵³) rounds to 1 − 2⁻⁵³ in numpy's power loop and to 1 in C pow (a numpy scalar's `**`); under
    ¬ and a geometric mean with a zero, that ulp became 1e-8 in the utility (a hypothesis draw of
    tests/test_backends_numerics.py). Every power now goes through numpy's loop, in the prelude and here."""
    spec = fplc.loads("fulfillment f0\nfulfillment w[1]\nlet g0 = ([f0]_2.8418614456289556e-129)^0.5\n"
                      "utility = (0.0) ∨ (g0)\n", name="near1.fpl")
    compiled = spec.compile("numpy")
    evaluator = row.build(spec, compiled)
    F = np.array([[1 - 1e-16, 0.0], [0.5, 0.5], [1.0, -0.25]])
    whole = compiled.utility(F)
    for i, values in enumerate(F):
        one = float(compiled.utility(values))
        assert same(one, float(whole[i])), (values, one, whole[i])
        if evaluator is not None:
            assert same(evaluator.utility([float(v) for v in values]), one), values
