"""`fplc bound`: the paper's theorem, soundness on random specs, tightness, the inverse, the CLI and docs/bounds.md."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

import fplc
import fplc.bounds
from fplc.bounds import ROUNDING, TOLERANCE, greatest_within, least_reaching, minimum_fulfillment_bound, need, solve_each

import reference
from strategies import specs

FAST = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
P_NEGATIVE = st.one_of(st.sampled_from([-0.5, -1.0, -2.0, -5.0, -10.0]), st.floats(-20.0, -0.05))
P_ANY = st.one_of(P_NEGATIVE, st.sampled_from([0.0, -math.inf]))
LEVEL = st.one_of(st.sampled_from([1.0, 0.9, 0.5, 1e-3]), st.floats(0.01, 1.0))


def _p_text(p: float) -> str:
    return "-inf" if p == -math.inf else repr(p)


def paper_bound(p: float, n: int, y: float) -> float:
    """The theorem's formula as printed: (n(y^p − 1) + 1)^(1/p), naively, for p < 0."""
    return (n * (y**p - 1) + 1) ** (1 / p)


def utility(spec, leaves) -> np.ndarray:
    """The reference interpreter on a batch of leaf vectors (rows in `spec.leaves` order)."""
    x = np.asarray(leaves, dtype=float)
    values = {}
    for name, info in spec.fulfillments.items():
        columns = x[..., info.leaf_start : info.leaf_start + info.count]
        values[name] = columns[..., 0] if info.size is None else columns
    return np.asarray(spec.evaluate(fulfillments=values)["utility"], dtype=float)


# ---------------------------------------------------------------------------------------------- the paper
@FAST
@given(st.data(), P_ANY, st.integers(1, 8))
def test_paper_theorem_every_component_is_above_the_bound(data, p, n):
    f = data.draw(st.lists(st.one_of(st.floats(0.0, 1.0), st.sampled_from([0.0, 1.0])), min_size=n, max_size=n))
    y = reference.power_mean(f, p)
    assert min(f) >= minimum_fulfillment_bound(p, n, y) - 1e-9


@FAST
@given(st.sampled_from([-0.5, -1.0, -2.0, -3.0, -10.0]), st.integers(1, 8), st.floats(0.05, 1.0))
def test_paper_formula_and_its_explicit_minimum(p, n, y):
    bound = minimum_fulfillment_bound(p, n, y)
    assert math.isclose(bound, paper_bound(p, n, y), rel_tol=1e-9)
    # Lemma (explicit minimum): n − 1 ones and the bound give exactly y, so the bound is attained.
    assert math.isclose(reference.power_mean([1.0] * (n - 1) + [bound], p), y, rel_tol=1e-9)


@FAST
@given(st.floats(0.1, 5.0), st.lists(st.floats(0.0, 1.0), min_size=2, max_size=6))
def test_theorem_for_positive_p_needs_the_radicand_read_as_zero(p, f):
    """Outside FPL (p > 0) the theorem holds with a negative radicand read as 0 — and it does go negative."""
    n = len(f)
    y = (sum(x**p for x in f) / n) ** (1 / p)
    radicand = n * (y**p - 1) + 1
    # In powers (x ↦ x^p is increasing for p > 0), so rounding in the radicand is not blown up by the root.
    assert min(f) ** p >= min(radicand, 1.0) - 1e-12
    assert 2 * (0.5**2 - 1) + 1 < 0  # n = 2, p = 2, y = 0.5: no real root at all


def test_theorem_limits_p_zero_and_minus_infinity():
    # p = 0 is outside the printed formula (1/p); its limit is y^n. p = −inf (the minimum) gives y itself.
    assert math.isclose(minimum_fulfillment_bound(0.0, 3, 0.9), 0.9**3, rel_tol=1e-12)
    assert minimum_fulfillment_bound(-math.inf, 3, 0.9) == 0.9
    assert math.isclose(paper_bound(-1e-6, 3, 0.9), 0.9**3, rel_tol=1e-5)
    assert math.isclose(minimum_fulfillment_bound(-500.0, 3, 0.9), 0.9, rel_tol=1e-2)


def test_no_overflow_for_very_negative_p():
    # y^p = 1e350 overflows a double; the log-space closed form does not: (2y^p − 1)^(1/p) ≈ y · 2^(1/p).
    y = 1e-7
    assert math.isclose(minimum_fulfillment_bound(-50.0, 2, y), y * 2 ** (-1 / 50), rel_tol=1e-9)
    b = fplc.loads("fulfillment a, b\nutility = a ∧^-50 b").bound(y)["a"]
    assert math.isclose(b.min, y * 2 ** (-1 / 50), rel_tol=1e-6) and b.tight_min


