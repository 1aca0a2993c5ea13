"""`fplc sweep report DIR`: markdown and a PNG of learning curves from a sweep's folder, or from a folder of the
sample-efficiency benchmark's run JSONs (`benchmarks/results/runs/<env>__<algo>__s<seed>.json`, read as they are).

Per (env, arm, spec parameters) — an arm is a learner with its hyperparameter grid values, or a sweep's `label` —
over the runs that finished:

* steps to threshold: the env step of a run's first evaluation whose mean return is ≥ the env's threshold. A run
  that never gets there within its budget is a FAILURE: it stays in the count and enters the statistics as +∞
  (shown as "> budget"), never dropped. Median and interquartile mean (IQM, the mean of the middle 50 %, Agarwal
  et al. 2021, "Deep RL at the edge of the statistical precipice"), each with a 95 % percentile bootstrap
  interval from `scipy.stats.bootstrap`. Each group is one task (one env), so the paper's stratified bootstrap —
  resampling runs within each task — is the bootstrap over the group's runs.
* final return (IQM with its interval, median) and final utility (mean), from each run's last evaluation; runs
  that stopped early at their threshold (the benchmark's --stop-at-threshold) are left out of the final values
  and the curves, as their last evaluation is not at the budget.
* learning curves: the median return over runs at each evaluation step, with the interquartile band.

Runs still in progress, interrupted or failed (crashed) are listed apart with their log: they have neither
reached the threshold nor failed to.

A trial's evaluations are read from its result.json (fplc.sweep.evaluation: the evaluator the sweep chose), or
from its run's metrics.csv for trials from before result.json. `benchmarks/report.py` takes its medians and
bootstrap intervals from here too.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .evaluation import read as read_result
from .trial import LOG_FILE, TRIAL_FILE, read_state

REPORT_MD, REPORT_PNG = "report.md", "report.png"


class ReportError(Exception):
    pass


@dataclass
class Run:
    env: str
    arm: str
    seed: int
    budget: int
    status: str  # "done", or why it is not in the statistics (running, interrupted, failed)
    evals: list[tuple[int, float, float | None]]  # (step, mean return, utility or None)
    params: dict = field(default_factory=dict)
    threshold: float | None = None
    full: bool = True  # False: it stopped early at its threshold (its last evaluation is not the budget's)
    note: str = ""  # the error and log of a run that is not done

    @property
    def group(self) -> tuple:
        return self.env, self.arm, tuple(sorted(self.params.items()))


# ---------------------------------------------------------------------------------------------- reading
def load(folder: str | Path) -> list[Run]:
    """Every run in a sweep's folder (trial folders) or a folder of benchmark run JSONs."""
    folder = Path(folder)
    trial_dirs = sorted(d for d in folder.iterdir() if d.is_dir() and (d / TRIAL_FILE).is_file())
    if trial_dirs:
        runs = [_sweep_run(d) for d in trial_dirs]
        return runs + _not_started(folder, {d.name for d in trial_dirs})
    jsons = sorted(p for p in folder.glob("*.json") if p.name.count("__") == 2)
    runs = [r for r in (_benchmark_run(p) for p in jsons) if r is not None]
    if not runs:
        raise ReportError(f"{folder} holds neither trial folders (with {TRIAL_FILE}) nor benchmark run JSONs "
                          f"(<env>__<algo>__s<seed>.json): give a sweep's folder, e.g. sweeps/<name>/")
    return runs


def _float(text) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def read_evals(metrics: Path) -> list[tuple[int, float, float | None]]:
    """The `eval` rows of a run's metrics.csv: (step, eval/return, eval/utility)."""
    rows = []
    try:
        with open(metrics, encoding="utf-8", newline="") as handle:
            for row in csv.DictReader(handle):
                if row.get("phase") == "eval" and _float(row.get("eval/return")) is not None:
                    rows.append((int(float(row["step"])), _float(row["eval/return"]), _float(row.get("eval/utility"))))
    except (OSError, ValueError, KeyError):
        return []
    return rows


