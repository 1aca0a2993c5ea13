"""The sweep's driver: plan the trials against what is on disk, connect to Ray, run the trials as Ray tasks (one
CPU each, spread over the cluster's nodes), and stream their evaluations back.

Ray core tasks rather than Ray Tune: a trial here is a whole `fplc train` run that writes its own run directory
and resumes from its own checkpoint (the trainer already resumes bit for bit), so what a sweep needs from Ray is
scheduling — resources, nodes, cancellation — and a channel for live results (a small actor, `_Events`). The
sweep's state lives in the trial folders (trial.json), not in Ray: a driver killed at any moment leaves folders
that `--resume` reads, and nothing in them is pickled (JSON and the trainer's weights-only checkpoints).

`import ray` happens only here, inside the functions that need it: `fplc check` never loads it.
"""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import trial as trial_mod
from .config import Sweep, SweepError, Trial


@dataclass
class Planned:
    trial: Trial
    folder: Path
    action: str  # "new", "resume" (an interrupted or failed trial with files) or "done" (skipped)


def plan(sweep: Sweep, out: str | Path, resume: bool) -> list[Planned]:
    """What to do with each trial, given the results folder `<out>/<name>/`. Without `resume`, a folder that
    already holds trials is an error (nothing is overwritten); with it, finished trials are skipped, started ones
    continue, and a trial folder whose recorded settings differ from the sweep file's is an error."""
    root = Path(out).resolve() / sweep.name  # absolute: workers on other nodes have other working folders
    if root.exists() and not root.is_dir():
        raise SweepError(f"{root} is a file; the sweep's results folder must be a folder")
    existing = [d for d in root.iterdir() if d.is_dir()] if root.is_dir() else []
    if existing and not resume:
        raise SweepError(f"{root} already holds {len(existing)} trial folder(s): continue the sweep with --resume, "
                         f"or give it another `name` (or --out)")
    planned = []
    for t in sweep.trials:
        folder = root / t.name
        state = trial_mod.read_state(folder)
        if state is None:
            action = "resume" if folder.is_dir() and trial_mod.run_dir_of(folder) is not None else "new"
        else:
            try:
                recorded = Trial.from_dict(state["trial"])
            except (KeyError, TypeError):
                raise SweepError(f"{folder / trial_mod.TRIAL_FILE} is damaged; delete the folder to rerun the "
                                 f"trial") from None
            if recorded.definition() != t.definition():
                changed = [k for k, v in t.definition().items() if recorded.definition().get(k) != v]
                raise SweepError(f"{folder} was run with other settings ({', '.join(changed)} differ from the sweep "
                                 f"file); a changed trial is a new sweep: give it another `name` (or --out)")
            done = state.get("status") == "done" and int(state.get("step") or 0) >= t.steps
            if state.get("stopped_at") is not None and not t.stop_at_threshold:
                done = False  # it stopped at its threshold; this sweep wants the whole curve: continue it
            action = "done" if done else "resume"
        planned.append(Planned(t, folder, action))
    return planned


LOCK_FILE = "driver.lock"


class FolderLock:
    """An exclusive `flock` on `<out>/<name>/driver.lock` while a driver runs the sweep: a second driver on the
    same folder (the same command run twice) is refused instead of running every trial twice. The kernel
    releases it however the process ends, so a killed driver leaves no stale lock; the file names the holder."""

    def __init__(self, root: Path):
        import os

        from ..files import LockHeld, ProcessLock

        root.mkdir(parents=True, exist_ok=True)
        self.path = root / LOCK_FILE
        try:
            self._lock = ProcessLock(self.path, f"fplc sweep, pid {os.getpid()} on {socket.gethostname()}")
        except LockHeld as held:
            raise SweepError(f"{root} is being run by {held.holder} (it holds {self.path}); wait for it or stop it "
                             f"(Ctrl-C) first") from None

    def release(self) -> None:
        self._lock.release()


def write_sweep_file(sweep: Sweep, out: str | Path) -> Path:
    """`<out>/<name>/sweep.json`: the expanded trial list, which `fplc sweep report` reads."""
    from ..files import atomic_write
    from .config import as_json

    root = Path(out) / sweep.name
    root.mkdir(parents=True, exist_ok=True)
    atomic_write(root / "sweep.json", as_json(sweep))
    return root