def test_worked_example_corrected():
    """The paper: n = 2, p = −2, y = 0.9 "guarantees each objective at least 0.38". The formula says 0.8250."""
    exact = (2 * (0.9**-2 - 1) + 1) ** (-1 / 2)
    assert math.isclose(exact, 0.8250286473253902, rel_tol=1e-15)
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-2 b")
    result = spec.bound(0.9)
    for leaf in ("a", "b"):
        assert math.isclose(result[leaf].min, exact, rel_tol=1e-12)
        assert result[leaf].max == 1.0 and result[leaf].tight_min
    assert round(exact, 2) != 0.38
    # 0.38 is what the same formula gives at y = 0.5, not 0.9.
    assert round(paper_bound(-2, 2, 0.5), 2) == 0.38
    # And 0.38 is far from the truth at 0.9: a = 0.5, b = 1 is a mean of 0.63, nowhere near 0.9.
    assert float(utility(spec, [0.5, 1.0])) < 0.9


@FAST
@given(P_ANY, st.lists(st.one_of(st.floats(0.0, 1.0), st.sampled_from([0.0, 1.0, 1e-30])), min_size=1, max_size=7),
       st.one_of(st.floats(0.0, 1.0), st.sampled_from([0.0, 1.0, -math.inf, math.inf])))
def test_all_operands_at_once_match_one_at_a_time(p, values, target):
    """The O(n) prefix/suffix solver agrees with solving for each operand with its siblings listed."""
    for mode, one in (("least", least_reaching), ("greatest", greatest_within)):
        if target == (math.inf if mode == "least" else -math.inf):
            continue  # requirements are lower bounds ≤ 1 (or none, −inf) and upper bounds ≥ 0 (or none, +inf)
        each = solve_each(p, target, values, mode)
        for i, got in enumerate(each):
            want = one(p, target, values[:i] + values[i + 1 :])
            assert got == want or math.isclose(got, want, rel_tol=1e-9), (mode, i, got, want)


# ---------------------------------------------------------------------------------------------- tightness
@FAST
@given(P_ANY, st.integers(1, 7), LEVEL)
def test_single_level_conjunction_is_tight(p, n, y):
    spec = fplc.loads(f"fulfillment v[{n}]\nutility = ∧^{_p_text(p)}(v)")
    result = spec.bound(y)
    expected = minimum_fulfillment_bound(p, n, y)
    if p not in (0.0, -math.inf) and y < 1.0:
        assert math.isclose(expected, paper_bound(p, n, y), rel_tol=1e-9)
    for leaf in spec.leaves:
        b = result[leaf]
        # Proved for utility ≥ y − ROUNDING (floating-point utilities are that exact): a hair below the formula.
        assert math.isclose(b.min, minimum_fulfillment_bound(p, n, y - ROUNDING), rel_tol=1e-12, abs_tol=1e-15)
        assert expected - 1e-12 <= b.min <= expected
        assert b.max == 1.0 and b.tight_min and b.tight_max
        w = [b.witness_min.leaves[name] for name in spec.leaves]
        assert w[spec.leaves.index(leaf)] == b.min
        assert all(v == 1.0 for name, v in zip(spec.leaves, w) if name != leaf)
        assert abs(float(utility(spec, w)) - y) <= 1e-9  # the witness attains utility = y


@FAST
@given(st.sampled_from([0.1, 0.5, 1.0, -0.3, -0.5, -0.9]), st.sampled_from([0.5, 2.0, 3.0]), LEVEL)
def test_offset_and_emphasis_invert_exactly(delta, k, y):
    spec = fplc.loads(f"fulfillment a\nutility = [a^{k}]_{delta}")
    b = spec.bound(y)["a"]
    level = y - ROUNDING
    inner = level * (1 + delta) - delta if delta > 0 else level * (1 + delta)  # the inversion rules
    assert math.isclose(b.min, max(inner, 0.0) ** (1 / k), rel_tol=1e-12, abs_tol=1e-15)
    assert b.tight_min


