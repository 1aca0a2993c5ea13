"""One trial, start to finish, in whatever process runs it (a Ray worker, or the caller itself in tests).

A trial's folder `<out>/<sweep>/<trial>/` holds

    trial.json   the trial's definition and state: status (running, done, failed, interrupted), the node and host
                 that ran it, the run directory, the last evaluation, the error of a failed trial
    log.txt      everything the trial printed (warnings, the traceback of a crash), appended across resumes
    <run dir>/   the run directory `fplc train` writes (config.json, spec.fpl, metrics.csv, checkpoint.pt), created
                 by the trainer itself (`fplc.runtime.train.start` with `out` = the trial folder), so every fplc
                 tool (`fplc rollout`, `fplc plot`, `fplc export`, `fplc train --resume`) works on it

    result.json  the trial's evaluations and outcome in the benchmark's run-JSON format (`fplc.sweep.evaluation`):
                 the curve of (step, return, utility), the first crossing of the threshold, status, budget, seconds

An fplc learner's trial resumes from its run's checkpoint exactly as `fplc train --resume` does; a baseline's
(`sb3:...`) from its own checkpoint (`fplc.sweep.sb3`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

from ..files import atomic_write
from . import evaluation
from .config import Trial

TRIAL_FILE = "trial.json"
LOG_FILE = "log.txt"
CHECKPOINT = "checkpoint.pt"  # fplc.runtime.train.CHECKPOINT, named here so planning a sweep imports no torch


def read_state(trial_dir: Path) -> dict | None:
    try:
        return json.loads((Path(trial_dir) / TRIAL_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def write_state(trial_dir: Path, state: dict) -> None:
    atomic_write(Path(trial_dir) / TRIAL_FILE, json.dumps(state, indent=1))


def run_dir_of(trial_dir: Path) -> Path | None:
    """The trial's run directory: the newest sub-folder with a checkpoint (or, for a baseline, metrics.csv)."""
    candidates = [d for d in Path(trial_dir).iterdir() if d.is_dir() and
                  ((d / CHECKPOINT).is_file() or (d / "metrics.csv").is_file())] if Path(trial_dir).is_dir() else []
    return max(candidates, key=lambda d: d.stat().st_mtime) if candidates else None


def node() -> tuple[str | None, str]:
    """(Ray node id or None outside Ray, host name)."""
    node_id = None
    if "ray" in sys.modules:
        import ray

        if ray.is_initialized():
            node_id = ray.get_runtime_context().get_node_id()
    return node_id, socket.gethostname()


def load_spec(path: str, params: dict):
    """The trial's spec with its parameter values (`fplc.load(path, params=...)`)."""
    import fplc

    if not params:
        return fplc.load(path)
    try:
        return fplc.load(path, params=params)
    except TypeError as error:
        if "params" not in str(error):
            raise
        raise RuntimeError("this fplc has no spec parameters (`param` declarations): update fplc or drop the "
                           "sweep's [params] table") from None


class Stop:
    """Asks `should_stop()` (the driver: Ctrl-C, SIGTERM) at most every `every` seconds; once it says yes, the
    trial ends at its next step with a checkpoint, as status "interrupted"."""

    def __init__(self, should_stop: Callable[[], bool] | None, every: float = 2.0):
        self.should_stop, self.every = should_stop, every
        self.next = time.monotonic() + every
        self.requested = False

    def __call__(self) -> bool:
        if self.should_stop is not None and not self.requested and time.monotonic() >= self.next:
            self.next = time.monotonic() + self.every
            self.requested = bool(self.should_stop())
        return self.requested