def _sweep_run(folder: Path) -> Run:
    state = read_state(folder) or {}
    trial = state.get("trial") or {}
    run_dir = Path(state["run_dir"]) if state.get("run_dir") else None
    if run_dir is not None and not run_dir.is_absolute():
        run_dir = folder.parent.parent / run_dir  # older trial.json with a path relative to the driver's folder
    if run_dir is None or not run_dir.is_dir():
        candidates = [d for d in folder.iterdir() if d.is_dir() and (d / "metrics.csv").is_file()]
        run_dir = max(candidates, key=lambda d: d.stat().st_mtime) if candidates else None
    evals = read_evals(run_dir / "metrics.csv") if run_dir is not None else []
    result = read_result(folder)
    if result is not None and result.get("trial") == trial.get("name") and result.get("evals") is not None:
        # the trial's own record: its evaluator's returns (the benchmark's, with evaluator = "gymnasium")
        evals = [(int(e["step"]), float(e["mean"]), _float(e.get("utility"))) for e in result["evals"]]
    status = state.get("status", "unknown")
    note = "" if status == "done" else f"{state.get('error') or status} (log: {folder / LOG_FILE})"
    return Run(env=trial.get("env", "?"), arm=trial.get("arm", trial.get("learner", "?")), seed=int(trial.get("seed", 0)),
               budget=int(trial.get("steps", 0)), status=status, evals=evals, params=dict(trial.get("params") or {}),
               threshold=trial.get("threshold"), note=note, full=state.get("stopped_at") is None)


