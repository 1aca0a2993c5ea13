"""The language as issue 2 and docs/language.md describe it: syntax, semantics, the API."""

import math

import numpy as np
import pytest

import fplc
from fplc import ir

import reference

HOPPER_LIKE = """
signal body_vel[4] in [-10, 10]
signal action[3] in [-1, 1]
fulfillment speed[4] = ramp(body_vel, 0, 2)
fulfillment effort[3] = 1 - abs(action)
utility = ∧^-1(speed) ∧^-1 ∧^-1(effort)
"""

ISSUE_EXAMPLE = """
# pendulum.fpl — swing up and stay upright, with little torque
signal theta in [-pi, pi]          # a real input provided by the environment, with its range
signal torque in [-2, 2]
signal joint_vel[3] in [-10, 10]   # a vector signal of length 3

fulfillment angle = 1 - abs(theta) / pi       # a real expression that must lie in [0,1]
fulfillment actuation = 1 - abs(torque) / 2
fulfillment speed[3] = ramp(joint_vel, 0, 2)  # elementwise: a vector of 3 fulfillments
fulfillment a, b                               # fulfillments supplied directly by the caller (no definition)
fulfillment w[2]                               # a caller-supplied vector of 2 fulfillments

let balance = angle ∧^-1 actuation             # a named sub-formula (optional)
utility = balance^2 ∧^0 ∧^-1(speed)            # exactly one utility per file
"""


def test_issue_example_parses_with_leaves_in_order():
    spec = fplc.loads(ISSUE_EXAMPLE, name="example.fpl")
    assert spec.leaves == ("angle", "actuation", "speed[0]", "speed[1]", "speed[2]", "a", "b", "w[0]", "w[1]")
    assert spec.signals["joint_vel"].shape == (3,)
    assert spec.signals["theta"].lo == pytest.approx(-math.pi)
    assert set(spec.lets) == {"balance"}
    # unused caller-supplied fulfillments are warnings, not errors
    assert {d.code for d in spec.warnings} == {"FPL201"}


def test_issue_example_semantics():
    spec = fplc.loads(ISSUE_EXAMPLE)
    signals = {"theta": 0.5, "torque": 1.0, "joint_vel": [0.5, 1.0, 3.0]}
    result = spec.evaluate(fulfillments={"a": 0.1, "b": 0.2, "w": [0.3, 0.4]}, signals=signals)
    angle, actuation = 1 - 0.5 / math.pi, 0.5
    balance = 2 / (1 / angle + 1 / actuation)
    speed = [0.25, 0.5, 1.0]
    speed_mean = 3 / sum(1 / s for s in speed)
    expected = math.sqrt(balance**2 * speed_mean)
    assert float(result["balance"]) == pytest.approx(balance, rel=1e-12)
    assert float(result["utility"]) == pytest.approx(expected, rel=1e-12)


def test_pendulum_eval_value_from_issue():
    spec = fplc.load("specs/pendulum.fpl")
    utility = float(spec.evaluate({"angle": 0.9, "actuation": 0.5})["utility"])
    assert utility == pytest.approx(math.sqrt(0.81 * 0.5), rel=1e-12)
    assert f"{utility:.7f}" == "0.6363961"


def test_hopper_like_summary_line():
    from fplc.cli.check import summary

    spec = fplc.loads(HOPPER_LIKE, name="specs/hopper.fpl")
    assert summary(spec)["text"] == (
        "specs/hopper.fpl: ok — 7 fulfillments (speed[4], effort[3]), 2 signals, utility ∧^-1 of 2 terms"
    )


@pytest.mark.parametrize("op", ["∧", "&", "and"])
@pytest.mark.parametrize("neg", ["¬", "!", "not "])
def test_every_spelling_means_the_same(op, neg):
    text = f"fulfillment a, b, c\nutility = {neg}a {op}^-1 b {op}^-1 c"
    spec = fplc.loads(text)
    assert spec.utility == ir.Mean("and", -1.0, (ir.Not(ir.Leaf(0, "a")), ir.Leaf(1, "b"), ir.Leaf(2, "c")))


