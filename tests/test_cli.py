"""The command line as a user meets it: output, exit codes (0 ok, 1 errors, 2 usage), and a fast `check`."""

import json
import subprocess
import sys

import pytest

PENDULUM = "specs/pendulum.fpl"


def fplc(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "fplc", *args], capture_output=True, text=True, input=stdin)


def test_check_ok_summary_and_exit_code():
    run = fplc("check", PENDULUM)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("specs/pendulum.fpl: ok — 2 fulfillments (angle, actuation), 2 signals, utility ∧^0")


def test_check_errors_exit_1_with_rendered_diagnostic(tmp_path):
    path = tmp_path / "broken.fpl"
    path.write_text("fulfillment a, b\nutility = a ∧^2 b\n")
    run = fplc("check", str(path))
    assert run.returncode == 1
    assert f"{path}:2:13: error: conjunction needs p ≤ 0, found p = 2\n  2 | utility = a ∧^2 b\n" in run.stderr
    assert "    |             ^^^ a positive p makes ∧ optimistic (an OR); use ∨, or p ≤ 0" in run.stderr
    assert "Traceback" not in run.stderr


def test_check_json(tmp_path):
    run = fplc("check", PENDULUM, "--json")
    payload = json.loads(run.stdout)
    assert payload["ok"] is True and payload["leaves"] == ["angle", "actuation"]
    path = tmp_path / "bad.fpl"
    path.write_text("utility = x\n")
    payload = json.loads(fplc("check", str(path), "--json").stdout)
    assert payload["ok"] is False and payload["diagnostics"][0]["code"] == "FPL011"


def test_usage_errors_exit_2(tmp_path):
    assert fplc("check", str(tmp_path / "missing.fpl")).returncode == 2
    assert fplc("check").returncode == 2
    assert fplc("check", PENDULUM, "--no-such-option").returncode == 2
    assert fplc("eval", PENDULUM, "angle=2").returncode == 2
    assert fplc("eval", PENDULUM, "nope=0.5").returncode == 2
    assert fplc("eval", PENDULUM, "angle=abc").returncode == 2
    assert fplc("eval", PENDULUM, "angle=0.5").returncode == 2  # actuation missing


def test_eval_json_matches_issue_example():
    run = fplc("eval", PENDULUM, "angle=0.9", "actuation=0.5", "--json")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["utility"] == pytest.approx(0.6363961030678928, rel=1e-12)


def test_eval_from_signals_and_vectors(tmp_path):
    path = tmp_path / "v.fpl"
    path.write_text("fulfillment speed[3], a\nlet s = ∧^-1(speed)\nutility = s ∧ a\n")
    run = fplc("eval", str(path), "speed=0.1,0.2,0.3", "a=1", "--json")
    payload = json.loads(run.stdout)
    assert payload["lets"]["s"] == pytest.approx(3 / (10 + 5 + 10 / 3))
    run = fplc("eval", PENDULUM, "theta=0", "torque=0")
    assert run.returncode == 0 and run.stdout.split()[:2] == ["utility", "1"]


def test_fmt_check_and_rewrite(tmp_path):
    path = tmp_path / "messy.fpl"
    path.write_text("fulfillment a,b\nutility=a and^-1 b\n")
    assert fplc("fmt", "--check", str(path)).returncode == 1
    assert fplc("fmt", str(path)).returncode == 0
    assert path.read_text() == "fulfillment a, b\nutility = a ∧^-1 b\n"
    assert fplc("fmt", "--check", str(path)).returncode == 0
    assert fplc("fmt", "-", "--ascii", stdin="fulfillment a\nutility = ¬a\n").stdout == "fulfillment a\nutility = !a\n"


def test_shipped_specs_are_formatted():
    import glob

    for path in glob.glob("specs/*.fpl"):
        assert fplc("fmt", "--check", path).returncode == 0, path


def test_check_imports_no_heavy_framework():
    code = (
        "import sys; from fplc.cli import app\n"
        "try:\n    app(['check', 'specs/pendulum.fpl'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('torch', 'jax', 'gymnasium', 'mujoco') if m in sys.modules]\n"
        "print(heavy)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.stdout.strip().splitlines()[-1] == "[]", run.stdout + run.stderr


def test_eval_refuses_repeated_names_and_ignored_signals():
    run = fplc("eval", PENDULUM, "angle=0.9", "angle=0.5", "actuation=1")
    assert run.returncode == 2 and "angle is given twice" in run.stderr
    # angle is computed from theta: giving both would silently ignore theta
    run = fplc("eval", PENDULUM, "angle=0.9", "theta=0", "torque=0")
    assert run.returncode == 2 and "theta would be ignored: angle is given directly" in run.stderr
    assert fplc("eval", PENDULUM, "angle=0.9", "torque=0").returncode == 0


def test_bound_refuses_repeated_levels_and_prints_every_digit_of_a_bad_one():
    run = fplc("bound", PENDULUM, "--y", "0.5", "--y", "0.9")
    assert run.returncode == 2 and "--y is given 2 times" in run.stderr
    run = fplc("bound", PENDULUM, "--y", "1.0000001")
    assert run.returncode == 2 and "found 1.0000001" in run.stderr
    run = fplc("bound", PENDULUM, "--y", "0.9999999")
    assert run.returncode == 0 and run.stdout.startswith("if utility ≥ 0.9999999 then:")


def test_check_env_prints_range_warnings_and_warnings_as_errors_counts_them(tmp_path):
    pytest.importorskip("gymnasium")
    path = tmp_path / "narrow.fpl"
    path.write_text("signal obs[3] in [-1, 1]\nfulfillment up = ramp(obs[0], -1, 1)\nutility = up\n")
    expected = (f"{path}: warning: signal 'obs' is declared in [-1, 1], narrower than Pendulum-v1's "
                "(obs[2] ranges over [-8, 8]); values outside will be clipped\n")
    run = fplc("check", str(path), "--env", "Pendulum-v1")
    assert run.returncode == 0 and run.stderr == expected
    assert run.stdout.endswith("; signals match Pendulum-v1\n")
    assert fplc("check", str(path), "--env", "Pendulum-v1", "--warnings-as-errors").returncode == 1
    payload = json.loads(fplc("check", str(path), "--env", "Pendulum-v1", "--json").stdout)
    assert payload["ok"] is True and payload["env"]["warnings"] == [expected.split(": warning: ", 1)[1].rstrip("\n")]
    strict = fplc("check", str(path), "--env", "Pendulum-v1", "--json", "--warnings-as-errors")
    assert strict.returncode == 1 and json.loads(strict.stdout)["ok"] is False
    # A spec whose ranges cover the env's gets no warning.
    path.write_text("signal obs[3] in [-8, 8]\nfulfillment up = ramp(obs[0], -1, 1)\nutility = up\n")
    run = fplc("check", str(path), "--env", "Pendulum-v1", "--warnings-as-errors")
    assert run.returncode == 0 and run.stderr == ""
