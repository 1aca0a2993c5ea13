"""Hypothesis properties of the semantics, the formatter and the parser's robustness."""

import math

import mpmath
import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import fplc
from fplc.fmt import format_source
from fplc.parser import parse
from fplc.diagnostics import Diagnostics

import reference
from strategies import leaf_values, specs

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
P = st.sampled_from([0.0, -0.5, -1.0, -2.0, -10.0, -math.inf])


def utility(spec, leaves):
    return float(spec.evaluate({f"f{i}": v for i, v in enumerate(leaves)})["utility"])


def exact_utility(spec, leaves) -> float:
    """The naive reference in 60-digit arithmetic (mpmath): the real number both float64 evaluations approximate."""
    with mpmath.workdps(60):
        return float(reference.formula(spec.utility, [mpmath.mpf(x) for x in leaves]))


def assert_matches_reference(spec, leaves):
    """The interpreter against the naive reference: to 1e-9 where they agree that closely, and otherwise no further
    from the exact value than 4x the naive float64 evaluation's own error. A formula can be ill-conditioned at an
    input: in [((f0) ∨^-1 (f0))^0.5]_-0.5 at f0 = 1e-12, 1 − (1 − 1e-12) keeps four digits and the root doubles
    their relative error, so both evaluations miss the exact 2e-6 by 1e-5 to 5e-5 (relative)."""
    got, naive = utility(spec, leaves), reference.utility(spec, leaves)
    if not math.isclose(got, naive, rel_tol=1e-9, abs_tol=1e-12):
        exact = exact_utility(spec, leaves)
        assert abs(got - exact) <= max(4 * abs(naive - exact), 1e-9 * abs(exact), 1e-12), (got, naive, exact)


@FAST
@given(st.data())
def test_interpreter_matches_naive_reference(data):
    spec = fplc.loads(data.draw(specs()))
    assert_matches_reference(spec, data.draw(leaf_values(len(spec.leaves))))


def test_interpreter_against_the_exact_value_where_the_formula_is_ill_conditioned():
    # a fresh clone's hypothesis draw: the two float64 evaluations differ by 5e-5 (relative), the exact value is 2e-6
    spec = fplc.loads("fulfillment f0\nutility = [((f0) ∨^-1 (f0))^0.5]_-0.5\n")
    assert exact_utility(spec, [1e-12]) == 2e-06
    assert not math.isclose(utility(spec, [1e-12]), reference.utility(spec, [1e-12]), rel_tol=1e-9)
    assert_matches_reference(spec, [1e-12])
    assert_matches_reference(spec, [0.25])


@FAST
@given(st.data())
def test_range_preservation(data):
    spec = fplc.loads(data.draw(specs()))
    leaves = data.draw(leaf_values(len(spec.leaves)))
    assert 0.0 <= utility(spec, leaves) <= 1.0


@FAST
@given(st.lists(st.floats(0, 1), min_size=1, max_size=6), P)
def test_power_mean_lies_between_min_and_max(xs, p):
    spec = fplc.loads(f"fulfillment v[{len(xs)}]\nutility = ∧^{_p(p)}(v)")
    value = float(spec.evaluate({"v": xs})["utility"])
    assert min(xs) - 1e-12 <= value <= max(xs) + 1e-12


@FAST
@given(st.lists(st.floats(0, 1), min_size=2, max_size=5), st.floats(0, 1), P, st.sampled_from(["∧", "∨"]))
def test_monotone_in_every_operand(xs, bump, p, op):
    spec = fplc.loads(f"fulfillment v[{len(xs)}]\nutility = {op}^{_p(p)}(v)")
    raised = list(xs)
    raised[0] = min(1.0, xs[0] + bump)
    low, high = (float(spec.evaluate({"v": v})["utility"]) for v in (xs, raised))
    assert low <= high + 1e-12


