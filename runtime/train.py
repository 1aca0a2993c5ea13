"""The training loop: collect, learn, evaluate, log, checkpoint — for any learner — and `rollout` of a saved run.

The loop knows nothing about an algorithm: it drives a `fplc.runtime.learner.Learner` (`--algo bpg`, the
default, `fpl-td3`, `fpl-sac`, `fpl-crossq`) through `explore`, `act` and `update`, and keeps everything else:
the envs, the replay buffer with its observed fulfillment values, evaluation, the CSV, checkpoints and resume.

A run lives in `runs/<spec>-<env>-<seed>-<time>/`:

    config.json      what was run: spec path, env id, seed, steps, algo and its hyperparameters (after overrides)
    spec.fpl         the spec's source, so a run is self-contained
    metrics.csv      one `train` row per finished episode, one `eval` row per evaluation
    checkpoint.pt    the learner, replay buffer and every RNG state: tensors and plain data only, loaded with
                     `torch.load(weights_only=True)`, written atomically (temporary file, fsync, rename)
    lock             held (flock) by the process training the run, so two processes never write one run

Determinism: every random number comes from generators seeded by `--seed` (torch's global one for network
initialisation, the learner's own for exploration and sampling, numpy's for warm-up actions and replay sampling,
the env's for resets and dynamics), and all of them are checkpointed. On the same machine, with the same thread
count and library versions, the same seed gives the same run, and `--resume` continues a checkpoint exactly as if
the run had never stopped (the episode in progress included, for envs whose state an adapter can capture:
Pendulum and every MuJoCo env; for others, e.g. the lander, the interrupted episode is closed as truncated and a
new one begins — the run stays reproducible but differs from an uninterrupted one).

Crash safety: a checkpoint is written every `checkpoint_every` env steps and every `checkpoint_seconds` seconds
(whichever comes first), after every evaluation, on Ctrl-C / SIGTERM and at the end. For an env that cannot be
snapshotted mid-episode it waits for the episode's end. A crash, a kill or a full disk therefore loses at most
the steps since the last checkpoint (plus, for such envs, the episode in progress), and never damages the last
checkpoint: `metrics.csv` is fsynced before each checkpoint and the checkpoint holds a copy of it, so a resume
puts the CSV back exactly as it was at the checkpoint.

Episode averages: every average fulfillment (training episodes, evaluation, rollout) follows one rule,
`episode_mean`: the steps an early-terminated episode did not live, up to the env's time limit, count as zero
fulfillment. Evaluation (every `eval_every` steps and at the end) runs `eval_episodes` episodes of the
deterministic policy on a separate env with fixed seeds, so it never disturbs training's random streams. It
reports the env's own return and the spec's utility of the episode's average fulfillment u(r̄).
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import re
import signal
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from fplc.files import LockHeld, ProcessLock, atomic_save, atomic_write

from . import adapters
from .learner import ALGOS, DEFAULT_ALGO, Learner, LoopConfig, Problem, config_class, make_learner
from .replay import ReplayBuffer

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
LOCK = "lock"
CHECKPOINT_FORMAT = 2
ENV_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:/-]*$")


class TrainError(Exception):
    """A problem with the user's request (bad override file, incompatible resume, damaged run, ...)."""


# ---------------------------------------------------------------------------------------------- configuration
@dataclass
class RunOptions:
    """What `fplc train` was asked to do (everything but the hyperparameters)."""

    spec_path: str
    env_id: str  # resolved once at the CLI boundary (`adapters.resolve_id`)
    steps: int = 10_000
    seed: int = 0
    out: str = "runs"
    eval_every: int = 1000
    threads: int = 1
    no_fpl: bool = False
    overrides_path: str | None = None  # the side file the hyperparameter overrides came from, if any
    algo: str = DEFAULT_ALGO
    checkpoint_every: int = 5000  # env steps between checkpoints (0: only at evaluations and the end)
    checkpoint_seconds: float = 300.0  # seconds between checkpoints (0: no time-based checkpoints)
    tensorboard: bool = False  # also write TensorBoard events into the run folder
    wandb: bool = False  # also log to Weights & Biases (needs `pip install wandb`)
    spec_params: dict[str, float] = field(default_factory=dict)  # `-P NAME=VALUE` overrides of the spec's parameters


def overrides_file(spec_path: str | Path) -> Path:
    """`specs/hopper.fpl` -> `specs/hopper.train.toml`."""
    spec_path = Path(spec_path)
    return spec_path.with_name(spec_path.stem + ".train.toml")


def _read_toml(path: Path) -> dict:
    import tomllib

    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise TrainError(f"{path}: not valid TOML: {error}") from None
    except OSError as error:
        raise TrainError(f"{path}: cannot read it: {error.strerror}") from None


def tables_for(data: dict, env_id: str, algo: str) -> list[tuple[str, dict]]:
    """The `[train...]` tables of a TOML document that apply to (env, algo), weakest first, with their names.

    `[train]` and `[train."<env id>"]` hold BPG's hyperparameters (they did before other learners existed);
    `[train.<algo>]` and `[train.<algo>."<env id>"]` those of any learner (`[train.bpg]` included)."""
    train = data.get("train", {})
    if not isinstance(train, dict):
        raise TrainError("`train` must be a table ([train])")
    plain = {k: v for k, v in train.items() if not isinstance(v, dict)}
    per_env = {k: v for k, v in train.items() if isinstance(v, dict) and k not in ALGOS}
    tables: list[tuple[str, dict]] = []
    if algo == DEFAULT_ALGO:
        tables.append(("[train]", plain))
        if env_id in per_env:
            tables.append((f'[train."{env_id}"]', per_env[env_id]))
    algo_table = train.get(algo, {})
    if isinstance(algo_table, dict):
        tables.append((f"[train.{algo}]", {k: v for k, v in algo_table.items() if not isinstance(v, dict)}))
        env_table = algo_table.get(env_id)
        if isinstance(env_table, dict):
            tables.append((f'[train.{algo}."{env_id}"]', env_table))
    return tables


