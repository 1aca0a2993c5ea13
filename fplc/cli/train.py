"""`fplc train` (BPG on a spec and a Gymnasium env) and `fplc rollout` (evaluate a saved run).

The trainer (torch, gymnasium) is imported inside the commands, so `fplc check` and friends never load it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from . import EXIT_ERRORS, EXIT_OK, app, err, load_spec, out, usage_error


def _runtime():
    try:
        from ..runtime import adapters, train as training
    except ImportError as error:
        raise usage_error(f"training needs the RL extra (pip install 'fplc[rl]'): {error}") from None
    return adapters, training


def _fulfillment_text(values: dict[str, float], width: int = 6) -> str:
    items = list(values.items())
    shown = " ".join(f"{name} {value:.2f}" for name, value in items[:width])
    return shown + (f" … (+{len(items) - width})" if len(items) > width else "")


class _Bar:
    """A rich progress bar: env steps, steps/s, the actor's utility, the last episode's fulfillment per leaf."""

    def __init__(self, total: int, start: int):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(
            TextColumn("[bold]train"), BarColumn(bar_width=24), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]:>6.0f} steps/s"), TimeElapsedColumn(),
            TextColumn("u {task.fields[utility]}"), TextColumn("{task.fields[detail]}"),
            console=err, transient=False,
        )
        self.task = self.progress.add_task("train", total=total, completed=start, rate=0.0, utility="–", detail="")

    def __enter__(self):
        self.progress.start()
        return self

    def __exit__(self, *exc):
        self.progress.stop()

    def __call__(self, p) -> None:
        detail = _fulfillment_text(p.fulfillment)
        if p.last_eval:
            detail = f"eval return {p.last_eval['eval/return']:.1f}  " + detail
        self.progress.update(self.task, completed=p.step, rate=p.steps_per_s,
                             utility="–" if p.utility is None else f"{p.utility:.3f}", detail=detail)


class _Lines:
    """Progress for logs (stderr not a terminal): one line per evaluation."""

    def __init__(self):
        self.seen = None

    def __call__(self, p) -> None:
        if p.last_eval is not None and p.last_eval is not self.seen:
            self.seen = p.last_eval
            err.print(f"step {p.last_eval_step}/{p.total}  {p.steps_per_s:.0f} steps/s  eval return "
                      f"{p.last_eval['eval/return']:.1f}  utility {p.last_eval['eval/utility']:.3f}  "
                      f"{_fulfillment_text(p.fulfillment)}")


@app.command()
def train(
    spec_path: Optional[Path] = typer.Argument(None, metavar="SPEC", help="The .fpl spec (omit with --resume)."),
    env: Optional[str] = typer.Option(None, "--env", help="Gymnasium env id, e.g. Pendulum-v1, Hopper-v5."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Total env steps [default: 10000; a resumed run "
                                        "keeps its own unless given]."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random stream; same seed, same run (CPU)."),
    out_dir: Path = typer.Option(Path("runs"), "--out", help="Where run directories are created."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue the run in this directory."),
    eval_every: int = typer.Option(1000, "--eval-every", help="Evaluate (10 deterministic episodes) every N steps."),
    threads: int = typer.Option(1, "--threads", help="torch intra-op threads; 1 is fastest for BPG's small nets."),
    no_fpl: bool = typer.Option(False, "--no-fpl", help="Ablation: optimise the env's scalar reward instead."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar (the CSV is written as always)."),
) -> None:
    """Train a policy with Balanced Policy Gradient on SPEC's utility in env ENV; logs to runs/<...>/metrics.csv."""
    adapters, training = _runtime()
    if threads < 1 or (steps is not None and steps < 1) or eval_every < 0:
        raise usage_error("--threads and --steps must be ≥ 1, --eval-every ≥ 0")
    try:
        if resume is not None:
            if not resume.is_dir():
                raise usage_error(f"--resume: no such run directory: {resume}")
            trainer, csv_bytes = training.resume(resume, steps=steps, threads=threads)
            err.print(f"resuming {resume} at step {trainer.step} of {trainer.options.steps}")
        else:
            if spec_path is None or env is None:
                raise usage_error("give a SPEC and --env ID (or --resume RUN_DIR)")
            env_id, notice = adapters.resolve_id(env)
            if notice:
                err.print(f"note: {notice}")
            spec = load_spec(spec_path)
            options = training.RunOptions(spec_path=str(spec_path), env_id=env, steps=steps or 10_000, seed=seed,
                                          out=str(out_dir), eval_every=eval_every, threads=threads, no_fpl=no_fpl)
            trainer = training.start(options, spec)
            csv_bytes = None
            if options.overrides_path:
                err.print(f"hyperparameter overrides from {options.overrides_path}")
    except adapters.AdapterError as error:
        raise usage_error(str(error)) from None
    except training.TrainError as error:
        err.print(f"[bold red]error[/]: {error}", markup=True)
        raise typer.Exit(EXIT_ERRORS) from None

    previous = training.install_interrupt(trainer)
    try:
        if quiet:
            status = trainer.run(None, resume_bytes=csv_bytes)
        elif not err.is_terminal:  # a log file: one line per evaluation instead of a bar
            status = trainer.run(_Lines(), resume_bytes=csv_bytes)
        else:
            with _Bar(trainer.options.steps, trainer.step) as bar:
                status = trainer.run(bar, resume_bytes=csv_bytes)
    finally:
        import signal

        signal.signal(signal.SIGINT, previous)
    run_dir = trainer.run_dir
    if status == "interrupted":
        err.print(f"interrupted at step {trainer.step}: checkpoint saved; continue with "
                  f"`fplc train --resume {run_dir}`")
        raise typer.Exit(130)
    ev = trainer.last_eval or {}
    minutes = trainer.wall_time() / 60
    out.print(f"{run_dir}: {trainer.step} steps in {minutes:.1f} min; "
              f"eval return {ev.get('eval/return', float('nan')):.1f}, utility {ev.get('eval/utility', float('nan')):.3f}")
    raise typer.Exit(EXIT_OK)


