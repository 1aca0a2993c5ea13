"""Learning curves of `fplc train` runs: env return, spec utility and each objective's fulfillment, to a PNG.

    from fplc.plotting import read_run, plot_runs
    plot_runs([read_run("runs/pendulum-Pendulum-v1-0-..."), ...], "curves.png")

A run folder's `metrics.csv` (written by `fplc.runtime.train`) has one `train` row per finished episode
(`episode/return`, `episode/utility` = u(r̄) of the episode, `episode/fulfillment/<leaf>`) and one `eval` row per
evaluation (`eval/return`, `eval/utility`, `eval/fulfillment/<leaf>`, over deterministic episodes). The plot draws
the evaluation curves as solid lines with markers and the training episodes, smoothed, as faint lines behind them.
matplotlib is imported only when a plot is drawn.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

METRICS = "metrics.csv"


class PlotError(Exception):
    """A run folder that cannot be plotted; the message says why."""


@dataclass
class Run:
    """The curves of one run: every column of its metrics.csv as float arrays, split by phase."""

    path: Path
    label: str
    leaves: tuple[str, ...]
    train: dict[str, np.ndarray] = field(default_factory=dict)
    eval: dict[str, np.ndarray] = field(default_factory=dict)


def _label(path: Path) -> str:
    try:
        config = json.loads((path / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return path.name
    options = config.get("options", config)
    spec = Path(str(options.get("spec_path", ""))).stem
    parts = [p for p in (spec, options.get("env_id"), f"seed {options['seed']}" if "seed" in options else None) if p]
    if options.get("no_fpl"):
        parts.append("--no-fpl")
    return " ".join(map(str, parts)) or path.name


def read_run(path: str | Path, label: str | None = None) -> Run:
    """Read a run folder (or a metrics.csv directly). Raises PlotError if there is nothing to plot."""
    path = Path(path)
    csv_path = path if path.is_file() else path / METRICS
    folder = csv_path.parent
    if not csv_path.exists():
        raise PlotError(f"{path}: no {METRICS} (is it a run directory of `fplc train`?)")
    with open(csv_path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        columns = reader.fieldnames or []
        if "phase" not in columns or "step" not in columns:
            raise PlotError(f"{csv_path}: not a metrics file of `fplc train` (no phase/step columns)")
        rows = list(reader)
    leaves = tuple(c.removeprefix("episode/fulfillment/") for c in columns if c.startswith("episode/fulfillment/"))
    run = Run(folder, label or _label(folder), leaves)
    for phase, table in (("train", run.train), ("eval", run.eval)):
        chosen = [r for r in rows if r.get("phase") == phase]
        for column in columns:
            if column == "phase":
                continue
            table[column] = np.array([_float(r.get(column)) for r in chosen], dtype=np.float64)
    if not len(run.train.get("step", ())) and not len(run.eval.get("step", ())):
        raise PlotError(f"{csv_path}: no finished episode or evaluation yet")
    return run


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last `window` finished episodes (NaNs ignored)."""
    if window <= 1 or len(values) == 0:
        return values
    out = np.empty_like(values)
    for i in range(len(values)):
        chunk = values[max(0, i - window + 1): i + 1]
        chunk = chunk[~np.isnan(chunk)]
        out[i] = chunk.mean() if len(chunk) else math.nan
    return out


def plot_runs(runs: list[Run], output: str | Path, smooth_window: int = 10, title: str | None = None,
              dpi: int = 110) -> Path:
    """Draw the panels (return, utility, one per leaf) for every run into `output` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    leaves: list[str] = []
    for run in runs:
        leaves += [leaf for leaf in run.leaves if leaf not in leaves]
    panels = [("return", "env return"), ("utility", "utility u(r̄)")] + [(f"fulfillment/{leaf}", leaf) for leaf in leaves]
    columns = 2 if len(panels) <= 4 else 3
    rows = math.ceil(len(panels) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.4 * rows), squeeze=False,
                             constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, (key, name) in enumerate(panels):
        ax = axes.flat[index]
        for number, run in enumerate(runs):
            colour = colours[number % len(colours)]
            train_y = run.train.get(f"episode/{key}")
            if train_y is not None and len(train_y) and not np.all(np.isnan(train_y)):
                ax.plot(run.train["step"], smooth(train_y, smooth_window), color=colour, alpha=0.35, linewidth=1)
            eval_y = run.eval.get(f"eval/{key}")
            if eval_y is not None and len(eval_y) and not np.all(np.isnan(eval_y)):
                ax.plot(run.eval["step"], eval_y, "o-", color=colour, markersize=3, linewidth=1.5,
                        label=run.label if index == 0 else None)
        ax.set(title=name, xlabel="env step")
        if key != "return":
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        axes.flat[0].legend(fontsize=8, loc="best")
    fig.suptitle(title or f"evaluation (markers) and training episodes (faint, mean of {smooth_window})")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=dpi)
    plt.close(fig)
    return output