def test_negation_flips_bounds_and_constants_are_known():
    result = fplc.loads("fulfillment a, b\nutility = ¬a ∧^-inf b").bound(0.7)
    assert math.isclose(result["a"].max, 0.3, rel_tol=1e-12) and result["a"].min == 0.0
    assert math.isclose(result["b"].min, 0.7, abs_tol=2 * ROUNDING)
    # A constant operand is a known value: a ∧^-1 0.95 ≥ 0.9 needs more from a than a ∧^-1 1 would.
    with_const = fplc.loads("fulfillment a\nutility = a ∧^-1 0.95").bound(0.9)["a"]
    assert math.isclose(with_const.min, 1 / (2 / 0.9 - 1 / 0.95), rel_tol=1e-12) and with_const.tight_min
    assert with_const.min > minimum_fulfillment_bound(-1.0, 2, 0.9)
    # ∨ with an operand that cannot reach 1 still pins the other one down.
    alone = fplc.loads("fulfillment a\nutility = a ∨^-1 0.2").bound(0.9)["a"]
    assert alone.min > 0.9 and alone.tight_min


def test_disjunction_gives_a_disjunctive_guarantee():
    result = fplc.loads("fulfillment a, b, c\nutility = c ∧^-1 (a ∨ b)").bound(0.9)
    assert result["a"].min == 0.0 and result["b"].min == 0.0
    (g,) = result.guarantees
    assert g.operands == ("a", "b") and g.relation == "≥"
    assert math.isclose(g.value, minimum_fulfillment_bound(-1.0, 2, 0.9), rel_tol=1e-12)
    assert [dict(b) for b in g.branches] == [{"a": (g.value, 1.0)}, {"b": (g.value, 1.0)}]
    # The guarantee is true: whichever of a, b is larger reaches g.value on every input that reaches 0.9.
    spec = fplc.loads("fulfillment a, b, c\nutility = c ∧^-1 (a ∨ b)")
    x = np.random.default_rng(0).random((20000, 3)) ** 0.1
    good = x[utility(spec, x) >= 0.9]
    assert len(good) > 100 and (np.maximum(good[:, 0], good[:, 1]) >= g.value - 1e-9).all()


def test_repeated_leaf_takes_the_tightest_bound():
    # Through `a ∧^-1 a` alone the rules give (2(1/0.9 − 1) + 1)^−1 < 0.9; a ∧ a = a, so the truth is 0.9.
    result = fplc.loads("fulfillment a\nutility = a ∧^-1 a").bound(0.9)["a"]
    assert math.isclose(result.min, 0.9, rel_tol=1e-9) and result.tight_min
    assert result.rule_min <= result.min


def test_let_intervals_are_reported():
    spec = fplc.loads("fulfillment a, b, c\nlet both = a ∧^-2 b\nutility = both ∧^-inf c")
    result = spec.bound(0.9)
    low, high = result.nodes["both"]
    assert math.isclose(low, 0.9, abs_tol=2 * ROUNDING) and high == 1.0
    assert math.isclose(result["a"].min, minimum_fulfillment_bound(-2.0, 2, 0.9), rel_tol=1e-12)


def test_domain_limits_leaves_like_a_known_sibling():
    # A leaf that can only reach 0.95 acts as the constant 0.95 would for its sibling's lower bound.
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-1 b")
    result = fplc.bounds.analyse(spec, 0.9, domain={"b": (0.0, 0.95)})
    assert math.isclose(result["a"].min, 1 / (2 / 0.9 - 1 / 0.95), rel_tol=1e-12) and result["a"].tight_min
    assert result["b"].max == 0.95
    with pytest.raises(ValueError):
        fplc.bounds.analyse(spec, 0.9, domain={"zz": (0.0, 1.0)})


def test_infeasible_level():
    result = fplc.loads("fulfillment a\nutility = a ∧^-inf 0.5").bound(0.6)
    assert not result.feasible and result.max_utility == 0.5
    assert result.to_json()["leaves"] == {"a": {"min": None, "max": None}}


def test_mixed_polarity_is_sound_and_flagged():
    """a ∧ ¬a ∧ b (p = 0): a(1 − a) ≤ 1/4, so b ≥ 4y³ exactly. The search may stop short; the flag says so."""
    spec = fplc.loads("fulfillment a, b\nutility = a ∧ ¬a ∧ b")
    for y in (0.3, 0.45, 0.5):
        b = spec.bound(y)["b"]
        truth = 4 * y**3
        assert b.min <= truth + 1e-12
        if b.tight_min:
            assert abs(b.min - truth) <= 1e-6
        else:
            assert b.witness_min.utility < y - TOLERANCE
        a = spec.bound(y)["a"]  # a alone: the 1-D search is exact, (1 − √(1 − 4y³/b))/2 with b = 1
        assert math.isclose(a.min, (1 - math.sqrt(1 - 4 * y**3)) / 2, rel_tol=1e-9) and a.tight_min


