"""The sample-efficiency benchmark as a sweep: benchmarks/sweeps/sample_efficiency.toml is what the builder makes
from the harness's tables (never edited by hand), it reads and checks, its trials are the harness's runs (same
names, arms, budgets, hyperparameters), and a baseline trial builds the harness's model."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from fplc.sweep import read, validate
from fplc.sweep.config import Sweep

ROOT = Path(__file__).resolve().parent.parent
SWEEP = ROOT / "benchmarks" / "sweeps" / "sample_efficiency.toml"


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)
    spec.loader.exec_module(module)
    return module


builder = _load(ROOT / "benchmarks" / "sweeps" / "build_sample_efficiency.py", "build_sample_efficiency")


def test_the_committed_sweep_file_is_the_builders_output():
    assert SWEEP.read_text(encoding="utf-8") == builder.build(), \
        "rebuild it: .venv/bin/python benchmarks/sweeps/build_sample_efficiency.py"


def test_its_trials_are_the_harness_runs():
    h = builder.harness()
    trials = read(SWEEP).trials
    assert len(trials) == len(h.ENVS) * len(builder.DEFAULT_ALGOS) * 5 + 5 * len(h.TEN_SEED_ENVS)
    by_name = {t.name: t for t in trials}
    for env in h.TEN_SEED_ENVS:  # BPG's 10 seeds there, one batched job
        bpg = [t for t in trials if t.env == env and t.arm == "bpg"]
        assert sorted(t.seed for t in bpg) == list(range(10)) and all(t.batch_seeds for t in bpg)
    assert not any(t.batch_seeds for t in trials if t.arm != "bpg")
    for env in h.ENVS:
        for algo in builder.DEFAULT_ALGOS:
            key = h.RunKey(env, algo, 3)
            trial = by_name[key.name]  # the harness's run name is the trial's
            assert trial.arm == algo and trial.steps == h.DEFAULT_STEPS[env] and trial.threshold == h.STOP_AT[env]
            if algo in h.BPG_VARIANTS:
                variant = h.BPG_VARIANTS[algo]
                assert trial.learner == variant.get("algo", "bpg")
                assert trial.no_fpl == variant.get("no_fpl", False)
            else:
                expected = h._jsonable(h.baseline_params(algo, env))
                assert trial.learner == "sb3:" + h.BASELINE_VARIANTS.get(algo, algo)
                assert {k: v for k, v in trial.hyperparameters.items() if k != "eval_episodes"} == expected


def test_the_pendulum_part_checks_and_a_zoo_schedule_builds():
    pytest.importorskip("stable_baselines3")
    sweep = read(SWEEP)
    pendulum = Sweep(sweep.name, sweep.path, "", [t for t in sweep.trials if t.env == "Pendulum-v1" and t.seed == 0])
    assert validate.check(pendulum) == []
    import gymnasium as gym

    from fplc.sweep import sb3

    lander = next(t for t in sweep.trials if t.name == "LunarLanderContinuous-v3__sac__s0")
    assert lander.hyperparameters["learning_rate"] == ["lin", 7.3e-4, 500_000]
    small = type(lander)(**{**lander.to_dict(), "hyperparameters": {**lander.hyperparameters, "buffer_size": 1000}})
    env = gym.make(lander.env)
    try:
        model = sb3.make_model(small, env)
        # the zoo's linear decay over ITS 500k steps, replayed over our 60k: at our last step lr0 * (1 - 60k/500k)
        assert model.lr_schedule(0.0) == pytest.approx(7.3e-4 * (1 - 60_000 / 500_000))
    finally:
        env.close()


def test_every_benchmark_trial_uses_the_benchmarks_evaluator():
    trials = read(SWEEP).trials
    assert {t.evaluator for t in trials} == {"gymnasium"} and all(t.eval_every == 1000 for t in trials)
    assert all(t.hyperparameters["eval_episodes"] == 10 for t in trials)


@pytest.mark.slow
def test_a_benchmark_trial_reproduces_the_legacy_harness_run(tmp_path):
    """The sweep's protocol is the legacy harness's: SAC on Pendulum, seed 0, evaluated at step 1000 by the
    gymnasium evaluator, gives the committed legacy run JSON's ten episode returns exactly (same libraries)."""
    pytest.importorskip("stable_baselines3")
    import importlib.metadata as md
    import json

    from cpu_kind import on_the_recording_kind
    from fplc.sweep import trial as trial_mod
    from fplc.sweep.evaluation import RESULT_FILE

    legacy_path = ROOT / "benchmarks" / "results" / "runs" / "Pendulum-v1__sac__s0.json"
    if not legacy_path.is_file():
        pytest.skip("no legacy run in this checkout")
    legacy = json.loads(legacy_path.read_text())
    versions = {name: md.version(name) for name in ("torch", "gymnasium", "stable-baselines3")}
    if any(legacy["versions"].get(name) != v for name, v in versions.items()):
        pytest.skip(f"the legacy run was made with other libraries ({legacy['versions']})")
    [trial] = [t for t in read(SWEEP).trials if t.name == "Pendulum-v1__sac__s0"]
    short = type(trial)(**{**trial.to_dict(), "steps": 1000, "stop_at_threshold": False})
    state = trial_mod.run(short, tmp_path / trial.name)
    assert state["status"] == "done", Path(state["log"]).read_text()
    [row] = json.loads((tmp_path / trial.name / RESULT_FILE).read_text())["evals"]
    assert row["step"] == legacy["evals"][0]["step"] == 1000
    result = json.loads((tmp_path / trial.name / RESULT_FILE).read_text())
    assert result["eval_seeds"] == legacy["eval_seeds"] and len(row["returns"]) == len(legacy["evals"][0]["returns"])
    if not on_the_recording_kind():  # the SB3 run itself rounds otherwise here (tests/cpu_kind.py)
        pytest.skip("the legacy run's returns were recorded on another CPU kind; its float32 kernels round otherwise")
    assert row["returns"] == legacy["evals"][0]["returns"] and row["mean"] == legacy["evals"][0]["mean"]
