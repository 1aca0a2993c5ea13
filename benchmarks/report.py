"""Turn the sample-efficiency results into docs/benchmarks.md and the plots in benchmarks/results/.

    .venv/bin/python benchmarks/report.py            # benchmarks/results/runs/*.json and sweeps/sample-efficiency/
    .venv/bin/python benchmarks/report.py --mark-interrupted --sweep-dir /data/sweeps/sample-efficiency

Two sources, in one format (fplc.sweep.evaluation): the legacy harness's run JSONs
(`benchmarks/results/runs/<env>__<algo>__s<seed>.json`, read as they are) and the `result.json` of every trial of
the benchmark's sweep (`benchmarks/sample_efficiency.py` runs it; its trials have the same names). Where both
hold the same (env, algorithm, seed), the sweep's trial counts once it is finished (or interrupted with
evaluations), the legacy run otherwise.

Steps-to-threshold of a run is the env step of its first evaluation whose mean return (10 deterministic
episodes) is >= the threshold. A finished run that never gets there is a FAILURE: it stays in the seed count and
in the median, as +inf (a median that lands on a failure prints as "> budget"), and lowers the success rate — it is
never dropped. Runs still in progress are left out of the table (they have not failed yet) and listed apart. The
statistics (median, bootstrap interval) are `fplc.sweep.report`'s, the same as `fplc sweep report`'s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from fplc.sweep import report as sweep_report
from fplc.sweep.evaluation import RESULT_FILE

ROOT = Path(__file__).resolve().parent.parent
RUNS_DIR = ROOT / "benchmarks" / "results" / "runs"
SWEEP_DIR = ROOT / "sweeps" / "sample-efficiency"  # benchmarks/sample_efficiency.py's default results
PLOTS_DIR = ROOT / "benchmarks" / "results"
DOC = ROOT / "docs" / "benchmarks.md"

ENV_ORDER = ("Pendulum-v1", "LunarLanderContinuous-v3", "Hopper-v5", "Reacher-v5")
ALGO_ORDER = ("bpg", "fpl-td3", "fpl-sac", "fpl-crossq", "sac", "tqc", "crossq", "ddpg", "sac-ls1k", "tqc-ls1k",
              "crossq-ls1k", "ddpg-ls1k", "crossq-q256")
# The issue "Learners that win": the fplc learners against the baselines at their best (zoo settings or the
# small-budget variant, whichever is faster per env), and each fplc core against its own --no-fpl arm.
FPLC_LEARNERS = ("bpg", "fpl-td3", "fpl-sac", "fpl-crossq", "fpl-td3-start200", "fpl-sac-start200", "fpl-td3-linear",
                 "bpg-utd2", "bpg-utd4", "fpl-crossq-zoo", "fpl-td3-qscale", "fpl-sac-qscale", "bpg-utd4-tau97",
                 "bpg-utd4-lr1e3", "fpl-crossq-afv0", "fpl-crossq-a1",
                 "fpl-sac-a1", "bpg-utd8", "bpg-utd4-noise4", "bpg-utd4-floor", "bpg-floor")
BASELINES = ("sac", "tqc", "crossq", "ddpg", "sac-ls1k", "tqc-ls1k", "crossq-ls1k", "ddpg-ls1k", "crossq-q256")
NOFPL_ARM = {"bpg": "bpg-nofpl", "fpl-td3": "fpl-td3-nofpl", "fpl-sac": "fpl-sac-nofpl",
             "fpl-crossq": "fpl-crossq-nofpl"}
ALGO_LABEL = {"bpg": "BPG", "sac": "SAC", "tqc": "TQC", "crossq": "CrossQ", "ddpg": "DDPG",
              "bpg-nofpl": "BPG --no-fpl", "bpg-afv0": "BPG α_FV=0", "bpg-afv075": "BPG α_FV=0.75",
              "bpg-afv2": "BPG α_FV=2", "bpg-calm": "BPG, benchmarks/specs/reacher_calm.fpl",
              "bpg-even": "BPG, benchmarks/specs/reacher_even.fpl",
              "bpg-even-wide": "BPG, reacher_even.fpl, 256×256 actor",
              "bpg-start200": "BPG, 200 warm-up steps",
              "bpg-nofpl-ddpgnets": "BPG --no-fpl, DDPG's nets and learning rate",
              "bpg-ddpgnets": "BPG, DDPG's nets and learning rate",
              "bpg-calm-ddpgnets": "BPG, reacher_calm.fpl, DDPG's nets and learning rate",
              "bpg-even-ddpgnets": "BPG, reacher_even.fpl, DDPG's nets and learning rate",
              "bpg-matched": "BPG, reacher_matched.fpl",
              "bpg-matched-ddpgnets": "BPG, reacher_matched.fpl, DDPG's nets and learning rate",
              "fpl-td3": "FPL-TD3", "fpl-td3-nofpl": "FPL-TD3 --no-fpl",
              "fpl-sac": "FPL-SAC", "fpl-sac-nofpl": "FPL-SAC --no-fpl",
              "fpl-crossq": "FPL-CrossQ", "fpl-crossq-nofpl": "FPL-CrossQ --no-fpl",
              "sac-ls1k": "SAC, 1k warm-up", "tqc-ls1k": "TQC, 1k warm-up", "crossq-ls1k": "CrossQ, 1k warm-up",
              "ddpg-ls1k": "DDPG, 1k warm-up",
              "fpl-td3-start200": "FPL-TD3, 200 warm-up steps", "fpl-sac-start200": "FPL-SAC, 200 warm-up steps",
              "fpl-td3-linear": "FPL-TD3, linear critic head",
              "bpg-utd2": "BPG, 2 updates per step, 200 warm-up", "bpg-utd4": "BPG, 4 updates per step, 200 warm-up",
              "crossq-q256": "CrossQ, 256-wide critics, 1k warm-up",
              "fpl-crossq-zoo": "FPL-CrossQ, policy delay 2, 200 warm-up (the zoo's CrossQ Pendulum settings)",
              "fpl-td3-qscale": "FPL-TD3, Q-scale critic", "fpl-sac-qscale": "FPL-SAC, Q-scale critic",
              "fpl-crossq-alive": "FPL-CrossQ, benchmarks/specs/hopper_alive.fpl",
              "bpg-utd4-tau97": "BPG, 4 updates per step, 200 warm-up, polyak 0.97",
              "bpg-utd4-lr1e3": "BPG, 4 updates per step, 200 warm-up, learning rates 1e-3",
              "bpg-utd8": "BPG, 8 updates per step, 200 warm-up",
              "bpg-utd4-noise4": "BPG, 4 updates per step, 200 warm-up, parameter noise σ = 0.2",
              "bpg-utd4-floor": "BPG, 4 updates per step, 200 warm-up, parameter noise ≥ σ/2",
              "bpg-floor": "BPG, parameter noise ≥ σ/2",
              "fpl-td3-quad": "FPL-TD3, benchmarks/specs/pendulum_quadratic.fpl",
              "fpl-td3-afv0": "FPL-TD3 α_FV=0",
              "fpl-sac-matched": "FPL-SAC, reacher_matched.fpl", "fpl-crossq-matched": "FPL-CrossQ, reacher_matched.fpl",
              "fpl-sac-g995": "FPL-SAC, γ = 0.995",
              "fpl-crossq-afv0": "FPL-CrossQ α_FV=0", "fpl-crossq-nofpl-afv0": "FPL-CrossQ --no-fpl α_FV=0",
              "fpl-crossq-nofpl-sb3": "FPL-CrossQ --no-fpl α_FV=0, α₀=1 (sb3-contrib CrossQ's settings)",
              "fpl-crossq-a1": "FPL-CrossQ α₀=1", "fpl-sac-a1": "FPL-SAC α₀=1",
              "bpg-utd4-quad": "BPG, 4 updates per step, 200 warm-up, benchmarks/specs/pendulum_quadratic.fpl",
              "bpg-utd4-offset": "BPG, 4 updates per step, 200 warm-up, benchmarks/specs/pendulum_offset.fpl"}
ABLATION_ORDER = ("bpg", "bpg-nofpl", "bpg-afv0", "bpg-afv075", "bpg-afv2", "bpg-start200", "bpg-calm", "bpg-even",
                  "bpg-even-wide", "bpg-nofpl-ddpgnets", "bpg-ddpgnets", "bpg-calm-ddpgnets", "bpg-even-ddpgnets",
                  "bpg-matched", "bpg-matched-ddpgnets", "fpl-td3", "fpl-td3-nofpl", "fpl-sac", "fpl-sac-nofpl",
                  "fpl-crossq", "fpl-crossq-nofpl", "fpl-td3-start200", "fpl-sac-start200", "fpl-td3-linear",
                  "bpg-utd2", "bpg-utd4", "fpl-crossq-zoo", "fpl-td3-qscale", "fpl-sac-qscale", "fpl-crossq-alive",
                  "bpg-utd4-tau97", "bpg-utd4-lr1e3", "fpl-td3-quad", "bpg-utd4-quad",
                  "fpl-td3-afv0", "fpl-sac-matched", "fpl-crossq-matched", "fpl-sac-g995",
                  "fpl-crossq-afv0", "fpl-crossq-nofpl-afv0", "fpl-crossq-nofpl-sb3",
                  "fpl-crossq-a1", "fpl-sac-a1", "bpg-utd8", "bpg-utd4-noise4", "bpg-utd4-floor", "bpg-floor",
                  "bpg-utd4-offset")
# The thresholds; the first of each env is the headline one (used by the violin plot). Reacher's −6 is
# ours: within 30k steps few runs reach −3.75 here (CrossQ 3 of 4, DDPG with a 1k warm-up 1 of 1), and −6 still
# separates the others.
THRESHOLDS = {
    "Pendulum-v1": (-170.0, -200.0),
    "LunarLanderContinuous-v3": (200.0,),
    "Hopper-v5": (2000.0,),
    "Reacher-v5": (-3.75, -6.0),
}
# Median steps to threshold as the paper reports them (its envs were the -v2/-v4 versions of these tasks).
PAPER = {
    ("LunarLanderContinuous-v3", "bpg"): 20_000, ("LunarLanderContinuous-v3", "crossq"): 36_000,
    ("LunarLanderContinuous-v3", "ddpg"): 128_000,
    ("Hopper-v5", "bpg"): 27_400, ("Hopper-v5", "crossq"): 66_600, ("Hopper-v5", "ddpg"): 154_400,
}


# ------------------------------------------------------------------------------------------ the logic (tested)
def _rows(evals: list[dict]) -> list[tuple[int, float, None]]:
    return [(int(r["step"]), float(r["mean"]), None) for r in sorted(evals, key=lambda r: r["step"])]


def steps_to_threshold(evals: list[dict], threshold: float) -> int | None:
    """Step of the first evaluation with mean >= threshold, or None if there is none."""
    step = sweep_report.steps_to_threshold(_rows(evals), threshold)
    return None if math.isinf(step) else int(step)


@dataclass(frozen=True)
class Summary:
    env: str
    algo: str
    threshold: float
    n: int  # finished runs (seeds)
    successes: int
    median: float  # over all n runs with failures as +inf; inf when the median is a failure; nan when n == 0
    median_of_successes: float  # nan when no run succeeded
    budget: int  # smallest budget among the runs: "failure" means "not within this many steps"
    steps: tuple[int | None, ...]  # per run, in seed order (None: failed)
    seeds: tuple[int, ...]
    unfinished: int = 0  # runs stopped before their budget without reaching the threshold, counted as failures

    @property
    def success_rate(self) -> float:
        return self.successes / self.n if self.n else float("nan")


def median_with_failures(values: list[int | None]) -> float:
    """Median where a failure (None) counts as +inf: a failure is slower than any success, not missing data."""
    if not values:
        return float("nan")
    return sweep_report.median([math.inf if v is None else float(v) for v in values])


def median_interval(values: list[int | None], budget: int, reps: int = 2000) -> tuple[float, float]:
    """95 % bootstrap interval of the median with failures (fplc.sweep.report.interval); a bound that is a
    failure (or half one: an even count's middle pair) is +inf."""
    if not values:
        return float("nan"), float("nan")
    slowest = max((float(v) for v in values if v is not None), default=0.0)
    big = 10.0 * max(budget, slowest) + 1.0  # the bootstrap needs numbers: a failure is a stand-in above all
    low, high = sweep_report.interval([big if v is None else float(v) for v in values], sweep_report.median, reps)
    return tuple(math.inf if b > slowest else b for b in (low, high))


def summarize(runs: list[dict], env: str, algo: str, threshold: float) -> Summary:
    """Finished runs, plus runs stopped before their budget (status "interrupted", see `mark_interrupted`):
    such a run's first crossing is final if it has one; if not, it counts as a failure — it did not reach the
    threshold by its last evaluation, and may have later, so the median is exact only when it lies below that
    step (`unfinished` says how many such runs a row holds; the per-run table shows where each stopped)."""
    mine = sorted((r for r in runs if r["env"] == env and r["algo"] == algo), key=lambda r: r["seed"])
    done = [r for r in mine if r.get("status") == "done"]
    stopped = [r for r in mine if r.get("status") == "interrupted" and r.get("evals")]  # not "running": live
    counted = sorted(done + stopped, key=lambda r: r["seed"])
    steps = [steps_to_threshold(r["evals"], threshold) for r in counted]
    ok = [s for s in steps if s is not None]
    unfinished = sum(1 for r in stopped if steps_to_threshold(r["evals"], threshold) is None)
    return Summary(env, algo, threshold, len(counted), len(ok), median_with_failures(steps),
                   sweep_report.median(ok) if ok else float("nan"),
                   min((int(r["steps"]) for r in counted), default=0), tuple(steps),
                   tuple(r["seed"] for r in counted), unfinished)


def learning_curve(runs: list[dict]) -> tuple[list[int], list[float], list[float], int]:
    """Mean and std over runs of the eval return at each step all of them have reached."""
    if not runs:
        return [], [], [], 0
    per_run = [{int(e["step"]): float(e["mean"]) for e in r["evals"]} for r in runs]
    common = sorted(set.intersection(*(set(p) for p in per_run)))
    means = [statistics.fmean(p[s] for p in per_run) for s in common]
    stds = [statistics.pstdev([p[s] for p in per_run]) if len(per_run) > 1 else 0.0 for s in common]
    return common, means, stds, len(per_run)


def ablation_rows(runs: list[dict], env: str) -> list[dict]:
    """Per BPG variant on `env`: mean ± std over finished seeds of the end-of-run metrics."""
    rows = []
    for algo in ABLATION_ORDER:
        done = [r for r in runs if r["env"] == env and r["algo"] == algo and r.get("status") == "done"
                and r.get("final")]
        if not done:
            continue
        row = {"algo": algo, "n": len(done), "steps": min(int(r["steps"]) for r in done),
               "to_threshold": summarize(runs, env, algo, THRESHOLDS[env][0])}
        for name in ("eval/return", "eval/utility", "fq_fv_abs_error", "fq_minus_fv_mean"):
            values = [float(r["final"][name]) for r in done if name in r["final"]]
            row[name] = (statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0,
                         len(values)) if values else None
        rows.append(row)
    return rows


GOAL_MIN_SEEDS = 2


def _harness():
    """benchmarks/sample_efficiency.py as a module (benchmarks/ is a folder of scripts, not a package)."""
    import importlib.util
    import sys

    name = "sample_efficiency"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / "sample_efficiency.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def same_as_zoo(algo: str, env: str) -> bool:
    """A small-budget variant whose settings on `env` are the zoo entry's own (its warm-up is already at most 1k,
    as on Pendulum): the zoo's runs are that variant's, so the report does not ask for it to be run."""
    h = _harness()
    base = h.BASELINE_VARIANTS.get(algo)
    if base is None or algo in h.NARROW_CROSSQ or env not in h.HYPERPARAMS.get(base, {}):
        return False
    zoo = {"learning_starts": h.SB3_DEFAULT_WARMUP, **h.baseline_params(base, env)}
    return h.baseline_params(algo, env) == zoo


def baseline_candidates(runs: list[dict], env: str) -> list[str]:
    """Every baseline variant of `env`'s headline row, as "label median (successes/runs)", fastest first; a variant
    identical to its zoo entry is named with it, one with fewer than GOAL_MIN_SEEDS runs says so."""
    h = _harness()
    threshold = THRESHOLDS[env][0]
    identical = [v for v in BASELINES if same_as_zoo(v, env)]
    items = []
    for algo in BASELINES:
        if algo in identical:
            continue
        s = summarize(runs, env, algo, threshold)
        if s.n == 0 and algo in h.NARROW_CROSSQ:
            continue  # a stand-in for one env's zoo CrossQ (Hopper's), not a variant of every env
        twins = [ALGO_LABEL.get(v, v) for v in identical if h.BASELINE_VARIANTS[v] == algo]
        label = ALGO_LABEL.get(algo, algo) + (f" (= {', '.join(twins)})" if twins else "")
        if s.n >= GOAL_MIN_SEEDS:
            items.append((s.median, f"{label} {format_steps(s.median, s.budget)} ({s.successes}/{s.n})"))
        else:
            one = f" ({format_steps(s.median, s.budget)})" if s.n == 1 else ""
            items.append((math.inf, f"{label}: {s.n} run{'s' if s.n != 1 else ''}{one}, not compared"))
    return [text for _, text in sorted(items, key=lambda item: item[0])]


def goal_rows(runs: list[dict], env: str) -> dict | None:
    """The issue's goal on one env: the best fplc learner's median steps to the headline threshold against the
    best baseline variant's (min over medians; a failure-median is +inf), each side among the variants with at
    least GOAL_MIN_SEEDS runs (a single lucky seed is not a median). None while either side has none."""
    threshold = THRESHOLDS[env][0]
    ours = [s for s in (summarize(runs, env, a, threshold) for a in FPLC_LEARNERS) if s.n >= GOAL_MIN_SEEDS]
    theirs = [s for s in (summarize(runs, env, a, threshold) for a in BASELINES) if s.n >= GOAL_MIN_SEEDS]
    if not ours or not theirs:
        return None
    best_ours = min(ours, key=lambda s: s.median)
    best_theirs = min(theirs, key=lambda s: s.median)
    ratio = best_ours.median / best_theirs.median if math.isfinite(best_theirs.median) else float("nan")
    return {"env": env, "threshold": threshold, "ours": best_ours, "theirs": best_theirs, "ratio": ratio}


def utility_at_common_step(run: dict, other: dict) -> tuple[int, float, float] | None:
    """(step, utility of `run`, utility of `other`) at the last evaluation step both recorded a utility for."""
    a = {int(e["step"]): e["utility"] for e in run.get("evals", []) if "utility" in e}
    b = {int(e["step"]): e["utility"] for e in other.get("evals", []) if "utility" in e}
    common = sorted(set(a) & set(b))
    if not common:
        return None
    step = common[-1]
    return step, float(a[step]), float(b[step])


def ran_full_budget(run: dict) -> bool:
    """Finished its budget (not stopped at a threshold), so its last evaluation is at `steps`."""
    return run.get("status") == "done" and run.get("stopped_at") is None and bool(run.get("evals")) and \
        int(run["evals"][-1]["step"]) >= int(run.get("steps") or 0)


def nofpl_rows(runs: list[dict], env: str) -> list[dict]:
    """Per fplc learner: the spec's utility of FPL and of its --no-fpl arm, seed by seed at the last step both
    evaluated. Where some seeds have both arms run to the same full budget, only those pairs are compared (at
    that budget: "full"); otherwise every pair, at the earlier of the two stops ("stopped"), which compares the
    arms at whatever point the faster one reached the threshold — a speed contest, not final utilities."""
    rows = []
    for algo, arm in NOFPL_ARM.items():
        pairs, full = [], []
        for r in runs:
            if r["env"] != env or r["algo"] != algo or r.get("status") != "done":
                continue
            match = [o for o in runs if o["env"] == env and o["algo"] == arm and o["seed"] == r["seed"]
                     and o.get("status") == "done"]
            if match and (found := utility_at_common_step(r, match[0])):
                pairs.append((r["seed"], *found))
                if ran_full_budget(r) and ran_full_budget(match[0]) and r.get("steps") == match[0].get("steps"):
                    full.append((r["seed"], *found))
        if full:
            pairs = full
        if pairs:
            rows.append({"algo": algo, "pairs": pairs, "compared": "full" if full else "stopped",
                         "fpl": statistics.fmean(p[2] for p in pairs), "nofpl": statistics.fmean(p[3] for p in pairs),
                         "wins": sum(p[2] > p[3] for p in pairs)})
    return rows


def mark_interrupted(runs_dir: Path, sweep_dirs: list[Path] = ()) -> list[Path]:
    """Status "running" -> "interrupted" for the run JSONs (and the sweep trials' result.json files) whose
    writing process (this host, its pid) is gone: the sweep was ended before those runs finished. Returns the
    files changed."""
    import os
    import socket

    from fplc.files import atomic_write

    changed = []
    paths = sorted(Path(runs_dir).glob("*.json")) + [p for d in sweep_dirs for p in sorted(Path(d).glob(f"*/{RESULT_FILE}"))]
    for path in paths:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            continue
        if data.get("status") != "running" or data.get("host") != socket.gethostname():
            continue
        try:
            os.kill(int(data.get("pid", -1)), 0)
            continue  # still running
        except ProcessLookupError:
            pass
        except (PermissionError, ValueError, OverflowError):
            continue
        data["status"] = "interrupted"
        atomic_write(path, json.dumps(data, indent=1))
        changed.append(path)
    return changed


def _read_runs(paths) -> list[dict]:
    runs = []
    for path in paths:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and {"env", "algo", "seed", "evals"} <= set(data):
            runs.append(data)
    return runs


def load_runs(runs_dir: Path, sweep_dirs: list[Path] = ()) -> list[dict]:
    """The legacy run JSONs of `runs_dir` and the result.json of every trial in `sweep_dirs`; one run per (env,
    algorithm, seed): the sweep's where it is finished or interrupted with evaluations, else the legacy one."""
    runs = _read_runs(sorted(Path(runs_dir).glob("*.json")))
    trials = _read_runs(p for d in sweep_dirs for p in sorted(Path(d).glob(f"*/{RESULT_FILE}")))
    by_key = {(r["env"], r["algo"], r["seed"]): r for r in runs}
    for trial in trials:
        key = (trial["env"], trial["algo"], trial["seed"])
        counted = trial.get("status") == "done" or (trial.get("status") == "interrupted" and trial["evals"])
        if key not in by_key or counted or by_key[key].get("status") not in ("done", "interrupted"):
            by_key[key] = trial
    return list(by_key.values())


def format_steps(value: float, budget: int) -> str:
    if math.isnan(value):
        return "–"
    if math.isinf(value):
        return f"> {budget / 1000:g}k"
    return f"{value / 1000:.1f}k"


# ------------------------------------------------------------------------------------------ plots
def plot(runs: list[dict], envs: list[str], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"bpg": "tab:red", "sac": "tab:blue", "tqc": "tab:green", "crossq": "tab:purple", "ddpg": "tab:orange",
              "fpl-td3": "tab:brown", "fpl-sac": "tab:pink", "fpl-crossq": "tab:olive", "sac-ls1k": "tab:cyan",
              "tqc-ls1k": "lime", "crossq-ls1k": "violet", "ddpg-ls1k": "gold",
              "crossq-q256": "indigo"}
    fig, axes = plt.subplots(2, len(envs), figsize=(4.2 * len(envs), 7.0), squeeze=False)
    for col, env in enumerate(envs):
        threshold = THRESHOLDS[env][0]
        algos = [a for a in ALGO_ORDER if any(r["env"] == env and r["algo"] == a for r in runs)]
        # Top: steps to threshold per seed; failures above the red line, as in the paper's Fig. 1.
        ax = axes[0][col]
        budget = max((int(r["steps"]) for r in runs if r["env"] == env), default=1000)
        fail_y = budget * 1.08
        for i, algo in enumerate(algos):
            s = summarize(runs, env, algo, threshold)
            ok = [v for v in s.steps if v is not None]
            if len(ok) >= 2:
                parts = ax.violinplot([ok], positions=[i], widths=0.8, showmedians=True)
                for body in parts["bodies"]:
                    body.set_facecolor(colors[algo])
                    body.set_alpha(0.35)
            ax.scatter([i] * len(ok), ok, color=colors[algo], s=14, zorder=3)
            fails = s.n - s.successes
            if fails:
                ax.scatter([i] * fails, [fail_y] * fails, color=colors[algo], marker="x", s=24, zorder=3)
                ax.annotate(f"{fails} fail", (i, fail_y), textcoords="offset points", xytext=(0, 6),
                            ha="center", fontsize=7)
        ax.axhline(budget * 1.03, color="red", lw=1)
        ax.set_xticks(range(len(algos)), [ALGO_LABEL.get(a, a) for a in algos], rotation=35, ha="right")
        ax.set_ylim(0, budget * 1.18)
        ax.set_title(f"{env}: steps to {threshold:g}", fontsize=9)
        ax.set_ylabel("env steps")
        # Bottom: learning curves, mean ± std over seeds.
        ax = axes[1][col]
        for algo in algos:
            group = [r for r in runs if r["env"] == env and r["algo"] == algo and r["evals"]]
            # Every run as a thin line (a run stopped at its threshold, or still running, ends early: marked);
            # mean ± std over seeds only where every finished full-budget run has data.
            for r in group:
                xs = [e["step"] for e in r["evals"]]
                ys = [e["mean"] for e in r["evals"]]
                ax.plot(xs, ys, color=colors[algo], lw=0.6, alpha=0.45)
                if r.get("stopped_at") is not None or r.get("status") != "done":
                    ax.plot(xs[-1:], ys[-1:], color=colors[algo], marker="o" if r.get("status") == "done" else ">",
                            ms=3, alpha=0.8)
            full = [r for r in group if r.get("stopped_at") is None and r.get("status") == "done"]
            steps, mean, std, n = learning_curve(full)
            label = f"{ALGO_LABEL.get(algo, algo)} ({len(group)} runs"
            label += f", mean of {n} full)" if n > 1 else ")"
            if n > 1:
                ax.plot(steps, mean, color=colors[algo], lw=1.6)
                ax.fill_between(steps, [m - d for m, d in zip(mean, std)], [m + d for m, d in zip(mean, std)],
                                color=colors[algo], alpha=0.15)
            ax.plot([], [], color=colors[algo], label=label)
        for t in THRESHOLDS[env]:
            ax.axhline(t, color="k", ls="--", lw=0.8)
        ax.set_xlabel("env steps")
        ax.set_ylabel("eval return (10 episodes)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "sample_efficiency.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


# ------------------------------------------------------------------------------------------ markdown
def components_table(runs: list[dict], envs: list[str]) -> list[str]:
    """Where the return comes from: the env's reward_* terms per episode at each run's last evaluation, mean
    over the finished runs that recorded them (older runs did not)."""
    rows = []
    for env in envs:
        for algo in dict.fromkeys(ABLATION_ORDER + ALGO_ORDER):  # each once (the fplc cores are in both)
            group = [r["evals"][-1] for r in runs if r["env"] == env and r["algo"] == algo
                     and r.get("status") == "done" and r["evals"] and "components" in r["evals"][-1]]
            if group:
                names = sorted({k for e in group for k in e["components"]})
                parts = ", ".join(f"{k} {sum(e['components'].get(k, 0.0) for e in group) / len(group):.2f}"
                                  for k in names)
                mean = sum(e["mean"] for e in group) / len(group)
                rows.append(f"| {env} | {ALGO_LABEL.get(algo, algo)} | {len(group)} | {mean:.1f} | {parts} |")
    if not rows:
        return []
    return ["", "## Where the return goes", "",
            "The env's own reward terms (`info['reward_*']`), summed per episode at each run's last evaluation and "
            "averaged over its seeds (runs from before the harness recorded them are not counted).", "",
            "| env | algorithm | runs | return | terms per episode |", "|---|---|---|---|---|"] + rows


def markdown(runs: list[dict], envs: list[str], plots: list[Path], doc: Path = DOC) -> str:
    lines = [
        "# Sample-efficiency benchmark",
        "",
        "<!-- generated by benchmarks/report.py from benchmarks/results/runs/*.json and the benchmark sweep's "
        "result.json files; edit the script, not this file -->",
        "",
        "The fplc learners (`fplc.runtime`: BPG, FPL-TD3, FPL-SAC and FPL-CrossQ, trained on the env's spec in "
        "`specs/`, and their `--no-fpl` arms) against stable-baselines3 SAC and DDPG and "
        "sb3-contrib TQC and CrossQ with rl-baselines3-zoo hyperparameters (the table and its caveats are in "
        "`benchmarks/sample_efficiency.py`). Every run is evaluated every 1,000 env steps on 10 deterministic "
        "episodes with fixed seeds, scored by the env's **original** return — BPG included. Every table uses one "
        "evaluator, the benchmark's: the 10 episodes stepped side by side on `gymnasium.make(env)` with the seeds "
        "1,000,000 + 1000 · seed + i, the policy run on the batch (`fplc.sweep.evaluation.evaluate`; a sweep's "
        "`evaluator = \"gymnasium\"`, which the benchmark's sweep file sets; the fplc trainer's own evaluator, "
        "used for the utility columns, scores the same episodes on the adapter's env). Steps to threshold "
        "is the first evaluation whose mean return reaches the threshold. Runs marked *stopped at threshold* were "
        "ended at that evaluation to save CPU (`--stop-at-threshold`, strictest threshold of the env); the "
        "curves show every run as a thin line (a dot where it stopped, an arrow where it is still running) and the "
        "mean ± std over seeds of the runs that ran their full budget. A run that never reaches it within its "
        "budget is a failure: it counts in `seeds`, lowers `success`, and enters the median as +∞ (`> 20k` means "
        "the median run did not reach it within 20k steps); `median 95% CI` is the percentile bootstrap interval "
        "of that median (`fplc.sweep.report`, scipy.stats.bootstrap, 2000 resamples), `> 20k` where it reaches a "
        "failure. One torch thread per run, 2 runs at a time, on a shared 2-core CPU machine.",
        "",
        "Reproduce: `.venv/bin/python benchmarks/sample_efficiency.py --envs <env> --algos bpg,sac,tqc,crossq,ddpg "
        "--seeds 0-4 --steps <N> --jobs 2` (a sweep, `fplc sweep` on a local Ray, into `sweeps/sample-efficiency/`; "
        "the same command again continues it, interrupted trials from their checkpoints), then "
        "`.venv/bin/python benchmarks/report.py --mark-interrupted` (it reads that sweep's trials and the legacy "
        "harness's runs in `benchmarks/results/runs/`). Or directly: `fplc sweep "
        "benchmarks/sweeps/sample_efficiency.toml --max-concurrent 2`, then `.venv/bin/python benchmarks/report.py "
        "--sweep-dir sweeps/sample-efficiency`.",
        "",
    ]
    for path in plots:
        rel = os.path.relpath(path, Path(doc).parent)
        lines += [f"![steps to threshold (top) and learning curves (bottom)]({rel})", ""]
    lines += ["## Median steps to threshold", "",
              "| env | threshold | algorithm | median steps | success | seeds | budget | median of successes "
              "| paper | median 95% CI |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for env in envs:
        for threshold in THRESHOLDS[env]:
            summaries = [summarize(runs, env, a, threshold) for a in ALGO_ORDER]
            summaries = [s for s in summaries if s.n]
            finite = [s.median for s in summaries if not math.isnan(s.median) and not math.isinf(s.median)]
            best = min(finite) if finite else None
            for s in summaries:
                med = format_steps(s.median, s.budget)
                if best is not None and s.median == best:
                    med = f"**{med}**"
                paper = PAPER.get((env, s.algo))
                lines.append(
                    f"| {env} | {threshold:g} | {ALGO_LABEL.get(s.algo, s.algo)} | {med} | {s.successes}/{s.n} "
                    f"({100 * s.success_rate:.0f}%) | {s.n}{f' ({s.unfinished} stopped unfinished)' if s.unfinished else ''} | {s.budget / 1000:g}k "
                    f"| {format_steps(s.median_of_successes, s.budget)} "
                    f"| {'' if paper is None else f'{paper / 1000:g}k'} "
                    f"| [{', '.join(format_steps(b, s.budget) for b in median_interval(list(s.steps), s.budget))}] |")
    lines += ["", "## Per run", "",
              "Steps to the headline threshold per seed (`fail`: not reached within the budget), final evaluation "
              "(mean of the last evaluation) and training throughput (env steps per second of training time, "
              "evaluation excluded; the machine is shared, so these vary with its load).", "",
              "| env | algorithm | seed | steps to threshold | last eval return | steps run | budget "
              "| train steps/s |",
              "|---|---|---|---|---|---|---|---|"]
    for env in envs:
        threshold = THRESHOLDS[env][0]
        for algo in ALGO_ORDER:
            group = sorted((r for r in runs if r["env"] == env and r["algo"] == algo and r.get("evals")),
                           key=lambda r: r["seed"])
            for r in group:
                s = steps_to_threshold(r["evals"], threshold)
                final = r["evals"][-1]["mean"] if r["evals"] else float("nan")
                ran = r["evals"][-1]["step"] if r["evals"] else 0
                rate = ran / r["train_s"] if r.get("train_s") else float("nan")
                stopped = " (stopped at threshold)" if r.get("stopped_at") is not None else ""
                if r.get("status") == "interrupted":
                    stopped = " (stopped unfinished)"
                elif r.get("status") != "done":
                    continue
                lines.append(f"| {env} | {ALGO_LABEL.get(algo, algo)} | {r['seed']} | {'fail' if s is None else s} "
                             f"| {final:.1f} | {ran}{stopped} | {r['steps']} | {rate:.0f} |")
    ablation_envs = [e for e in envs if any(r["env"] == e and r["algo"] != "bpg" and r["algo"].startswith("bpg")
                                            for r in runs)]
    if ablation_envs:
        lines += ["", "## Ablations (BPG variants)", "",
                  "Steps to the env's headline threshold as in the main table; end of run, mean ± std over seeds: the env's return and the spec's utility of the deterministic "
                  "policy (the runtime's evaluator: utility of the episode's average fulfillment, steps an early "
                  "termination cut off count as 0), and the critic's mean |FQ(s, a) − FV_obs| and mean "
                  "FQ − FV_obs (> 0: overestimation) over 10,000 stored transitions. `--no-fpl` learns the env's "
                  "reward with a linear critic head, so its FQ is in reward units and its error is not comparable.",
                  "", "| env | variant | seeds | budget | median steps to threshold | success | return | utility "
                  "| mean abs(FQ − FV_obs) | mean FQ − FV_obs |",
                  "|---|---|---|---|---|---|---|---|---|---|"]

        def cell(v, digits):
            return "–" if v is None else f"{v[0]:.{digits}f} ± {v[1]:.{digits}f}"

        for env in ablation_envs:
            for row in ablation_rows(runs, env):
                t = row["to_threshold"]
                lines.append(f"| {env} | {ALGO_LABEL.get(row['algo'], row['algo'])} | {row['n']} | {row['steps']} "
                             f"| {format_steps(t.median, t.budget)} | {t.successes}/{t.n} "
                             f"| {cell(row['eval/return'], 1)} | {cell(row['eval/utility'], 3)} "
                             f"| {cell(row['fq_fv_abs_error'], 3)} | {cell(row['fq_minus_fv_mean'], 3)} |")
    goals = [g for g in (goal_rows(runs, env) for env in envs) if g]
    if goals:
        lines += ["", "## Goal: the best fplc learner against the best baseline variant", "",
                  "Per env, the fplc learner (BPG, FPL-TD3, FPL-SAC, FPL-CrossQ) and the baseline variant (zoo "
                  "settings, or the same with a 1k-step warm-up: `-ls1k`) with the lowest median steps to the "
                  f"headline threshold, among the variants with at least {GOAL_MIN_SEEDS} runs; the issue's goal "
                  "is a ratio ≤ 1 on every env and ≤ 0.67 on at least two.",
                  "", "| env | threshold | best fplc learner | median (success) | best baseline | median (success) "
                  "| ratio |", "|---|---|---|---|---|---|---|"]
        for g in goals:
            o, t = g["ours"], g["theirs"]
            if not math.isnan(g["ratio"]):
                ratio = f"{g['ratio']:.2f}"
            elif math.isfinite(o.median):
                ratio = "0 (no baseline's median reaches it)"
            else:
                ratio = "– (neither median reaches it)"
            lines.append(f"| {g['env']} | {g['threshold']:g} | {ALGO_LABEL.get(o.algo, o.algo)} "
                         f"| {format_steps(o.median, o.budget)} ({o.successes}/{o.n}) "
                         f"| {ALGO_LABEL.get(t.algo, t.algo)} | {format_steps(t.median, t.budget)} "
                         f"({t.successes}/{t.n}) | {ratio} |")
        lines += ["", "The baseline variants each bar was chosen from (median steps to the headline threshold, "
                  "successes/runs; the zoo's settings and the small-budget ones both):", ""]
        lines += [f"- {g['env']}: " + "; ".join(baseline_candidates(runs, g["env"])) for g in goals]
    nofpl = [(env, row) for env in envs for row in nofpl_rows(runs, env)]
    if nofpl:
        lines += ["", "## Each core with and without FPL: the spec's utility", "",
                  "The spec's utility of the deterministic policy (the trainer's evaluator) for each fplc core and "
                  "its `--no-fpl` arm (the env's scalar reward through the same core), seed by seed at the last "
                  "evaluation step both runs reached. Where seeds have both arms run to the same budget without "
                  "stopping at the threshold, only those are compared, at that budget (*compared at*: the "
                  "steps); otherwise every pair at the earlier of the two stops (*at the first stop*), which "
                  "compares the arms wherever the faster one reached the threshold: a speed contest, not the "
                  "utility each arm ends with.", "",
                  "| env | core | seeds | compared at | utility with FPL | utility --no-fpl | FPL higher on |",
                  "|---|---|---|---|---|---|---|"]
        for env, row in nofpl:
            steps = sorted({p[1] for p in row["pairs"]})
            at = (f"{format_steps(steps[0], steps[0])}" if len(steps) == 1 else "several budgets") \
                if row["compared"] == "full" else "the first stop"
            lines.append(f"| {env} | {ALGO_LABEL.get(row['algo'], row['algo'])} | {len(row['pairs'])} | {at} "
                         f"| {row['fpl']:.3f} | {row['nofpl']:.3f} | {row['wins']}/{len(row['pairs'])} |")
    lines += components_table(runs, envs)
    unfinished = [r for r in runs if r.get("status") != "done"]
    if unfinished:
        lines += ["", "## Not finished", "",
                  "*interrupted*: stopped before its budget; the tables above count it with its first crossing if it "
                  "has one, otherwise as a failure (not reached by its last evaluation; it might have been later, "
                  "so a median is exact only if it lies below that step). *running*: still being written when this "
                  "report was made, left out of the tables.", ""]
        for r in sorted(unfinished, key=lambda r: (r["env"], r["algo"], r["seed"])):
            last = r["evals"][-1]["step"] if r["evals"] else 0
            lines.append(f"- {r['env']} {ALGO_LABEL.get(r['algo'], r['algo'])} seed {r['seed']}: "
                         f"{last} of {r['steps']} steps evaluated ({r.get('status')})")
    lines += ["", "## Coverage", "",
              "Finished seeds per (env, algorithm); the issue asks for 5 BPG seeds everywhere, all five algorithms "
              "× 5 seeds on Pendulum, and at least 2 seeds per baseline elsewhere; a 0 is a run not done yet (the "
              "harness resumes: rerun the sweep command). With the zoo's settings CrossQ is cheap on Pendulum "
              "(256-wide critics) but slow on this CPU elsewhere: its 2048-wide MuJoCo critics train at 2.5 env "
              "steps per CPU-second on Hopper (SAC 63, BPG 161; `benchmarks/train_speed.py --envs Hopper-v5 "
              "--learners bpg sb3_sac sb3_crossq_zoo --quick`, benchmarks/results/train_speed_crossq.json), "
              "about 6 CPU-hours per 60k-step Hopper run, so the zoo's Hopper CrossQ is left to a faster machine (the "
              "harness runs it unchanged); Hopper's CrossQ row here is `crossq-q256`, the same settings with 256-wide "
              "critics and a 1k warm-up, labelled as such. The lander's and Reacher's CrossQ use sb3-contrib's 1024-wide default "
              "critics (the zoo has no Reacher entry), about 10 env steps/s here; their throughput is in the "
              "per-run table. `= zoo`: the small-budget variant's settings on that env are the zoo entry's (its "
              "warm-up is already at most 1k), so the zoo's runs are its runs.", "",
              "| env | " + " | ".join(ALGO_LABEL[a] for a in ALGO_ORDER) + " |",
              "|---|" + "---|" * len(ALGO_ORDER)]
    for env in envs:
        counts = defaultdict(int)
        for r in runs:
            if r["env"] == env and r.get("status") == "done":
                counts[r["algo"]] += 1
        lines.append(f"| {env} | " + " | ".join("= zoo" if same_as_zoo(a, env) else str(counts[a])
                                               for a in ALGO_ORDER) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs-dir", default=str(RUNS_DIR))
    parser.add_argument("--plots-dir", default=str(PLOTS_DIR))
    parser.add_argument("--doc", default=str(DOC))
    parser.add_argument("--sweep-dir", action="append", default=None,
                        help=f"a folder of the benchmark's sweep trials (repeatable; default: {SWEEP_DIR.relative_to(ROOT)} "
                             f"if it exists)")
    parser.add_argument("--mark-interrupted", action="store_true",
                        help="first mark runs whose process is gone as interrupted (counted, see summarize)")
    args = parser.parse_args(argv)
    if args.sweep_dir is None:
        sweep_dirs = [SWEEP_DIR] if SWEEP_DIR.is_dir() else []
    else:
        sweep_dirs = [Path(d) for d in args.sweep_dir]
        missing = [str(d) for d in sweep_dirs if not d.is_dir()]
        if missing:
            parser.error(f"--sweep-dir: no such folder: {', '.join(missing)}")
    if args.mark_interrupted:
        for path in mark_interrupted(Path(args.runs_dir), sweep_dirs):
            print(f"interrupted: {path.parent.name if path.name == RESULT_FILE else path.name}")
    runs = load_runs(Path(args.runs_dir), sweep_dirs)
    envs = [e for e in ENV_ORDER if any(r["env"] == e for r in runs)]
    plots = plot(runs, envs, Path(args.plots_dir)) if envs else []
    Path(args.doc).parent.mkdir(parents=True, exist_ok=True)
    Path(args.doc).write_text(markdown(runs, envs, plots, Path(args.doc)), encoding="utf-8")
    print(f"{len(runs)} runs -> {args.doc}" + "".join(f", {p}" for p in plots))
    if sweep_dirs:
        print("sweep trials from " + ", ".join(str(d) for d in sweep_dirs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