@pytest.mark.parametrize("op", ["∨", "|", "or"])
def test_disjunction_spellings_and_calls(op):
    chain = fplc.loads(f"fulfillment a, b\nutility = a {op}^-2 b").utility
    call = fplc.loads(f"fulfillment a, b\nutility = {op}^-2(a, b)").utility
    assert chain == call == ir.Mean("or", -2.0, (ir.Leaf(0, "a"), ir.Leaf(1, "b")))


def test_precedence_tightest_first():
    # emphasis > negation > conjunction > disjunction
    spec = fplc.loads("fulfillment a, b, c\nutility = ¬a^2 ∧ b ∨ c")
    a, b, c = (ir.Leaf(i, n) for i, n in enumerate("abc"))
    assert spec.utility == ir.Mean("or", 0.0, (ir.Mean("and", 0.0, (ir.Not(ir.Emphasis(a, 2.0)), b)), c))


def test_chain_is_one_nary_mean_not_nested():
    spec = fplc.loads("fulfillment a, b, c\nutility = a ∧ b ∧ c")
    assert spec.utility == ir.Mean("and", 0.0, tuple(ir.Leaf(i, n) for i, n in enumerate("abc")))
    value = float(spec.evaluate({"a": 0.2, "b": 0.5, "c": 0.9})["utility"])
    assert value == pytest.approx((0.2 * 0.5 * 0.9) ** (1 / 3), rel=1e-12)


def test_parentheses_group_power_means():
    spec = fplc.loads("fulfillment a, b, c\nutility = (a ∧^0 b) ∧^-1 c")
    inner = ir.Mean("and", 0.0, (ir.Leaf(0, "a"), ir.Leaf(1, "b")))
    assert spec.utility == ir.Mean("and", -1.0, (inner, ir.Leaf(2, "c")))


def test_vector_arguments_are_flattened_into_calls():
    spec = fplc.loads("fulfillment v[3], a\nutility = ∧^-inf(v, a)")
    assert [o.name for o in spec.utility.operands] == ["v[0]", "v[1]", "v[2]", "a"]
    assert float(spec.evaluate({"v": [0.3, 0.2, 0.9], "a": 0.5})["utility"]) == pytest.approx(0.2)


def test_offsets_and_emphasis():
    spec = fplc.loads("fulfillment a, b\nlet hi = [a]_0.5\nlet lo = [b]_-0.5\nutility = hi ∧ lo^3")
    r = spec.evaluate({"a": 0.2, "b": 0.25})
    assert float(r["hi"]) == pytest.approx((0.2 + 0.5) / 1.5)
    assert float(r["lo"]) == pytest.approx(0.25 / 0.5)
    assert float(spec.evaluate({"a": 0.2, "b": 0.9})["lo"]) == 1.0  # clamped: 0.9 / 0.5 would be 1.8


