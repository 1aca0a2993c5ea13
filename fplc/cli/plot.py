"""`fplc plot RUN... -o out.png`: learning curves (return, utility, per-objective fulfillment) of training runs.

A batch folder of `fplc train --seeds` (or `--over-seeds` with several runs of one configuration) is drawn over
seeds: the mean, a 95 % bootstrap band and every seed as a thin line; `--json` prints per-seed and aggregate
numbers."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import List, Optional

import typer

from . import EXIT_OK, app, out, usage_error


@app.command()
def plot(
    runs: List[Path] = typer.Argument(..., help="Run directories of `fplc train` (or their metrics.csv files)."),
    output: Path = typer.Option(Path("curves.png"), "-o", "--output", help="The PNG to write."),
    smooth: int = typer.Option(10, "--smooth", min=1, help="Training curves: mean over this many episodes."),
    title: Optional[str] = typer.Option(None, "--title", help="The figure's title."),
    dpi: int = typer.Option(110, "--dpi", min=20, max=600, help="Resolution (a smaller file at a lower value)."),
    over_seeds: bool = typer.Option(False, "--over-seeds", help="Runs of one configuration as one curve: mean, "
                                    "95 % bootstrap band, each seed thin (automatic for a batch folder of "
                                    "`fplc train --seeds`)."),
    as_json: bool = typer.Option(False, "--json", help="Print per-seed and aggregate (mean, 95 % interval over "
                                 "seeds) numbers as JSON instead of the summary lines."),
) -> None:
    """Plot learning curves of runs: env return, utility u(r̄) and each objective's fulfillment."""
    from ..plotting import PlotError, expand_runs, group_seeds, plot_runs, plot_seed_groups, read_run, seed_summary

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise usage_error("fplc plot needs matplotlib (pip install 'fplc[rl]')") from None
    if output.suffix.lower() != ".png":
        raise usage_error(f"{output}: the output is a PNG; name it *.png")
    loaded = []
    for path in runs:
        if not path.exists():
            raise usage_error(f"no such run: {path}")
        try:
            over_seeds = over_seeds or expand_runs(path) != [path]
            loaded.extend(read_run(run) for run in expand_runs(path))
        except PlotError as error:
            raise usage_error(str(error)) from None
    groups = group_seeds(loaded) if over_seeds or as_json else []
    if over_seeds:
        written = plot_seed_groups(groups, output, title=title, dpi=dpi)
    else:
        written = plot_runs(loaded, output, smooth_window=smooth, title=title, dpi=dpi)
    if as_json:
        sys.stdout.write(json.dumps({"output": str(written), "groups": seed_summary(groups)}, indent=2) + "\n")
        raise typer.Exit(EXIT_OK)
    for run in loaded:
        evals = run.eval.get("eval/return")
        last = f"last eval return {evals[-1]:.1f}, utility {run.eval['eval/utility'][-1]:.3f}" if evals is not None and len(evals) else "no evaluation yet"
        out.print(f"{run.path}: {len(run.train.get('step', []))} episodes, {len(run.eval.get('step', []))} evaluations; {last}")
    for group in groups:
        final = {c: v for c, v in seed_summary([group])[0]["final"].items() if c in ("eval/return", "eval/utility")}
        if final and len(group.runs) > 1:
            out.print(f"{group.label}: at step {group.steps[-1]:.0f} " + ", ".join(
                f"{c.removeprefix('eval/')} {v['mean']:.3f} [{v['low']:.3f}, {v['high']:.3f}]"
                for c, v in final.items()) + " (mean over seeds [95 % bootstrap interval])")
    out.print(f"wrote {written}")
    raise typer.Exit(EXIT_OK)
