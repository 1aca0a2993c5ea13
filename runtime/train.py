"""The BPG training loop: collect, learn, evaluate, log, checkpoint — and `rollout` of a saved run.

A run lives in `runs/<spec>-<env>-<seed>-<time>/`:

    config.json      what was run: spec path, env id, seed, steps, hyperparameters (after overrides)
    spec.fpl         the spec's source, so a run is self-contained
    metrics.csv      one `train` row per finished episode, one `eval` row per evaluation
    checkpoint.pt    the learner, optimisers, replay buffer and every RNG state, written atomically

Determinism: every random number comes from generators seeded by `--seed` (torch's for initialisation and
parameter noise, numpy's for warm-up actions and replay sampling, the env's own for resets and dynamics), and all
of them are checkpointed. On CPU with a fixed thread count the same seed gives the same run, and `--resume`
continues a checkpoint exactly as if the run had never stopped (the episode in progress included, for envs whose
state an adapter can capture: Pendulum and every MuJoCo env; for others, e.g. the lander, the interrupted episode
is closed as truncated and a new one begins — the run stays reproducible but differs from an uninterrupted one).

Evaluation (every `eval_every` steps and at the end) runs `eval_episodes` episodes of the deterministic policy on
a separate env with fixed seeds, so it never disturbs training's random streams. It reports the env's own return
and the spec's utility of the episode's average fulfillment u(r̄), where the steps an early-terminated episode did
not live (up to the env's time limit) count as zero fulfillment.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import adapters
from .bpg import Agent, BPGConfig, act, identity_utility, noise_std, to_torch, update
from .replay import ReplayBuffer

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"


class TrainError(Exception):
    """A problem with the user's request (bad override file, incompatible resume, ...): the message says what."""


# ---------------------------------------------------------------------------------------------- configuration
@dataclass
class RunOptions:
    """What `fplc train` was asked to do (everything but the hyperparameters)."""

    spec_path: str
    env_id: str
    steps: int = 10_000
    seed: int = 0
    out: str = "runs"
    eval_every: int = 1000
    threads: int = 1
    no_fpl: bool = False
    overrides_path: str | None = None  # the side file the hyperparameter overrides came from, if any


def overrides_file(spec_path: str | Path) -> Path:
    """`specs/hopper.fpl` -> `specs/hopper.train.toml`."""
    spec_path = Path(spec_path)
    return spec_path.with_name(spec_path.stem + ".train.toml")


def load_config(spec_path: str | Path, env_id: str) -> tuple[BPGConfig, str | None]:
    """The authors' defaults, updated by `[train]` of the spec's side file and then by `[train."<env id>"]`."""
    path = overrides_file(spec_path)
    if not path.exists():
        return BPGConfig(), None
    import tomllib

    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise TrainError(f"{path}: not valid TOML: {error}") from None
    table = dict(data.get("train", {}))
    per_env = {k: table.pop(k) for k in list(table) if isinstance(table[k], dict)}
    table.update(per_env.get(env_id, {}))
    try:
        return BPGConfig.from_dict(table), str(path)
    except (ValueError, TypeError) as error:
        raise TrainError(f"{path}: {error}") from None


# ---------------------------------------------------------------------------------------------- the spec side
class SpecFunctions:
    """The spec compiled for the loop: signals -> r (numpy, per step) and FQ -> utility (torch, per batch)."""

    def __init__(self, spec, training: str | None = "fpl"):
        """`training`: "fpl" (the actor's utility is the spec's, in torch), "reward" (`--no-fpl`), None (no torch)."""
        self.spec = spec
        self.leaves = spec.leaves
        self.bounds = adapters.spec_signal_bounds(spec)
        self.numpy = spec.compile("numpy")
        if training == "fpl":
            self.torch_utility = spec.compile("torch").utility
        elif training == "reward":
            self.torch_utility = identity_utility

    def fulfillments(self, signals: dict[str, np.ndarray]) -> np.ndarray:
        # The range proof assumed the declared ranges; a spec may declare ranges tighter than the env's.
        inputs = {name: np.clip(signals[name], lo, hi) for name, (lo, hi) in self.bounds.items()}
        return np.asarray(self.numpy.fulfillments(inputs), dtype=np.float64).reshape(-1)

    def utility(self, r: np.ndarray) -> float:
        return float(self.numpy.utility(np.asarray(r, dtype=np.float64)))