def resolve_config(spec_path: str | Path, env_id: str, algo: str = DEFAULT_ALGO, config_file: str | Path | None = None,
                   sets: dict[str, str] | None = None) -> tuple[LoopConfig, list[str]]:
    """The learner's hyperparameters: its defaults, then the spec's side file, then `--config FILE`, then
    `--set key=value`. Returns (config, the sources that changed anything). Every error names the file, table
    and key."""
    cls = config_class(algo)
    values: dict = {}
    origin: dict[str, str] = {}
    sources: list[str] = []
    files = [overrides_file(spec_path)] if overrides_file(spec_path).exists() else []
    if config_file is not None:
        if not Path(config_file).is_file():
            raise TrainError(f"--config: no such file: {config_file}")
        files.append(Path(config_file))
    for path in files:
        used = False
        for name, table in tables_for(_read_toml(path), env_id, algo):
            for key, value in table.items():
                values[key] = value
                origin[key] = f"{path} {name}"
                used = True
        if used:
            sources.append(str(path))
    for key, value in (sets or {}).items():
        values[key] = value
        origin[key] = f"--set {key}"
    if sets:
        sources.append("--set")
    try:
        return cls.from_dict(values), sources
    except (ValueError, TypeError) as error:
        message = str(error)
        where = next((origin[k] for k in origin if re.search(rf"\b{re.escape(k)}\b", message)), None)
        raise TrainError(f"{where}: {message}" if where else message) from None


def load_config(spec_path: str | Path, env_id: str, algo: str = DEFAULT_ALGO) -> tuple[LoopConfig, str | None]:
    """The learner's defaults updated by the spec's side file (`specs/<name>.train.toml`) for `env_id`;
    returns (config, the side file's path or None)."""
    config, sources = resolve_config(spec_path, env_id, algo)
    return config, (sources[0] if sources else None)


def parse_sets(items: list[str]) -> dict[str, str]:
    """`["batch_size=64", ...]` -> {"batch_size": "64"}; ValueError for an item without `=` or a repeated key."""
    sets: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set {item!r}: write it as key=value, e.g. --set batch_size=256")
        if key in sets:
            raise ValueError(f"--set {key} is given twice")
        sets[key] = value.strip()
    return sets


# ---------------------------------------------------------------------------------------------- the spec side
class SpecFunctions:
    """The spec compiled for the loop: signals -> r (numpy, per step) and FQ -> utility (torch, per batch)."""

    def __init__(self, spec, training: str | None = "fpl"):
        """`training`: "fpl" (the actor's utility is the spec's, in torch), "reward" (`--no-fpl`), None (no torch)."""
        supplied = [name for name, f in spec.fulfillments.items() if f.definition is None]
        if supplied:
            raise TrainError(
                f"fulfillment {', '.join(supplied)} has no definition (`fulfillment {supplied[0]} = ...`): the "
                f"trainer computes every fulfillment from the env's signals, so each needs one")
        self.spec = spec
        self.leaves = spec.leaves
        self.bounds = adapters.spec_signal_bounds(spec)
        self.numpy = spec.compile("numpy")
        if training == "fpl":
            self.torch_utility = spec.compile("torch").utility
        elif training == "reward":
            from .bpg import identity_utility

            self.torch_utility = identity_utility

    def fulfillments(self, signals: dict[str, np.ndarray]) -> np.ndarray:
        # The range proof assumed the declared ranges; a spec may declare ranges tighter than the env's.
        inputs = {name: np.clip(signals[name], lo, hi) for name, (lo, hi) in self.bounds.items()}
        return np.asarray(self.numpy.fulfillments(inputs), dtype=np.float64).reshape(-1)

    def utility(self, r: np.ndarray) -> float:
        return float(self.numpy.utility(np.asarray(r, dtype=np.float64)))


def eval_seeds(seed: int, episodes: int) -> list[int]:
    """The reset seeds of a run's evaluation episodes: 1_000_000 + 1000 · seed + i, disjoint from every training
    seed (those are small) and the same for every learner of a run seed. The one definition: the sweep's
    evaluators (`fplc.sweep.evaluation`, SB3 trials) read it from here."""
    return [1_000_000 + 1000 * seed + i for i in range(episodes)]


def episode_mean(r_sum: np.ndarray, steps: int, terminated: bool, horizon: int | None) -> np.ndarray:
    """An episode's average fulfillment: the one rule for training logs, evaluation and rollout.

    An episode that terminated early (the robot fell) counts the steps it did not live, up to the env's time
    limit `horizon`, as zero fulfillment — otherwise falling fast would score as well as standing all along.
    A truncated episode (or one of an env without a time limit) is averaged over the steps it took."""
    lived = horizon if (terminated and horizon and horizon > steps) else steps
    return r_sum / max(lived, 1)


def action_map(env: adapters.EnvAdapter) -> tuple[np.ndarray, np.ndarray]:
    """(scale, bias) with env action = a · scale + bias for a ∈ [-1, 1]^m — in float32 precision, as the
    policy networks' own `scale`/`bias` buffers hold them, so the loop and an exported policy act alike."""
    low, high = env.action_low, env.action_high
    return (((high - low) / 2.0).astype(np.float32).astype(np.float64),
            ((high + low) / 2.0).astype(np.float32).astype(np.float64))


