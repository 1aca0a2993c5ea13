"""`fplc sweep`: the sweep file and its trials, the checks before any trial starts, one trial in process (no Ray),
resume, the report (statistics, the benchmark's JSONs), and one local-Ray run through the CLI."""

from __future__ import annotations

import inspect
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import fplc
from fplc.cli import app
from fplc.sweep import SweepError, read
from fplc.sweep import config as sweep_config
from fplc.sweep import driver, report
from fplc.sweep import trial as trial_mod

ROOT = Path(__file__).resolve().parent.parent
PENDULUM = ROOT / "specs" / "pendulum.fpl"
HAS_PARAMS = "params" in inspect.signature(fplc.load).parameters  # spec `param` declarations (issue 14, item 1)
runner = CliRunner()


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def small(tmp_path: Path, extra: str = "", name: str = "small", **keys) -> Path:
    """A sweep of short Pendulum trainings (seeds 0 and 1, 200 steps, evaluations at 100 and 200)."""
    values = {"name": f'"{name}"', "spec": f'"{PENDULUM}"', "env": '"Pendulum-v1"', "learner": '"bpg"',
              "seeds": "[0, 1]", "steps": "200", "eval_every": "100", "threshold": "-1000", **keys}
    body = "\n".join(f"{k} = {v}" for k, v in values.items())
    return write(tmp_path / f"{name}.toml", body + "\n[hyperparameters]\neval_episodes = 1\n" + extra)


# ---------------------------------------------------------------------------------------------- the sweep file
def test_grids_expand_into_named_trials(tmp_path):
    path = write(tmp_path / "s.toml", f"""
name = "grid"
spec = "{PENDULUM}"
env = "Pendulum-v1"
learner = ["bpg", "fpl-sac"]
seeds = "0-2"
steps = 500
[hyperparameters]
batch_size = [64, 128]
actor_hidden = [[32, 32]]
""")
    sweep = read(path)
    assert len(sweep.trials) == 2 * 2 * 3
    names = [t.name for t in sweep.trials]
    assert len(set(names)) == len(names)
    assert "Pendulum-v1__bpg-batch_size=64__s0" in names  # the varying hyperparameter names the arm
    first = sweep.trials[0]
    assert first.hyperparameters == {"batch_size": 64, "actor_hidden": [32, 32]}  # [[...]]: one list value
    assert first.steps == 500 and first.eval_every == 1000 and first.seed == 0


def test_groups_override_the_top_level_and_labels_name_arms(tmp_path):
    path = write(tmp_path / "s.toml", f"""
name = "groups"
spec = "{PENDULUM}"
env = "Pendulum-v1"
seeds = [0]
[hyperparameters]
learning_starts = 500
[[group]]
learner = "bpg"
[[group]]
learner = "bpg"
label = "bpg-warm200"
hyperparameters = {{ learning_starts = 200 }}
[[group]]
learner = "sb3:sac"
steps = 300
""")
    trials = read(path).trials
    # learning_starts varies across the sweep, so it names the arms that have no label
    assert [t.arm for t in trials] == ["bpg-learning_starts=500", "bpg-warm200", "sb3-sac-learning_starts=500"]
    assert [t.hyperparameters["learning_starts"] for t in trials] == [500, 200, 500]
    assert trials[2].steps == 300 and trials[2].is_baseline


def test_two_groups_making_the_same_trial_is_an_error(tmp_path):
    path = write(tmp_path / "s.toml", f'name = "d"\nspec = "{PENDULUM}"\nenv = "Pendulum-v1"\nseeds = [0]\n'
                                      '[[group]]\nlearner = "bpg"\n[[group]]\nlearner = "bpg"\n')
    with pytest.raises(SweepError, match="defined twice.*label"):
        read(path)


