"""`fplc plot RUN... -o out.png`: learning curves (return, utility, per-objective fulfillment) of training runs."""

from __future__ import annotations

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
) -> None:
    """Plot learning curves of runs: env return, utility u(r̄) and each objective's fulfillment."""
    from ..plotting import PlotError, plot_runs, read_run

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
            loaded.append(read_run(path))
        except PlotError as error:
            raise usage_error(str(error)) from None
    written = plot_runs(loaded, output, smooth_window=smooth, title=title, dpi=dpi)
    for run in loaded:
        evals = run.eval.get("eval/return")
        last = f"last eval return {evals[-1]:.1f}, utility {run.eval['eval/utility'][-1]:.3f}" if evals is not None and len(evals) else "no evaluation yet"
        out.print(f"{run.path}: {len(run.train.get('step', []))} episodes, {len(run.eval.get('step', []))} evaluations; {last}")
    out.print(f"wrote {written}")
    raise typer.Exit(EXIT_OK)