# ---------------------------------------------------------------------------------------------- soundness
def _probes(spec, result, rng, count=200):
    """Inputs that try hard to break a bound: witnesses, points just outside each bound, near-best points."""
    n = len(spec.leaves)
    rows = [rng.random((count // 4, n)), 1.0 - rng.random((count // 2, n)) ** 4 * rng.choice([1e-3, 0.1, 0.5])]
    rows.append(rng.integers(0, 2, size=(count // 4, n)).astype(float))
    if result.feasible:
        for i, leaf in enumerate(spec.leaves):
            b = result[leaf]
            for side, w in (("min", b.witness_min), ("max", b.witness_max)):
                x = np.array([w.leaves[name] for name in spec.leaves])
                rows.append(x[None])
                for eps in (1e-7, 1e-3, 3e-2):
                    probe = x.copy()
                    probe[i] = b.min - eps if side == "min" else b.max + eps
                    rows.append(probe[None])
    return np.clip(np.concatenate(rows), 0.0, 1.0)


@FAST
@given(specs(max_leaves=4), LEVEL, st.integers(0, 2**32 - 1))
def test_soundness_on_random_specs(text, y, seed):
    spec = fplc.loads(text)
    result = spec.bound(y)
    x = _probes(spec, result, np.random.default_rng(seed))
    feasible = utility(spec, x) >= y
    if not result.feasible:
        assert not feasible.any()
        return
    lo = np.array([result[leaf].min for leaf in spec.leaves])
    hi = np.array([result[leaf].max for leaf in spec.leaves])
    good = x[feasible]
    assert (good >= lo - TOLERANCE).all() and (good <= hi + TOLERANCE).all(), (text, y)


@FAST
@given(specs(max_leaves=4), LEVEL)
def test_tight_flags_are_certified_by_the_reference_evaluator(text, y):
    spec = fplc.loads(text)
    result = spec.bound(y)
    assume(result.feasible)
    for leaf in spec.leaves:
        b = result[leaf]
        for bound, w, tight in ((b.min, b.witness_min, b.tight_min), (b.max, b.witness_max, b.tight_max)):
            x = [w.leaves[name] for name in spec.leaves]
            u = float(utility(spec, x))
            assert math.isclose(u, w.utility, abs_tol=1e-12)
            if tight:  # an input within 1e-9 of the bound that reaches y: no better bound exists
                assert u >= y - TOLERANCE and abs(w.leaves[leaf] - bound) <= 1e-9
            else:
                assert u < y - TOLERANCE


@FAST
@given(specs(max_leaves=4), LEVEL)
def test_with_no_leaf_used_both_ways_every_bound_is_tight(text, y):
    """The utility is then monotone in every leaf, so propagation is exact: every witness attains its bound."""
    from fplc.bounds import leaf_polarities

    spec = fplc.loads(text)
    assume(all(len(signs) < 2 for signs in leaf_polarities(spec)))
    result = spec.bound(y)
    assume(result.feasible)
    assert result.tight


@FAST
@given(specs(max_leaves=3), LEVEL)
def test_bounds_shrink_as_the_level_rises(text, y):
    spec = fplc.loads(text)
    low, high = spec.bound(y * 0.9), spec.bound(y)
    assume(high.feasible)
    for leaf in spec.leaves:
        assert low[leaf].min <= high[leaf].min + 1e-9 and low[leaf].max >= high[leaf].max - 1e-9


# ---------------------------------------------------------------------------------------------- need
@FAST
@given(P_ANY, st.integers(1, 5), st.floats(0.01, 0.99))
def test_need_inverts_the_bound_exactly(p, n, value):
    spec = fplc.loads(f"fulfillment v[{n}]\nutility = ∧^{_p_text(p)}(v)")
    answer = need(spec, "v[0]", value)
    assert answer.method == "exact"
    # The witness with v[0] = value and the others at 1 is the inverse: M_p(value, 1, …, 1).
    # (plus the bounds' rounding margin, so that the forward analysis shows it too).
    assert math.isclose(answer.y, reference.power_mean([value] + [1.0] * (n - 1), p) + ROUNDING, rel_tol=1e-12)
    assert spec.bound(answer.y)["v[0]"].min >= value - 1e-9
    if answer.y > 1e-6:
        assert spec.bound(answer.y * (1 - 1e-6))["v[0]"].min < value


@FAST
@given(specs(max_leaves=3), st.floats(0.05, 0.95), st.sampled_from(["≥", "≤"]), st.integers(0, 2**32 - 1))
@example("fulfillment f0\nutility = ((f0) ∧^-1 ((f0)^3))^2\n", 0.0625, "≥", 0)  # a draw: y = 2.4e-7, see below
@example("fulfillment f0\nutility = (([f0]_0.1) ∧^-1 ((f0)^3))^2\n", 0.0625, "≥", 0)  # flatter still: see below
def test_need_is_consistent_with_the_forward_analysis(text, value, relation, seed):
    spec = fplc.loads(text)
    leaf = spec.leaves[0]
    answer = need(spec, leaf, value, relation)
    holds = (lambda b: b >= value - 1e-9) if relation == "≥" else (lambda b: b <= value + 1e-9)
    side = (lambda r: r[leaf].min) if relation == "≥" else (lambda r: r[leaf].max)
    if answer.y is None:
        assert answer.method == "impossible"
        top = spec.bound(min(1.0, spec.bound(1e-9).max_utility)) if spec.bound(1e-9).max_utility > 0 else None
        assert top is None or not top.feasible or not holds(side(top))
        return
    if answer.method == "trivial":
        return
    if answer.method in ("exact", "top") and not answer.strict:
        at = spec.bound(answer.y)
        if at.max_utility - answer.y < 1e-9:
            # y within 1e-9 of the spec's maximum utility: there the inversion is ill-conditioned (part = 1 ∧^-10 f0
            # ∧^-10 0.25³ with f0 ≥ 0.125 gave y 1.6e-12 below the top and f0 ≥ 0.12499997 back), so the forward
            # bound agrees to 1e-6 rather than 1e-9.
            assert at.feasible
            assert side(at) >= value - 1e-6 if relation == "≥" else side(at) <= value + 1e-6
        else:
            assert at.feasible
            if not holds(side(at)):
                # Where the utility is flat in the leaf the two agree in utility, not in the leaf: the forward
                # analysis stops refining once its witness is within 1e-9 of y in utility, and at y = 2.4e-7 of
                # ((f0) ∧^-1 ((f0)^3))^2 (u ≈ 4·f0^6) that left f0 ≥ 0.0624999956 for 0.0625; with [f0]_0.1 in
                # place of f0 (slope du/df0 ≈ 2.3e-5 there) f0 ≥ 0.06247 (a fresh draw). Its witness, the input with
                # the leaf at that bound, must then reach y to 1e-9, and the same input with the leaf at `value`
                # must score within that 1e-9 of it (both evaluated independently): a leaf gap the utility's
                # tolerance explains, however flat the utility.
                b = at[leaf]
                witness = b.witness_min if relation == "≥" else b.witness_max
                reached = float(spec.evaluate(fulfillments=dict(witness.leaves))["utility"])
                at_value = float(spec.evaluate(fulfillments={**dict(witness.leaves), leaf: value})["utility"])
                assert reached >= answer.y - 1e-9, (side(at), reached, answer.y)
                assert abs(side(at) - value) <= 1e-6 or abs(at_value - reached) <= 1e-9 + 1e-12, (
                    side(at), value, reached, at_value)
        if answer.method == "exact" and answer.y > 2e-6:
            below = spec.bound(answer.y - 1e-6)
            assert not below.feasible or not holds(side(below))  # and no smaller level does
    # Whatever the method: no input that violates the requirement reaches above y.
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.random((400, len(spec.leaves))), rng.integers(0, 2, (50, len(spec.leaves)))])
    column = spec.leaves.index(leaf)
    x[:, column] = rng.uniform(0, value - 1e-9, len(x)) if relation == "≥" else rng.uniform(value + 1e-9, 1, len(x))
    assert (utility(spec, x) <= answer.y + 1e-12).all()


def test_need_cases():
    spec = fplc.loads("fulfillment a, b, c\nutility = c ∧^-1 (a ∨ b)")
    assert need(spec, "a", 0.5).y is None  # a can stay at 0 whatever the level: b covers the ∨
    assert need(spec, "c", 0.0).method == "trivial"
    # Here b may not cover the ∨ alone: [¬b]_-0.5 drops below 1 once b > 0.5. With a = 0.5 the best is b = 0.5:
    # M_-1(1, 1 − √(0.5 · 0.5), 1) = 0.75. b is used both ways: a branch and bound, rounded up.
    spec = fplc.loads("fulfillment a, b, c\nutility = c ∧^-1 (a ∨ b) ∧^-1 [¬b]_-0.5")
    answer = need(spec, "a", 0.5)
    assert answer.method == "search" and 0.75 <= answer.y <= 0.75 + 1e-4 and answer.gap <= 1e-4
    saturated = fplc.loads("fulfillment a\nutility = [a]_-0.5")
    assert need(saturated, "a", 0.7).y is None  # [a]_-0.5 is 1 from a = 0.5 on: no level asks for more
    assert need(saturated, "a", 0.5).y == 1.0 and need(saturated, "a", 0.5).method == "top"
    assert math.isclose(need(saturated, "a", 0.4).y, 0.8, rel_tol=1e-12)
    mixed = fplc.loads("fulfillment a\nutility = a ∧^-1 ¬a")
    answer = need(mixed, "a", 0.3)
    assert answer.method == "search" and 0.42 - 1e-12 <= answer.y <= 0.42 + 1e-8  # M_-1(0.3, 0.7) = 0.42
    # Flat in a: a ∈ [0.5, 0.79] all give 0.5, so only utility > 0.5 forces a ≥ 0.6 (then a³ > 0.5).
    flat = need(fplc.loads("fulfillment a\nutility = (a ∧^-inf 0.5) ∨^-inf a^3"), "a", 0.6)
    assert math.isclose(flat.y, 0.5, abs_tol=2 * ROUNDING) and flat.strict
    negated = need(fplc.loads("fulfillment a, b\nutility = ¬a ∧ b"), "a", 0.2, "≤")
    assert math.isclose(negated.y, math.sqrt(0.8), rel_tol=1e-12) and negated.method == "exact"


# ---------------------------------------------------------------------------------------------- API shape
def test_result_is_typed_and_frozen():
    result = fplc.loads("fulfillment a, b\nutility = a ∧^-2 b").bound(0.9)
    with pytest.raises(Exception):
        result.y = 0.5
    with pytest.raises(Exception):
        result["a"].min = 0.0
    payload = result.to_json()
    assert list(payload)[:3] == ["y", "leaves", "guarantees"]
    assert set(payload["leaves"]["a"]) >= {"min", "max"}
    json.dumps(result.to_json(witnesses=True))
    with pytest.raises(ValueError):
        fplc.loads("fulfillment a\nutility = a").bound(0.0)


# ---------------------------------------------------------------------------------------------- CLI
def fplc_cli(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "fplc", "bound", *args], capture_output=True, text=True,
                          input=stdin)


@pytest.fixture
def two_leaves(tmp_path):
    path = tmp_path / "spec.fpl"
    path.write_text("fulfillment a, b\nutility = a ∧^-2 b\n")
    return path


def test_cli_text_and_json(two_leaves):
    run = fplc_cli(str(two_leaves), "--y", "0.9")
    assert run.returncode == 0, run.stderr
    assert run.stdout == "if utility ≥ 0.9 then:\n  a ≥ 0.82\n  b ≥ 0.82\n"  # 0.8250… rounded down stays true
    run = fplc_cli(str(two_leaves), "--y", "0.9", "--json")
    payload = json.loads(run.stdout)
    assert list(payload)[:3] == ["y", "leaves", "guarantees"] and payload["y"] == 0.9
    assert payload["leaves"]["a"]["min"] == pytest.approx(0.8250286473253902, rel=1e-12)
    assert payload["leaves"]["a"]["max"] == 1.0


def test_cli_explain_and_need(two_leaves):
    run = fplc_cli(str(two_leaves), "--y", "0.9", "--explain")
    assert run.returncode == 0 and "a = 0.8250 (others 1) → utility 0.900000  (tight: attained)" in run.stdout
    run = fplc_cli(str(two_leaves), "--need", "a=0.8250286473253902", "--json")
    (answer,) = json.loads(run.stdout)["need"]
    assert answer["method"] == "exact" and answer["y"] == pytest.approx(0.9, rel=1e-12)
    run = fplc_cli(str(two_leaves), "--need", "a>=0.5")
    assert run.returncode == 0 and run.stdout.startswith("a ≥ 0.5 needs utility ≥ ")


def test_cli_starts_from_the_proven_ranges_of_defined_fulfillments(tmp_path):
    # effort = 1 - 0.5·action² is proved to lie in [0.5, 1]: the utility level alone only gives 0.05.
    path = tmp_path / "spec.fpl"
    path.write_text("signal action in [-1, 1]\nsignal v in [0, 2]\nfulfillment effort = 1 - 0.5 * action^2\n"
                    "fulfillment forward = ramp(v, 0, 2)\nutility = forward ∧^-1 effort\n")
    spec = fplc.load(path)
    assert fplc.bounds.proven_domain(spec) == {"effort": (0.5, 1.0)}
    run = fplc_cli(str(path), "--y", "0.5")
    assert run.returncode == 0, run.stderr
    with_domain = fplc.bounds.analyse(spec, 0.5, domain={"effort": (0.5, 1.0)})
    assert with_domain["effort"].min == 0.5 and with_domain["effort"].tight_min
    assert run.stdout == ("if utility ≥ 0.5 then:\n  effort ≥ 0.50\n  forward ≥ 0.33\n")
    payload = json.loads(fplc_cli(str(path), "--y", "0.5", "--json").stdout)
    assert payload["leaves"]["effort"]["min"] == 0.5
    assert payload["leaves"]["forward"]["min"] == pytest.approx(with_domain["forward"].min, rel=1e-12)
    # --no-domain: every leaf over [0, 1], the numbers of spec.bound(y)
    run = fplc_cli(str(path), "--y", "0.5", "--no-domain")
    assert run.stdout == "if utility ≥ 0.5 then:\n  effort ≥ 0.33\n  forward ≥ 0.33\n"
    payload = json.loads(fplc_cli(str(path), "--y", "0.5", "--json", "--no-domain").stdout)
    assert payload == json.loads(json.dumps(spec.bound(0.5).to_json()))
    explained = fplc_cli(str(path), "--y", "0.5", "--explain").stdout
    assert "effort ≥ 0.500000: effort = 0.5000 (others 1)" in explained
    assert "(tight: attained; from the definition: effort ∈ [0.5, 1])" in explained
    assert "from the definition" not in fplc_cli(str(path), "--y", "0.5", "--explain", "--no-domain").stdout
    # --need asks within the same ranges: effort ≥ 0.5 holds at every level
    assert fplc_cli(str(path), "--need", "effort=0.5").stdout == "effort ≥ 0.5: holds at every utility level\n"
    assert "needs utility ≥" in fplc_cli(str(path), "--need", "effort=0.5", "--no-domain").stdout


def test_cli_leaves_out_definition_ranges_that_round_to_nothing(tmp_path):
    # near = exp(-20·d) is proved ≥ 2e-9 and nothing more: "near ≥ 0.00" would be a line that says nothing.
    path = tmp_path / "spec.fpl"
    path.write_text("signal d in [0, 1]\nfulfillment near = exp(-20 * d)\nfulfillment b\nutility = near ∨ b\n")
    spec = fplc.load(path)
    assert 0.0 < fplc.bounds.proven_domain(spec)["near"][0] < 1e-8
    run = fplc_cli(str(path), "--y", "0.5", "--explain")
    assert run.returncode == 0, run.stderr
    assert "near ≥" not in run.stdout and "near: no bound" in run.stdout


@pytest.mark.parametrize(
    "args,message",
    [
        (["--y", "0"], "--y must lie in (0, 1]"),
        (["--y", "1.5"], "--y must lie in (0, 1]"),
        (["--y", "nan"], "--y must lie in (0, 1]"),
        (["--need", "a"], "--need expects NAME=VALUE"),
        (["--need", "a=x"], "is not a number"),
        (["--need", "a=2"], "lies in [0, 1]"),
        (["--need", "zz=0.5"], "has no fulfillment `zz`"),
        ([], "give a utility level"),
    ],
)
def test_cli_usage_errors_exit_2(two_leaves, args, message):
    run = fplc_cli(str(two_leaves), *args)
    assert run.returncode == 2 and message in run.stderr and "Traceback" not in run.stderr


def test_cli_spec_errors_exit_1(tmp_path):
    bad = tmp_path / "bad.fpl"
    bad.write_text("fulfillment a, b\nutility = a ∧^2 b\n")
    run = fplc_cli(str(bad), "--y", "0.9")
    assert run.returncode == 1 and "conjunction needs p ≤ 0" in run.stderr
    assert fplc_cli(str(tmp_path / "missing.fpl"), "--y", "0.9").returncode == 2


SHIPPED = sorted(Path("specs").glob("*.fpl")) + sorted(Path("examples").glob("**/*.fpl"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_spec(path):
    spec = fplc.load(path)
    result = spec.bound(0.9)
    run = fplc_cli(str(path), "--y", "0.9", "--json")
    assert run.returncode == 0, run.stderr
    assert set(json.loads(run.stdout)["leaves"]) == set(spec.leaves)
    if result.feasible:
        x = np.array([[result[leaf].witness_min.leaves[name] for name in spec.leaves] for leaf in spec.leaves])
        assert (utility(spec, x) >= 0.9 - TOLERANCE).all() or not result.tight


# ---------------------------------------------------------------------------------------------- docs/bounds.md
DOC = Path("docs/bounds.md")


def test_docs_console_examples_are_real_output():
    page = DOC.read_text(encoding="utf-8")
    examples = re.findall(r"```console\n\$ fplc bound ([^\n]*)\n(.*?)```", page, re.S)
    assert len(examples) >= 3
    for args, shown in examples:
        run = subprocess.run([sys.executable, "-m", "fplc", "bound", *args.split()], capture_output=True, text=True)
        assert run.returncode == 0, (args, run.stderr)
        assert run.stdout == shown, args


def test_docs_numbers_are_computed():
    """Every number docs/bounds.md states in its prose, recomputed (the console blocks are run above)."""
    page = DOC.read_text(encoding="utf-8")
    inner = 1 / (2 / 0.9 - 1)
    lander = 1 / (5 / 0.9 - 4)
    claims = [
        ("(2(0.9^-2 − 1) + 1)^(-1/2) = 0.8250286", paper_bound(-2, 2, 0.9)),
        ("(2(0.5^-2 − 1) + 1)^(-1/2) = 0.3779645", paper_bound(-2, 2, 0.5)),
        ("M_-2(0.38, 1) = 0.5024", reference.power_mean([0.38, 1.0], -2)),
        ("4y³ = 0.5", 4 * 0.5**3),
        ("0.52 · 2.5 = 1.3", 0.52 * 2.5),
        ("√0.8 = 0.8944", math.sqrt(0.8)),
        ("1/(2/0.9 − 1) = 0.8182", inner),
        ("1/(4/(1/(2/0.9 − 1)) − 3) = 0.5294", 1 / (4 / inner - 3)),
        ("1/(3/(1/(2/0.9 − 1)) − 2) = 0.6000", 1 / (3 / inner - 2)),
        ("1/(7/0.9 − 6) = 0.5625", 1 / (7 / 0.9 - 6)),
        ("1/(5/0.9 − 4) = 0.6429", lander),
        ("1.1/(5/0.9 − 4) − 0.1 = 0.6071", 1.1 * lander - 0.1),
        ("1.5/(5/0.9 − 4) − 0.5 = 0.4643", 1.5 * lander - 0.5),
    ]
    for text, value in claims:
        assert text in page, text
        shown = text.rsplit("= ", 1)[1]
        assert f"{value:.{len(shown.split('.')[1])}f}" == shown, (text, value)
    # The prose's other claims about those numbers.
    assert "2(0.25 − 1) + 1 < 0" in page and 2 * (0.25 - 1) + 1 < 0
    assert "needs a ≥ 1/(2/0.9 − 1/0.95)" in page
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-2 b")
    drift = paper_bound(-2, 2, 0.9) - spec.bound(0.9)["a"].min
    assert "differs from the formula in the 14th digit" in page and 1e-14 <= drift < 1e-13
    for leaf, value in (("speed[0]", 0.5294), ("effort[0]", 0.6)):  # the hopper numbers are the analysis's
        assert round(fplc.load("specs/hopper.fpl").bound(0.9)[leaf].min, 4) == value


def test_docs_python_examples():
    import doctest

    failures, tried = doctest.testfile(str(DOC.resolve()), module_relative=False, globs={"fplc": fplc},
                                       optionflags=doctest.ELLIPSIS)
    assert tried >= 3 and failures == 0


def test_docs_quote_the_committed_benchmark():
    page = DOC.read_text(encoding="utf-8")
    result = json.loads(Path("benchmarks/results/bound_soundness.json").read_text())
    assert result["violations"] == 0 and result["feasible_cases"] >= 10**5
    quoted = (f"{result['cases']} cases, {result['feasible_cases']} of them with utility ≥ y,\n  "
              f"{result['violations']} violations; of {result['bounds']['total']} bounds, {result['bounds']['tight']} "
              f"tight")
    assert quoted in page and f"and {result['bounds']['conservative']}\n  conservative" in page
    assert "the specs with leaves used both ways" in page
    assert result["bounds"]["conservative_with_no_leaf_used_both_ways"] == 0