@pytest.mark.parametrize("text, message", [
    ('name = "x"\nspce = "a.fpl"\n', r"s\.toml:2:1: unknown key `spce` at the top level \(did you mean `spec`\?\)"),
    ('name = "x"\n[[group]]\n  sede = 3\n', r"s\.toml:3:3: unknown key `sede` in \[\[group\]\] number 1 "
                                            r"\(did you mean `seed`\?\)"),
    ('name = "x"\nspec = "a.fpl"\nenv = "E-v1"\nlearner = "bpg"\nseeds = [-1]\n', r"s\.toml:5:1: seeds must be"),
    ('name = "x"\nspec = "a.fpl"\nenv = "E-v1"\nlearner = "bpg"\nseeds = [0]\nsteps = "many"\n',
     r"s\.toml:6:1: `steps` must be an integer ≥ 1"),
    ('name = "x"\nspec = "a.fpl"\nenv = "E-v1"\nlearner = "sb3:ppo"\nseeds = [0]\n', r"unknown baseline 'sb3:ppo'"),
    ('name = "x"\nspec = "a.fpl"\nenv = "E-v1"\nlearner = "bpg"\nseeds = [0]\n[params]\np = ["a"]\n',
     r"s\.toml:7:1: spec parameter `p` takes numbers"),
    ('name = "../up"\n', r"`name` must be a string of letters"),
    ('name = "x"\nspec = [\n', r"not valid TOML"),
    ('spec = "a.fpl"\n', r"needs a `name"),
    ('name = "x"\nspec = "a.fpl"\nenv = "E-v1"\nlearner = "bpg"\nseeds = [0]\nevaluator = "gym"\n',
     r"s\.toml:6:1: `evaluator` must be \"trainer\" or \"gymnasium\""),
])
def test_bad_sweep_files_name_the_line_and_the_fix(tmp_path, text, message):
    with pytest.raises(SweepError, match=message):
        read(write(tmp_path / "s.toml", text))