class Book:
    """One trial's records in the process that runs it: trial.json's state, result.json (`evaluation.Record`) and
    the evaluation hook every learner's loop calls (`on_eval`)."""

    def __init__(self, trial: Trial, trial_dir: str | Path, report: Callable[[dict], None] | None = None):
        self.trial, self.dir, self.report = trial, Path(trial_dir), report
        self.dir.mkdir(parents=True, exist_ok=True)
        self.node_id, self.host = node()
        self.log_path = self.dir / LOG_FILE
        self.previous = read_state(self.dir) or {}
        previous = self.previous
        self.state = {"trial": trial.to_dict(), "status": "running", "node_id": self.node_id, "host": self.host,
                      "pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "log": str(self.log_path),
                      "run_dir": previous.get("run_dir"), "step": previous.get("step", 0),
                      "last_eval": previous.get("last_eval"), "attempts": previous.get("attempts", 0) + 1,
                      "error": None, "stopped_at": None}
        write_state(self.dir, self.state)
        self.started = time.perf_counter()
        self.ended_at: tuple[float, float] | None = None  # (perf_counter, monotonic) where a seed of a batch
        # ended before the batch did
        self.record = evaluation.Record(trial, self.dir, int(trial.hyperparameters.get("eval_episodes", 10)))

    def on_eval(self, step: int, values: dict, row: dict | None = None, seconds: float = 0.0) -> bool:
        """Record an evaluation (`values`: eval/return, the evaluator's headline return, and eval/utility; `row`:
        the result record's row, built from `values` when None; `seconds`: the evaluation's own time, left out of
        train_s); False when the trial should stop here (stop_at_threshold)."""
        trial, state = self.trial, self.state
        state["step"], state["last_eval"] = step, {"step": step, **values}
        if row is None:
            row = {"step": step, "mean": values["eval/return"], "std": values.get("eval/return_std", 0.0)}
        if values.get("eval/utility") is not None:
            row["utility"] = round(float(values["eval/utility"]), 5)
        self.record.add(row, seconds)
        write_state(self.dir, state)
        if self.report is not None:
            self.report({"trial": trial.name, "step": step, "total": trial.steps, "node_id": self.node_id,
                         "return": values.get("eval/return"), "utility": values.get("eval/utility")})
        if trial.stop_at_threshold and values.get("eval/return", -math.inf) >= trial.threshold:
            state["stopped_at"] = self.record.data["stopped_at"] = step
            return False
        return True

    def ended(self, status: str, interrupted: bool) -> None:
        self.state["status"] = "interrupted" if interrupted else \
            "done" if status in ("done", "finished", "stopped") else status

    def failed(self, error: BaseException) -> None:
        self.state["status"] = "failed"
        self.state["error"] = f"{type(error).__name__}: {error}"
        traceback.print_exc()

    def close(self) -> dict:
        """The trial's end, printed to its log (the caller's stdout) and written to trial.json and result.json."""
        state = self.state
        end, until = self.ended_at if self.ended_at is not None else (time.perf_counter(), None)
        state["wall_s"] = round(self.previous.get("wall_s", 0.0) + end - self.started, 1)
        state["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        print(f"--- {state['finished']} {self.trial.name} {state['status']}" +
              (f": {state['error']}" if state["error"] else ""))
        self.record.write(state["status"], until)
        write_state(self.dir, state)
        return state


class _Tee:
    """A text stream writing to several open files: the log of every trial of a batch."""

    def __init__(self, files):
        self.files = files

    def write(self, text: str) -> int:
        for f in self.files:
            f.write(text)
        return len(text)

    def flush(self) -> None:
        for f in self.files:
            f.flush()


def run(trial: Trial, trial_dir: str | Path, resume: bool = False,
        report: Callable[[dict], None] | None = None, should_stop: Callable[[], bool] | None = None) -> dict:
    """Run (or continue) one trial; returns its final state (what trial.json holds). Never raises for a failing
    trial: a crash is recorded as status "failed" with its error and log path. `report(event)` receives one event
    per evaluation: {"trial", "step", "return", "utility"}; `should_stop()`, asked every few seconds, ends the
    trial early (checkpointed, status "interrupted")."""
    book = Book(trial, trial_dir, report)
    state = book.state
    stop = Stop(should_stop)
    with open(book.log_path, "a", encoding="utf-8", buffering=1) as log, \
            contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {'resume' if resume else 'start'} {trial.name} on "
              f"{book.host} (node {book.node_id}, pid {os.getpid()})")
        try:
            if trial.is_baseline:
                from . import sb3

                status, _ = sb3.train(trial, book.dir, book.on_eval, state, stop, book.record, resume)
            else:
                fplc_run = FplcRun(book, resume, stop)
                status = fplc_run.trainer.run(callback=fplc_run.callback, callback_every=1)
                fplc_run.finish(status)
            book.ended(status, stop.requested)
            if stop.requested:  # a baseline keeps its last checkpoint (fplc.sweep.sb3); the trainer saves one
                print(f"interrupted: resume continues from step {state['step']}" if trial.is_baseline else
                      f"interrupted at step {state['step']}: checkpoint saved")
        except KeyboardInterrupt:  # ray.cancel: the last checkpoint stands; --resume continues from it
            state["status"] = "interrupted"
            if trial.is_baseline and state.get("run_dir"):
                from . import sb3

                with contextlib.suppress(ValueError):
                    state["step"] = (sb3.read_checkpoint(Path(state["run_dir"])) or {}).get("step", 0)
            print(f"interrupted: resume continues from step {state['step']}")
        except BaseException as error:  # noqa: BLE001 - a trial's crash is its result; the sweep goes on
            book.failed(error)
        return book.close()


def batch_key(trial: Trial) -> str:
    """Trials with the same key run as one batch (`run_batch`): one `batch_seeds` arm's seeds."""
    data = trial.definition()
    for key in ("name", "seed"):
        data.pop(key)
    return json.dumps(data, sort_keys=True)