def time_limit(env: adapters.EnvAdapter) -> int | None:
    """The env's registered episode step limit (gymnasium's EnvSpec), if it has one."""
    return env.max_episode_steps()


# ---------------------------------------------------------------------------------------------- checkpoints
def to_plain(value):
    """Checkpoint state as tensors and plain data: numpy arrays become tensors tagged to come back as arrays."""
    import torch

    if isinstance(value, np.ndarray):
        return {"__ndarray__": torch.from_numpy(np.ascontiguousarray(value).copy())}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(to_plain(v) for v in value)
    return value


def from_plain(value):
    if isinstance(value, dict):
        if set(value) == {"__ndarray__"}:
            return value["__ndarray__"].numpy()
        return {k: from_plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(from_plain(v) for v in value)
    return value


def read_checkpoint(path: Path) -> dict:
    """A checkpoint's state, loaded with `weights_only=True` (nothing in it can run code). TrainError for a file
    that is not an fplc checkpoint of this format, damaged, or not a file."""
    import pickle
    import zipfile

    import torch

    if not path.exists():
        raise FileNotFoundError(path)
    if not path.is_file():
        raise TrainError(f"{path} is not a file")
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as error:
        raise TrainError(
            f"{path}: refused — it holds Python objects other than tensors and plain data, which could run code "
            f"when loaded. fplc's own checkpoints (format {CHECKPOINT_FORMAT}) never do; one from fplc 0.1's "
            f"first trainer (format 1) or from anywhere else is not loaded. ({str(error).splitlines()[0]})") from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile, KeyError, IndexError) as error:
        raise TrainError(f"{path}: not a readable checkpoint (truncated or damaged: {error})") from None
    if not isinstance(state, dict) or "fplc_checkpoint" not in state:
        raise TrainError(f"{path}: not an fplc checkpoint")
    if state["fplc_checkpoint"] != CHECKPOINT_FORMAT:
        raise TrainError(f"{path}: checkpoint format {state['fplc_checkpoint']!r}; this fplc reads format "
                         f"{CHECKPOINT_FORMAT}")
    return state


class RunLock:
    """An exclusive `flock` on `<run>/lock`: one process trains a run at a time. The kernel releases it when the
    process ends however it ends, so a kill leaves no stale lock; the file records the holder's pid for the
    message."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / LOCK
        try:
            self._lock = ProcessLock(self.path, str(os.getpid()))
        except LockHeld as held:
            raise TrainError(f"{run_dir} is being trained by process {held.holder} (it holds {self.path}); "
                             f"wait for it to finish or stop it first") from None

    def release(self) -> None:
        self._lock.release()


# ---------------------------------------------------------------------------------------------- the trainer
@dataclass
class EpisodeStats:
    steps: int = 0
    env_return: float = 0.0
    r_sum: np.ndarray | None = None


@dataclass
class Progress:
    """What the CLI's progress display shows."""

    step: int
    total: int
    steps_per_s: float
    episodes: int
    utility: float | None  # last batch utility (the actor's objective)
    fulfillment: dict[str, float]  # last finished TRAINING episode's mean fulfillment per leaf
    last_return: float | None  # last finished training episode's env return
    last_eval: dict | None  # the latest evaluation's row (eval/return, eval/utility, eval/fulfillment/<leaf>)
    last_eval_step: int | None
    start_step: int = 0  # where this process started (a resumed run's checkpoint)


