"""`fplc sweep SWEEP.toml` (run a grid of trainings on Ray) and `fplc sweep report DIR` (its statistics).

Ray, torch and gymnasium are imported inside the commands (fplc.sweep.driver, .validate), never at import time,
so `fplc check` and the other commands start as fast as before.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import List, Optional

import typer
from typer.core import TyperGroup

from . import EXIT_ERRORS, EXIT_OK, app, err, out, print_error, render_diagnostics, usage_error


class _RunByDefault(TyperGroup):
    """`fplc sweep FILE ...` is `fplc sweep run FILE ...`; `fplc sweep report DIR` is the report."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


sweep_app = typer.Typer(cls=_RunByDefault, no_args_is_help=True, context_settings={"help_option_names": ["-h", "--help"]},
                        help="Run a grid of trainings on Ray (`fplc sweep SWEEP.toml`), or report on one "
                             "(`fplc sweep report DIR`). See docs/sweeps.md.")
app.add_typer(sweep_app, name="sweep")


def _fail(message: str) -> typer.Exit:
    print_error(message)
    return typer.Exit(EXIT_ERRORS)


def _number(value) -> str:
    return "–" if value is None else f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"


class _Display:
    """What the driver reports, as a live table on a terminal (trials done / running / failed, best utility so
    far, one row per running trial) or one line per event in a log."""

    def __init__(self, planned, live: bool):
        self.total = len(planned)
        self.done = sum(p.action == "done" for p in planned)
        self.skipped = self.done
        self.failed = 0
        self.running: dict[str, dict] = {}
        self.best: tuple[float, str] | None = None
        self.steps = {p.trial.name: p.trial.steps for p in planned}
        self.live = None
        if live:
            from rich.live import Live

            self.live = Live(self._render(), console=err, refresh_per_second=4, transient=False)

    def __enter__(self):
        if self.live is not None:
            self.live.start()
        return self

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.update(self._render())
            self.live.stop()

    def _header(self) -> str:
        pending = self.total - self.done - self.failed - len(self.running)
        best = f"best utility {self.best[0]:.3f} ({self.best[1]})" if self.best else "best utility –"
        return (f"trials: {self.done} done, {len(self.running)} running, {self.failed} failed, {pending} pending "
                f"of {self.total} · {best}")

    def _render(self):
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        table = Table(show_edge=False)
        for column in ("trial", "node", "step", "return", "utility"):
            table.add_column(column, justify="left" if column in ("trial", "node") else "right")
        for name, row in self.running.items():
            table.add_row(name, (row.get("host") or "") + (f" {row['node_id'][:8]}" if row.get("node_id") else ""),
                          f"{row.get('step', 0)}/{self.steps.get(name, '?')}", _number(row.get("return")),
                          _number(row.get("utility")))
        header = Text(self._header(), overflow="fold", no_wrap=False)  # folded onto the next line, never cut
        return Group(header, table) if self.running else header

    def _line(self, text: str) -> None:
        if self.live is not None:
            self.live.console.print(text, markup=False, highlight=False)
        else:
            err.print(f"{time.strftime('%H:%M:%S')} {text}", markup=False, highlight=False)

    def __call__(self, kind: str, data: dict) -> None:
        name = data.get("trial")
        if kind == "start":
            self.running[name] = {"host": data.get("host"), "node_id": data.get("node_id"), "step": 0}
            if self.live is None:
                self._line(f"start {name} on {data.get('host')} (node {(data.get('node_id') or '?')[:8]})")
        elif kind == "eval":
            if name in self.running:  # an evaluation can arrive after its trial's end: it counts, as a result
                self.running[name].update(step=data.get("step"), **{"return": data.get("return"),
                                                                   "utility": data.get("utility")})
            if data.get("utility") is not None and (self.best is None or data["utility"] > self.best[0]):
                self.best = (data["utility"], name)
            if self.live is None:
                self._line(f"{name} step {data.get('step')}/{data.get('total')} return {_number(data.get('return'))} "
                           f"utility {_number(data.get('utility'))}")
        elif kind == "end":
            name = data.get("trial", {}).get("name")
            self.running.pop(name, None)
            if data.get("status") == "done":
                self.done += 1
                self._line(f"done {name}")
            else:
                self.failed += 1
                self._line(f"{data.get('status')} {name}: {data.get('error') or ''} (log: {data.get('log')})")
        if self.live is not None:
            self.live.update(self._render())