def run_batch(trials: list[Trial], trial_dirs: list[str | Path], resume: list[bool] | bool = False,
              report: Callable[[dict], None] | None = None,
              should_stop: Callable[[], bool] | None = None) -> list[dict]:
    """Run (or continue) several seeds of one arm (`batch_seeds = true`) in this process as one batched job
    (`fplc.runtime.batched.BatchedTrainer`: one stacked update serves every seed). Each trial keeps its own folder,
    run directory, trial.json, result.json and log, exactly as `run` writes them, and ends on its own: at its
    threshold (stop_at_threshold) while the others go on, or failed. Seeds resumed from checkpoints at different
    steps run as one batch per step, one after another. Returns the trials' final states, in order."""
    resume = [resume] * len(trials) if isinstance(resume, bool) else list(resume)
    books = [Book(t, d, report) for t, d in zip(trials, trial_dirs)]
    stop = Stop(should_stop)
    seeds = [t.seed for t in trials]
    with contextlib.ExitStack() as stack:
        logs = [stack.enter_context(open(b.log_path, "a", encoding="utf-8", buffering=1)) for b in books]
        tee = _Tee(logs)
        stack.enter_context(contextlib.redirect_stdout(tee))
        stack.enter_context(contextlib.redirect_stderr(tee))
        print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} batch of seeds {', '.join(map(str, seeds))} "
              f"({', '.join(t.name for t in trials)}) on {books[0].host} (node {books[0].node_id}, pid {os.getpid()})")
        runs: list[FplcRun] = []
        for book, again in zip(books, resume):
            try:
                runs.append(FplcRun(book, again, stop))
            except BaseException as error:  # noqa: BLE001 - this seed fails; the others run
                book.failed(error)
        by_step: dict[tuple[int, int], list[FplcRun]] = {}
        for r in runs:
            by_step.setdefault((r.trainer.step, r.trainer.options.steps), []).append(r)
        for group in by_step.values():
            if stop.requested:  # asked to stop before this group began: it is where its checkpoints left it
                for r in group:
                    r.trainer.close()
                    r.book.ended("interrupted", True)
                continue
            try:
                _run_group(group, stop)
            except KeyboardInterrupt:  # ray.cancel: the last checkpoints stand; --resume continues from them
                for r in group:
                    r.trainer.close()
                    r.book.ended("interrupted", True)
                print("interrupted: resume continues from each seed's last checkpoint")
                stop.requested = True  # the groups not started yet stay where their checkpoints left them
            except BaseException as error:  # noqa: BLE001 - a crash fails the group's trials; the sweep goes on
                for r in group:
                    r.trainer.close()
                    r.book.failed(error)
        return [book.close() for book in books]


def _run_group(group: list["FplcRun"], stop: Stop) -> None:
    from ..runtime.batched import BatchedTrainer

    folder = group[0].book.dir.parent
    batch = BatchedTrainer([r.trainer for r in group], folder, [r.torch_rng for r in group])
    names = [r.book.trial.name for r in group]
    for r in group:
        r.book.record.data["batch"] = {"seeds": [x.book.trial.seed for x in group], "trials": names}

    def callback(index: int, trainer) -> bool:
        go_on = group[index].evaluated_if_new()
        if not go_on:  # this seed ends here: its wall time is the batch's until now
            group[index].book.ended_at = (time.perf_counter(), time.monotonic())
        if stop():
            batch.request_stop()
        return go_on

    status = batch.run(callback=callback)
    for i, r in enumerate(group):
        r.finish("stopped" if i in batch.stopped else status)
        r.book.ended("stopped" if i in batch.stopped else status, stop.requested and i not in batch.stopped)
        if stop.requested and i not in batch.stopped:
            print(f"{r.book.trial.name}: interrupted at step {r.book.state['step']}: checkpoint saved")


def torch_policy(module) -> Callable:
    """obs batch -> action batch of a learner's `policy()` module (no gradients)."""
    import numpy as np
    import torch

    @torch.no_grad()
    def policy(obs):
        return module(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).numpy()

    return policy


