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


def run(trial: Trial, trial_dir: str | Path, resume: bool = False,
        report: Callable[[dict], None] | None = None, should_stop: Callable[[], bool] | None = None) -> dict:
    """Run (or continue) one trial; returns its final state (what trial.json holds). Never raises for a failing
    trial: a crash is recorded as status "failed" with its error and log path. `report(event)` receives one event
    per evaluation: {"trial", "step", "return", "utility"}; `should_stop()`, asked every few seconds, ends the
    trial early (checkpointed, status "interrupted")."""
    trial_dir = Path(trial_dir)
    trial_dir.mkdir(parents=True, exist_ok=True)
    node_id, host = node()
    log_path = trial_dir / LOG_FILE
    previous = read_state(trial_dir) or {}
    state = {"trial": trial.to_dict(), "status": "running", "node_id": node_id, "host": host, "pid": os.getpid(),
             "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "log": str(log_path),
             "run_dir": previous.get("run_dir"), "step": previous.get("step", 0), "last_eval": previous.get("last_eval"),
             "attempts": previous.get("attempts", 0) + 1, "error": None, "stopped_at": None}
    write_state(trial_dir, state)
    started = time.perf_counter()
    stop = Stop(should_stop)
    record = evaluation.Record(trial, trial_dir, int(trial.hyperparameters.get("eval_episodes", 10)))

    def on_eval(step: int, values: dict, row: dict | None = None, seconds: float = 0.0) -> bool:
        """Record an evaluation (`values`: eval/return, the evaluator's headline return, and eval/utility; `row`:
        the result record's row, built from `values` when None; `seconds`: the evaluation's own time, left out of
        train_s); False when the trial should stop here (stop_at_threshold)."""
        state["step"], state["last_eval"] = step, {"step": step, **values}
        if row is None:
            row = {"step": step, "mean": values["eval/return"], "std": values.get("eval/return_std", 0.0)}
        if values.get("eval/utility") is not None:
            row["utility"] = round(float(values["eval/utility"]), 5)
        record.add(row, seconds)
        write_state(trial_dir, state)
        if report is not None:
            report({"trial": trial.name, "step": step, "total": trial.steps, "node_id": node_id,
                    "return": values.get("eval/return"), "utility": values.get("eval/utility")})
        if trial.stop_at_threshold and values.get("eval/return", -math.inf) >= trial.threshold:
            state["stopped_at"] = record.data["stopped_at"] = step
            return False
        return True

    with open(log_path, "a", encoding="utf-8", buffering=1) as log, \
            contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {'resume' if resume else 'start'} {trial.name} on {host} "
              f"(node {node_id}, pid {os.getpid()})")
        try:
            if trial.is_baseline:
                from . import sb3

                status, run_dir = sb3.train(trial, trial_dir, on_eval, state, stop, record, resume)
            else:
                status, run_dir = _train_fplc(trial, trial_dir, resume, on_eval, state, stop, record)
            state["status"] = "interrupted" if stop.requested else \
                "done" if status in ("done", "finished", "stopped") else status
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
            state["status"] = "failed"
            state["error"] = f"{type(error).__name__}: {error}"
            traceback.print_exc()
        state["wall_s"] = round(previous.get("wall_s", 0.0) + time.perf_counter() - started, 1)  # all attempts
        state["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        print(f"--- {state['finished']} {state['status']}" + (f": {state['error']}" if state["error"] else ""))
    record.write(state["status"])
    write_state(trial_dir, state)
    return state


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


def _train_fplc(trial: Trial, trial_dir: Path, resume: bool, on_eval, state: dict, stop: Stop,
                record: evaluation.Record) -> tuple[str, Path]:
    """An fplc learner through the trainer's public API: `start`/`resume`, then `Trainer.run(callback=...)`."""
    from ..runtime import adapters, train as training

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
    episodes = trainer.config.eval_episodes
    record.data.update(eval_episodes=episodes, eval_seeds=evaluation.eval_seeds(trial.seed, episodes), config={
        "spec": trial.spec, "spec_source": trainer.spec.source, "algo": trial.learner, "bpg": trainer.config.to_dict(),
        "no_fpl": trial.no_fpl, "params": dict(trial.params), "variant": dict(trial.hyperparameters)})
    state["run_dir"] = str(trainer.run_dir)
    write_state(trial_dir, state)
    seen = [trainer.last_eval]

    def evaluated(t) -> bool:
        """A new evaluation of the trainer's; with the gymnasium evaluator, the same policy scored by it too."""
        values, row, seconds = dict(t.last_eval), None, 0.0
        if trial.evaluator == "gymnasium":
            started = time.perf_counter()
            components: dict = {}
            returns = evaluation.evaluate(torch_policy(t.learner.policy()), t.options.env_id,
                                          evaluation.eval_seeds(trial.seed, episodes), components)
            seconds = time.perf_counter() - started
            row = evaluation.row(t.last_eval_step, returns, components)
            values["trainer/return"] = values["eval/return"]
            values["eval/return"], values["eval/return_std"] = row["mean"], row["std"]
        return on_eval(t.last_eval_step, values, row, seconds)

    def callback(t) -> bool:  # every step: a new evaluation is a new dict
        if t.last_eval is not seen[0]:
            seen[0] = t.last_eval
            go_on = evaluated(t)
            write_state(trial_dir, state)
            if not go_on:
                return False
        return not stop()  # False ends the run: the trainer saves a checkpoint first

    status = trainer.run(callback=callback, callback_every=1)
    if status != "stopped":
        callback(trainer)  # the final evaluation comes after the last callback
    record.data["final"] = final_metrics(trainer)
    # A trial stopped at its threshold is complete at the step it stopped: resume does not continue it (unless
    # the sweep no longer stops there: fplc.sweep.driver.plan).
    state["step"] = trial.steps if status == "stopped" and not stop.requested else trainer.step
    return status, trainer.run_dir
