"""The registry of built-ins (fplc.builtins): every entry is complete, its interval rule is sound for its reference
value, its reference value is the textbook function (checked against plain `math`), and every library's generated
code agrees with the reference in float64. Every pass reads the same table."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import fplc
from fplc import builtins, ranges
from fplc.backends.targets import NAMES, TARGETS
from fplc.builtins import BUILTINS, CONNECTIVES, OPERATORS, lookup
from fplc.check import FUNCTIONS, REDUCTIONS

# Independent, straightforward scalar definitions of every function (math only): the semantics the registry's
# reference must agree with.
_clip01 = lambda t: min(max(t, 0.0), 1.0)  # noqa: E731
TEXTBOOK = {
    "abs": abs, "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "tanh": math.tanh, "sin": math.sin,
    "cos": math.cos, "atan2": lambda y, x: (0.0 if x == 0 else math.atan2(0.0, x)) if y == 0 else math.atan2(y, x),
    "min": min, "max": max,
    "clip": lambda x, lo, hi: min(max(x, lo), hi),
    "ramp": lambda x, lo, hi: _clip01((x - lo) / (hi - lo)),
    "bump": lambda x, c, w: math.exp(-(((x - c) / w) ** 2)),
    "smoothstep": lambda x, lo, hi: (lambda t: t * t * (3 - 2 * t))(_clip01((x - lo) / (hi - lo))),
    "norm": lambda *v: math.sqrt(sum(e * e for e in v)), "sum": lambda *v: math.fsum(v),
    "mean": lambda *v: math.fsum(v) / len(v),
}
# Arguments inside every function's domain, for the elementwise ones (one interval per argument).
DOMAINS = {"log": [(0.01, 50)], "sqrt": [(0.0, 50)], "exp": [(-20, 20)], "ramp": [(-5, 5), (-5, -1), (1, 5)],
           "smoothstep": [(-5, 5), (-5, -1), (1, 5)], "bump": [(-5, 5), (-5, 5), (0.1, 3)]}


def arity(entry) -> int:
    return entry.fewest if entry.most is not None else 3


def domain(name: str, n: int):
    return DOMAINS.get(name, [(-5.0, 5.0)] * n)


def test_every_entry_is_complete_and_every_view_agrees():
    assert set(TEXTBOOK) == set(BUILTINS), "a built-in without its textbook definition in this test"
    for name, entry in BUILTINS.items():
        assert entry.name == name and entry.usage.startswith(f"{name}(") and entry.doc
        assert entry.fewest >= 1 and (entry.most is None or entry.most >= entry.fewest)
        assert callable(entry.interval) and callable(entry.reference) and entry.code
        if entry.helper:
            assert entry.helper.startswith("def _") and entry.code.startswith(entry.helper[4:entry.helper.index("(")])
    assert FUNCTIONS == {n: (b.fewest, b.most, b.usage) for n, b in BUILTINS.items()}
    assert REDUCTIONS == {"norm", "sum", "mean"}
    from fplc.pygments import BUILTINS as LEXED

    assert set(LEXED) == set(BUILTINS)
    grammar = json.loads(Path("editors/fpl.tmLanguage.json").read_text(encoding="utf-8"))
    match = grammar["repository"]["function"]["match"]
    assert set(match[match.index("(") + 1:match.index(")")].split("|")) == set(BUILTINS)
    page = Path("docs/language.md").read_text(encoding="utf-8")
    table = page[page.index("| function | value |"):]
    table = table[:table.index("\n\n")]
    for name in BUILTINS:
        assert re.search(rf"`[^`]*\b{name}\b", table), f"docs/language.md's table of functions lacks {name}"
    assert {c.kind for c in CONNECTIVES.values()} == {"and", "or", "not"}
    assert set(OPERATORS) == set("+-*/^")


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_reference_is_the_textbook_function(data):
    name = data.draw(st.sampled_from(sorted(BUILTINS)))
    entry = BUILTINS[name]
    if entry.reduces:
        v = data.draw(st.lists(st.floats(-5, 5), min_size=1, max_size=5))
        got = float(entry.reference(np, np.array(v)))
        assert got == pytest.approx(TEXTBOOK[name](*v), rel=1e-12, abs=1e-12)
        return
    args = [data.draw(st.floats(lo, hi)) for lo, hi in domain(name, arity(entry))]
    got = float(entry.reference(np, *[np.float64(a) for a in args]))
    assert got == pytest.approx(TEXTBOOK[name](*args), rel=1e-12, abs=1e-300)
    if entry.one_vector is not None:
        v = data.draw(st.lists(st.floats(-5, 5), min_size=1, max_size=5))
        assert float(lookup(name, 1).reference(np, np.array(v))) == TEXTBOOK[name](v)


def _interval(draw, lo, hi):
    a, b = draw(st.floats(lo, hi)), draw(st.floats(lo, hi))
    return ranges.Interval(min(a, b), max(a, b))


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_interval_rules_contain_every_value(data):
    """Soundness of the range proof, entry by entry: for arguments drawn inside the argument intervals, the
    reference value lies inside the interval the rule gives (or the rule refuses the intervals)."""
    name = data.draw(st.sampled_from(sorted(BUILTINS)))
    entry = BUILTINS[name]
    if entry.reduces:
        size = data.draw(st.integers(1, 4))
        box = _interval(data.draw, -5, 5)
        try:
            interval = entry.interval(box, size)
        except ranges.DomainIssue:
            return
        v = np.array([data.draw(st.floats(box.lo, box.hi)) for _ in range(size)])
        value = float(entry.reference(np, v))
        assert interval.lo - 1e-9 <= value <= interval.hi + 1e-9, (name, box, v, interval)
        return
    boxes = [_interval(data.draw, lo, hi) for lo, hi in domain(name, arity(entry))]
    try:
        interval = entry.interval(*boxes)
    except ranges.DomainIssue:
        return
    args = [data.draw(st.floats(b.lo, b.hi)) for b in boxes]
    value = float(entry.reference(np, *[np.float64(a) for a in args]))
    assume(math.isfinite(value))
    assert interval.lo - 1e-9 * (1 + abs(value)) <= value <= interval.hi + 1e-9 * (1 + abs(value)), \
        (name, boxes, args, interval)


def _library(name):
    if name == "numpy":
        return np, np.asarray, np.asarray
    if name == "torch":
        torch = pytest.importorskip("torch")
        return torch, lambda a: torch.as_tensor(a, dtype=torch.float64), lambda t: t.detach().numpy()
    jax = pytest.importorskip("jax")
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    return jnp, lambda a: jnp.asarray(a, dtype=jnp.float64), np.asarray


def _namespace(target) -> dict:
    namespace: dict = {}
    exec(compile(target.prelude_source(), f"<prelude {target.name}>", "exec"), namespace)
    return namespace


@pytest.mark.parametrize("target_name", sorted(TARGETS))
def test_every_library_computes_every_builtin_as_the_reference(target_name):
    """Conformance: each entry's code (and helper) in each library, on arrays and at the ends of its domain,
    equals the reference in float64."""
    _, to_array, to_numpy = _library(target_name)
    target = TARGETS[target_name]
    assert set(target.names) == set(NAMES)
    namespace = _namespace(target)
    rng = np.random.default_rng(0)
    for name, entry in BUILTINS.items():
        for chosen in [entry] + ([entry.one_vector] if entry.one_vector else []):
            if chosen.reduces:
                values = [rng.uniform(-5, 5, size=(7, 4))]
            else:
                values = [np.concatenate([rng.uniform(lo, hi, 9), [lo, hi]]) for lo, hi in
                          domain(name, arity(chosen))]
            names = [f"a{i}" for i in range(len(values))]
            expression = target.call(chosen, names)
            scope = dict(namespace, **{n: to_array(v) for n, v in zip(names, values)})
            got = to_numpy(eval(expression, scope))  # noqa: S307 - the expression is the code generator's own
            want = chosen.reference(np, *values)
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-300, err_msg=f"{target_name} {name}")


def test_a_spec_using_every_builtin_compiles_alike_everywhere():
    lines = ["signal x in [-2, 2]", "signal y in [1, 3]", "signal v[3] in [-1, 1]"]
    calls = {"abs": "abs(x)", "exp": "exp(x)", "log": "log(y)", "sqrt": "sqrt(y)", "tanh": "tanh(x)",
             "sin": "sin(x)", "cos": "cos(x)", "atan2": "atan2(x, y)", "min": "min(x, y, 0.5) + min(v)",
             "max": "max(x, y) + max(v)", "clip": "clip(x, -1, 1)", "ramp": "ramp(x, -2, y)",
             "bump": "bump(x, 0, y)", "smoothstep": "smoothstep(x, -1, y)", "norm": "norm(v)", "sum": "sum(v)",
             "mean": "mean(v)"}
    assert set(calls) == set(BUILTINS)
    for name, call in calls.items():
        lines.append(f"fulfillment f_{name} = clip(({call}) / 40 + 0.5, 0, 1)")
    lines.append("utility = ∧^-1(" + ", ".join(f"f_{n}" for n in calls) + ")")
    spec = fplc.loads("\n".join(lines) + "\n")
    rng = np.random.default_rng(1)
    signals = {"x": rng.uniform(-2, 2, 50), "y": rng.uniform(1, 3, 50), "v": rng.uniform(-1, 1, (50, 3))}
    reference = spec.evaluate(signals=signals)
    want = np.stack([reference["fulfillments"][leaf] for leaf in spec.leaves], axis=-1)
    for target_name in sorted(TARGETS):
        module, to_array, to_numpy = _library(target_name)
        got = to_numpy(spec.compile(target_name).fulfillments({k: to_array(v) for k, v in signals.items()}))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15, err_msg=target_name)


def test_the_old_function_table_of_a_target_is_still_there():
    numpy = TARGETS["numpy"]
    assert numpy.functions["ramp"] == "_ramp({0}, {1}, {2})" and numpy.functions["min/1"] == "np.min({0}, axis=-1)"
    assert TARGETS["torch"].functions["sum"] == "torch.sum({0}, dim=-1)"
    assert numpy.runtime_source() == numpy.prelude_source()


def test_smoothstep_is_a_ramp_with_flat_ends():
    spec = fplc.loads("signal x in [-3, 3]\nfulfillment f = smoothstep(x, -1, 1)\nutility = f\n")
    assert spec.fulfillments["f"].interval == (0.0, 1.0)
    x = np.array([-3.0, -1.0, -0.5, 0.0, 0.5, 1.0, 3.0])
    values = spec.evaluate(signals={"x": x})["fulfillments"]["f"]
    np.testing.assert_allclose(values, [0.0, 0.0, 0.15625, 0.5, 0.84375, 1.0, 1.0], rtol=0, atol=1e-15)
    narrow = fplc.loads("signal x in [0, 0.5]\nfulfillment f = smoothstep(x, 0, 1)\nutility = f\n")
    assert narrow.fulfillments["f"].interval == (0.0, 0.5)  # s(0.5) = 0.5 exactly
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads("signal x in [0, 1]\nfulfillment f = smoothstep(x, 1, 1)\nutility = f\n")
    assert caught.value.errors[0].code == "FPL041"
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads("signal x in [0, 1]\nfulfillment f = smoothstep(x, 1)\nutility = f\n")
    assert caught.value.errors[0].code == "FPL026" and "smoothstep(x, lo, hi)" in caught.value.errors[0].hint


def test_smoothstep_gradients_are_finite_at_the_ends():
    torch = pytest.importorskip("torch")
    spec = fplc.loads("signal x in [-3, 3]\nfulfillment f = smoothstep(x, -1, 1)\nutility = f\n")
    x = torch.tensor([-3.0, -1.0, 0.0, 1.0, 3.0], dtype=torch.float64, requires_grad=True)
    spec.compile("torch").fulfillments({"x": x}).sum().backward()
    assert torch.isfinite(x.grad).all()
    np.testing.assert_allclose(x.grad.numpy(), [0.0, 0.0, 0.75, 0.0, 0.0], atol=1e-15)


def test_every_pass_reads_the_registry(monkeypatch):
    """One definition per rule: a function added to the table is checked, proven, evaluated and compiled."""
    import dataclasses

    cube = dataclasses.replace(BUILTINS["abs"], name="cube", usage="cube(x)", doc="x³",
                               interval=lambda x: ranges.power(x, ranges.point(3.0)),
                               reference=lambda np, x: x**3, code="({0} * {0} * {0})")
    monkeypatch.setitem(builtins.BUILTINS, "cube", cube)
    spec = fplc.loads("signal x in [0, 1]\nfulfillment f = cube(x)\nutility = f\n")
    assert spec.fulfillments["f"].interval == (0.0, 1.0)
    assert float(spec.evaluate(signals={"x": 0.5})["utility"]) == 0.125
    assert "(s_x * s_x * s_x)" in fplc.backends.generate_source(spec, "numpy")
    with pytest.raises(fplc.SpecError):
        fplc.loads("signal x in [0, 2]\nfulfillment f = cube(x)\nutility = f\n")  # the rule proves [0, 8]