def final_metrics(trainer, samples: int = 10_000) -> dict:
    """What the paper's ablations report at the end of a run: the spec's utility and fulfillments of the
    deterministic policy (the trainer's last evaluation), and for BPG mean |FQ(s, a) − FV_obs| over stored
    transitions."""
    import numpy as np
    import torch

    metrics = dict(trainer.last_eval or {})
    buffer = trainer.buffer
    n = min(samples, buffer.ready)
    if n and getattr(trainer.learner, "algo", None) == "bpg":  # BPG's one critic; the twin-critic cores differ
        batch = buffer.sample(n, np.random.default_rng(12345))  # its own generator: training's stream is untouched
        with torch.no_grad():
            fq = trainer.agent.critic(torch.as_tensor(batch["obs"], dtype=torch.float32),
                                      torch.as_tensor(batch["action"], dtype=torch.float32)).numpy()
        error = np.abs(fq - batch["fv"])
        metrics["fq_fv_abs_error"] = float(error.mean())
        metrics["fq_fv_abs_error_per_objective"] = [float(v) for v in error.mean(axis=0)]
        metrics["fq_minus_fv_mean"] = float((fq - batch["fv"]).mean())  # > 0: overestimation on average
    return metrics


class FplcRun:
    """An fplc learner's trial through the trainer's public API: `start`/`resume` (here), then the caller runs
    `trainer.run(callback=self.callback)` (or a batch of them) and calls `finish`."""

    def __init__(self, book: Book, resume: bool, stop: Stop):
        import torch

        from ..runtime import adapters, train as training

        trial, trial_dir, record = book.trial, book.dir, book.record
        self.book, self.stop = book, stop
        run_dir = run_dir_of(trial_dir) if resume else None
        if run_dir is not None and (run_dir / CHECKPOINT).is_file():
            trainer = training.resume(run_dir, steps=trial.steps, threads=1)
            print(f"resuming {run_dir} at step {trainer.step} of {trainer.options.steps}")
            record.resumed_at(trainer.step)
        else:
            spec = load_spec(trial.spec, trial.params)
            env_id, _ = adapters.resolve_id(trial.env)
            config, _ = training.resolve_config(trial.spec, env_id, trial.learner, None, trial.hyperparameters)
            fields = training.RunOptions.__dataclass_fields__
            extra = {"spec_params": dict(trial.params)} if trial.params and "spec_params" in fields else {}
            options = training.RunOptions(
                spec_path=trial.spec, env_id=env_id, steps=trial.steps, seed=trial.seed, out=str(trial_dir),
                eval_every=trial.eval_every, threads=1, no_fpl=trial.no_fpl, algo=trial.learner,
                checkpoint_every=trial.checkpoint_every, checkpoint_seconds=60.0, **extra)
            trainer = training.start(options, spec, config)
            record.restart()
        self.trainer = trainer
        self.torch_rng = torch.get_rng_state()  # this run's torch stream, for a batch (fplc.runtime.batched)
        self.episodes = trainer.config.eval_episodes
        record.data.update(eval_episodes=self.episodes, eval_seeds=evaluation.eval_seeds(trial.seed, self.episodes),
                           config={"spec": trial.spec, "spec_source": trainer.spec.source, "algo": trial.learner,
                                   "bpg": trainer.config.to_dict(), "no_fpl": trial.no_fpl,
                                   "params": dict(trial.params), "variant": dict(trial.hyperparameters)})
        book.state["run_dir"] = str(trainer.run_dir)
        write_state(trial_dir, book.state)
        self.seen = trainer.last_eval

    def evaluated_if_new(self) -> bool:
        """After every env step: a new evaluation of the trainer's is recorded (with the gymnasium evaluator, the
        same policy scored by it too); False when the trial stops at it (its threshold)."""
        t, trial = self.trainer, self.book.trial
        if t.last_eval is self.seen:  # a new evaluation is a new dict
            return True
        self.seen = t.last_eval
        values, row, seconds = dict(t.last_eval), None, 0.0
        if trial.evaluator == "gymnasium":
            started = time.perf_counter()
            components: dict = {}
            returns = evaluation.evaluate(torch_policy(t.learner.policy()), t.options.env_id,
                                          evaluation.eval_seeds(trial.seed, self.episodes), components)
            seconds = time.perf_counter() - started
            row = evaluation.row(t.last_eval_step, returns, components)
            values["trainer/return"] = values["eval/return"]
            values["eval/return"], values["eval/return_std"] = row["mean"], row["std"]
        return self.book.on_eval(t.last_eval_step, values, row, seconds)  # which writes trial.json

    def callback(self, trainer) -> bool:
        """`Trainer.run`'s callback: False ends the run (the trainer saves a checkpoint first)."""
        return self.evaluated_if_new() and not self.stop()

    def finish(self, status: str) -> None:
        """After the run: its final evaluation (which comes after the last callback), the final metrics, the step."""
        if status != "stopped":
            self.evaluated_if_new()
        self.book.record.data["final"] = final_metrics(self.trainer)
        # A trial stopped at its threshold is complete at the step it stopped: resume does not continue it (unless
        # the sweep no longer stops there: fplc.sweep.driver.plan).
        self.book.state["step"] = self.book.trial.steps if status == "stopped" and not self.stop.requested \
            else self.trainer.step