def _interrupt(signum, frame):
    raise KeyboardInterrupt


@sweep_app.command("run")
def run(
    sweep_file: Path = typer.Argument(..., metavar="SWEEP.toml", help="The sweep file (docs/sweeps.md)."),
    address: Optional[str] = typer.Option(None, "--address", help="Join a Ray cluster: auto (the one on this "
                                          "machine) or HOST:PORT of its head. Omitted: start a local Ray."),
    max_concurrent: Optional[int] = typer.Option(None, "--max-concurrent", help="At most N trials at once, "
                                                 "a batch of seeds (batch_seeds) counting as one (default: as many as "
                                                 "the cluster has CPUs; each takes one)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the sweep: skip finished trials, resume "
                                "interrupted ones from their checkpoints."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Check the sweep and print its trials; run nothing."),
    out_dir: Path = typer.Option(Path("sweeps"), "--out", help="Where the sweep's folder <name>/ is created."),
) -> None:
    """Run every trial of SWEEP.toml (one `fplc train` run each, one CPU each) on Ray."""
    from ..sweep import SweepError, driver, read, validate

    if max_concurrent is not None and max_concurrent < 1:
        raise usage_error("--max-concurrent must be ≥ 1")
    if not sweep_file.exists():
        raise usage_error(f"no such file: {sweep_file}")
    try:
        sweep = read(sweep_file)
        planned = driver.plan(sweep, out_dir, resume)
    except SweepError as error:
        raise _fail(str(error)) from None
    problems = validate.check(sweep)
    for problem in problems:
        print_error(problem.message)
        if problem.spec_error is not None:
            render_diagnostics(problem.spec_error)
    if problems:
        err.print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''}; no trial was started")
        raise typer.Exit(EXIT_ERRORS)
    counts = {a: sum(p.action == a for p in planned) for a in ("new", "resume", "done")}
    batched = [job for job in driver.jobs(planned) if job[0].trial.batch_seeds]
    summary = (f"{sweep.name}: {len(planned)} trials ({counts['new']} new, {counts['resume']} to resume, "
               f"{counts['done']} done) in {out_dir / sweep.name}")
    if batched:
        summary += (f"; {sum(len(job) for job in batched)} of them in {len(batched)} batch"
                    f"{'es' if len(batched) != 1 else ''} of seeds")
    if dry_run:  # one line per trial: greppable, never cut to the terminal's width
        from ..sweep.config import grid_summary

        out.print(summary)
        for p in planned:
            t = p.trial
            details = [t.learner + (" --no-fpl" if t.no_fpl else ""), t.env, f"seed {t.seed}", f"{t.steps} steps"]
            details += [f"params {grid_summary(t.params)}"] if t.params else []
            details += [f"hyperparameters {grid_summary(t.hyperparameters)}"] if t.hyperparameters else []
            details += [f"evaluator {t.evaluator}"] if t.evaluator != "trainer" else []
            details += [f"stops at return {t.threshold:g}"] if t.stop_at_threshold else []
            details += ["batched with the arm's other seeds"] if t.batch_seeds else []
            out.print(f"{p.action:6} {t.name}  ({'; '.join(details)})")
        raise typer.Exit(EXIT_OK)
    if not any(p.action != "done" for p in planned):
        out.print(f"{summary}: nothing to run; report with `fplc sweep report {out_dir / sweep.name}`")
        raise typer.Exit(EXIT_OK)
    try:
        lock = driver.FolderLock(Path(out_dir).resolve() / sweep.name)
    except SweepError as error:
        raise _fail(str(error)) from None
    except OSError as error:
        raise _fail(f"cannot write the sweep's folder {out_dir / sweep.name}: {error.strerror or error}") from None
    try:
        where = driver.connect(address)
    except SweepError as error:
        lock.release()
        raise _fail(str(error)) from None
    err.print(f"{summary}; on {where}")
    previous = signal.signal(signal.SIGTERM, _interrupt)  # kill, or a batch system's end of job: as Ctrl-C
    try:
        driver.write_sweep_file(sweep, out_dir)
        with _Display(planned, live=err.is_terminal) as display:
            states = driver.execute(planned, display, max_concurrent)
    except KeyboardInterrupt:
        err.print(f"interrupted: the running trials are checkpointed; continue with "
                  f"`fplc sweep {sweep_file} --resume`")
        raise typer.Exit(130)
    except OSError as error:
        raise _fail(f"cannot write the sweep's folder {out_dir / sweep.name}: {error.strerror or error}") from None
    finally:
        signal.signal(signal.SIGTERM, previous)
        driver.disconnect()
        lock.release()
    failed = [s for s in states if s.get("status") != "done"]
    out.print(f"{out_dir / sweep.name}: {len(states) - len(failed)} of {len(planned)} trials done"
              + (f", {len(failed)} failed" if failed else "")
              + f"; report with `fplc sweep report {out_dir / sweep.name}`")
    for state in failed:
        out.print(f"  {state.get('status')}: {state.get('trial', {}).get('name')}: {state.get('error')} "
                  f"(log: {state.get('log')})")
    raise typer.Exit(EXIT_ERRORS if failed else EXIT_OK)


