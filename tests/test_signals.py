"""`fplc signals`, `fplc init` and `fplc --version`: what an env offers, a starter spec that checks against it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.runtime import adapters  # noqa: E402


def fplc_cli(*args):
    return subprocess.run([sys.executable, "-m", "fplc", *args], capture_output=True, text=True)


def test_signals_lists_per_element_bounds():
    run = fplc_cli("signals", "MountainCarContinuous-v0")
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[0] == "MountainCarContinuous-v0: 2 signals"
    # The velocity is ±0.07, not the hull of position and velocity.
    assert any(line.split() == ["obs[1]", "[-0.07,", "0.07]"] for line in lines), run.stdout
    assert any(line.split()[:3] == ["action[1]", "[-1,", "1]"] for line in lines)
    assert "observed" not in run.stdout


def test_signals_marks_observed_bounds_and_has_json():
    run = fplc_cli("signals", "InvertedPendulum-v5", "--json", "--steps", "100")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    obs = data["signals"]["obs"]
    assert data["env"] == "InvertedPendulum-v5" and data["observe_steps"] == 100
    assert obs["size"] == 4 and obs["observed"] == [True] * 4
    assert all(lo is not None and hi is not None and lo <= hi for lo, hi in obs["elements"])
    assert data["signals"]["action"]["elements"] == [[-3.0, 3.0]] and data["signals"]["action"]["observed"] == [False]
    text = fplc_cli("signals", "InvertedPendulum-v5", "--steps", "100").stdout
    assert text.count(" observed") == 4 and "random steps" in text


def test_signals_of_an_unknown_env_is_a_clear_error():
    run = fplc_cli("signals", "NoSuchEnv-v0")
    assert run.returncode == 1 and "cannot make env 'NoSuchEnv-v0'" in run.stderr and "Traceback" not in run.stderr


@pytest.mark.parametrize("env_id", ["MountainCarContinuous-v0", "InvertedPendulum-v5", "CartPole-v1", "Pendulum-v1"])
def test_init_writes_a_spec_that_checks_against_the_env(tmp_path, env_id):
    if env_id == "InvertedPendulum-v5":
        pytest.importorskip("mujoco")
    path = tmp_path / "starter.fpl"
    run = fplc_cli("init", "--env", env_id, "-o", str(path))
    assert run.returncode == 0, run.stderr
    check = fplc_cli("check", str(path), "--env", env_id)
    assert check.returncode == 0, check.stderr
    assert check.stdout.strip().endswith(f"signals match {env_id}") and check.stderr == ""
    spec = fplc.load(path)
    # Every signal is declared (with the env's shape), and no declared range is narrower than the env's.
    assert set(spec.signals) == set(adapters.signals_of(env_id))
    assert adapters.signal_range_warnings(spec, env_id) == []


def test_init_refuses_to_overwrite_without_force(tmp_path):
    path = tmp_path / "mine.fpl"
    path.write_text("# my work\n")
    run = fplc_cli("init", "--env", "Pendulum-v1", "-o", str(path))
    assert run.returncode == 1 and "exists" in run.stderr and "--force" in run.stderr
    assert path.read_text() == "# my work\n"
    run = fplc_cli("init", "--env", "Pendulum-v1", "-o", str(path), "--force")
    assert run.returncode == 0 and "signal theta in [-3.14159, 3.14159]" in path.read_text()


def test_init_prints_to_stdout_without_output():
    run = fplc_cli("init", "--env", "MountainCarContinuous-v0")
    assert run.returncode == 0
    spec = fplc.loads(run.stdout)
    assert spec.signals["obs"].size == 2 and "obs_1_small" in spec.leaves  # per-element examples: ±0.07 scale
    assert "ramp(abs(obs[1]), 0, 0.07)" in run.stdout


def test_version_and_completion():
    run = fplc_cli("--version")
    assert run.returncode == 0 and run.stdout == f"fplc {fplc.__version__}\n"
    assert "--install-completion" in fplc_cli("--help").stdout


def test_the_wrappers_page_shows_what_fplc_signals_prints():
    import re
    from pathlib import Path

    page = Path("docs/wrappers.md").read_text(encoding="utf-8")
    shown = re.search(r"\$ fplc signals MountainCarContinuous-v0\n(.*?)```", page, re.S).group(1)
    assert fplc_cli("signals", "MountainCarContinuous-v0").stdout == shown
