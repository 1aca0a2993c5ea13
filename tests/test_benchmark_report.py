"""The benchmark's bookkeeping: steps to threshold, aggregation with failures, reading the legacy run JSONs
together with the sweep trials' result.json, and the harness's command line (now a sweep).

Synthetic curves only; nothing here trains (the command-line tests run `fplc sweep --dry-run`)."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _load(name: str, as_name: str):
    spec = importlib.util.spec_from_file_location(as_name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[as_name] = module
    spec.loader.exec_module(module)
    return module


report = _load("report", "fplc_bench_report")
harness = _load("sample_efficiency", "fplc_bench_harness")


def curve(*means, every=1000):
    return [{"step": every * (i + 1), "mean": float(m), "std": 0.0} for i, m in enumerate(means)]


def run(env="Pendulum-v1", algo="sac", seed=0, means=(), steps=None, status="done", **extra):
    evals = curve(*means)
    return {"env": env, "algo": algo, "seed": seed, "steps": steps or 1000 * len(means), "status": status,
            "evals": evals, **extra}


# ------------------------------------------------------------------------------------------ steps to threshold
def test_first_eval_at_or_above_threshold():
    assert report.steps_to_threshold(curve(-900, -300, -170, -150), -170) == 3000  # equality counts


def test_first_crossing_wins_even_if_the_curve_falls_back():
    assert report.steps_to_threshold(curve(-900, -160, -800, -150), -170) == 2000


def test_never_reaching_is_none():
    assert report.steps_to_threshold(curve(-900, -300, -171), -170) is None
    assert report.steps_to_threshold([], -170) is None


def test_unsorted_evals_are_read_in_step_order():
    evals = [{"step": 3000, "mean": -100.0}, {"step": 1000, "mean": -500.0}, {"step": 2000, "mean": -150.0}]
    assert report.steps_to_threshold(evals, -170) == 2000


# ------------------------------------------------------------------------------------------ aggregation
def test_failures_count_in_seeds_success_rate_and_median():
    runs = [
        run(seed=0, means=(-900, -160, -150, -150)),        # 2000
        run(seed=1, means=(-900, -900, -160, -150)),        # 3000
        run(seed=2, means=(-900, -900, -900, -900)),        # fail
        run(seed=3, means=(-900, -900, -900, -900)),        # fail
        run(seed=4, means=(-100, -100, -100, -100)),        # 1000
    ]
    s = report.summarize(runs, "Pendulum-v1", "sac", -170)
    assert s.n == 5 and s.successes == 3
    assert s.success_rate == pytest.approx(0.6)
    assert s.steps == (2000, 3000, None, None, 1000)
    # Sorted with failures as +inf: 1000, 2000, 3000, inf, inf -> the median is 3000, not 2000 (successes only).
    assert s.median == 3000
    assert s.median_of_successes == 2000
    assert s.budget == 4000


def test_median_is_a_failure_when_most_runs_fail():
    runs = [run(seed=i, means=(-900, -900)) for i in range(3)] + [run(seed=3, means=(-100, -100))]
    s = report.summarize(runs, "Pendulum-v1", "sac", -170)
    assert math.isinf(s.median)
    assert report.format_steps(s.median, s.budget) == "> 2k"
    assert s.success_rate == 0.25


def test_even_count_median_averages_the_middle_two():
    runs = [run(seed=0, means=(-100,)), run(seed=1, means=(-900, -100, -100))]
    s = report.summarize(runs, "Pendulum-v1", "sac", -170)
    assert s.median == 1500


def test_unfinished_runs_and_other_groups_are_not_counted():
    runs = [
        run(seed=0, means=(-100,)),
        run(seed=1, means=(-900,), status="running"),  # not failed yet
        run(seed=2, algo="ddpg", means=(-100,)),
        run(seed=3, env="Hopper-v5", means=(3000,)),
    ]
    s = report.summarize(runs, "Pendulum-v1", "sac", -170)
    assert s.n == 1 and s.seeds == (0,)


def test_empty_group_is_nan_not_zero():
    s = report.summarize([], "Pendulum-v1", "sac", -170)
    assert s.n == 0 and math.isnan(s.median) and math.isnan(s.success_rate)
    assert report.format_steps(s.median, s.budget) == "–"


def test_learning_curve_mean_and_std_over_common_steps():
    a = run(seed=0, means=(-1000, -500, -200))
    b = run(seed=1, means=(-800, -300))  # shorter: only the first two steps are common
    steps, mean, std, n = report.learning_curve([a, b])
    assert steps == [1000, 2000] and n == 2
    assert mean == [-900, -400]
    assert std == [100, 100]


def test_report_writes_table_with_failures(tmp_path):
    runs_dir = tmp_path / "runs"
    runs_dir.mkdir()
    for i, means in enumerate([(-900, -160), (-900, -900)]):
        (runs_dir / f"Pendulum-v1__bpg__s{i}.json").write_text(json.dumps(run(algo="bpg", seed=i, means=means)))
    doc = tmp_path / "bench.md"
    assert report.main(["--runs-dir", str(runs_dir), "--plots-dir", str(tmp_path), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert "| Pendulum-v1 | -170 | BPG | > 2k | 1/2 (50%) | 2 | 2k | 2.0k |" in text
    assert (tmp_path / "sample_efficiency.png").stat().st_size > 0


# ------------------------------------------------------------------------------------------ the harness: a sweep
def test_parse_seeds():
    assert harness.parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert harness.parse_seeds("0-1,5,1") == [0, 1, 5]


def test_the_old_command_builds_the_benchmark_sweep_and_plans_it(tmp_path, capsys):
    """`--dry-run` writes the sweep file and has `fplc sweep --resume --dry-run` list its trials, named as the
    legacy run JSONs; a trial with a result already there is done."""
    assert harness.main(["--envs", "Pendulum-v1", "--algos", "sac,bpg-utd2", "--seeds", "0", "--steps", "3000",
                         "--stop-at-threshold", "--out", str(tmp_path), "--dry-run"]) == 0
    from fplc.sweep import read

    sweep = read(tmp_path / "sample-efficiency" / "sweep.toml")
    by_name = {t.name: t for t in sweep.trials}
    assert set(by_name) == {"Pendulum-v1__sac__s0", "Pendulum-v1__bpg-utd2__s0"}
    utd2 = by_name["Pendulum-v1__bpg-utd2__s0"]
    assert utd2.learner == "bpg" and utd2.steps == 3000 and utd2.stop_at_threshold and utd2.threshold == -170
    assert utd2.hyperparameters == {"eval_episodes": 10, "learning_starts": 200, "updates_per_step": 2}
    assert utd2.evaluator == "gymnasium" and by_name["Pendulum-v1__sac__s0"].learner == "sb3:sac"
    assert harness.main(["--envs", "Pendulum-v1", "--algos", "sac", "--seeds", "0", "--out", str(tmp_path),
                         "--name", "full", "--dry-run"]) == 0
    assert not read(tmp_path / "full" / "sweep.toml").trials[0].stop_at_threshold  # the old default: full curves


def test_bad_arguments_are_messages_not_tracebacks(tmp_path, capsys):
    assert harness.main(["--envs", "CartPole-v1", "--algos", "ppo", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown env 'CartPole-v1'" in err and "unknown algorithm 'ppo'" in err
    assert harness.main(["--runs-dir", str(tmp_path), "--dry-run"]) == 2  # retired: says what replaces it
    assert "--runs-dir is retired" in (err := capsys.readouterr().err) and "--out" in err
    assert harness.main(["--seeds", "x", "--out", str(tmp_path)]) == 2
    assert harness.main(["--jobs", "0", "--out", str(tmp_path)]) == 2
    assert not any(tmp_path.iterdir())  # nothing was written


def test_hyperparameter_table_covers_every_baseline_and_env():
    for algo in ("sac", "tqc", "crossq", "ddpg"):
        assert set(harness.HYPERPARAMS[algo]) == set(harness.ENVS)


def test_ablation_rows_average_final_metrics_over_finished_seeds():
    runs = [
        run(env="Hopper-v5", algo="bpg-afv0", seed=0, means=(500,),
            final={"eval/return": 1000.0, "eval/utility": 0.2, "fq_fv_abs_error": 0.6, "fq_minus_fv_mean": 0.5}),
        run(env="Hopper-v5", algo="bpg-afv0", seed=1, means=(500,),
            final={"eval/return": 2000.0, "eval/utility": 0.4, "fq_fv_abs_error": 0.4, "fq_minus_fv_mean": 0.3}),
        run(env="Hopper-v5", algo="bpg-afv0", seed=2, means=(500,), status="running"),
    ]
    (row,) = report.ablation_rows(runs, "Hopper-v5")
    assert row["algo"] == "bpg-afv0" and row["n"] == 2
    assert row["eval/return"] == pytest.approx((1500.0, 500.0, 2))
    assert row["fq_fv_abs_error"] == pytest.approx((0.5, 0.1, 2))


def test_stop_thresholds_are_the_reports_strictest():
    assert harness.STOP_AT == {env: max(ts) for env, ts in report.THRESHOLDS.items()}


def test_stopped_run_counts_as_success_at_every_lower_threshold():
    r = run(seed=0, means=(-900, -190, -160), steps=20000, stopped_at=3000)
    assert report.summarize([r], "Pendulum-v1", "sac", -170).steps == (3000,)
    assert report.summarize([r], "Pendulum-v1", "sac", -200).steps == (2000,)


def test_components_table_averages_the_last_evaluation_of_runs_that_recorded_them():
    a = run(env="Reacher-v5", algo="bpg", seed=0, means=(-20, -8))
    a["evals"][-1]["components"] = {"reward_ctrl": -3.0, "reward_dist": -5.0}
    b = run(env="Reacher-v5", algo="bpg", seed=1, means=(-20, -6))
    b["evals"][-1]["components"] = {"reward_ctrl": -1.0, "reward_dist": -5.0}
    old = run(env="Reacher-v5", algo="sac", seed=0, means=(-5,))  # from before components were recorded
    lines = report.components_table([a, b, old], ["Reacher-v5"])
    assert "| Reacher-v5 | BPG | 2 | -7.0 | reward_ctrl -2.00, reward_dist -5.00 |" in lines
    assert not any("| SAC |" in line for line in lines)
    assert report.components_table([old], ["Reacher-v5"]) == []


def test_evaluator_sums_the_envs_reward_terms():
    pytest.importorskip("gymnasium")
    pytest.importorskip("mujoco")
    import numpy as np

    components: dict = {}
    from fplc.sweep import evaluation

    returns = evaluation.evaluate(lambda obs: np.zeros((len(obs), 2)), "Reacher-v5", [0, 1], components)
    assert set(components) >= {"reward_dist", "reward_ctrl"}
    assert components["reward_ctrl"] == 0.0  # zero torque costs nothing
    # Reacher's reward is exactly the sum of its two terms.
    assert math.isclose(np.mean(returns), components["reward_dist"] + components["reward_ctrl"], rel_tol=1e-9)


def test_every_algorithm_and_variant_of_the_harness_has_a_report_label_and_an_ablation_row():
    assert set(harness.ALL_ALGOS) <= set(report.ALGO_LABEL)
    assert set(harness.BPG_VARIANTS) <= set(report.ABLATION_ORDER)


def test_small_budget_variants_identical_to_the_zoo_entry_are_its_runs():
    # Pendulum's zoo SAC/TQC/CrossQ warm up for SB3's default 100 steps: capping at 1k changes nothing
    assert report.same_as_zoo("sac-ls1k", "Pendulum-v1") and report.same_as_zoo("crossq-ls1k", "Pendulum-v1")
    assert not report.same_as_zoo("ddpg-ls1k", "Pendulum-v1")  # the zoo's DDPG waits 10k steps there
    assert not report.same_as_zoo("sac-ls1k", "LunarLanderContinuous-v3")
    assert not report.same_as_zoo("crossq-q256", "Hopper-v5") and not report.same_as_zoo("sac", "Pendulum-v1")


def test_goal_lists_every_baseline_variant_fastest_first():
    runs = [run(env="LunarLanderContinuous-v3", algo=algo, seed=seed, means=means)
            for algo, curves in (("crossq", ((0, 210), (0, 0, 220))), ("sac-ls1k", ((205,), (0, 230))),
                                 ("tqc-ls1k", ((0, 0, 0, 201),)))
            for seed, means in enumerate(curves)]
    items = report.baseline_candidates(runs, "LunarLanderContinuous-v3")
    assert items[0] == "SAC, 1k warm-up 1.5k (2/2)" and items[1] == "CrossQ 2.5k (2/2)"
    assert "TQC, 1k warm-up: 1 run (4.0k), not compared" in items
    assert not any("256-wide" in item for item in items)  # Hopper's stand-in, not a lander variant
    assert report.goal_rows(runs, "LunarLanderContinuous-v3") is None  # no fplc learner run: no goal row


def test_crossq_arms_keep_their_temperature_whatever_the_side_file_says():
    """specs/hopper.train.toml gives `fplc train --algo fpl-crossq` α₀ = 1 on Hopper; the harness's fpl-crossq arm
    still runs the learner's default and fpl-crossq-a1 the α₀ = 1 setting (a trial's hyperparameters come after the
    side file)."""
    from fplc.runtime import train as training
    from fplc.runtime.fpl_crossq import Config as FPLCrossQConfig

    assert harness.CROSSQ_DEFAULT_ALPHA_INIT == FPLCrossQConfig().alpha_init
    spec = ROOT / "specs" / "hopper.fpl"
    user, _ = training.resolve_config(spec, "Hopper-v5", "fpl-crossq")
    assert user.alpha_init == 1.0
    for name, expected in (("fpl-crossq", FPLCrossQConfig().alpha_init), ("fpl-crossq-nofpl", 0.1),
                           ("fpl-crossq-a1", 1.0)):
        hyper = {k: v for k, v in harness.BPG_VARIANTS[name].items() if k not in ("algo", "spec", "no_fpl")}
        config, _ = training.resolve_config(spec, "Hopper-v5", "fpl-crossq", None, hyper)
        assert config.alpha_init == expected, name


def test_interrupted_runs_count_with_their_crossing_or_as_failures():
    runs = [
        run(seed=0, means=(-100,)),
        run(seed=1, means=(-900, -150), status="interrupted"),  # crossed before it was stopped: final
        run(seed=2, means=(-900,), status="interrupted"),  # not reached by its last evaluation: a failure
        run(seed=3, means=(-900,), status="running"),  # live: left out
    ]
    s = report.summarize(runs, "Pendulum-v1", "sac", -170)
    assert s.seeds == (0, 1, 2) and s.steps == (1000, 2000, None) and s.unfinished == 1
    assert s.successes == 2 and s.median == 2000


def test_mark_interrupted_changes_only_runs_whose_process_is_gone(tmp_path):
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    for name, pid, status in (("a", gone.pid, "running"), ("b", os.getpid(), "running"), ("c", gone.pid, "done")):
        data = run(seed=0, means=(-900,), status=status)
        data.update(host=socket.gethostname(), pid=pid)
        (tmp_path / f"{name}.json").write_text(json.dumps(data))
    trial = tmp_path / "sweep" / "Pendulum-v1__sac__s0"  # a sweep trial's result.json, its worker gone
    trial.mkdir(parents=True)
    data = run(seed=0, means=(-900,), status="running")
    data.update(host=socket.gethostname(), pid=gone.pid)
    (trial / "result.json").write_text(json.dumps(data))
    changed = report.mark_interrupted(tmp_path, [tmp_path / "sweep"])
    assert [p.name for p in changed] == ["a.json", "result.json"]
    statuses = {p.stem: json.loads(p.read_text())["status"] for p in tmp_path.glob("*.json")}
    assert statuses == {"a": "interrupted", "b": "running", "c": "done"}
    assert json.loads((trial / "result.json").read_text())["status"] == "interrupted"


def test_sweep_trials_and_legacy_runs_are_read_together(tmp_path):
    legacy = tmp_path / "runs"
    legacy.mkdir()
    (legacy / "Pendulum-v1__sac__s0.json").write_text(json.dumps(run(seed=0, means=(-900, -900))))
    (legacy / "Pendulum-v1__sac__s1.json").write_text(json.dumps(run(seed=1, means=(-900, -100))))
    sweep = tmp_path / "sweep"
    for seed, means, status in ((0, (-100, -100), "done"), (1, (-900,), "running"), (2, (-100,), "done")):
        folder = sweep / f"Pendulum-v1__sac__s{seed}"
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps(run(seed=seed, means=means, status=status,
                                                           trial=folder.name)))
    by_seed = {r["seed"]: r for r in report.load_runs(legacy, [sweep])}
    assert sorted(by_seed) == [0, 1, 2]
    assert by_seed[0]["evals"][0]["mean"] == -100  # the finished trial replaces the legacy run
    assert len(by_seed[1]["evals"]) == 2 and by_seed[1]["status"] == "done"  # a live trial does not
    doc = tmp_path / "bench.md"
    assert report.main(["--runs-dir", str(legacy), "--sweep-dir", str(sweep), "--plots-dir", str(tmp_path),
                        "--doc", str(doc)]) == 0
    text = doc.read_text()
    # steps 1000, 2000, 1000: median 1k; the bootstrap's median is 2k in 7/27 of the resamples
    assert "| Pendulum-v1 | -170 | SAC | **1.0k** | 3/3 (100%) | 3 | 1k | 1.0k |  | [1.0k, 2.0k] |" in text
    with pytest.raises(SystemExit) as exit_info:  # a missing sweep folder is a usage error, not a traceback
        report.main(["--runs-dir", str(legacy), "--sweep-dir", str(tmp_path / "nope"), "--doc", str(doc)])
    assert exit_info.value.code == 2


def test_the_median_interval_is_the_shared_bootstrap_and_reaches_failures():
    assert report.median_interval([1000, 1000, 1000], 3000) == (1000, 1000)
    low, high = report.median_interval([1000, None, None, 2000, None], 3000, reps=500)
    assert low <= 2000 and math.isinf(high)  # most runs fail: the interval reaches "> budget"
    assert report.median_with_failures([1000, None]) == math.inf


def test_fpl_against_nofpl_compares_full_budget_pairs_when_there_are_any():
    def with_utility(r, utilities, stopped_at=None):
        for e, u in zip(r["evals"], utilities):
            e["utility"] = u
        r["stopped_at"] = stopped_at
        return r

    early = [with_utility(run(algo="fpl-td3", seed=0, means=(-900, -160), steps=5000), (0.3, 0.5), 2000),
             with_utility(run(algo="fpl-td3-nofpl", seed=0, means=(-160,), steps=5000), (0.7,), 1000)]
    [row] = report.nofpl_rows(early, "Pendulum-v1")
    assert row["compared"] == "stopped" and row["pairs"] == [(0, 1000, 0.3, 0.7)]  # at the first stop
    full = [with_utility(run(algo="fpl-td3", seed=1, means=(-900, -160, -150)), (0.3, 0.8, 0.9)),
            with_utility(run(algo="fpl-td3-nofpl", seed=1, means=(-160, -150, -140)), (0.7, 0.8, 0.85))]
    [row] = report.nofpl_rows(early + full, "Pendulum-v1")
    assert row["compared"] == "full" and row["pairs"] == [(1, 3000, 0.9, 0.85)] and row["wins"] == 1