def test_constants_pi_e_and_functions():
    text = """
signal x in [0, 4]
signal v[2] in [-3, 4]
fulfillment f1 = bump(x, 2, 1)
fulfillment f2 = ramp(x, 4, 0)
fulfillment f3 = clip(norm(v) / 5, 0, 1)
fulfillment f4 = (tanh(x) + 1) / 2
fulfillment f5 = exp(-x) * 0.5 + sin(x)^2 / 4 + cos(x)^2 / 4
fulfillment f6 = min(sqrt(x) / 2, 1)
fulfillment f7 = mean(ramp(v, -3, 4))
fulfillment f8 = (atan2(x, 1) + pi) / (2 * pi)
fulfillment f9 = log(x + e) / log(4 + e)
fulfillment f10 = max(v) / 8 + 0.5
utility = ∧(f1, f2, f3, f4, f5, f6, f7, f8, f9, f10)
"""
    spec = fplc.loads(text)
    x, v = 1.5, np.array([-1.0, 2.0])
    r = spec.evaluate(signals={"x": x, "v": v})["fulfillments"]
    expected = {
        "f1": math.exp(-((x - 2) ** 2)),
        "f2": (x - 4) / (0 - 4),
        "f3": math.hypot(*v) / 5,
        "f4": (math.tanh(x) + 1) / 2,
        "f5": math.exp(-x) * 0.5 + math.sin(x) ** 2 / 4 + math.cos(x) ** 2 / 4,
        "f6": math.sqrt(x) / 2,
        "f7": ((v + 3) / 7).mean(),
        "f8": (math.atan2(x, 1) + math.pi) / (2 * math.pi),
        "f9": math.log(x + math.e) / math.log(4 + math.e),
        "f10": 2.0 / 8 + 0.5,
    }
    for name, value in expected.items():
        assert float(r[name]) == pytest.approx(value, rel=1e-12), name


def test_scalar_broadcasts_into_vector_fulfillment():
    spec = fplc.loads("signal x in [0, 1]\nsignal v[3] in [0, 1]\nfulfillment f[3] = v * x\nutility = ∧(f)")
    r = spec.evaluate(signals={"x": 0.5, "v": [0.2, 0.4, 1.0]})["fulfillments"]
    assert [float(r[f"f[{i}]"]) for i in range(3)] == pytest.approx([0.1, 0.2, 0.5])


def test_batched_evaluation_matches_reference():
    spec = fplc.loads(ISSUE_EXAMPLE)
    rng = np.random.default_rng(0)
    batch = {"theta": rng.uniform(-3, 3, 7), "torque": rng.uniform(-2, 2, 7), "joint_vel": rng.uniform(-10, 10, (7, 3))}
    given = {"a": rng.uniform(0, 1, 7), "b": rng.uniform(0, 1, 7), "w": rng.uniform(0, 1, (7, 2))}
    result = spec.evaluate(fulfillments=given, signals=batch)
    assert result["utility"].shape == (7,)
    for row in range(7):
        leaves = [float(result["fulfillments"][leaf][row]) for leaf in spec.leaves]
        assert float(result["utility"][row]) == pytest.approx(reference.utility(spec, leaves), rel=1e-12, abs=1e-15)


def test_zero_is_exact_for_every_p():
    for p in ["0", "-1", "-0.5", "-50", "-inf"]:
        spec = fplc.loads(f"fulfillment a, b\nutility = a ∧^{p} b")
        assert float(spec.evaluate({"a": 0.0, "b": 1.0})["utility"]) == 0.0


def test_extreme_p_does_not_overflow():
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-50 b")
    value = float(spec.evaluate({"a": 1e-30, "b": 1e-29})["utility"])
    assert math.isfinite(value) and 1e-30 <= value <= 1e-29


def test_load_raises_spec_error_with_diagnostics(tmp_path):
    path = tmp_path / "broken.fpl"
    path.write_text("fulfillment a, b\nutility = a ∧^2 b\n")
    with pytest.raises(fplc.SpecError) as caught:
        fplc.load(path)
    (diagnostic,) = caught.value.errors
    assert (diagnostic.code, diagnostic.span.line, diagnostic.span.column) == ("FPL100", 2, 13)
    assert str(caught.value).splitlines() == [
        f"{path}:2:13: error: conjunction needs p ≤ 0, found p = 2",
        "  2 | utility = a ∧^2 b",
        "    |             ^^^ a positive p makes ∧ optimistic (an OR); use ∨, or p ≤ 0",
        "  hint: p = 0 is the geometric mean, p = -1 harmonic, `∧^-inf` the minimum",
    ]


def test_all_errors_in_a_file_are_reported():
    text = "fulfillment a\nutility = a ∧^2 b\nlet x = [a]_-1\nutility = a\nsignal s in [1, 0]\n"
    spec, diagnostics = fplc.check_text(text)
    assert spec is None
    assert [d.code for d in diagnostics if d.severity == "error"] == ["FPL100", "FPL011", "FPL102", "FPL014", "FPL030"]