# ---------------------------------------------------------------------------------------------- Ray
def connect(address: str | None, num_cpus: int | None = None) -> str:
    """Start a local Ray (address None) or join a cluster ("auto", "host:port"); returns a description.
    `SweepError` when the cluster cannot be reached, before anything else happens."""
    try:
        import ray
    except ImportError:
        raise SweepError("fplc sweep needs Ray: pip install 'fplc[sweep]'") from None
    if address not in (None, "auto"):
        host, sep, port = address.rpartition(":")
        if address.startswith("ray://"):
            pass  # Ray Client: let Ray report
        elif not sep or not host or not port.isdigit():
            raise SweepError(f"--address {address!r}: give host:port of the cluster's head (e.g. 10.0.0.5:6379), "
                             f"or auto")
        else:
            try:
                socket.create_connection((host, int(port)), timeout=5).close()
            except OSError as error:
                raise SweepError(f"--address {address}: cannot reach a Ray head there ({error.strerror or error}); "
                                 f"is `ray start --head --port {port}` running on {host}?") from None
    kwargs = dict(logging_level=logging.WARNING, log_to_driver=False)
    try:
        if address is None:
            ray.init(num_cpus=num_cpus, include_dashboard=False, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as error:
        raise SweepError(f"--address {address}: cannot join the Ray cluster: {error}") from None
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    cpus = int(ray.cluster_resources().get("CPU", 0))
    where = "a local Ray" if address is None else f"the Ray cluster at {address}"
    return f"{where}: {len(nodes)} node{'s' if len(nodes) != 1 else ''}, {cpus} CPUs"


def disconnect() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()


class _Events:
    """A Ray actor the trials send their events to and the driver drains. Trials call `put.remote(...)` without
    waiting for it: a task blocked in `ray.get` gives its CPU back to the scheduler, which would start one trial
    more than there are CPUs (ray.util.queue.Queue's `put` waits)."""

    def __init__(self):
        self.events: list[dict] = []
        self.stop = False

    def request_stop(self) -> None:
        self.stop = True

    def stopping(self) -> bool:
        return self.stop

    def put(self, event: dict) -> None:
        self.events.append(event)

    def drain(self) -> list[dict]:
        events, self.events = self.events, []
        return events


def _ray_trial(trial_data: dict, folder: str, resume: bool, events) -> dict:
    """A Ray task: one trial, its events sent to the driver (a dead driver does not stop the trial)."""
    t = Trial.from_dict(trial_data)
    report, should_stop = _channel(events)
    node_id, host = trial_mod.node()
    report({"trial": t.name, "event": "start", "node_id": node_id, "host": host})
    return trial_mod.run(t, folder, resume, report, should_stop)


def _channel(events):
    """(report, should_stop) of a Ray task: events sent to the driver's `_Events` actor without waiting, and the
    driver's stop request, polled."""

    def report(event: dict) -> None:
        try:
            events.put.remote(event)
        except Exception:  # noqa: BLE001 - the driver went away; the trial's files are the record
            pass

    import ray

    pending = [events.stopping.remote()]

    def should_stop() -> bool:
        """Never waits: a task waiting in `ray.get` lends its CPU to the next trial. The answer to the previous
        question is read if it has come (`ray.wait(timeout=0)`), and the next question is sent."""
        try:
            ready, _ = ray.wait(pending, timeout=0)
            if not ready:
                return False
            answer = bool(ray.get(ready[0]))
            pending[0] = events.stopping.remote()
            return answer
        except Exception:  # noqa: BLE001 - no driver: nobody to stop for
            return False

    return report, should_stop


def _ray_batch(trials_data: list[dict], folders: list[str], resume: list[bool], events) -> list[dict]:
    """A Ray task: one `batch_seeds` arm's trials as one batched job (`trial.run_batch`), events as `_ray_trial`."""
    trials = [Trial.from_dict(data) for data in trials_data]
    report, should_stop = _channel(events)
    node_id, host = trial_mod.node()
    for t in trials:
        report({"trial": t.name, "event": "start", "node_id": node_id, "host": host})
    return trial_mod.run_batch(trials, folders, resume, report, should_stop)


def jobs(planned: list[Planned]) -> list[list[Planned]]:
    """The Ray tasks to run: one per trial, except that the trials of one `batch_seeds` arm (`trial.batch_key`)
    are one task. Seed-major (an interrupted sweep has every arm's first seeds before any arm's later ones); a
    batch goes where its first seed would."""
    todo = sorted((p for p in planned if p.action != "done"), key=lambda p: p.trial.seed)
    out: list[list[Planned]] = []
    batches: dict[str, list[Planned]] = {}
    for p in todo:
        if p.trial.batch_seeds:
            key = trial_mod.batch_key(p.trial)
            if key in batches:
                batches[key].append(p)
                continue
            batches[key] = [p]
            out.append(batches[key])
        else:
            out.append([p])
    return out


def execute(planned: list[Planned], on_event: Callable[[str, dict], None], max_concurrent: int | None = None,
            poll: float = 0.25) -> list[dict]:
    """Run every planned trial that is not done on the connected Ray; returns every trial's final state (the
    skipped ones' too). `on_event(kind, data)`: "start" (a trial began on a node), "eval" (an evaluation row),
    "end" (its final state). A failed trial does not stop the others. Ctrl-C asks the running trials to stop
    (each saves a checkpoint at its next step and records "interrupted"), cancels those that do not answer within
    30 s (their last checkpoints stand), and re-raises."""
    import ray

    queue = ray.remote(num_cpus=0)(_Events).remote()
    remote = ray.remote(num_cpus=1, max_retries=0, scheduling_strategy="SPREAD")(_ray_trial)
    remote_batch = ray.remote(num_cpus=1, max_retries=0, scheduling_strategy="SPREAD")(_ray_batch)
    results = {p.trial.name: trial_mod.read_state(p.folder) for p in planned if p.action == "done"}
    todo = jobs(planned)
    running: dict = {}  # a Ray task -> the trials it runs

    started: set[str] = set()

    def drain() -> None:
        for event in ray.get(queue.drain.remote()):
            kind = event.pop("event", "eval")
            if kind == "start":
                started.add(event["trial"])
            on_event(kind, event)

    try:
        while todo or running:
            while todo and (not max_concurrent or len(running) < max_concurrent):
                job = todo.pop(0)
                for p in job:
                    p.folder.mkdir(parents=True, exist_ok=True)
                if len(job) == 1 and not job[0].trial.batch_seeds:
                    p = job[0]
                    ref = remote.remote(p.trial.to_dict(), str(p.folder), p.action == "resume", queue)
                else:
                    ref = remote_batch.remote([p.trial.to_dict() for p in job], [str(p.folder) for p in job],
                                              [p.action == "resume" for p in job], queue)
                running[ref] = job
            ready, _ = ray.wait(list(running), num_returns=1, timeout=poll)
            drain()
            for ref in ready:
                job = running.pop(ref)
                try:
                    states = ray.get(ref)
                    states = [states] if isinstance(states, dict) else states
                except ray.exceptions.RayError as error:  # the worker died (killed, out of memory, ...)
                    states = []
                    for p in job:
                        state = trial_mod.read_state(p.folder) or {"trial": p.trial.to_dict()}
                        state.update(status="failed", error=f"{type(error).__name__}: {str(error).splitlines()[0]}",
                                     log=str(p.folder / trial_mod.LOG_FILE))
                        trial_mod.write_state(p.folder, state)
                        states.append(state)
                for p, state in zip(job, states):
                    results[p.trial.name] = state
                    on_event("end", state)
        drain()
    except KeyboardInterrupt:
        # Ask the trials to stop: each ends at its next step with a checkpoint (within a few seconds), then
        # cancel whatever has not answered in time.
        try:
            ray.get(queue.request_stop.remote(), timeout=10)
            drain()
        except Exception:  # noqa: BLE001 - the actor is gone: cancel below
            pass
        for ref, job in list(running.items()):  # not started yet: taken off Ray's queue, nothing to save
            if not any(p.trial.name in started for p in job):
                ray.cancel(ref)
                running.pop(ref)
        deadline = time.monotonic() + 30
        while running and time.monotonic() < deadline:
            try:
                ready, _ = ray.wait(list(running), num_returns=len(running), timeout=1)
            except KeyboardInterrupt:  # a second Ctrl-C: stop waiting
                break
            for ref in ready:
                running.pop(ref)
        for ref in running:
            ray.cancel(ref, force=True)
        for p in [p for job in running.values() for p in job]:  # did not answer in time: ray.shutdown ends them
            state = trial_mod.read_state(p.folder)
            if state is not None and state.get("status") == "running":
                state["status"] = "interrupted"
                trial_mod.write_state(p.folder, state)
        raise
    return [results[p.trial.name] for p in planned if p.trial.name in results]