class Trainer:
    """One run: the envs, a learner, the replay buffer and the bookkeeping. Files are written only once a run
    directory is attached (`start` / `resume` do it; a trainer made with `start(..., write=False)` writes none)."""

    def __init__(self, options: RunOptions, config: LoopConfig, spec):
        import torch

        self.options, self.spec = options, spec
        torch.set_num_threads(options.threads)
        self.fns = SpecFunctions(spec, "reward" if options.no_fpl else "fpl")
        self.env = adapters.make(options.env_id)
        try:
            self.eval_env = adapters.make(options.env_id)
        except Exception:
            self.env.close()
            raise
        problems = adapters.check_signals_against(spec, self.env.signals, options.env_id)
        if problems:
            self.env.close()
            self.eval_env.close()
            raise TrainError("; ".join(problems))
        self.horizon = time_limit(self.env)
        self.n_objectives = 1 if options.no_fpl else len(spec.leaves)
        seed = options.seed
        torch.manual_seed(seed)  # network initialisation draws from torch's global generator
        self.learner: Learner = make_learner(options.algo, Problem(
            self.env.obs_dim, self.env.act_dim, self.n_objectives, self.env.action_low, self.env.action_high,
            self.fns.torch_utility, options.no_fpl, seed), config)
        self.config = self.learner.config  # the learner may adapt it (e.g. a linear head for --no-fpl)
        self._scale, self._bias = action_map(self.env)
        self.buffer = ReplayBuffer(self.config.buffer_size, self.env.obs_dim, self.env.act_dim, self.n_objectives,
                                   self.config.gamma)
        self.rng = np.random.default_rng(seed)
        self.step = 0
        self.episodes = 0
        self.last_metrics: dict = {}
        self.last_fulfillment: dict[str, float] = {}
        self.last_return: float | None = None
        self.last_eval: dict | None = None
        self.last_eval_step: int | None = None
        self.elapsed = 0.0  # training wall time before this process (resumed runs)
        self.obs = self.env.reset(seed=seed)
        self._can_snapshot = self.env.snapshot() is not None
        self.episode = EpisodeStats(r_sum=np.zeros(len(spec.leaves)))
        self.need_reset = False
        # A driver whose updates run after `collect` returns (the batched trainer) sets this, so that an episode's
        # row is written by `log_pending_episode` once this step's update has run, as a single run writes it.
        self.defer_episode_log = False
        self._pending_episode: bool | None = None  # `terminated` of an ended episode whose row is not written yet
        self.notices: list[str] = []  # things the CLI should tell the user (a repaired metrics.csv, ...)
        self.run_dir: Path | None = None
        self._stop = False
        self._checkpoint_due = False
        self._last_checkpoint = (0, time.monotonic())
        self._metrics_text = ""  # metrics.csv as of the last checkpoint (the checkpoint keeps a copy)
        self._file = None
        self._writer = None
        self._loggers: list = []
        self._lock: RunLock | None = None
        self._started = time.perf_counter()  # reset by run(); for the rate and wall-time columns
        self._start_step = 0

    @property
    def agent(self):
        """BPG's `Agent` (actor, critic, targets, optimisers); only for `--algo bpg`."""
        return self.learner.agent

    # ------------------------------------------------------------------ one env step
    def env_action(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1]^m -> the env's action box."""
        return action * self._scale + self._bias

    def collect(self) -> bool:
        """One env step and its learning; True when the episode ended."""
        if self.need_reset:
            self.obs = self.env.reset()
            self.episode = EpisodeStats(r_sum=np.zeros(len(self.spec.leaves)))
            self.need_reset = False
        config = self.config
        if self.step < config.learning_starts:
            action = self.rng.uniform(-1.0, 1.0, self.env.act_dim)
        else:
            action = self.learner.explore(self.obs)
        result = self.env.step(self.env_action(action))
        r_spec = self.fns.fulfillments(result.signals)
        reward = np.array([result.reward]) if self.options.no_fpl else r_spec
        self.buffer.add(self.obs, action, reward, result.obs, result.terminated)
        self.episode.steps += 1
        self.episode.env_return += result.reward
        self.episode.r_sum += r_spec
        self.obs = result.obs
        self.step += 1

        if self.step > config.learning_starts and self.buffer.ready >= config.batch_size:
            from .bpg import to_torch

            for _ in range(config.updates_per_step):
                self.last_metrics = self.learner.update(to_torch(self.buffer.sample(config.batch_size, self.rng)))

        if result.terminated or result.truncated:
            self.buffer.end_episode(truncated=result.truncated)
            self.episodes += 1
            self.need_reset = True
            if self.defer_episode_log:
                self._pending_episode = bool(result.terminated)
            else:
                self._log_episode(result.terminated)
            return True
        return False

    @property
    def u_last(self) -> float | None:
        """The latest batch utility (the actor's objective), None before the first update."""
        value = self.last_metrics.get("utility")
        return None if value is None else float(value)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        leaves = self.spec.leaves
        returns, means = self.evaluate_policy(lambda obs: self.env_action(self.learner.act(obs)))
        utilities = [self.fns.utility(r_mean) for r_mean in means]
        mean_r = np.mean(means, axis=0)
        self.last_eval = {
            "eval/return": float(np.mean(returns)),
            "eval/return_std": float(np.std(returns)),
            "eval/utility": float(np.mean(utilities)),
            **{f"eval/fulfillment/{leaf}": float(v) for leaf, v in zip(leaves, mean_r)},
        }
        self.last_eval_step = self.step
        self._write_row("eval", {**self.last_eval, **self.guarantee_values(self.last_eval["eval/utility"])})
        return self.last_eval

    def evaluate_policy(self, act, episodes: int | None = None, on_step=None) -> tuple[list[float], list[np.ndarray]]:
        """Each evaluation episode's return and average fulfillment (`episode_mean`'s rule) for `act`, a
        deterministic policy from observations to env actions (this run's learner, or any other: an SB3 model's
        `predict`), on the run's fixed evaluation episodes (`eval_seeds`; `episodes` of them, the config's by
        default). `on_step(result)`, if given, sees every step's `StepResult` (its `info` holds the env's own
        reward terms). Changes nothing in the run: the evaluation env is the run's own."""
        returns, means = [], []
        for episode_seed in eval_seeds(self.options.seed, self.config.eval_episodes if episodes is None else episodes):
            obs = self.eval_env.reset(seed=episode_seed)
            total, r_sum, steps = 0.0, np.zeros(len(self.spec.leaves)), 0
            while True:
                result = self.eval_env.step(act(obs))
                if on_step is not None:
                    on_step(result)
                total += result.reward
                r_sum += self.fns.fulfillments(result.signals)
                steps += 1
                obs = result.obs
                if result.terminated or result.truncated:
                    break
            returns.append(total)
            means.append(episode_mean(r_sum, steps, result.terminated, self.horizon))
        return returns, means

    def guarantee_values(self, utility: float) -> dict[str, float]:
        """What the spec guarantees every leaf at the level `utility` (the compiled spec's `guarantees(u)`): any
        fulfillments whose utility is ≥ it give leaf i at least `guarantee/<leaf>`, and at most
        `guarantee_max/<leaf>` for the leaves some level bounds from above (`bounded_above`). Rounded outward
        to 6 decimals, so the logged number is as sound as the computed one."""
        from fplc.bounds import Relation, round_out

        def outward(value, relation: Relation) -> float:
            value = float(value)  # a NaN utility (an env that returned NaN signals) gives NaN bounds, logged as such
            return round_out(value, relation, 6) if math.isfinite(value) else value

        bounds = self.fns.numpy.guarantees(np.float64(utility))
        values = {f"guarantee/{leaf}": outward(v, Relation.AT_LEAST) for leaf, v in zip(self.spec.leaves, bounds["min"])}
        values.update({f"guarantee_max/{self.spec.leaves[i]}": outward(bounds["max"][i], Relation.AT_MOST)
                       for i in self.bounded_above})
        return values

    @functools.cached_property
    def bounded_above(self) -> tuple[int, ...]:
        """The leaves whose guaranteed maximum drops below 1 at some utility level (a leaf used under ¬): the
        maximum only falls as the level rises, so these are the leaves below 1 at the top level."""
        top = self.fns.numpy.guarantees(np.float64(1.0))["max"]
        return tuple(i for i, v in enumerate(top) if v < 1.0)

    # ------------------------------------------------------------------ logging
    def columns(self) -> list[str]:
        leaves = self.spec.leaves
        objectives = ["reward"] if self.options.no_fpl else list(leaves)
        return (["phase", "step", "episode", "time_s", "steps_per_s",
                 "episode/return", "episode/length", "episode/utility"]
                + [f"episode/fulfillment/{leaf}" for leaf in leaves]
                + ["loss/critic", "loss/td", "loss/fv", "loss/actor", "utility", "fq/mean"]
                + [f"fq_pi/{name}" for name in objectives]
                + [name for name in self.learner.extra_metrics]
                + ["eval/return", "eval/return_std", "eval/utility"]
                + [f"eval/fulfillment/{leaf}" for leaf in leaves]
                + [f"guarantee/{leaf}" for leaf in leaves]
                + [f"guarantee_max/{leaves[i]}" for i in self.bounded_above])

    def _header(self) -> str:
        buffer = io.StringIO()
        csv.DictWriter(buffer, fieldnames=self.columns(), lineterminator="\r\n").writeheader()
        return buffer.getvalue()

    def _open_metrics(self) -> None:
        path = self.run_dir / METRICS
        if path.exists() and not path.is_file():
            raise TrainError(f"{path} is not a file")
        if not self._metrics_text:
            self._metrics_text = self._header()
        self._file = open(path, "a+b")
        self._file.seek(0)
        current = self._file.read()
        expected = self._metrics_text.encode("utf-8")
        if current.startswith(expected):
            if len(current) > len(expected):
                self._file.truncate(len(expected))  # rows written after the checkpoint: they are written again
        else:
            if current or self._metrics_text != self._header():
                self.notices.append(f"{path} was missing or did not match the checkpoint (damaged or edited); "
                                    f"it was rewritten from the checkpoint's copy")
            self._file.close()
            atomic_write(path, expected)
            self._file = open(path, "a+b")
        self._file.seek(0, os.SEEK_END)
        self._text = io.TextIOWrapper(self._file, encoding="utf-8", newline="", write_through=True)
        # A run keeps the columns it began with: one begun before the guarantee columns were added logs those to
        # TensorBoard / W&B only, and its metrics.csv stays one table.
        header = next(csv.reader([self._metrics_text.split("\r\n", 1)[0]]))
        self._writer = csv.DictWriter(self._text, fieldnames=header, lineterminator="\r\n",
                                      extrasaction="raise" if header == self.columns() else "ignore")
        if self.options.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._loggers.append(_TensorBoard(SummaryWriter(str(self.run_dir / "tensorboard"))))
        if self.options.wandb:
            self._loggers.append(_WandB(self))

    def _write_row(self, phase: str, values: dict) -> None:
        for logger in self._loggers:
            logger.log(values, self.step)
        if self._writer is None:
            return
        row = {"phase": phase, "step": self.step, "episode": self.episodes,
               "time_s": f"{self.wall_time():.3f}", "steps_per_s": f"{self.rate():.1f}"}
        for name, value in values.items():
            row[name] = f"{value:.6g}" if isinstance(value, float) else value
        self._writer.writerow(row)
        self._text.flush()  # a row is on disk (in the page cache) as soon as it is written: plots see it live

    def _log_episode(self, terminated: bool) -> None:
        ep = self.episode
        r_mean = episode_mean(ep.r_sum, ep.steps, terminated, self.horizon)
        self.last_fulfillment = dict(zip(self.spec.leaves, map(float, r_mean)))
        self.last_return = ep.env_return
        values = {"episode/return": float(ep.env_return), "episode/length": ep.steps,
                  "episode/utility": self.fns.utility(r_mean)}
        values.update({f"episode/fulfillment/{k}": v for k, v in self.last_fulfillment.items()})
        m = self.last_metrics
        for name in ("loss/critic", "loss/td", "loss/fv", "loss/actor", "utility", "fq/mean",
                     *self.learner.extra_metrics):
            if isinstance(m.get(name), (int, float)):
                values[name] = float(m[name])
        if "fq_pi" in m:
            objectives = ["reward"] if self.options.no_fpl else list(self.spec.leaves)
            values.update({f"fq_pi/{k}": float(v) for k, v in zip(objectives, m["fq_pi"])})
        self._write_row("train", values)

    def log_pending_episode(self) -> None:
        """Write the row of the episode that the last `collect` ended, if its writing was deferred."""
        if self._pending_episode is not None:
            terminated, self._pending_episode = self._pending_episode, None
            self._log_episode(terminated)

    def wall_time(self) -> float:
        """Seconds of training so far, earlier processes of a resumed run included."""
        return self.elapsed + (time.perf_counter() - self._started)

    def rate(self) -> float:
        """Env steps per second in this process (warm-up and evaluations included)."""
        seconds = time.perf_counter() - self._started
        return (self.step - self._start_step) / seconds if seconds > 0 else 0.0

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        import fplc
        import torch

        at_boundary = self.need_reset or self.episode.steps == 0
        return to_plain({
            "fplc_checkpoint": CHECKPOINT_FORMAT,
            "fplc_version": fplc.__version__,
            "options": asdict(self.options),
            "algo": self.options.algo,
            "config": self.config.to_dict(),
            "spec_source": self.spec.source,
            "leaves": list(self.spec.leaves),
            "step": self.step,
            "episodes": self.episodes,
            "last_metrics": self.last_metrics,
            "last_fulfillment": self.last_fulfillment,
            "last_return": self.last_return,
            "last_eval": self.last_eval,
            "last_eval_step": self.last_eval_step,
            "elapsed": self.wall_time(),
            "learner": self.learner.state_dict(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "env_rng": self.env.rng_state(),
            "obs": self.obs,
            "need_reset": self.need_reset,
            "episode": asdict(self.episode),
            "env_snapshot": None if at_boundary else self.env.snapshot(),
            "at_boundary": at_boundary,
            "metrics_text": self._metrics_text,
        })

    def save(self) -> Path | None:
        """Write the checkpoint (atomically, after fsyncing metrics.csv); None when no run directory is attached."""
        import torch

        if self.run_dir is None:
            return None
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.seek(0)
            self._metrics_text = self._file.read().decode("utf-8")
            self._file.seek(0, os.SEEK_END)
        state = self.state()
        path = self.run_dir / CHECKPOINT
        atomic_save(path, lambda handle: torch.save(state, handle))
        self._last_checkpoint = (self.step, time.monotonic())
        self._checkpoint_due = False
        return path

    def load(self, state: dict) -> None:
        import torch

        state = from_plain(state)
        self.step, self.episodes = state["step"], state["episodes"]
        self.last_metrics, self.last_fulfillment = state["last_metrics"], state["last_fulfillment"]
        self.last_return, self.last_eval, self.elapsed = state["last_return"], state["last_eval"], state["elapsed"]
        self.last_eval_step = state["last_eval_step"]
        self.learner.load_state_dict(state["learner"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.env.set_rng_state(state["env_rng"])
        self.obs = state["obs"]
        self.episode = EpisodeStats(**state["episode"])
        self.need_reset = state["need_reset"]
        self._metrics_text = state["metrics_text"]
        self._last_checkpoint = (self.step, time.monotonic())
        if not state["at_boundary"]:
            if state["env_snapshot"] is not None:
                self.env.restore(state["env_snapshot"])
            else:
                # The env's mid-episode state could not be saved: end that episode here, as a time limit would.
                self.buffer.end_episode(truncated=True)
                self.need_reset = True

    def _note_checkpoint_due(self) -> None:
        options = self.options
        steps, since = self._last_checkpoint
        if (options.checkpoint_every and self.step - steps >= options.checkpoint_every) or \
                (options.checkpoint_seconds and time.monotonic() - since >= options.checkpoint_seconds):
            self._checkpoint_due = True

    # ------------------------------------------------------------------ the loop
    def request_stop(self) -> None:
        self._stop = True

    @property
    def finished(self) -> bool:
        return self.step >= self.options.steps

    def run(self, progress: Callable[[Progress], None] | None = None, progress_every: float = 0.25,
            callback: Callable[["Trainer"], bool | None] | None = None, callback_every: int = 0) -> str:
        """Train until `options.steps`. Returns "done", "interrupted" (`request_stop`, Ctrl-C, SIGTERM), "stopped"
        (`callback` returned False) — a checkpoint is saved in each case — or "finished" when the run had already
        reached its steps (nothing is done or written).

        `callback(trainer)` is called every `callback_every` env steps (the benchmark harness evaluates through it);
        returning False ends the run early."""
        options = self.options
        if self.finished:
            self.close()
            return "finished"
        if self.run_dir is not None and self._file is None:
            self._open_metrics()
        self._started, self._start_step = time.perf_counter(), self.step
        next_report = 0.0
        status = "done"
        try:
            while self.step < options.steps:
                if self._stop:
                    status = "interrupted"
                    break
                ended = self.collect()
                if options.eval_every > 0 and self.step % options.eval_every == 0 and self.step < options.steps:
                    self.evaluate()
                    self._checkpoint_due = True
                if callback is not None and callback_every > 0 and self.step % callback_every == 0:
                    if callback(self) is False:
                        status = "stopped"
                        break
                self._note_checkpoint_due()
                if self._checkpoint_due and (ended or self._can_snapshot):
                    self.save()
                if progress is not None and time.perf_counter() >= next_report:
                    progress(self.progress())
                    next_report = time.perf_counter() + progress_every
            if status == "done":
                self.evaluate()
                if callback is not None and callback_every > 0 and self.step % callback_every != 0:
                    callback(self)
            self.save()
        finally:
            self.close()
        if progress is not None:
            progress(self.progress())
        return status

    def progress(self) -> Progress:
        return Progress(self.step, self.options.steps, self.rate(), self.episodes, self.u_last,
                        self.last_fulfillment, self.last_return, self.last_eval, self.last_eval_step,
                        self._start_step)

    def close(self) -> None:
        """Close the metrics log, loggers, both envs and the run's lock (idempotent; `run` calls it when it ends)."""
        if self._file is not None:
            self._text.flush()
            self._file.close()
            self._file = self._writer = None
        for logger in self._loggers:
            logger.close()
        self._loggers = []
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        self.env.close()
        self.eval_env.close()


class _TensorBoard:
    """TensorBoard events under `<run>/tensorboard/` with the CSV's metric names (eval/return, loss/critic, ...)."""

    def __init__(self, writer):
        self.writer = writer

    def log(self, values: dict, step: int) -> None:
        for name, value in values.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self.writer.add_scalar(name, value, step)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


class _WandB:
    """Weights & Biases, when `--wandb` is given (and wandb is installed: the CLI checks)."""

    def __init__(self, trainer: Trainer):
        import wandb

        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "fplc"), name=trainer.run_dir.name,
                              config={"options": asdict(trainer.options), "config": trainer.config.to_dict()},
                              dir=str(trainer.run_dir), resume="allow", id=trainer.run_dir.name)

    def log(self, values: dict, step: int) -> None:
        self.run.log({k: v for k, v in values.items() if isinstance(v, (int, float))}, step=step)

    def close(self) -> None:
        self.run.finish()


# ---------------------------------------------------------------------------------------------- entry points
def safe_name(text: str) -> str:
    """A string as one path component: letters, digits, '.', '_', '-' kept, everything else '_', no leading dot
    (so `..` and `/` in an env id or a spec name can never leave the output folder)."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", text).lstrip(".")
    return name[:80] or "_"


def run_name(spec_path: str, env_id: str, seed: int) -> str:
    return (f"{safe_name(Path(spec_path).stem)}-{safe_name(env_id)}-{seed}-{time.strftime('%Y%m%d-%H%M%S')}")


def check_env_id(env_id: str) -> None:
    """Env ids are gymnasium's `[namespace/]name-vN`: refuse anything else before it is used anywhere."""
    if not ENV_ID.match(env_id) or ".." in env_id:
        raise TrainError(f"{env_id!r} is not an env id (letters, digits and . _ - : / only, e.g. Hopper-v5)")


def validate_options(options: RunOptions) -> None:
    check_env_id(options.env_id)
    if options.algo not in ALGOS:
        raise TrainError(f"unknown --algo {options.algo!r}; known: {', '.join(ALGOS)}")
    if options.seed < 0 or options.seed >= 2**32:
        raise TrainError(f"--seed must lie in [0, 2^32), got {options.seed}")
    if options.steps < 1 or options.eval_every < 0 or options.threads < 1 or options.checkpoint_every < 0 \
            or not options.checkpoint_seconds >= 0:
        raise TrainError("--steps and --threads must be ≥ 1; --eval-every, --checkpoint-every and "
                         "--checkpoint-seconds ≥ 0")
    out = Path(options.out)
    if out.exists() and not out.is_dir():
        raise TrainError(f"--out {out} is a file; give a folder for the run directories")


def start(options: RunOptions, spec, config: LoopConfig | None = None, write: bool = True) -> Trainer:
    """A fresh trainer and (unless `write=False`) a new run directory under `options.out`. The envs are made and
    checked first, so a failed start leaves no folder behind. Hyperparameters from the spec's side file unless
    given."""
    validate_options(options)
    if config is None:
        config, sources = resolve_config(options.spec_path, options.env_id, options.algo)
        options = replace(options, overrides_path=sources[0] if sources else None)
    trainer = Trainer(options, config, spec)
    if not write:
        return trainer
    try:
        out = Path(options.out)
        out.mkdir(parents=True, exist_ok=True)
        base = run_name(options.spec_path, options.env_id, options.seed)
        run_dir, suffix = out / base, 1
        while True:
            try:
                run_dir.mkdir()
                break
            except FileExistsError:  # two runs started within the same second
                suffix += 1
                run_dir = out / f"{base}-{suffix}"
        trainer.run_dir = run_dir
        trainer._lock = RunLock(run_dir)
        atomic_write(run_dir / "spec.fpl", spec.source)
        atomic_write(run_dir / "config.json", json.dumps(
            {"options": asdict(options), "algo": options.algo, "config": trainer.config.to_dict(),
             "leaves": list(spec.leaves)}, indent=2))
        trainer._open_metrics()
        trainer.save()  # a run that exists has a checkpoint: step 0, resumable at once
    except OSError as error:
        trainer.close()
        raise TrainError(f"cannot write the run directory under {options.out}: {error.strerror or error}") from None
    return trainer


@dataclass
class SavedRun:
    """A run directory's checkpoint, read and checked: what `resume` and `rollout` start from."""

    run_dir: Path
    state: dict
    options: RunOptions
    config: LoopConfig
    spec: object
    notices: list[str] = field(default_factory=list)


def load_run(run_dir: str | Path, missing: str | None = None) -> SavedRun:
    """Read `run_dir`'s checkpoint (weights_only) and the spec it was trained on. TrainError for anything that is
    not a complete fplc run directory, with what is wrong."""
    import fplc

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise TrainError(f"{run_dir} is not a run directory")
    try:
        state = read_checkpoint(run_dir / CHECKPOINT)
    except FileNotFoundError:
        raise TrainError(missing or f"{run_dir} has no {CHECKPOINT}: is it a run directory of `fplc train`?") from None
    notices = []
    try:
        options = RunOptions(**state["options"])
        source = state["spec_source"]
        config = config_class(state["algo"]).from_dict(state["config"])
        validate_options(options)
    except (KeyError, TypeError, ValueError, TrainError) as error:
        raise TrainError(f"{run_dir / CHECKPOINT}: damaged checkpoint ({type(error).__name__}: {error})") from None
    spec_file = run_dir / "spec.fpl"
    try:
        on_disk = spec_file.read_text(encoding="utf-8") if spec_file.is_file() else None
    except (OSError, UnicodeDecodeError):
        on_disk = None
    if on_disk is None:
        notices.append(f"{spec_file} was missing or unreadable; restored from the checkpoint")
        atomic_write(spec_file, source)
    elif on_disk.replace("\r\n", "\n") != source.replace("\r\n", "\n"):
        raise TrainError(f"{spec_file} differs from the spec this run was trained on (kept in {CHECKPOINT}): a "
                         f"changed spec is a new run — train it with `fplc train {spec_file} --env "
                         f"{options.env_id}`, or restore the file")
    try:
        spec = fplc.loads(source, name=str(spec_file), params=options.spec_params)
    except (fplc.SpecError, TypeError) as error:  # TypeError: recorded spec_params that are not name -> number
        raise TrainError(f"{run_dir / CHECKPOINT}: the spec it holds does not check: {error}") from None
    if list(spec.leaves) != list(state.get("leaves", spec.leaves)):
        raise TrainError(f"{run_dir / CHECKPOINT}: damaged checkpoint (its leaves do not match its spec)")
    return SavedRun(run_dir, state, options, config, spec, notices)


def resume(run_dir: str | Path, steps: int | None = None, threads: int | None = None, **changes) -> Trainer:
    """The trainer of `run_dir` as its checkpoint left it, holding the run's lock; `steps` may extend the run,
    `changes` set other `RunOptions` that may change on resume (eval_every, checkpoint_every, tensorboard...)."""
    saved = load_run(run_dir, f"{run_dir} has no {CHECKPOINT} to resume from")
    options = saved.options
    if steps is not None:
        options.steps = steps
    if threads is not None:
        options.threads = threads
    for name, value in changes.items():
        if value is not None:
            setattr(options, name, value)
    lock = RunLock(saved.run_dir)
    try:
        trainer = Trainer(options, saved.config, saved.spec)
        try:
            trainer.load(saved.state)
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as error:
            trainer.close()
            raise TrainError(f"{saved.run_dir / CHECKPOINT}: damaged checkpoint "
                             f"({type(error).__name__}: {error})") from None
    except BaseException:
        lock.release()
        raise
    trainer.run_dir, trainer._lock = saved.run_dir, lock
    trainer.notices.extend(saved.notices)
    if not trainer.finished:
        trainer._open_metrics()
    return trainer


def install_interrupt(trainer: Trainer):
    """First Ctrl-C or SIGTERM: stop after the current step and save; a second one aborts at once. Returns the
    previous handlers (for `restore_interrupt`)."""

    def handler(signum, frame):
        if trainer._stop:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        trainer.request_stop()

    return signal.signal(signal.SIGINT, handler), signal.signal(signal.SIGTERM, handler)


def restore_interrupt(previous) -> None:
    signal.signal(signal.SIGINT, previous[0])
    signal.signal(signal.SIGTERM, previous[1])


# ---------------------------------------------------------------------------------------------- rollout
@dataclass
class EpisodeReport:
    env_return: float
    steps: int
    utility: float
    fulfillment: dict[str, float]


def load_learner(saved: SavedRun, env: adapters.EnvAdapter) -> Learner:
    """The run's learner with the checkpoint's weights, for acting (no optimiser is used)."""
    import torch

    options = saved.options
    n_objectives = 1 if options.no_fpl else len(saved.spec.leaves)
    state = from_plain(saved.state)
    with torch.random.fork_rng():
        learner = make_learner(options.algo, Problem(env.obs_dim, env.act_dim, n_objectives, env.action_low,
                                                     env.action_high, lambda fq: fq[..., 0], options.no_fpl,
                                                     options.seed), saved.config)
    try:
        learner.load_state_dict(state["learner"])
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise TrainError(f"{saved.run_dir / CHECKPOINT}: damaged checkpoint ({type(error).__name__}: {error})") from None
    return learner


def rollout(run_dir: str | Path, episodes: int = 5, video: str | None = None, seed: int | None = None,
            noise: float = 0.0) -> list[EpisodeReport]:
    """Run a saved policy deterministically; optionally record a video (.mp4 needs imageio-ffmpeg, .gif does not)."""
    saved = load_run(run_dir)
    options, spec = saved.options, saved.spec
    if video:
        folder = Path(video).parent
        if not folder.is_dir():
            raise TrainError(f"--video: no such folder: {folder}")
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame renders off-screen; no display needed
    fns = SpecFunctions(spec, training=None)
    env = adapters.make(options.env_id, render_mode="rgb_array" if video else None)
    learner = load_learner(saved, env)
    horizon = time_limit(env)
    scale, bias = action_map(env)
    frames = []
    reports = []
    base = 2_000_000 + 1000 * options.seed if seed is None else seed
    try:
        for i in range(episodes):
            obs = env.reset(seed=base + i)
            total, r_sum, steps = 0.0, np.zeros(len(spec.leaves)), 0
            while True:
                result = env.step(learner.act(obs) * scale + bias)
                if video:
                    frames.append(env.render())
                total += result.reward
                r_sum += fns.fulfillments(result.signals)
                steps += 1
                obs = result.obs
                if result.terminated or result.truncated:
                    break
            r_mean = episode_mean(r_sum, steps, result.terminated, horizon)
            reports.append(EpisodeReport(total, steps, fns.utility(r_mean),
                                         dict(zip(spec.leaves, map(float, r_mean)))))
    finally:
        env.close()
    if video:
        write_video(video, frames, fps=int(env.unwrapped.metadata.get("render_fps", 30)))
    return reports


def write_video(path: str, frames: list, fps: int) -> None:
    import imageio.v2 as imageio

    suffix = Path(path).suffix
    tmp = Path(path).with_name(f".{Path(path).stem}.tmp{suffix}")  # imageio picks the format by the suffix
    try:
        if path.endswith(".gif"):
            imageio.mimsave(tmp, frames, duration=1000 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps)
        os.replace(tmp, path)
    except (ValueError, RuntimeError, ImportError, OSError) as error:
        tmp.unlink(missing_ok=True)
        raise TrainError(f"cannot write {path}: {error}. For .mp4 install imageio-ffmpeg "
                         f"(pip install imageio-ffmpeg), or ask for a .gif") from None

