"""`fplc plot` over seeds: a batch folder (or several runs of one configuration) as the mean, a 95 % bootstrap
band and thin per-seed lines; `--json` with per-seed and aggregate numbers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("scipy")

from fplc.plotting import expand_runs, group_seeds, read_run, seed_summary  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PNG = b"\x89PNG\r\n\x1a\n"
HEADER = ["phase", "step", "episode", "time_s", "steps_per_s", "episode/return", "episode/length",
          "episode/utility", "episode/fulfillment/angle", "eval/return", "eval/return_std", "eval/utility",
          "eval/fulfillment/angle"]


def fplc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fplc", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})


def write_run(folder: Path, seed: int, returns: list[float], critic=(400, 300), steps=(100, 200, 300)) -> Path:
    """A run folder as `fplc train` writes it (config.json, metrics.csv), with given evaluation returns."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({
        "options": {"spec_path": "specs/pendulum.fpl", "env_id": "Pendulum-v1", "seed": seed, "out": str(folder.parent),
                    "algo": "bpg", "no_fpl": False}, "config": {"critic_hidden": list(critic)}}))
    lines = [",".join(HEADER)]
    for step, value in zip(steps, returns):
        row = {"phase": "eval", "step": step, "eval/return": value, "eval/utility": (value + 2000) / 2000,
               "eval/fulfillment/angle": 0.5}
        lines.append(",".join(str(row.get(column, "")) for column in HEADER))
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_mean_and_bootstrap_band_over_seeds(tmp_path):
    values = {0: [-1500.0, -900.0, -300.0], 1: [-1400.0, -700.0, -200.0], 2: [-1600.0, -1000.0, -250.0],
              3: [-1450.0, -800.0, -150.0]}
    runs = [read_run(write_run(tmp_path / f"run{seed}", seed, v)) for seed, v in values.items()]
    other = read_run(write_run(tmp_path / "other", 0, [-1.0, -1.0, -1.0], critic=(64, 64)))
    groups = group_seeds(runs + [other])
    assert [len(g.runs) for g in groups] == [4, 1]  # a different critic is a different configuration
    group = groups[0]
    table = np.array(list(values.values()))
    np.testing.assert_allclose(group.mean["eval/return"], table.mean(axis=0))
    # a 95 % interval of the mean lies inside the seeds' range and around the mean, and is not a point
    assert np.all(group.low["eval/return"] >= table.min(axis=0)) and np.all(group.high["eval/return"] <= table.max(axis=0))
    assert np.all(group.low["eval/return"] < group.mean["eval/return"])
    assert np.all(group.mean["eval/return"] < group.high["eval/return"])
    # identical seeds: no spread, so the interval is the value itself; one run: no interval at all
    np.testing.assert_allclose(group.low["eval/fulfillment/angle"], 0.5)
    np.testing.assert_allclose(group.high["eval/fulfillment/angle"], 0.5)
    assert np.array_equal(groups[1].low["eval/return"], groups[1].high["eval/return"])
    summary = seed_summary(groups)
    assert [s["seed"] for s in summary[0]["seeds"]] == [0, 1, 2, 3]
    assert summary[0]["seeds"][1]["last_eval"]["eval/return"] == -200.0
    assert summary[0]["final"]["eval/return"]["mean"] == pytest.approx(-225.0)
    assert summary[0]["label"] == "pendulum Pendulum-v1 (4 seeds)"


def test_only_the_steps_every_seed_reached_are_aggregated(tmp_path):
    a = read_run(write_run(tmp_path / "a", 0, [1.0, 2.0, 3.0]))
    b = read_run(write_run(tmp_path / "b", 1, [3.0, 4.0], steps=(100, 200)))
    (group,) = group_seeds([a, b])
    assert group.steps.tolist() == [100.0, 200.0]
    np.testing.assert_allclose(group.mean["eval/return"], [2.0, 3.0])


def test_a_batch_folder_expands_to_its_present_runs(tmp_path):
    runs = [write_run(tmp_path / "batch" / f"r{seed}", seed, [1.0, 2.0, 3.0]) for seed in range(3)]
    (tmp_path / "batch" / "batch.json").write_text(json.dumps({"fplc_batch": 1, "runs": ["r0", "r1", "r2", "gone"]}))
    assert expand_runs(tmp_path / "batch") == runs
    assert expand_runs(runs[0]) == [runs[0]]


def test_plot_a_trained_batch_over_seeds(tmp_path):
    result = fplc("train", "specs/pendulum.fpl", "--env", "Pendulum-v1", "--seeds", "0-2", "--steps", "400",
                  "--eval-every", "200", "--set", "learning_starts=100", "--set", "batch_size=32", "--set",
                  "critic_hidden=32,32", "--set", "eval_episodes=1", "--out", str(tmp_path / "runs"), "--quiet")
    assert result.returncode == 0, result.stderr
    (folder,) = (tmp_path / "runs").iterdir()
    png = tmp_path / "seeds.png"
    result = fplc("plot", str(folder), "-o", str(png), "--dpi", "40")
    assert result.returncode == 0, result.stderr
    assert png.read_bytes()[:8] == PNG
    assert "(3 seeds): at step 400 return" in result.stdout and "95 % bootstrap interval" in result.stdout
    result = fplc("plot", str(folder), "-o", str(png), "--dpi", "40", "--json")
    assert result.returncode == 0, result.stderr
    (group,) = json.loads(result.stdout)["groups"]
    assert [s["seed"] for s in group["seeds"]] == [0, 1, 2] and group["steps"] == [200.0, 400.0]
    returns = [s["last_eval"]["eval/return"] for s in group["seeds"]]
    assert group["final"]["eval/return"]["mean"] == pytest.approx(np.mean(returns))
    assert group["final"]["eval/return"]["low"] <= group["final"]["eval/return"]["mean"] \
        <= group["final"]["eval/return"]["high"]
    # the seeds' own folders with --over-seeds: the same aggregate
    result = fplc("plot", *map(str, expand_runs(folder)), "--over-seeds", "-o", str(png), "--json")
    assert json.loads(result.stdout)["groups"][0]["final"] == group["final"]