@sweep_app.command("report")
def report(
    folder: Path = typer.Argument(..., metavar="DIR", help="A sweep's folder (sweeps/<name>/) or a folder of "
                                  "benchmark run JSONs (benchmarks/results/runs/)."),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Where report.md and report.png go (default: DIR)."),
    thresholds: List[str] = typer.Option([], "--threshold", help="ENV=RETURN: the threshold for ENV's steps to "
                                         "threshold (repeatable; overrides the sweep file's)."),
    reps: int = typer.Option(2000, "--reps", help="Bootstrap resamples for the 95% intervals."),
    sweep_file: Optional[Path] = typer.Option(None, "--sweep", help="Take the thresholds from this sweep file "
                                              "(e.g. benchmarks/sweeps/sample_efficiency.toml for the benchmark's "
                                              "run JSONs); --threshold overrides them."),
) -> None:
    """Steps to threshold (median, IQM, 95% stratified bootstrap intervals, failures counted), final return and
    utility, and learning curves, per (env, learner, spec parameters)."""
    if not folder.is_dir():
        raise usage_error(f"no such folder: {folder}")
    if reps < 100:
        raise usage_error("--reps must be ≥ 100")
    given: dict[str, float] = {}
    if sweep_file is not None:
        from ..sweep import SweepError, read

        if not sweep_file.is_file():
            raise usage_error(f"--sweep: no such file: {sweep_file}")
        try:
            given.update({t.env: t.threshold for t in read(sweep_file).trials if t.threshold is not None})
        except SweepError as error:
            raise _fail(str(error)) from None
    for item in thresholds:
        env, sep, value = item.rpartition("=")
        try:
            given[env] = float(value)
        except ValueError:
            env = ""
        if not sep or not env:
            raise usage_error(f"--threshold {item!r}: write it as ENV=RETURN, e.g. --threshold Pendulum-v1=-200")
    try:
        from ..sweep import report as reporting
    except ImportError as error:
        raise usage_error(f"the report needs the sweep extra (pip install 'fplc[sweep]'): {error}") from None
    try:
        runs = reporting.load(folder)
        markdown, png = reporting.write(runs, out_dir or folder, given, reps=reps, title=folder.name)
    except reporting.ReportError as error:
        raise _fail(str(error)) from None
    except OSError as error:
        raise _fail(f"cannot write the report into {out_dir or folder}: {error.strerror or error}") from None
    out.print(f"{markdown}" + (f", {png}" if png else ""))
    raise typer.Exit(EXIT_OK)