@FAST
@given(st.floats(0, 1), st.floats(0, 1), P)
def test_de_morgan(a, b, p):
    text = "fulfillment a, b\nlet lhs = a ∨^{p} b\nlet rhs = ¬(¬a ∧^{p} ¬b)\nutility = lhs ∧ rhs".format(p=_p(p))
    spec = fplc.loads(text)
    result = spec.evaluate({"a": a, "b": b})
    assert math.isclose(float(result["lhs"]), float(result["rhs"]), rel_tol=1e-12, abs_tol=1e-15)


@FAST
@given(st.floats(0, 1), P, st.integers(2, 5))
def test_idempotence(x, p, n):
    spec = fplc.loads(f"fulfillment a\nutility = ∧^{_p(p)}({', '.join(['a'] * n)})")
    assert math.isclose(float(spec.evaluate({"a": x})["utility"]), x, rel_tol=1e-12, abs_tol=1e-15)


@FAST
@given(st.lists(st.floats(0, 1), min_size=2, max_size=5), st.sampled_from([-0.5, -1.0, -2.0, -10.0]))
def test_monotone_in_p(xs, p):
    stricter = fplc.loads(f"fulfillment v[{len(xs)}]\nutility = ∧^{p * 2}(v)")
    looser = fplc.loads(f"fulfillment v[{len(xs)}]\nutility = ∧^{p}(v)")
    assert float(stricter.evaluate({"v": xs})["utility"]) <= float(looser.evaluate({"v": xs})["utility"]) + 1e-12


@FAST
@given(specs())
def test_fmt_is_idempotent_and_preserves_the_tree(text):
    once, _ = format_source(text)
    twice, _ = format_source(once)
    assert once == twice
    ascii_text, _ = format_source(text, ascii=True)
    original = fplc.loads(text)
    for formatted in (once, ascii_text):
        assert fplc.loads(formatted).utility == original.utility
        assert fplc.loads(formatted).lets == original.lets


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(list("ab01.,^-+*/()[]_=#\n ∧∨¬&|!") + ["and ", "or ", "not ", "signal ",
       "fulfillment ", "let ", "utility", " in ", "inf", "pi", "ramp", "[0, 1]", "x"]), max_size=40).map("".join))
def test_random_text_only_ever_raises_spec_error(text):
    try:
        fplc.loads(text)
    except fplc.SpecError as error:
        assert error.errors
        str(error)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=80))
def test_random_bytes_only_ever_raise_spec_error(data):
    try:
        fplc.loads(data.decode("utf-8", errors="replace"))
    except fplc.SpecError as error:
        assert error.errors


def _p(p):
    return "-inf" if p == -math.inf else repr(p)


def test_fmt_keeps_comments_and_aligns_them():
    text = "# title\nfulfillment a,b   # two\n\n\n\nutility=a&^-1  b # the utility\n"
    formatted, _ = format_source(text)
    assert formatted == "# title\nfulfillment a, b  # two\n\nutility = a ∧^-1 b  # the utility\n"
    ascii_text, _ = format_source(text, ascii=True)
    assert "utility = a &^-1 b" in ascii_text


def test_fmt_keeps_grouping_parentheses():
    formatted, _ = format_source("fulfillment a, b, c\nutility = (a ∧ b) ∧ c ∨ not (a)\n")
    assert formatted == "fulfillment a, b, c\nutility = ((a ∧ b) ∧ c) ∨ ¬a\n"
    assert fplc.loads(formatted).utility == fplc.loads("fulfillment a, b, c\nutility = (a ∧ b) ∧ c ∨ not (a)").utility


def test_fmt_real_expressions_round_trip():
    text = "signal x in [-pi, pi]\nfulfillment f = clip(1 - (x - 1) - -x^2 / (2 * (3 - (x + 4)^-1)), 0, 1)\nutility = f\n"
    formatted, _ = format_source(text)
    d1, d2 = Diagnostics(), Diagnostics()
    strip = lambda m: [type(s) for s in m.statements]  # noqa: E731
    assert strip(parse(text, d1)) == strip(parse(formatted, d2))
    x = np.linspace(-3, 3, 11)
    a = fplc.loads(text).evaluate(signals={"x": x})["utility"]
    b = fplc.loads(formatted).evaluate(signals={"x": x})["utility"]
    assert np.array_equal(a, b)
