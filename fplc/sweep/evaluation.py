"""The sample-efficiency benchmark's evaluation protocol and per-trial result record, for any trial.

A trial evaluates with one of two evaluators (the sweep file's `evaluator`):

    trainer    the learner's own: an fplc learner's `Trainer.evaluate` (on the adapter's env; the env's return,
               the spec's utility and fulfillments), a baseline's `fplc.sweep.sb3.evaluate` (one episode after
               another on `gymnasium.make(env)`)
    gymnasium  the benchmark's (formerly benchmarks/sample_efficiency.py's): `evaluate` below, every episode of
               an evaluation stepped side by side on its own `gymnasium.make(env)`, the policy run on the batch,
               actions clipped into the env's box, scored by the env's ORIGINAL return, and the mean per-episode
               sum of every `reward_*` term the env reports in `info`. An fplc learner's row also gets the spec's
               utility of the same policy from the trainer's evaluator.

Both use the episode seeds `eval_seeds(seed, episodes)`: 1_000_000 + 1000 * seed + i, disjoint from every
training seed and the same for every learner of a run seed.

Every trial writes `result.json` (`Record`), in the format of the benchmark's run JSONs
(`benchmarks/results/runs/<env>__<algo>__s<seed>.json`), after each evaluation: `env`, `algo` (the trial's arm),
`seed`, `steps` (budget), `eval_every`, `eval_episodes`, `eval_seeds`, `status`, `host`, `pid`, `started`,
`wall_s`, `train_s` (wall time less evaluation, over all attempts), `config`, `versions`, `evals` (rows of
`step`, `mean`, `std`, `returns`, `components`, `utility`), `stop_at_threshold` (the return a trial stops at, or
null), `stopped_at`, `final` (an fplc learner's end-of-run metrics), and besides those `trial`, `evaluator`,
`threshold`, `threshold_step` (the first evaluation at or above `threshold`, null if none) and `resumed_at` (the
checkpoint step of each resume). `benchmarks/report.py` and `fplc sweep report` read it as they read those JSONs.

Standard library at import time; numpy and gymnasium inside the functions.
"""

from __future__ import annotations

import json
import os
import platform
import socket
import time
from pathlib import Path
from typing import Callable

from ..files import atomic_write
from ..runtime.train import eval_seeds  # the trainer's evaluation seeds, one definition for every evaluator

RESULT_FILE = "result.json"
EVALUATORS = ("trainer", "gymnasium")


def evaluate(policy: Callable, env_id: str, seeds: list[int], components: dict | None = None) -> list[float]:
    """Undiscounted env return of deterministic `policy` (obs batch -> env-action batch), one episode per seed.

    The episodes are stepped side by side so that the policy runs on a batch: evaluation costs little next to
    training even for 1000-step MuJoCo episodes. If `components` is a dict, it receives the mean per-episode sum
    of every `reward_*` term the env reports in `info` (MuJoCo: reward_dist, reward_ctrl, reward_forward, ...),
    which says where a return comes from."""
    import gymnasium as gym
    import numpy as np

    envs = [gym.make(env_id) for _ in seeds]
    try:
        obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds)]
        returns = [0.0] * len(envs)
        live = list(range(len(envs)))
        while live:
            actions = np.asarray(policy(np.stack([obs[i] for i in live])))
            still = []
            for i, action in zip(live, actions):
                env = envs[i]
                action = np.clip(action, env.action_space.low, env.action_space.high).astype(env.action_space.dtype)
                obs[i], reward, terminated, truncated, info = env.step(action)
                returns[i] += float(reward)
                if components is not None:
                    for name, value in info.items():
                        if name.startswith("reward_") and np.ndim(value) == 0:
                            components[name] = components.get(name, 0.0) + float(value) / len(envs)
                if not (terminated or truncated):
                    still.append(i)
            live = still
        return returns
    finally:
        for env in envs:
            env.close()


def row(step: int, returns: list[float], components: dict | None = None) -> dict:
    """One evaluation row of a result record."""
    import numpy as np

    out = {"step": int(step), "mean": float(np.mean(returns)), "std": float(np.std(returns)),
           "returns": [round(float(r), 3) for r in returns]}
    if components:
        out["components"] = {name: round(value, 3) for name, value in sorted(components.items())}
    return out