def test_shipped_specs_check():
    import glob

    paths = sorted(glob.glob("specs/*.fpl") + glob.glob("examples/**/*.fpl", recursive=True))
    assert "specs/pendulum.fpl" in paths
    for path in paths:
        spec = fplc.load(path)
        assert spec.leaves


def test_subnormal_minimum_with_small_p():
    # (x/m)^p would overflow for m = 5e-324; the interpreter goes through logs. Exact value from the definition:
    # ((5e-324^-0.001 + 1) / 2)^(-1000).
    spec = fplc.loads("fulfillment a, b\nutility = a ∧^-0.001 b")
    expected = math.exp(-1000 * math.log((math.exp(-0.001 * math.log(5e-324)) + 1) / 2))
    assert float(spec.evaluate({"a": 5e-324, "b": 1.0})["utility"]) == pytest.approx(expected, rel=1e-9)


def test_small_p_does_not_cancel():
    # 1 − M_p(1, 1 − ε) ≈ ε/2 for small |p|; a plain mean of (x/m)^p ≈ 1 loses most digits of that difference.
    spec = fplc.loads("fulfillment f\nutility = 0 ∨^-0.00390625 f")
    eps = 1.0 - (1.0 - 1e-12)  # the ε that float64 actually represents
    p = -0.00390625
    expected = 1.0 - math.exp(math.log1p(math.expm1(p * math.log1p(-eps)) / 2) / p)
    assert float(spec.evaluate({"f": 1e-12})["utility"]) == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(eps / 2, rel=1e-3)


def test_chained_emphasis_is_right_associative_like_the_real_power():
    # a^2^3 = a^(2^3) = a⁸ in a formula, as x^2^3 = x⁸ in a real expression; (a^2)^3 = a⁶ keeps its parentheses.
    from fplc.fmt import format_source

    chained = fplc.loads("fulfillment a\nutility = a^2^3")
    grouped = fplc.loads("fulfillment a\nutility = (a^2)^3")
    real = fplc.loads("signal x in [0, 1]\nfulfillment a = x^2^3\nutility = a")
    assert float(chained.evaluate({"a": 0.5})["utility"]) == 0.5**8
    assert float(grouped.evaluate({"a": 0.5})["utility"]) == 0.5**6
    assert float(real.evaluate(signals={"x": 0.5})["utility"]) == 0.5**8
    assert format_source("fulfillment a\nutility = (a^2)^3")[0] == "fulfillment a\nutility = (a^2)^3\n"
    assert format_source("fulfillment a\nutility = a ^ 2 ^ 3")[0] == "fulfillment a\nutility = a^2^3\n"
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads("fulfillment a\nutility = a^2^1e400")
    assert caught.value.errors[0].code == "FPL004"


def test_intervals_never_print_negative_zero():
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads("signal x in [0, 1]\nfulfillment a = -x\nutility = a")
    assert "[-1, 0]" in caught.value.errors[0].message and "-0]" not in str(caught.value)


@pytest.mark.parametrize("value", [None, 5, b"fulfillment a\nutility = a", ["fulfillment a"]])
def test_loads_of_something_other_than_text_is_a_plain_type_error(value):
    with pytest.raises(TypeError, match=r"fplc.loads takes the spec's text as a str, not (NoneType|int|bytes|list)"):
        fplc.loads(value)


def test_decode_source_reads_bytes_as_files_are_read():
    assert fplc.loads(fplc.decode_source(b"\xef\xbb\xbffulfillment a\r\nutility = a\r\n")).leaves == ("a",)
    with pytest.raises(fplc.SpecError) as caught:
        fplc.decode_source(b"fulfillment a\n\xff")
    assert caught.value.errors[0].code == "FPL002" and caught.value.errors[0].span.line == 2
