"""Work is bounded by the size of the input: shared lets cost their size, not their paths; depth, sizes and files
have limits that are located errors; rendering is linear; every pass runs at the limits without RecursionError."""

import inspect
import subprocess
import sys
import time

import pytest

import fplc
from fplc.backends import generate_source
from fplc.check import MAX_FORMULA_DEPTH
from fplc.diagnostics import render_all


def doubling_lets(n: int) -> str:
    """`let l{i} = l{i-1} ∧^-1 ¬l{i-1}`: 2^n paths through n lets (the issue's 39 s at n = 21)."""
    lines = ["fulfillment a, b", "let l0 = a ∧^-1 b"]
    lines += [f"let l{i} = l{i - 1} ∧^-1 ¬l{i - 1}" for i in range(1, n)]
    return "\n".join(lines + [f"utility = l{n - 1}"]) + "\n"


def chained_lets(n: int) -> str:
    """n lets, each one level of ∧ and ¬ deeper than the one before."""
    lines = ["fulfillment a, b", "let l0 = a ∧^-1 b"] + [f"let l{i} = ¬l{i - 1} ∧ a" for i in range(1, n)]
    return "\n".join(lines + [f"utility = l{n - 1}"]) + "\n"


def test_lets_used_twice_cost_their_size_not_their_paths():
    spec = fplc.loads(doubling_lets(60))  # 2^60 paths
    start = time.perf_counter()
    result = spec.evaluate({"a": 0.5, "b": 0.7})
    source = generate_source(spec, "numpy")
    hash(spec.utility)
    elapsed = time.perf_counter() - start
    assert elapsed < 5.0, elapsed  # exponential work would not finish; measured ~0.02 s
    assert source.count("\n") < 2000
    compiled = spec.compile("numpy")
    assert float(compiled.utility([[0.5, 0.7]])[0]) == pytest.approx(float(result["utility"]), rel=1e-12)
    assert float(result["l59"]) == pytest.approx(float(result["utility"]))


def test_equal_dags_built_apart_compare_in_their_size_not_their_paths():
    # Two parses share no objects, so Python's identity shortcut cannot help; caches keyed by nodes (the code
    # generator's bounds) compare such trees when one spec is compiled twice in a process.
    text = doubling_lets(60)
    first, second = fplc.loads(text).utility, fplc.loads(text).utility
    assert first is not second
    start = time.perf_counter()
    assert first == second and not (first != second) and hash(first) == hash(second)
    deep = fplc.loads(text.replace("let l0 = a ∧^-1 b", "let l0 = a ∧^-2 b")).utility  # differs 60 lets down
    assert first != deep and not (first == deep)
    assert time.perf_counter() - start < 1.0  # the dataclass __eq__ walks 2^60 paths
    for _ in range(2):  # the regression: generating the same text twice stalled on the second
        generate_source(fplc.loads(text), "numpy")


def test_a_chain_of_200_lets_is_a_located_error_not_a_recursion_error():
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads(chained_lets(200))
    (error,) = caught.value.errors
    assert error.code == "FPL003"
    assert error.span.line > 2 and error.span.column == 1
    assert f"at most {MAX_FORMULA_DEPTH}" in error.message and "goes through `l" in error.notes[0]


def test_every_pass_runs_at_the_depth_limit_with_room_to_spare():
    depth = 0
    for n in range(1, 200):  # the longest chain that checks
        try:
            spec = fplc.loads(chained_lets(n))
        except fplc.SpecError:
            break
        last, depth = spec, n
    assert 50 < depth < 200
    # Callers (pytest, typer, a trainer) sit on the stack too: every pass must leave at least 300 frames of
    # Python's default limit of 1000 to them.
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack()) + 700)
    try:
        fresh = fplc.loads(chained_lets(depth))
        hash(fresh.utility)
        value = float(fresh.evaluate({"a": 0.5, "b": 0.7})["utility"])
        generate_source(fresh, "numpy")
        fresh.bound(0.3)
    finally:
        sys.setrecursionlimit(old)
    assert float(last.compile("numpy").utility([[0.5, 0.7]])[0]) == pytest.approx(value)


def test_rendering_is_linear_in_the_number_of_diagnostics():
    def seconds(n):
        text = "fulfillment a\n" + "utility = a ∧^2 b\n" * n
        spec, diagnostics = fplc.check_text(text)
        start = time.perf_counter()
        rendered = render_all(diagnostics, text, "x.fpl")
        assert rendered.count("error:") >= n
        return time.perf_counter() - start

    small, large = seconds(1000), seconds(8000)
    assert large < 20 * small + 0.5  # 8x the input; quadratic rendering was 64x


@pytest.mark.parametrize("separator", ["\f", "\x85", "\v", "\u2028", "\x1c"])
def test_a_line_separator_inside_a_line_does_not_shift_the_caret(separator):
    text = f"fulfillment a, b  # a comment{separator}with a separator\nlet m = a ∧ b\nutility = m ∧^2 b\n"
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads(text)
    (error,) = caught.value.errors
    assert (error.code, error.span.line, error.span.column) == ("FPL100", 3, 13)
    rendered = str(caught.value)
    assert "  3 | utility = m ∧^2 b\n" in rendered
    assert "    |             ^^^" in rendered


def test_control_characters_in_a_source_line_are_shown_as_one_column_each():
    text = "fulfillment a\x1b[31m, b\nutility = a\n"
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads(text)
    rendered = str(caught.value)
    assert "\x1b" not in rendered  # no terminal escape from a spec reaches the terminal
    assert "fulfillment a\ufffd[31m, b" in rendered


def test_check_reads_no_more_than_the_size_limit(tmp_path):
    run = subprocess.run([sys.executable, "-m", "fplc", "check", "/dev/zero"], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 1 and "too large" in run.stderr and "Traceback" not in run.stderr
    with pytest.raises(fplc.SpecError) as caught:
        fplc.loads("#" * (fplc.MAX_SOURCE_BYTES + 1))
    assert caught.value.errors[0].code == "FPL002"


def test_binary_on_stdin_is_fpl002():
    run = subprocess.run([sys.executable, "-m", "fplc", "check", "-", "--json"], capture_output=True,
                         input=b"\x00\xff\xfe\x80junk", timeout=60)
    assert run.returncode == 1 and b"Traceback" not in run.stderr
    assert b'"FPL002"' in run.stdout