def versions(root: Path | None = None) -> dict:
    """Python and library versions, and (in a source checkout) the git head and a fingerprint of the trainer's
    sources, which tells runs of an edited trainer apart."""
    import hashlib
    import importlib.metadata as md
    import subprocess

    out = {"python": platform.python_version()}
    root = Path(__file__).resolve().parent.parent.parent if root is None else root
    if (root / ".git").exists():
        try:
            out["git_head"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                             timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    sources = sorted((root / "runtime").glob("*.py"))
    if sources:
        digest = hashlib.sha256()
        for path in sources:
            digest.update(path.name.encode() + path.read_bytes())
        out["runtime_sha256"] = digest.hexdigest()[:16]
    for name in ("torch", "gymnasium", "stable-baselines3", "sb3-contrib", "mujoco", "fplc"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    out["cpu"] = cpu_kind()
    return out


def cpu_kind() -> str:
    """The processor's model name and, where torch is loaded, the instruction set its kernels use: a seed repeats
    bit for bit only on the same kind of CPU (float32 kernels round differently across instruction sets)."""
    import sys

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), model)
    except OSError:
        pass
    torch = sys.modules.get("torch")
    if torch is not None and hasattr(torch.backends, "cpu"):
        model += f" ({torch.backends.cpu.get_cpu_capability()})"
    return model


def first_crossing(evals: list[dict], threshold: float | None) -> int | None:
    if threshold is None:
        return None
    return next((int(e["step"]) for e in sorted(evals, key=lambda e: e["step"]) if e["mean"] >= threshold), None)


class Record:
    """A trial's result.json: created (or read back, on resume) when the trial starts, rewritten atomically after
    every evaluation and at the end."""

    def __init__(self, trial, trial_dir: Path, eval_episodes: int, config: dict | None = None):
        self.path = Path(trial_dir) / RESULT_FILE
        self.trial = trial
        self.started = time.monotonic()
        self.eval_s = 0.0
        previous = read(trial_dir) or {}
        same = previous.get("trial") == trial.name
        self.data = {
            "env": trial.env, "algo": trial.arm, "seed": trial.seed, "steps": trial.steps,
            "eval_every": trial.eval_every, "eval_episodes": eval_episodes,
            "eval_seeds": eval_seeds(trial.seed, eval_episodes),
            "status": "running", "host": socket.gethostname(), "pid": os.getpid(),
            "started": previous.get("started") if same else None, "wall_s": 0.0, "train_s": 0.0,
            "config": config or {}, "versions": versions(), "evals": previous.get("evals", []) if same else [],
            "stop_at_threshold": trial.threshold if trial.stop_at_threshold else None, "stopped_at": None,
            "trial": trial.name, "evaluator": trial.evaluator, "threshold": trial.threshold, "threshold_step": None,
            "resumed_at": previous.get("resumed_at", []) if same else [],
        }
        self.data["started"] = self.data["started"] or time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.previous_wall = float(previous.get("wall_s", 0.0)) if same else 0.0
        self.previous_train = float(previous.get("train_s", 0.0)) if same else 0.0
        self.write()

    def resumed_at(self, step: int) -> None:
        """The trial continues from its checkpoint at `step`: the evaluations after it will be made again."""
        self.data["evals"] = [e for e in self.data["evals"] if int(e["step"]) <= step]
        self.data["resumed_at"].append(int(step))
        self.write()

    def restart(self) -> None:
        """The trial starts over from step 0 (no checkpoint to resume from)."""
        self.data["evals"] = []
        self.write()

    def add(self, evaluation: dict, seconds: float) -> None:
        self.eval_s += seconds
        self.data["evals"] = [e for e in self.data["evals"] if int(e["step"]) < evaluation["step"]] + [evaluation]
        self.write()

    def write(self, status: str | None = None, until: float | None = None) -> None:
        """Rewrite result.json; `until` (a `time.monotonic()` reading) ends the trial's clock there rather than
        now (a seed of a batch that stopped before the batch did)."""
        if status is not None:
            self.data["status"] = status
        wall = (time.monotonic() if until is None else until) - self.started
        self.data["wall_s"] = round(self.previous_wall + wall, 1)
        self.data["train_s"] = round(self.previous_train + wall - self.eval_s, 1)
        self.data["threshold_step"] = first_crossing(self.data["evals"], self.trial.threshold)
        atomic_write(self.path, json.dumps(self.data, indent=1))


def read(trial_dir: Path) -> dict | None:
    try:
        return json.loads((Path(trial_dir) / RESULT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
