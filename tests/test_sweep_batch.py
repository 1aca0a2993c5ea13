"""`batch_seeds = true` in a sweep: an arm's seeds train as one batched job (fplc.runtime.batched) while each
trial keeps its own folder, run, trial.json and result.json; a seed at its threshold stops while the others go
on; a stopped batch resumes; a batch of one is the single trial exactly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from cpu_kind import on_the_recording_kind  # noqa: E402
from fplc.runtime import batched, train as training  # noqa: E402
from fplc.sweep import SweepError, driver, read  # noqa: E402
from fplc.sweep import trial as trial_mod  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_sweep import PENDULUM, small  # noqa: E402


def test_batch_seeds_groups_an_arms_seeds_into_one_job(tmp_path):
    path = small(tmp_path, seeds="[0, 1, 2]", extra="[[group]]\nlabel = \"one\"\nbatch_seeds = true\n"
                 "[[group]]\nlabel = \"two\"\nbatch_seeds = true\n[[group]]\nlabel = \"apart\"\n")
    sweep = read(path)
    jobs = driver.jobs(driver.plan(sweep, tmp_path / "out", resume=False))
    sizes = sorted((job[0].trial.arm, len(job)) for job in jobs)
    assert sizes == [("apart", 1)] * 3 + [("one", 3), ("two", 3)]
    batch = next(job for job in jobs if job[0].trial.arm == "one")
    assert [p.trial.seed for p in batch] == [0, 1, 2]


def test_batch_seeds_is_checked(tmp_path):
    with pytest.raises(SweepError, match=r"small.toml:\d+:\d+: `batch_seeds` trains the bpg learner only"):
        read(small(tmp_path, batch_seeds="true", learner='"fpl-sac"'))
    with pytest.raises(SweepError, match="`batch_seeds` must be true or false"):
        read(small(tmp_path, batch_seeds='"yes"'))


def test_the_dry_run_says_which_trials_are_batched(tmp_path):
    from typer.testing import CliRunner

    from fplc.cli import app

    result = CliRunner().invoke(app, ["sweep", str(small(tmp_path, batch_seeds="true")), "--dry-run", "--out",
                                      str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "2 of them in 1 batch of seeds" in result.output
    assert result.output.count("batched with the arm's other seeds") == 2


def test_a_batch_of_one_is_the_single_trial_exactly(tmp_path):
    """The sweep's batch wiring (records, evaluations, final metrics) adds nothing to the trainer's: with one seed
    the batched update is bit-identical (tests/test_batched.py) on the CPU kind that recorded the references, so
    there result.json's curve is the single trial's exactly; elsewhere to float32 rounding (tests/cpu_kind.py)."""
    [single] = read(small(tmp_path, seeds="[1]", name="single", evaluator='"gymnasium"')).trials
    [alone] = read(small(tmp_path, seeds="[1]", name="alone", batch_seeds="true", evaluator='"gymnasium"')).trials
    trial_mod.run(single, tmp_path / "single")
    [state] = trial_mod.run_batch([alone], [tmp_path / "alone"])
    assert state["status"] == "done" and state["step"] == 200
    a, b = (json.loads((tmp_path / d / "result.json").read_text()) for d in ("single", "alone"))
    assert b["batch"] == {"seeds": [1], "trials": [alone.name]} and "batch" not in a
    if on_the_recording_kind():
        assert [(e["step"], e["returns"], e["utility"]) for e in a["evals"]] == \
            [(e["step"], e["returns"], e["utility"]) for e in b["evals"]]
        assert a["final"] == b["final"]
        return
    assert [e["step"] for e in a["evals"]] == [e["step"] for e in b["evals"]]
    for x, y in zip(a["evals"], b["evals"]):
        assert x["returns"] == pytest.approx(y["returns"], rel=1e-3)
        assert x["utility"] == pytest.approx(y["utility"], rel=1e-3)
    assert a["final"].keys() == b["final"].keys()
    for key, value in a["final"].items():
        assert value == pytest.approx(b["final"][key], rel=1e-3, abs=1e-6), key


def test_a_batch_stops_resumes_and_each_trial_has_its_own_records(tmp_path):
    sweep = read(small(tmp_path, seeds="[0, 1]", steps="1500", eval_every="500", batch_seeds="true"))
    planned = driver.plan(sweep, tmp_path / "out", resume=False)
    [job] = driver.jobs(planned)
    events: list[dict] = []
    states = trial_mod.run_batch([p.trial for p in job], [p.folder for p in job], report=events.append,
                                 should_stop=lambda: True)  # asked after 2 s, as the driver would
    assert [s["status"] for s in states] == ["interrupted", "interrupted"], Path(states[0]["log"]).read_text()
    step = states[0]["step"]
    assert 0 < step < 1500 and states[1]["step"] == step
    for p, state in zip(job, states):
        run = Path(state["run_dir"])
        assert run.parent == p.folder and training.load_run(run).state["step"] == step
        log = Path(state["log"]).read_text()
        assert "batch of seeds 0, 1" in log and "checkpoint saved" in log
    assert [p.action for p in driver.plan(sweep, tmp_path / "out", resume=True)] == ["resume", "resume"]
    states = trial_mod.run_batch([p.trial for p in job], [p.folder for p in job], resume=True,
                                 report=events.append)
    assert [(s["status"], s["step"], s["attempts"]) for s in states] == [("done", 1500, 2)] * 2
    for p, seed in zip(job, (0, 1)):
        result = json.loads((p.folder / "result.json").read_text())
        assert result["seed"] == seed and result["resumed_at"] == [step]
        assert [e["step"] for e in result["evals"]] == [500, 1000, 1500]
        assert result["batch"]["seeds"] == [0, 1]
    assert {e["trial"] for e in events} == {p.trial.name for p in job}
    assert [p.action for p in driver.plan(sweep, tmp_path / "out", resume=True)] == ["done", "done"]


def test_seeds_resumed_at_different_steps_run_as_one_batch_per_step(tmp_path):
    sweep = read(small(tmp_path, seeds="[0, 1]", batch_seeds="true"))
    planned = driver.plan(sweep, tmp_path / "out", resume=False)
    trial_mod.run(planned[0].trial, planned[0].folder)  # seed 0 alone to its 200 steps
    longer = read(small(tmp_path, seeds="[0, 1]", steps="300", batch_seeds="true"))
    planned = driver.plan(longer, tmp_path / "out", resume=True)
    assert [p.action for p in planned] == ["resume", "new"]
    states = trial_mod.run_batch([p.trial for p in planned], [p.folder for p in planned],
                                 [p.action == "resume" for p in planned])
    assert [(s["status"], s["step"]) for s in states] == [("done", 300), ("done", 300)]
    first = json.loads((planned[0].folder / "result.json").read_text())
    assert first["resumed_at"] == [200] and first["batch"]["seeds"] == [0]  # its own batch, from step 200


def test_a_seed_the_callback_ends_stops_there_and_the_others_go_on(tmp_path):
    options = training.RunOptions(spec_path=str(PENDULUM), env_id="Pendulum-v1", steps=400, seed=0,
                                  out=str(tmp_path), eval_every=100)
    config = training.resolve_config(str(PENDULUM), "Pendulum-v1", "bpg", None,
                                     {"learning_starts": 50, "batch_size": 16, "critic_hidden": [16, 16],
                                      "eval_episodes": 1})[0]
    batch = batched.start_batch(options, [0, 1], fplc.load(PENDULUM), config)
    status = batch.run(callback=lambda i, t: not (i == 0 and t.step >= 100))
    assert status == "done" and batch.stopped == [0]
    first, second = (training.load_run(t.run_dir).state["step"] for t in batch.trainers)
    assert (first, second) == (100, 400)
    resumed = training.resume(batch.trainers[0].run_dir, steps=200)  # the stopped seed goes on alone
    assert resumed.run() == "done" and resumed.step == 200
    everyone = batched.start_batch(options, [2, 3], fplc.load(PENDULUM), config)
    assert everyone.run(callback=lambda i, t: False) == "stopped" and everyone.stopped == [0, 1]


def test_a_batched_sweep_runs_on_ray(tmp_path):
    pytest.importorskip("ray")
    fplc_bin = Path(sys.executable).with_name("fplc")
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")
    path = small(tmp_path, batch_seeds="true")
    command = [str(fplc_bin), "sweep", str(path), "--out", str(tmp_path / "sweeps"), "--max-concurrent", "1"]
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=240, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2 of 2 trials done" in done.stdout
    for seed in (0, 1):
        result = json.loads((tmp_path / "sweeps" / "small" / f"Pendulum-v1__bpg__s{seed}" / "result.json")
                            .read_text())
        assert result["status"] == "done" and result["batch"]["seeds"] == [0, 1]


def test_a_seed_that_stops_early_keeps_its_own_wall_time(tmp_path):
    """A batch where one seed reaches its threshold at the first evaluation and the other never does: the first
    stops there (its curve ends, its trial is complete) while the other trains on, and each records the wall
    time until its own end."""
    sweep = read(small(tmp_path, seeds="[0, 1]", steps="600", eval_every="100", batch_seeds="true",
                       stop_at_threshold="true", threshold="-1e9"))
    planned = driver.plan(sweep, tmp_path / "out", resume=False)
    from fplc.sweep.config import Trial

    trials = [planned[0].trial, Trial(**{**planned[1].trial.to_dict(), "threshold": 1e9})]  # one never gets there
    states = trial_mod.run_batch(trials, [p.folder for p in planned])
    assert [(s["status"], s["stopped_at"], s["step"]) for s in states] == [("done", 100, 600), ("done", None, 600)]
    first, second = (json.loads((p.folder / "result.json").read_text()) for p in planned)
    assert [e["step"] for e in first["evals"]] == [100] and [e["step"] for e in second["evals"]][-1] == 600
    assert first["wall_s"] < second["wall_s"] and states[0]["wall_s"] < states[1]["wall_s"]