@app.command()
def rollout(
    run: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `fplc train`."),
    episodes: int = typer.Option(5, "--episodes", help="How many deterministic episodes."),
    video: Optional[str] = typer.Option(None, "--video", help="Record the episodes (.mp4 needs imageio-ffmpeg, or .gif)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the first episode (default: fixed per run)."),
    as_json: bool = typer.Option(False, "--json", help="Print the episodes as JSON."),
) -> None:
    """Run a saved policy and print each episode's env return, spec utility and per-objective fulfillment."""
    adapters, training = _runtime()
    if episodes < 1:
        raise usage_error("--episodes must be ≥ 1")
    if not run.is_dir():
        raise usage_error(f"no such run directory: {run}")
    try:
        reports = training.rollout(run, episodes=episodes, video=video, seed=seed)
    except (training.TrainError, adapters.AdapterError) as error:
        err.print(f"[bold red]error[/]: {error}", markup=True)
        raise typer.Exit(EXIT_ERRORS) from None
    if as_json:
        sys.stdout.write(json.dumps([r.__dict__ for r in reports], indent=2) + "\n")
        raise typer.Exit(EXIT_OK)
    from rich.table import Table

    leaves = list(reports[0].fulfillment)
    table = Table(title=f"{run}: {episodes} episode{'s' if episodes != 1 else ''}", show_lines=False)
    for column in ["episode", "return", "steps", "utility", *leaves]:
        table.add_column(column, justify="right")
    for i, r in enumerate(reports):
        table.add_row(str(i), f"{r.env_return:.1f}", str(r.steps), f"{r.utility:.3f}",
                      *(f"{r.fulfillment[leaf]:.3f}" for leaf in leaves))
    n = len(reports)
    table.add_row("mean", f"{sum(r.env_return for r in reports) / n:.1f}", f"{sum(r.steps for r in reports) / n:.0f}",
                  f"{sum(r.utility for r in reports) / n:.3f}",
                  *(f"{sum(r.fulfillment[leaf] for r in reports) / n:.3f}" for leaf in leaves))
    out.print(table)
    if video:
        out.print(f"video written to {video}")
    raise typer.Exit(EXIT_OK)