# ---------------------------------------------------------------------------------------------- the trainer
@dataclass
class EpisodeStats:
    steps: int = 0
    env_return: float = 0.0
    r_sum: np.ndarray | None = None


@dataclass
class Progress:
    """What the CLI's progress bar shows."""

    step: int
    total: int
    steps_per_s: float
    episodes: int
    utility: float | None  # last batch utility (the actor's objective)
    fulfillment: dict[str, float]  # last finished episode's mean fulfillment per leaf
    last_return: float | None
    last_eval: dict | None
    last_eval_step: int | None


class Trainer:
    def __init__(self, options: RunOptions, config: BPGConfig, spec, run_dir: Path):
        import torch

        self.options, self.config, self.spec, self.run_dir = options, config, spec, run_dir
        torch.set_num_threads(options.threads)
        self.fns = SpecFunctions(spec, "reward" if options.no_fpl else "fpl")
        env_id, _ = adapters.resolve_id(options.env_id)
        self.env = adapters.make(env_id)
        self.eval_env = adapters.make(env_id)
        problems = adapters.check_signals_against(spec, self.env.signals, env_id)
        if problems:
            raise TrainError("; ".join(problems))
        self.n_objectives = 1 if options.no_fpl else len(spec.leaves)
        if options.no_fpl and config.critic_head == "sigmoid":
            # Env rewards are not fulfillments: their scaled Q-values are unbounded.
            self.config = config = BPGConfig(**{**asdict(config), "critic_head": "linear"})
        seed = options.seed
        torch.manual_seed(seed)
        self.agent = Agent(self.env.obs_dim, self.env.act_dim, self.n_objectives,
                           self.env.action_low, self.env.action_high, config)
        self._scale = self.agent.actor.scale.numpy().astype(np.float64)
        self._bias = self.agent.actor.bias.numpy().astype(np.float64)
        self.buffer = ReplayBuffer(config.buffer_size, self.env.obs_dim, self.env.act_dim, self.n_objectives,
                                   config.gamma)
        self.rng = np.random.default_rng(seed)
        self.noise_gen = torch.Generator().manual_seed(seed + 1)
        self.step = 0
        self.episodes = 0
        self.u_last: float | None = None
        self.last_metrics: dict = {}
        self.last_fulfillment: dict[str, float] = {}
        self.last_return: float | None = None
        self.last_eval: dict | None = None
        self.last_eval_step: int | None = None
        self.elapsed = 0.0  # training wall time before this process (resumed runs)
        self.obs = self.env.reset(seed=seed)
        self.episode = EpisodeStats(r_sum=np.zeros(len(spec.leaves)))
        self.need_reset = False
        self._stop = False
        self._checkpoint_due = False  # an evaluation happened; save at the next episode end
        self._file = None
        self._writer = None
        self._tb = None
        self._started = time.perf_counter()  # reset by run(); for the rate and wall-time columns
        self._start_step = 0

    # ------------------------------------------------------------------ one env step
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
            u_last = None if self.options.no_fpl else self.u_last
            action = act(self.agent.actor, self.obs, noise_std(config, u_last), self.noise_gen)
        env_action = action * self._scale + self._bias
        result = self.env.step(env_action)
        r_spec = self.fns.fulfillments(result.signals)
        reward = np.array([result.reward]) if self.options.no_fpl else r_spec
        self.buffer.add(self.obs, action, reward, result.obs, result.terminated)
        self.episode.steps += 1
        self.episode.env_return += result.reward
        self.episode.r_sum += r_spec
        self.obs = result.obs
        self.step += 1

        if self.step > config.learning_starts and self.buffer.ready >= config.batch_size:
            for _ in range(config.updates_per_step):
                batch = to_torch(self.buffer.sample(config.batch_size, self.rng))
                self.last_metrics = update(self.agent, batch, self.fns.torch_utility)
            self.u_last = self.last_metrics["utility"]

        if result.terminated or result.truncated:
            self.buffer.end_episode(truncated=result.truncated)
            self.episodes += 1
            self.need_reset = True
            self._log_episode()
            return True
        return False

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        leaves = self.spec.leaves
        limit = self.eval_env._time_limit()
        horizon = None if limit is None else limit._max_episode_steps
        returns, utilities, means = [], [], []
        for i in range(self.config.eval_episodes):
            obs = self.eval_env.reset(seed=1_000_000 + 1000 * self.options.seed + i)
            total, r_sum, steps = 0.0, np.zeros(len(leaves)), 0
            while True:
                action = act(self.agent.actor, obs)
                result = self.eval_env.step(action * self._scale + self._bias)
                total += result.reward
                r_sum += self.fns.fulfillments(result.signals)
                steps += 1
                obs = result.obs
                if result.terminated or result.truncated:
                    break
            lived = horizon if (result.terminated and horizon) else steps
            r_mean = r_sum / max(lived, steps)
            returns.append(total)
            means.append(r_mean)
            utilities.append(self.fns.utility(r_mean))
        mean_r = np.mean(means, axis=0)
        self.last_eval = {
            "eval/return": float(np.mean(returns)),
            "eval/return_std": float(np.std(returns)),
            "eval/utility": float(np.mean(utilities)),
            **{f"eval/fulfillment/{leaf}": float(v) for leaf, v in zip(leaves, mean_r)},
        }
        self.last_eval_step = self.step
        self._write_row("eval", self.last_eval)
        return self.last_eval

    # ------------------------------------------------------------------ logging
    def _columns(self) -> list[str]:
        leaves = self.spec.leaves
        objectives = ["reward"] if self.options.no_fpl else list(leaves)
        return (["phase", "step", "episode", "time_s", "steps_per_s",
                 "episode/return", "episode/length", "episode/utility"]
                + [f"episode/fulfillment/{leaf}" for leaf in leaves]
                + ["loss/critic", "loss/td", "loss/fv", "loss/actor", "utility", "fq/mean"]
                + [f"fq_pi/{name}" for name in objectives]
                + ["eval/return", "eval/return_std", "eval/utility"]
                + [f"eval/fulfillment/{leaf}" for leaf in leaves])

    def _open_metrics(self, resume_bytes: int | None) -> None:
        path = self.run_dir / METRICS
        if resume_bytes is None:
            self._file = open(path, "w", newline="", encoding="utf-8")
            self._writer = csv.DictWriter(self._file, fieldnames=self._columns())
            self._writer.writeheader()
        else:
            # Rows written after the checkpoint will be written again, identically: drop them.
            with open(path, "r+b") as f:
                f.truncate(resume_bytes)
            self._file = open(path, "a", newline="", encoding="utf-8")
            self._writer = csv.DictWriter(self._file, fieldnames=self._columns())
        self._file.flush()
        try:
            from torch.utils.tensorboard import SummaryWriter  # only when tensorboard is installed

            self._tb = SummaryWriter(str(self.run_dir))
        except ImportError:
            self._tb = None

    def _write_row(self, phase: str, values: dict) -> None:
        if self._writer is None:
            return
        row = {"phase": phase, "step": self.step, "episode": self.episodes,
               "time_s": f"{self.wall_time():.3f}", "steps_per_s": f"{self.rate():.1f}"}
        for name, value in values.items():
            row[name] = f"{value:.6g}" if isinstance(value, float) else value
        self._writer.writerow(row)
        self._file.flush()
        if self._tb is not None:
            for name, value in values.items():
                if isinstance(value, (int, float)):
                    self._tb.add_scalar(name, value, self.step)

    def _log_episode(self) -> None:
        ep = self.episode
        r_mean = ep.r_sum / max(ep.steps, 1)
        self.last_fulfillment = dict(zip(self.spec.leaves, map(float, r_mean)))
        self.last_return = ep.env_return
        values = {"episode/return": float(ep.env_return), "episode/length": ep.steps,
                  "episode/utility": self.fns.utility(r_mean)}
        values.update({f"episode/fulfillment/{k}": v for k, v in self.last_fulfillment.items()})
        m = self.last_metrics
        for name in ("loss/critic", "loss/td", "loss/fv", "loss/actor", "utility", "fq/mean"):
            if name in m:
                values[name] = float(m[name])
        if "fq_pi" in m:
            objectives = ["reward"] if self.options.no_fpl else list(self.spec.leaves)
            values.update({f"fq_pi/{k}": float(v) for k, v in zip(objectives, m["fq_pi"])})
        self._write_row("train", values)

    def wall_time(self) -> float:
        """Seconds of training so far, earlier processes of a resumed run included."""
        return self.elapsed + (time.perf_counter() - self._started)

    def rate(self) -> float:
        """Env steps per second in this process (warm-up and evaluations included)."""
        seconds = time.perf_counter() - self._started
        return (self.step - self._start_step) / seconds if seconds > 0 else 0.0

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        import torch

        at_boundary = self.need_reset or self.episode.steps == 0
        self._file.flush()
        return {
            "format": 1,
            "options": asdict(self.options),
            "config": asdict(self.config),
            "step": self.step,
            "episodes": self.episodes,
            "u_last": self.u_last,
            "last_metrics": self.last_metrics,
            "last_fulfillment": self.last_fulfillment,
            "last_return": self.last_return,
            "last_eval": self.last_eval,
            "last_eval_step": self.last_eval_step,
            "elapsed": self.wall_time(),
            "agent": self.agent.state_dict_full(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "noise_gen": self.noise_gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "env_rng": self.env.rng_state(),
            "obs": self.obs,
            "need_reset": self.need_reset,
            "episode": asdict(self.episode),
            "env_snapshot": None if at_boundary else self.env.snapshot(),
            "at_boundary": at_boundary,
            "metrics_bytes": self._file.tell(),
        }

    def save(self) -> Path:
        import torch

        path = self.run_dir / CHECKPOINT
        tmp = path.with_suffix(".pt.tmp")
        torch.save(self.state(), tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)  # atomic: a crash leaves the previous checkpoint intact
        return path

    def load(self, state: dict) -> None:
        import torch

        self.step, self.episodes, self.u_last = state["step"], state["episodes"], state["u_last"]
        self.last_metrics, self.last_fulfillment = state["last_metrics"], state["last_fulfillment"]
        self.last_return, self.last_eval, self.elapsed = state["last_return"], state["last_eval"], state["elapsed"]
        self.last_eval_step = state["last_eval_step"]
        self.agent.load_state_dict_full(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.noise_gen.set_state(state["noise_gen"])
        torch.set_rng_state(state["torch_rng"])
        self.env.set_rng_state(state["env_rng"])
        self.obs = state["obs"]
        self.episode = EpisodeStats(**state["episode"])
        self.need_reset = state["need_reset"]
        if not state["at_boundary"]:
            if state["env_snapshot"] is not None:
                self.env.restore(state["env_snapshot"])
            else:
                # The env's mid-episode state could not be saved: end that episode here, as a time limit would.
                self.buffer.end_episode(truncated=True)
                self.need_reset = True

    # ------------------------------------------------------------------ the loop
    def request_stop(self) -> None:
        self._stop = True

    def run(self, progress: Callable[[Progress], None] | None = None, progress_every: float = 0.25,
            resume_bytes: int | None = None) -> str:
        """Train until `options.steps`; returns "done" or "interrupted" (a checkpoint was saved either way)."""
        options = self.options
        self._open_metrics(resume_bytes)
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
                if ended and self._checkpoint_due:
                    self.save()  # at an episode boundary, so a resume is exact for every env
                    self._checkpoint_due = False
                if progress is not None and time.perf_counter() >= next_report:
                    progress(self.progress())
                    next_report = time.perf_counter() + progress_every
            if status == "done":
                self.evaluate()
            self.save()
        finally:
            self.close()
        if progress is not None:
            progress(self.progress())
        return status

    def progress(self) -> Progress:
        return Progress(self.step, self.options.steps, self.rate(), self.episodes, self.u_last,
                        self.last_fulfillment, self.last_return, self.last_eval, self.last_eval_step)

    def close(self) -> None:
        """Close the metrics log, TensorBoard writer and both envs (idempotent; `run` calls it when it ends)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        self.env.close()
        self.eval_env.close()


# ---------------------------------------------------------------------------------------------- entry points
def run_name(spec_path: str, env_id: str, seed: int) -> str:
    return f"{Path(spec_path).stem}-{env_id}-{seed}-{time.strftime('%Y%m%d-%H%M%S')}"


def start(options: RunOptions, spec, config: BPGConfig | None = None) -> Trainer:
    """A new run directory and a fresh trainer (hyperparameters from the spec's side file unless given)."""
    overrides = None
    if config is None:
        config, overrides = load_config(options.spec_path, adapters.resolve_id(options.env_id)[0])
    options.overrides_path = overrides
    run_dir = Path(options.out) / run_name(options.spec_path, options.env_id, options.seed)
    suffix = 1
    while run_dir.exists():  # two runs started within the same second
        suffix += 1
        run_dir = Path(options.out) / (run_name(options.spec_path, options.env_id, options.seed) + f"-{suffix}")
    run_dir.mkdir(parents=True)
    trainer = Trainer(options, config, spec, run_dir)
    (run_dir / "spec.fpl").write_text(spec.source, encoding="utf-8")
    (run_dir / "config.json").write_text(json.dumps(
        {"options": asdict(options), "config": asdict(trainer.config), "leaves": list(spec.leaves)}, indent=2))
    return trainer


def _load_run(run_dir: Path, missing: str):
    """(checkpoint state, RunOptions, Spec, BPGConfig) of a run directory; TrainError `missing` if it has none."""
    import torch
    import fplc

    path = run_dir / CHECKPOINT
    if not path.exists():
        raise TrainError(missing)
    state = torch.load(path, weights_only=False)
    options = RunOptions(**state["options"])
    spec = fplc.loads((run_dir / "spec.fpl").read_text(encoding="utf-8"), name=str(run_dir / "spec.fpl"))
    config = BPGConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in state["config"].items()})
    return state, options, spec, config


def resume(run_dir: str | Path, steps: int | None = None, threads: int | None = None) -> tuple[Trainer, int]:
    """The trainer of `run_dir` as its checkpoint left it; `steps` may extend the run. Returns (trainer, csv bytes)."""
    run_dir = Path(run_dir)
    state, options, spec, config = _load_run(run_dir, f"{run_dir} has no {CHECKPOINT} to resume from")
    if steps is not None:
        options.steps = steps
    if threads is not None:
        options.threads = threads
    trainer = Trainer(options, config, spec, run_dir)
    trainer.load(state)
    return trainer, state["metrics_bytes"]


def install_interrupt(trainer: Trainer):
    """First Ctrl-C: stop after the current step and save; a second one aborts at once."""

    def handler(signum, frame):
        if trainer._stop:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        trainer.request_stop()

    return signal.signal(signal.SIGINT, handler)


# ---------------------------------------------------------------------------------------------- rollout
@dataclass
class EpisodeReport:
    env_return: float
    steps: int
    utility: float
    fulfillment: dict[str, float]


def rollout(run_dir: str | Path, episodes: int = 5, video: str | None = None, seed: int | None = None,
            noise: float = 0.0) -> list[EpisodeReport]:
    """Run a saved policy deterministically; optionally record a video (.mp4 needs imageio-ffmpeg, .gif does not)."""
    run_dir = Path(run_dir)
    state, options, spec, config = _load_run(
        run_dir, f"{run_dir} has no {CHECKPOINT}: is it a run directory of `fplc train`?"
    )
    fns = SpecFunctions(spec, training=None)
    if video:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame renders off-screen; no display needed
    env = adapters.make(adapters.resolve_id(options.env_id)[0], render_mode="rgb_array" if video else None)
    n_objectives = 1 if options.no_fpl else len(spec.leaves)
    agent = Agent(env.obs_dim, env.act_dim, n_objectives, env.action_low, env.action_high, config)
    agent.load_state_dict(state["agent"]["networks"])
    frames = []
    reports = []
    base = 2_000_000 + 1000 * options.seed if seed is None else seed
    for i in range(episodes):
        obs = env.reset(seed=base + i)
        total, r_sum, steps = 0.0, np.zeros(len(spec.leaves)), 0
        while True:
            action = act(agent.actor, obs)
            result = env.step(action * agent.actor.scale.numpy() + agent.actor.bias.numpy())
            if video:
                frames.append(env.render())
            total += result.reward
            r_sum += fns.fulfillments(result.signals)
            steps += 1
            obs = result.obs
            if result.terminated or result.truncated:
                break
        r_mean = r_sum / steps
        reports.append(EpisodeReport(total, steps, fns.utility(r_mean), dict(zip(spec.leaves, map(float, r_mean)))))
    env.close()
    if video:
        write_video(video, frames, fps=int(env.unwrapped.metadata.get("render_fps", 30)))
    return reports


def write_video(path: str, frames: list, fps: int) -> None:
    import imageio.v2 as imageio

    try:
        if path.endswith(".gif"):
            imageio.mimsave(path, frames, duration=1000 / fps, loop=0)
        else:
            imageio.mimsave(path, frames, fps=fps)
    except (ValueError, RuntimeError, ImportError) as error:
        raise TrainError(f"cannot write {path}: {error}. For .mp4 install imageio-ffmpeg "
                         f"(pip install imageio-ffmpeg), or ask for a .gif") from None