def test_cli_bad_input_exits_1_before_any_trial(tmp_path):
    bad = write(tmp_path / "s.toml", 'name = "x"\nspce = "a.fpl"\n')
    result = runner.invoke(app, ["sweep", str(bad), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and "did you mean `spec`" in result.output
    assert not (tmp_path / "out").exists()
    assert runner.invoke(app, ["sweep", str(tmp_path / "missing.toml")]).exit_code == 2
    assert runner.invoke(app, ["sweep", str(bad), "--max-concurrent", "0"]).exit_code == 2


def test_checks_before_any_trial_env_learner_hyperparameters(tmp_path):
    path = small(tmp_path, env='["Pendulum-v1", "NoSuchEnv-v9"]', learner='["bpg", "sb3:sac"]',
                 extra="batch_sise = 3\n")
    result = runner.invoke(app, ["sweep", str(path), "--dry-run", "--out", str(tmp_path / "out")])
    assert result.exit_code == 1, result.output
    assert "NoSuchEnv-v9" in result.output
    assert "unknown hyperparameter(s) batch_sise" in result.output  # the fplc learner's
    assert "sb3:sac takes no hyperparameter `batch_sise`" in result.output  # the baseline's
    assert "no trial was started" in result.output
    assert not (tmp_path / "out").exists()


def test_dry_run_lists_the_trials(tmp_path):
    result = runner.invoke(app, ["sweep", "--dry-run", str(small(tmp_path)), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "small: 2 trials (2 new, 0 to resume, 0 done)" in result.output
    assert "new    Pendulum-v1__bpg__s0  (bpg; Pendulum-v1; seed 0; 200 steps; hyperparameters eval_episodes=1)" \
        in result.output


@pytest.mark.skipif(not HAS_PARAMS, reason="spec parameters (issue 14 item 1) are not in this fplc yet")
def test_parameter_grids_are_checked_per_value(tmp_path):
    source = PENDULUM.read_text(encoding="utf-8")
    assert "utility = angle^2 ∧^0 actuation" in source
    spec = write(tmp_path / "p.fpl", source.replace("utility = angle^2 ∧^0 actuation",
                                                    "param p = 0\nutility = angle^2 ∧^p actuation"))
    good = fplc.load(spec, params={"p": -1})
    assert good.params["p"] == -1
    sweep = small(tmp_path, spec=f'"{spec}"', extra="[params]\np = [-1, 0.5]\n")
    result = runner.invoke(app, ["sweep", str(sweep), "--dry-run", "--out", str(tmp_path / "out")])
    assert result.exit_code == 1, result.output
    assert "with p=0.5 does not check" in result.output  # the value that breaks the rule, with the checker's words
    undeclared = small(tmp_path, name="undeclared", extra="[params]\nq = [1]\n")
    result = runner.invoke(app, ["sweep", str(undeclared), "--dry-run", "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and "q" in result.output


# ---------------------------------------------------------------------------------------------- one trial
def test_a_trial_in_process_writes_a_run_and_streams_its_evaluations(tmp_path):
    trial = read(small(tmp_path)).trials[0]
    events = []
    state = trial_mod.run(trial, tmp_path / "t", report=events.append)
    assert state["status"] == "done", (tmp_path / "t" / "log.txt").read_text()
    assert [e["step"] for e in events] == [100, 200]
    assert all(math.isfinite(e["utility"]) for e in events)
    run_dir = Path(state["run_dir"])
    assert (run_dir / "checkpoint.pt").is_file() and (run_dir / "config.json").is_file()
    assert json.loads((tmp_path / "t" / "trial.json").read_text())["last_eval"]["step"] == 200


def test_a_crashing_trial_is_reported_with_its_log(tmp_path):
    trial = read(small(tmp_path)).trials[0]
    broken = sweep_config.Trial(**{**trial.to_dict(), "spec": str(tmp_path / "gone.fpl")})
    state = trial_mod.run(broken, tmp_path / "t")
    assert state["status"] == "failed" and "gone.fpl" in state["error"]
    log = Path(state["log"]).read_text()
    assert "Traceback" in log and "gone.fpl" in log


def test_resume_skips_finished_trials_and_continues_interrupted_ones(tmp_path):
    out = tmp_path / "out"
    sweep = read(small(tmp_path))
    planned = driver.plan(sweep, out, resume=False)
    assert [p.action for p in planned] == ["new", "new"]
    driver.write_sweep_file(sweep, out)
    trial_mod.run(sweep.trials[0], planned[0].folder)
    listed = report.load(out / "small")  # the second trial has not started: listed apart, not counted
    assert [(r.seed, r.status) for r in listed] == [(0, "done"), (1, "not started")]
    assert "seed 1: not started" in report.markdown(listed, report.summaries(listed, {}, 100), None, "t")
    with pytest.raises(SweepError, match="--resume"):
        driver.plan(sweep, out, resume=False)
    longer = read(small(tmp_path, steps="300"))  # the budget may grow: the trial continues from its checkpoint
    assert [p.action for p in driver.plan(sweep, out, resume=True)] == ["done", "new"]
    p = driver.plan(longer, out, resume=True)[0]
    assert p.action == "resume"
    state = trial_mod.run(p.trial, p.folder, resume=True)
    assert state["status"] == "done" and state["step"] == 300 and state["attempts"] == 2
    rows = [r for r in (Path(state["run_dir"]) / "metrics.csv").read_text().splitlines() if r.startswith("eval,")]
    assert [int(r.split(",")[1]) for r in rows] == [100, 200, 300]  # one run, continued (not restarted)
    changed = read(small(tmp_path, learner='"fpl-td3"', name="small"))
    changed_trial = sweep_config.Trial(**{**changed.trials[0].to_dict(), "name": sweep.trials[0].name})
    changed.trials[0] = changed_trial
    with pytest.raises(SweepError, match="other settings.*learner"):
        driver.plan(changed, out, resume=True)


def test_a_baseline_runs_as_a_trial(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    import tempfile

    # SB3 makes an empty folder tempdir/SB3-<date> for every learn() without a logger of the caller's: a trial
    # sets its own, so a sweep leaves nothing in the user's temporary directory.
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    path = small(tmp_path, learner='"sb3:td3"', seeds="[0]", extra="noise_std = 0.1\nlearning_starts = 100\n")
    trial = read(path).trials[0]
    state = trial_mod.run(trial, tmp_path / "t")
    assert state["status"] == "done", (tmp_path / "t" / "log.txt").read_text()
    evals = report.read_evals(Path(state["run_dir"]) / "metrics.csv")
    assert [e[0] for e in evals] == [100, 200] and all(math.isfinite(e[1]) for e in evals)
    assert list(scratch.iterdir()) == []


# ---------------------------------------------------------------------------------------------- the report
def _run(seed, steps_returns, budget=3000, arm="a"):
    return report.Run(env="E-v1", arm=arm, seed=seed, budget=budget, status="done",
                      evals=[(s, r, 0.5) for s, r in steps_returns], threshold=0.0)


def test_failures_count_in_steps_to_threshold():
    runs = [_run(0, [(1000, -1), (2000, 1), (3000, 1)]), _run(1, [(1000, 1), (2000, 1), (3000, 1)]),
            _run(2, [(1000, -1), (2000, -1), (3000, -1)])]
    s = report.summarize(runs, 0.0, reps=500)
    assert s.reached == 2 and s.n == 3
    assert s.median_steps == 2000.0
    assert s.median_ci[1] > s.budget  # the interval reaches the failure: "> budget"
    assert "> 3,000" in report._ci_steps(s.median_ci, s.budget)
    assert s.final_iqm == pytest.approx(1 / 3)  # three runs: trim_mean cuts none, the IQM is their mean
    assert s.final_median == 1.0 and s.final_utility == 0.5
    all_fail = report.summarize([runs[2], _run(3, [(3000, -5)])], 0.0, reps=500)
    assert all_fail.reached == 0 and report._steps(all_fail.median_steps, all_fail.budget) == "> 3,000"


def test_iqm_is_the_mean_of_the_middle_half():
    assert report.iqm([1, 2, 3, 4, 100, -100, 5, 6]) == pytest.approx(np.mean([2, 3, 4, 5]))


def test_report_reads_the_committed_benchmark_runs(tmp_path):
    runs_dir = ROOT / "benchmarks" / "results" / "runs"
    if not any(runs_dir.glob("*.json")):
        pytest.skip("no benchmark results in this checkout")
    result = runner.invoke(app, ["sweep", "report", str(runs_dir), "--out", str(tmp_path), "--threshold",
                                 "Pendulum-v1=-170", "--reps", "200"])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "report.md").read_text()
    assert "| Pendulum-v1 | bpg | – | " in text and (tmp_path / "report.png").stat().st_size > 1000
    assert runner.invoke(app, ["sweep", "report", str(runs_dir), "--threshold", "nonsense"]).exit_code == 2
    # the benchmark's thresholds from its sweep file
    result = runner.invoke(app, ["sweep", "report", str(runs_dir), "--out", str(tmp_path / "b"), "--reps", "200",
                                 "--sweep", str(ROOT / "benchmarks" / "sweeps" / "sample_efficiency.toml")])
    assert result.exit_code == 0, result.output
    assert "| Pendulum-v1 | bpg | – | " in (text := (tmp_path / "b" / "report.md").read_text())
    assert "no threshold" not in text and "| -170 |" in text


def test_report_of_an_empty_folder_is_a_clear_error(tmp_path):
    result = runner.invoke(app, ["sweep", "report", str(tmp_path)])
    assert result.exit_code == 1 and "neither trial folders" in result.output


# ---------------------------------------------------------------------------------------------- Ray
def test_sweep_does_not_load_ray_for_other_commands():
    code = "import sys, fplc.cli; assert 'ray' not in sys.modules and 'torch' not in sys.modules, sorted(sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_an_unreachable_address_is_an_error_before_any_trial(tmp_path):
    pytest.importorskip("ray")
    result = runner.invoke(app, ["sweep", str(small(tmp_path)), "--address", "127.0.0.1:1", "--out",
                                 str(tmp_path / "out")])
    assert result.exit_code == 1 and "cannot reach a Ray head" in result.output, result.output
    assert not any((tmp_path / "out").glob("*/*/trial.json"))
    assert runner.invoke(app, ["sweep", str(small(tmp_path)), "--address", "nohost",
                               "--out", str(tmp_path / "out")]).exit_code == 1


def test_a_second_driver_on_the_same_folder_is_refused(tmp_path):
    """The legacy harness skipped runs a live process was writing; a sweep's folder has one driver at a time."""
    path = small(tmp_path)
    held = driver.FolderLock(tmp_path / "out" / "small")
    try:
        with pytest.raises(SweepError, match=r"is being run by fplc sweep, pid \d+"):
            driver.FolderLock(tmp_path / "out" / "small")
        result = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out")])
        assert result.exit_code == 1 and "is being run by" in result.output, result.output
        assert not any((tmp_path / "out").glob("*/*/trial.json"))
    finally:
        held.release()
    driver.FolderLock(tmp_path / "out" / "small").release()  # released: the next driver gets it


def test_a_local_sweep_runs_then_resumes_to_nothing_and_reports(tmp_path):
    pytest.importorskip("ray")
    fplc_bin = Path(sys.executable).with_name("fplc")
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")
    path = small(tmp_path)
    command = [str(fplc_bin), "sweep", str(path), "--out", str(tmp_path / "sweeps"), "--max-concurrent", "2"]
    first = subprocess.run(command, capture_output=True, text=True, env=env, timeout=240, cwd=tmp_path)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "2 of 2 trials done" in first.stdout
    again = subprocess.run(command + ["--resume"], capture_output=True, text=True, env=env, timeout=240,
                           cwd=tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "(0 new, 0 to resume, 2 done)" in again.stdout and "nothing to run" in again.stdout
    folder = tmp_path / "sweeps" / "small"
    result = runner.invoke(app, ["sweep", "report", str(folder), "--reps", "200"])
    assert result.exit_code == 0, result.output
    assert "| Pendulum-v1 | bpg | – | 2 | -1000 |" in (folder / "report.md").read_text()


def test_stop_at_threshold_ends_a_trial_at_its_first_evaluation_there(tmp_path):
    path = small(tmp_path, threshold="-1e9", stop_at_threshold="true", seeds="[0]", steps="300")
    trial = read(path).trials[0]
    state = trial_mod.run(trial, tmp_path / "small" / trial.name)
    assert state["status"] == "done" and state["stopped_at"] == 100 and state["step"] == 300  # complete: not resumed
    [run] = report.load(tmp_path / "small")
    assert [e[0] for e in run.evals] == [100] and not run.full  # left out of final values and curves
    assert report.summarize([run], -1e9, reps=100).median_steps == 100
    with pytest.raises(SweepError, match="needs a `threshold`"):
        read(small(tmp_path, name="nothreshold", stop_at_threshold="true", threshold="{}"))


def test_a_stopped_trial_continues_when_the_sweep_no_longer_stops_and_keeps_one_curve(tmp_path):
    """Turning stop_at_threshold off makes a trial that stopped there a trial to resume: it continues from the
    checkpoint of its stopping step. The gymnasium evaluator's rows (per-episode returns) are in result.json."""
    stopping = read(small(tmp_path, threshold="-1e9", stop_at_threshold="true", seeds="[0]", steps="300",
                          evaluator='"gymnasium"'))
    out = tmp_path / "out"
    [p] = driver.plan(stopping, out, resume=True)
    state = trial_mod.run(p.trial, p.folder)
    assert state["status"] == "done" and state["stopped_at"] == 100
    assert [p.action for p in driver.plan(stopping, out, resume=True)] == ["done"]
    full = read(small(tmp_path, name="small2", threshold="-1e9", seeds="[0]", steps="300", evaluator='"gymnasium"'))
    full.name = stopping.name
    [p] = driver.plan(full, out, resume=True)
    assert p.action == "resume"
    state = trial_mod.run(p.trial, p.folder, resume=True)
    assert state["status"] == "done" and state["stopped_at"] is None and state["step"] == 300
    result = json.loads((p.folder / "result.json").read_text())
    assert [e["step"] for e in result["evals"]] == [100, 200, 300] and result["resumed_at"] == [100]
    assert result["evaluator"] == "gymnasium" and all(len(e["returns"]) == 1 for e in result["evals"])
    assert all(0 <= e["utility"] <= 1 for e in result["evals"]) and result["threshold_step"] == 100
    assert "resuming" in Path(state["log"]).read_text()
    [run] = report.load(out / "small")
    assert run.full and [e[1] for e in run.evals] == [e["mean"] for e in result["evals"]]


def test_docs_name_every_key_of_a_sweep_file():
    text = (ROOT / "docs" / "sweeps.md").read_text(encoding="utf-8")
    missing = [k for k in {**sweep_config.TRIAL_KEYS, **sweep_config.TOP_KEYS}
               if f"`{k}`" not in text and f"`[{k}]`" not in text and f"`[[{k}]]`" not in text]
    assert not missing, f"docs/sweeps.md does not describe {missing}"


@pytest.mark.skipif(not HAS_PARAMS, reason="spec parameters (issue 14 item 1) are not in this fplc yet")
def test_the_example_sweep_is_two_priorities_by_three_seeds(tmp_path):
    path = ROOT / "examples" / "sweep_pendulum.toml"
    assert len(path.read_text(encoding="utf-8").splitlines()) <= 13
    result = runner.invoke(app, ["sweep", str(path), "--dry-run", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "pendulum-p: 6 trials (6 new" in result.output
    assert "new    Pendulum-v1__bpg__p=-1__s2  (bpg; Pendulum-v1; seed 2; 10000 steps; params p=-1)" in result.output


def test_the_progress_display_counts_trials_and_keeps_the_best_utility(tmp_path):
    from rich.console import Console

    from fplc.cli import sweep as cli_sweep

    planned = driver.plan(read(small(tmp_path)), tmp_path / "out", resume=False)
    display = cli_sweep._Display(planned, live=False)
    names = [p.trial.name for p in planned]
    display("start", {"trial": names[0], "host": "h", "node_id": "n" * 56})
    display("start", {"trial": names[1], "host": "h", "node_id": "m" * 56})
    display("eval", {"trial": names[0], "step": 100, "total": 200, "return": -900.0, "utility": 0.4})
    display("eval", {"trial": names[1], "step": 100, "total": 200, "return": -800.0, "utility": 0.6})
    display("end", {"trial": {"name": names[1]}, "status": "failed", "error": "boom", "log": "x/log.txt"})
    assert display._header() == (f"trials: 0 done, 1 running, 1 failed, 0 pending of 2 · best utility 0.600 "
                                 f"({names[1]})")
    display("eval", {"trial": names[1], "step": 200, "total": 200, "return": 0.0, "utility": 0.9})  # arrived late
    assert list(display.running) == [names[0]] and display.best == (0.9, names[1])
    console = Console(record=True, width=160)
    console.print(display._render())
    text = console.export_text()
    assert f"{names[0]} │ h nnnnnnnn │ 100/200 │ -900.0 │   0.400" in text


def test_a_stop_request_ends_a_trial_with_a_checkpoint_and_resume_finishes_it(tmp_path):
    trial = read(small(tmp_path, steps="3000", seeds="[0]", eval_every="0")).trials[0]
    state = trial_mod.run(trial, tmp_path / "t", should_stop=lambda: True)  # asked after 2 s, as the driver would
    assert state["status"] == "interrupted", Path(state["log"]).read_text()
    assert 0 < state["step"] < 3000 and "checkpoint saved" in Path(state["log"]).read_text()
    state = trial_mod.run(trial, tmp_path / "t", resume=True)
    assert state["status"] == "done" and state["step"] == 3000 and state["attempts"] == 2
    assert "resuming" in Path(state["log"]).read_text()


def test_a_result_records_the_cpu_kind_its_float32_numbers_depend_on():
    """A seed repeats bit for bit only on the same kind of CPU (tests/cpu_kind.py), so every result.json's
    `versions` says which kind made it: the processor's model and, torch being loaded, its kernels' instruction set."""
    torch = pytest.importorskip("torch")
    from fplc.sweep.evaluation import versions

    cpu = versions()["cpu"]
    assert isinstance(cpu, str) and cpu.endswith(f"({torch.backends.cpu.get_cpu_capability()})") and len(cpu) > 8