def _not_started(folder: Path, seen: set[str]) -> list[Run]:
    """The trials of the sweep's sweep.json that have no trial folder yet (listed apart, never counted)."""
    try:
        trials = json.loads((folder / "sweep.json").read_text(encoding="utf-8"))["trials"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [Run(env=t["env"], arm=t["arm"], seed=int(t["seed"]), budget=int(t["steps"]), status="not started",
                evals=[], params=dict(t.get("params") or {}), note="not started")
            for t in trials if isinstance(t, dict) and t.get("name") not in seen and "env" in t and "arm" in t]


def _benchmark_run(path: Path) -> Run | None:
    """A run JSON of the legacy benchmarks/sample_efficiency.py, in its own format (evals: step, mean, utility);
    a sweep trial's result.json has the same format."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        evals = [(int(e["step"]), float(e["mean"]), _float(e.get("utility"))) for e in data["evals"]]
        run = Run(env=data["env"], arm=data["algo"], seed=int(data["seed"]), budget=int(data["steps"]),
                  status="done" if data.get("status") == "done" else str(data.get("status")), evals=evals,
                  full=data.get("stopped_at") is None)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    final = data.get("final") or {}
    if run.evals and "eval/utility" in final and run.evals[-1][2] is None:  # the fplc learners' final utility
        step, ret, _ = run.evals[-1]
        run.evals[-1] = (step, ret, _float(final["eval/utility"]))
    if run.status != "done":
        run.note = f"{run.status} ({path})"
    return run


# ---------------------------------------------------------------------------------------------- statistics
def steps_to_threshold(evals, threshold: float) -> float:
    """The first evaluation step at or above the threshold; +inf when none is."""
    return next((float(step) for step, ret, _ in evals if ret >= threshold), math.inf)


def iqm(values, axis=None):
    """Interquartile mean: the mean of the middle 50 % (scipy.stats.trim_mean, 25 % cut off each end)."""
    from scipy.stats import trim_mean

    values = np.asarray(values, dtype=float)
    return float(trim_mean(values.ravel(), 0.25)) if axis is None else trim_mean(values, 0.25, axis=axis)


def median(values, axis=None):
    return float(np.median(values)) if axis is None else np.median(values, axis=axis)


def interval(values, statistic, reps: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile bootstrap interval of `statistic(values, axis)` over the runs (scipy.stats.bootstrap,
    vectorised). Failures must be passed as a finite stand-in larger than every budget (the caller's); one run
    has no spread to resample."""
    from scipy.stats import bootstrap

    values = np.asarray(values, dtype=float)
    if len(values) < 2 or np.all(values == values[0]):
        point = float(statistic(values))
        return point, point
    result = bootstrap((values,), statistic, vectorized=True, n_resamples=reps, confidence_level=0.95, method="percentile", rng=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


@dataclass
class Summary:
    env: str
    arm: str
    params: dict
    n: int
    budget: int
    threshold: float | None
    reached: int = 0
    median_steps: float = math.nan
    median_ci: tuple[float, float] = (math.nan, math.nan)
    iqm_steps: float = math.nan
    iqm_ci: tuple[float, float] = (math.nan, math.nan)
    final_n: int = 0
    final_iqm: float = math.nan
    final_ci: tuple[float, float] = (math.nan, math.nan)
    final_median: float = math.nan
    final_utility: float | None = None


def summarize(runs: list[Run], threshold: float | None, reps: int = 2000) -> Summary:
    first = runs[0]
    budget = min(r.budget for r in runs)
    s = Summary(first.env, first.arm, first.params, len(runs), budget, threshold)
    if threshold is not None:
        steps = np.array([steps_to_threshold(r.evals, threshold) for r in runs])
        s.reached = int(np.isfinite(steps).sum())
        # A failure is +inf; the bootstrap needs numbers, so it is a stand-in above every budget, and every
        # statistic that lands above the budget is shown as "> budget".
        big = 10.0 * max(r.budget for r in runs) + 1.0
        finite = np.where(np.isfinite(steps), steps, big)
        s.median_steps, s.iqm_steps = median(finite), iqm(finite)
        s.median_ci = interval(finite, median, reps)
        s.iqm_ci = interval(finite, iqm, reps)
    full = [r for r in runs if r.full and r.evals]
    if full:
        finals = np.array([r.evals[-1][1] for r in full])
        s.final_n = len(full)
        s.final_iqm, s.final_median = iqm(finals), median(finals)
        s.final_ci = interval(finals, iqm, reps)
        utilities = [r.evals[-1][2] for r in full if r.evals[-1][2] is not None]
        s.final_utility = float(np.mean(utilities)) if utilities else None
    return s


def curve(runs: list[Run]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(steps, median, 25th, 75th percentile) of the return over the runs, at the steps every full run has."""
    full = [r for r in runs if r.full and r.evals]
    if not full:
        return (np.array([]),) * 4
    common = sorted(set.intersection(*(set(step for step, _, _ in r.evals) for r in full)))
    table = np.array([[dict((step, ret) for step, ret, _ in r.evals)[step] for step in common] for r in full])
    return (np.array(common), np.median(table, axis=0), np.percentile(table, 25, axis=0),
            np.percentile(table, 75, axis=0))


# ---------------------------------------------------------------------------------------------- output
def _steps(value: float, budget: int) -> str:
    if not math.isfinite(value):
        return "–"
    return f"> {budget:,}" if value > budget else f"{value:,.0f}"


def _ci_steps(ci: tuple[float, float], budget: int) -> str:
    return f"[{_steps(ci[0], budget)}, {_steps(ci[1], budget)}]"


def _params(params: dict) -> str:
    return ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in params.items()) or "–"


def summaries(runs: list[Run], thresholds: dict[str, float], reps: int = 2000) -> list[Summary]:
    groups: dict[tuple, list[Run]] = defaultdict(list)
    for run in runs:
        if run.status == "done":
            groups[run.group].append(run)
    out = []
    for key in sorted(groups, key=lambda k: (k[0], k[1], k[2])):
        members = groups[key]
        threshold = thresholds.get(key[0], next((r.threshold for r in members if r.threshold is not None), None))
        out.append(summarize(members, threshold, reps))
    return out


def markdown(runs: list[Run], table: list[Summary], png: str | None, title: str) -> str:
    lines = [f"# Sweep report: {title}", "",
             "Steps to threshold: the env step of a run's first evaluation whose mean return reaches the threshold; "
             "a run that never does is a failure, counted as +∞ (`> budget`). Median and IQM (interquartile mean) "
             "over runs, each with a 95 % bootstrap interval (scipy.stats.bootstrap, percentile). Final values: "
             "each run's last evaluation (IQM of the return with its interval, median; mean utility).", ""]
    if png:
        lines += [f"![learning curves]({png})", ""]
    lines += ["| env | arm | params | runs | threshold | reached | median steps [95% CI] | IQM steps [95% CI] "
              "| final return IQM [95% CI] | final return median | final utility |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in table:
        if s.threshold is None:
            reached = median = iqm_text = "no threshold"
        else:
            reached = f"{s.reached}/{s.n}"
            median = f"{_steps(s.median_steps, s.budget)} {_ci_steps(s.median_ci, s.budget)}"
            iqm_text = f"{_steps(s.iqm_steps, s.budget)} {_ci_steps(s.iqm_ci, s.budget)}"
        final = (f"{s.final_iqm:.1f} [{s.final_ci[0]:.1f}, {s.final_ci[1]:.1f}]" if s.final_n else "–")
        lines.append(f"| {s.env} | {s.arm} | {_params(s.params)} | {s.n} | "
                     f"{'–' if s.threshold is None else f'{s.threshold:g}'} | {reached} | {median} | {iqm_text} | "
                     f"{final} | {f'{s.final_median:.1f}' if s.final_n else '–'} | "
                     f"{'–' if s.final_utility is None else f'{s.final_utility:.3f}'} |")
    apart = [r for r in runs if r.status != "done"]
    if apart:
        lines += ["", "Not in the statistics (not finished):", ""]
        lines += [f"- {r.env} {r.arm} {_params(r.params)} seed {r.seed}: {r.note}" for r in apart]
    return "\n".join(lines) + "\n"


def plot(runs: list[Run], table: list[Summary], path: Path) -> bool:
    """Learning curves per env (median return, interquartile band, the threshold); False when no run has any."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..files import atomic_save

    envs = sorted({s.env for s in table})
    done = [r for r in runs if r.status == "done"]
    if not envs or not any(r.evals for r in done):
        return False
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4.2), squeeze=False)
    for ax, env in zip(axes[0], envs):
        # 20 arms before a colour repeats: tab20's ten dark hues first, then their light pairs
        ax.set_prop_cycle(color=plt.cm.tab20.colors[::2] + plt.cm.tab20.colors[1::2])
        for s in (s for s in table if s.env == env):
            members = [r for r in done if r.group == (s.env, s.arm, tuple(sorted(s.params.items())))]
            steps, median, low, high = curve(members)
            if not len(steps):
                continue
            label = s.arm + (f" ({_params(s.params)})" if s.params else "") + f", n={len([r for r in members if r.full])}"
            line, = ax.plot(steps, median, label=label, lw=1.5)
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, lw=0)
        threshold = next((s.threshold for s in table if s.env == env and s.threshold is not None), None)
        if threshold is not None:
            ax.axhline(threshold, color="grey", ls="--", lw=1)
        ax.set_title(env)
        ax.set_xlabel("env steps")
        ax.set_ylabel("eval return (median, IQR band)")
        if ax.get_legend_handles_labels()[0]:  # every run stopped at its threshold: no curve to name
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.8, "every run stopped at its threshold:\nno full-budget curve", ha="center",
                    va="center", transform=ax.transAxes, fontsize=8, color="grey")
    fig.tight_layout()
    atomic_save(path, lambda handle: fig.savefig(handle, format="png", dpi=110))
    plt.close(fig)
    return True


def write(runs: list[Run], out: str | Path, thresholds: dict[str, float] | None = None, reps: int = 2000,
          title: str = "sweep") -> tuple[Path, Path | None]:
    from ..files import atomic_write

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = summaries(runs, thresholds or {}, reps)
    png = out / REPORT_PNG
    have_png = plot(runs, table, png)
    md = out / REPORT_MD
    atomic_write(md, markdown(runs, table, REPORT_PNG if have_png else None, title))
    return md, (png if have_png else None)
