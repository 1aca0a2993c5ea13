"""Baselines as sweep trials: `learner = "sb3:sac"` (td3, ddpg from Stable-Baselines3; tqc, crossq from
sb3-contrib) with the sweep's `[hyperparameters]` as the algorithm's keyword arguments.

Besides the algorithm's own arguments (`learning_rate`, `batch_size`, `policy_kwargs = {net_arch = [400, 300]}`,
...), a trial takes

    noise_std      Gaussian action noise (std in SB3's [-1, 1] action scale), for ddpg and td3
    eval_episodes  deterministic episodes per evaluation (default 10)
    learning_rate = ["lin", lr0, n]   the RL Zoo's `lin_<lr0>` over ITS training length n: lr0 * (1 - t/n)

Evaluation, every `eval_every` steps and at the end (before that step's gradient update, as the legacy
benchmark harness did), `eval_episodes` deterministic episodes with the seeds 1_000_000 + 1000 * seed + i scored
by the env's own return: with the sweep's `evaluator = "trainer"` (the default) one episode after another on a
separate `gymnasium.make(env)` (`evaluate` below), with `evaluator = "gymnasium"` the benchmark's batched
evaluator (`fplc.sweep.evaluation.evaluate`). The run directory
(`<trial>/sb3-<algo>-<env>-<seed>/`) holds config.json and a metrics.csv of `eval` rows in the trainer's column
names (step, time_s, eval/return, eval/return_std), so `fplc sweep report` and `fplc plot` read it like any run,
and model.zip at the end (SB3's own format, for SB3 users; never read back here).

Checkpoints (`checkpoint.json` and the two files it names) hold everything that decides the rest of the run:
the policy's and optimisers' state dicts and the entropy coefficient (`checkpoint-<step>.pt`, a torch file of
tensors, read with `torch.load(weights_only=True)`), the replay buffer's filled rows and the last observation
(`checkpoint-<step>.npz`, read with `np.load(allow_pickle=False)`), and the counters and random generators —
numpy's global, Python's, torch's, the action space's, the env's — in the JSON. Nothing in them is pickled, and
SB3's `save`/`load` and `save_replay_buffer` (cloudpickle) are not used. The JSON is written last, atomically: it
names the files of the checkpoint it describes, so a kill at any moment leaves the previous checkpoint whole.

A checkpoint is taken between two env steps, after the previous step's gradient updates, at the first episode
end after each evaluation, each `checkpoint_every` steps and each minute: at an episode end the env's state is
its random generator before the reset that began the next episode, so any Gymnasium env is restored exactly
(the reset is replayed, and its observation checked against the saved one). A trial stopped in the middle of an
episode (Ctrl-C, a kill) resumes from its last checkpoint; training after it is done again. Resumed, a trial
continues exactly as an uninterrupted run would (tests/test_sweep_baseline_resume.py, for each of the five
algorithms: the same evaluations, to the last bit, on one machine).
"""

from __future__ import annotations

import csv
import inspect
import json
import time
from pathlib import Path
from typing import Callable

from ..files import atomic_save, atomic_write
from .config import SB3_PREFIX, Trial

EXTRA_KEYS = ("noise_std", "eval_episodes")
COLUMNS = ["phase", "step", "time_s", "eval/return", "eval/return_std"]


def algorithm_class(name: str):
    """The SB3 / sb3-contrib class of `sb3:<name>`."""
    name = name.removeprefix(SB3_PREFIX)
    if name in ("sac", "td3", "ddpg"):
        import stable_baselines3

        return getattr(stable_baselines3, name.upper())
    import sb3_contrib

    return {"tqc": sb3_contrib.TQC, "crossq": sb3_contrib.CrossQ}[name]


def check_hyperparameters(learner: str, hyperparameters: dict) -> list[str]:
    """Problems with a baseline's hyperparameters (names the class does not take, a bad schedule)."""
    try:
        cls = algorithm_class(learner)
    except ImportError as error:
        return [f"{learner} needs stable-baselines3 and sb3-contrib (pip install 'fplc[bench]'): {error}"]
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env"}
    problems = []
    for key, value in hyperparameters.items():
        if key not in accepted and key not in EXTRA_KEYS:
            problems.append(f"{learner} takes no hyperparameter `{key}`; it takes "
                            f"{', '.join(sorted(accepted | set(EXTRA_KEYS)))}")
        if key == "learning_rate" and isinstance(value, list) and \
                not (len(value) == 3 and value[0] == "lin" and all(isinstance(v, (int, float)) for v in value[1:])):
            problems.append(f"{learner}: learning_rate is a number or [\"lin\", lr0, steps], got {value!r}")
        if key == "noise_std" and learner.removeprefix(SB3_PREFIX) not in ("ddpg", "td3"):
            problems.append(f"{learner}: noise_std is for sb3:ddpg and sb3:td3 (SAC-type learners explore by "
                            f"their entropy)")
    return problems


def make_model(trial: Trial, env):
    """The model with the trial's hyperparameters."""
    import numpy as np

    params = {k: v for k, v in trial.hyperparameters.items() if k not in EXTRA_KEYS}
    lr = params.get("learning_rate")
    if isinstance(lr, list):
        _, lr0, n = lr
        steps = trial.steps
        # SB3 passes progress_remaining = 1 - t/steps; the zoo's schedule is lr0 * (1 - t/n).
        params["learning_rate"] = lambda remaining: lr0 * (1.0 - (1.0 - remaining) * steps / n)
    if "noise_std" in trial.hyperparameters:
        from stable_baselines3.common.noise import NormalActionNoise

        n_act = env.action_space.shape[0]
        std = float(trial.hyperparameters["noise_std"])
        params["action_noise"] = NormalActionNoise(mean=np.zeros(n_act), sigma=std * np.ones(n_act))
    cls = algorithm_class(trial.learner)
    model = cls("MlpPolicy", env, seed=trial.seed, device="cpu", verbose=0, **params)
    silence_logger(model)  # the trial keeps its own metrics.csv
    return model


def silence_logger(model) -> None:
    """Give an SB3 model a logger that records but writes nothing. Without a logger of the caller's, every
    `learn()` makes an empty folder tempdir/SB3-<date> (stable_baselines3.common.logger.configure), never removed."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


def evaluate(model, env_id: str, seed: int, episodes: int) -> list[float]:
    """Env returns of the deterministic policy, one episode per fixed seed (the trainer's evaluation seeds)."""
    import gymnasium as gym

    from .evaluation import eval_seeds

    env = gym.make(env_id)
    try:
        returns = []
        for episode_seed in eval_seeds(seed, episodes):
            obs, _ = env.reset(seed=episode_seed)
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        return returns
    finally:
        env.close()


class _RngAtReset:
    """Wraps the training env (a `gymnasium.Wrapper`, built lazily so that this module imports no gymnasium) to
    keep its random generator's state from just before each unseeded reset: at an episode end that is all of
    the env's state a checkpoint needs."""

    @staticmethod
    def wrap(env):
        import copy

        import gymnasium as gym

        class RngAtReset(gym.Wrapper):
            rng_before_reset = None

            def reset(self, *, seed=None, options=None):
                if seed is None:
                    self.rng_before_reset = copy.deepcopy(self.unwrapped.np_random.bit_generator.state)
                return super().reset(seed=seed, options=options)

        return RngAtReset(env)


CHECKPOINT_FILE = "checkpoint.json"
CHECKPOINT_FORMAT = 1
_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
_TORCH_VARIABLES = ("log_ent_coef",)  # SAC, TQC, CrossQ with ent_coef="auto"; its optimiser is a state dict


def _plain(value):
    """numpy scalars and tuples -> JSON."""
    import numpy as np

    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_checkpoint(model, run_dir: Path, wrapper, extra: dict) -> Path:
    """Write the model's checkpoint at its current step (see the module's docstring); returns checkpoint.json."""
    import io
    import random

    import numpy as np
    import torch

    step = int(model.num_timesteps)
    tensors = {"parameters": model.get_parameters(), "torch_rng": torch.get_rng_state(),
               "variables": {name: getattr(model, name).detach().clone() for name in _TORCH_VARIABLES
                             if isinstance(getattr(model, name, None), torch.Tensor)}}
    buffer = model.replay_buffer
    n = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:n] for name in _BUFFER_FIELDS if getattr(buffer, name, None) is not None}
    arrays["last_obs"] = np.asarray(model._last_obs)
    arrays["last_episode_starts"] = np.asarray(model._last_episode_starts)
    if model._last_original_obs is not None:
        arrays["last_original_obs"] = np.asarray(model._last_original_obs)
    model_file, arrays_file = f"checkpoint-{step}.pt", f"checkpoint-{step}.npz"
    atomic_save(run_dir / model_file, lambda handle: torch.save(tensors, handle))

    def write_arrays(handle):
        data = io.BytesIO()
        np.savez(data, **arrays)
        handle.write(data.getvalue())

    atomic_save(run_dir / arrays_file, write_arrays)
    numpy_rng = np.random.get_state()
    state = {
        "fplc_sb3_checkpoint": CHECKPOINT_FORMAT, "step": step, "model": model_file, "arrays": arrays_file,
        "n_updates": int(model._n_updates), "episode_num": int(model._episode_num),
        "progress_remaining": float(model._current_progress_remaining),
        "buffer": {"pos": int(buffer.pos), "full": bool(buffer.full), "rows": int(n)},
        "numpy_rng": {"kind": numpy_rng[0], "keys": numpy_rng[1].tolist(), "pos": int(numpy_rng[2]),
                      "has_gauss": int(numpy_rng[3]), "cached_gaussian": float(numpy_rng[4])},
        "python_rng": _plain(random.getstate()),
        "action_space_rng": _plain(model.action_space.np_random.bit_generator.state),
        "env_rng_before_reset": _plain(wrapper.rng_before_reset),
        **extra,
    }
    path = run_dir / CHECKPOINT_FILE
    atomic_write(path, json.dumps(state))
    for old in list(run_dir.glob("checkpoint-*.pt")) + list(run_dir.glob("checkpoint-*.npz")):
        if old.name not in (model_file, arrays_file):
            old.unlink(missing_ok=True)
    return path


def read_checkpoint(run_dir: Path) -> dict | None:
    """checkpoint.json of a baseline's run directory, None when there is none; `ValueError` when it is damaged."""
    path = Path(run_dir) / CHECKPOINT_FILE
    if not path.is_file():
        return None
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: damaged checkpoint ({error}); delete the trial's folder to rerun it from step "
                         f"0") from None
    if not isinstance(state, dict) or state.get("fplc_sb3_checkpoint") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a baseline checkpoint of this fplc (format "
                         f"{state.get('fplc_sb3_checkpoint') if isinstance(state, dict) else '?'}); delete the "
                         f"trial's folder to rerun it from step 0")
    return state


def load_checkpoint(model, run_dir: Path, state: dict) -> None:
    """Put the model (freshly made with the trial's settings and env) where `save_checkpoint` left it. The env is
    reset to the episode the checkpoint's step began: its generator restored, the reset replayed."""
    import random

    import numpy as np
    import torch

    tensors = torch.load(run_dir / state["model"], weights_only=True)
    model.set_parameters(tensors["parameters"], exact_match=True)
    for name, value in tensors["variables"].items():
        with torch.no_grad():
            getattr(model, name).copy_(value)  # in place: its optimiser holds this very tensor
    with np.load(run_dir / state["arrays"], allow_pickle=False) as arrays:
        buffer = model.replay_buffer
        rows = state["buffer"]["rows"]
        for name in _BUFFER_FIELDS:
            target = getattr(buffer, name, None)
            if target is None:
                continue
            saved = arrays[name]
            if saved.shape[0] != rows or saved.shape[1:] != target.shape[1:] or rows > target.shape[0]:
                raise ValueError(f"{run_dir / state['arrays']}: {name} has shape {saved.shape}, the replay buffer "
                                 f"{target.shape} (was the buffer size changed?)")
            target[:rows] = saved
        buffer.pos, buffer.full = state["buffer"]["pos"], state["buffer"]["full"]
        last_obs = arrays["last_obs"]
        model._last_episode_starts = arrays["last_episode_starts"]
        model._last_original_obs = arrays["last_original_obs"] if "last_original_obs" in arrays else None
    model.num_timesteps = state["step"]
    model._n_updates, model._episode_num = state["n_updates"], state["episode_num"]
    model._current_progress_remaining = state["progress_remaining"]
    # The env: its first (seeded) reset, as SB3 would make it, then the reset that began the current episode.
    vec_env = model.get_env()
    vec_env.reset()
    env = vec_env.envs[0]
    if state["env_rng_before_reset"] is not None:
        env.unwrapped.np_random.bit_generator.state = state["env_rng_before_reset"]
        obs, _ = env.reset()
        if not np.array_equal(np.asarray(obs, dtype=last_obs.dtype).reshape(last_obs.shape), last_obs):
            print("warning: the env's reset did not give the checkpoint's observation; the run goes on from the "
                  "env's new episode (not bit for bit)")
            last_obs = np.asarray(obs, dtype=last_obs.dtype).reshape(last_obs.shape)
    model._last_obs = last_obs
    rng = state["numpy_rng"]
    np.random.set_state((rng["kind"], np.asarray(rng["keys"], dtype=np.uint32), rng["pos"], rng["has_gauss"],
                         rng["cached_gaussian"]))
    version, internal, gauss = state["python_rng"]
    random.setstate((version, tuple(internal), gauss))
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    torch.set_rng_state(tensors["torch_rng"])


def _keep_rows(metrics: Path, step: int) -> None:
    """metrics.csv without the rows after `step` (made again by the resumed run)."""
    if not metrics.is_file():
        return
    lines = metrics.read_text(encoding="utf-8").splitlines(keepends=True)
    kept = lines[:1] + [line for line in lines[1:] if int(float(line.split(",")[1])) <= step]
    atomic_write(metrics, "".join(kept))


def train(trial: Trial, trial_dir: Path, on_eval: Callable[..., bool], state: dict,
          stop: Callable[[], bool] = lambda: False, record=None, resume: bool = False) -> tuple[str, Path]:
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from . import evaluation

    torch.set_num_threads(1)
    algo = trial.learner.removeprefix(SB3_PREFIX)
    run_dir = Path(trial_dir) / f"sb3-{algo}-{trial.env}-{trial.seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    state["run_dir"] = str(run_dir)
    episodes = int(trial.hyperparameters.get("eval_episodes", 10))
    atomic_write(run_dir / "config.json", json.dumps({
        "options": {"env_id": trial.env, "steps": trial.steps, "seed": trial.seed, "eval_every": trial.eval_every},
        "algo": trial.learner, "config": trial.hyperparameters}, indent=2))
    wrapper = _RngAtReset.wrap(gym.make(trial.env))
    model = make_model(trial, wrapper)
    wrapper = model.get_env().envs[0]  # SB3's Monitor around our wrapper
    while not hasattr(wrapper, "rng_before_reset"):
        if not hasattr(wrapper, "env"):
            raise RuntimeError(f"{trial.learner}: SB3 did not keep the training env's wrappers; cannot checkpoint")
        wrapper = wrapper.env
    checkpoint = read_checkpoint(run_dir) if resume else None
    metrics = run_dir / "metrics.csv"
    if checkpoint is not None:
        load_checkpoint(model, run_dir, checkpoint)
        print(f"resuming {run_dir} at step {model.num_timesteps} of {trial.steps}")
        _keep_rows(metrics, model.num_timesteps)
        if record is not None:
            record.resumed_at(model.num_timesteps)
    else:
        metrics.unlink(missing_ok=True)
        if record is not None:
            record.restart()
    if record is not None:
        record.data["config"] = {"algo": trial.learner, "hyperparameters": dict(trial.hyperparameters)}
    seeds = evaluation.eval_seeds(trial.seed, episodes)
    started = time.perf_counter() - float((checkpoint or {}).get("time_s", 0.0))
    fresh = not metrics.is_file()
    with open(metrics, "a", encoding="utf-8", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS, lineterminator="\r\n")
        if fresh:
            writer.writeheader()
            handle.flush()

        def record_eval(step: int) -> bool:
            t0 = time.perf_counter()
            row = None
            if trial.evaluator == "gymnasium":
                components: dict = {}
                returns = evaluation.evaluate(lambda obs: model.predict(obs, deterministic=True)[0], trial.env,
                                              seeds, components)
                row = evaluation.row(step, returns, components)
            else:
                returns = evaluate(model, trial.env, trial.seed, episodes)
            seconds = time.perf_counter() - t0
            values = {"eval/return": float(np.mean(returns)), "eval/return_std": float(np.std(returns))}
            writer.writerow({"phase": "eval", "step": step, "time_s": f"{time.perf_counter() - started:.3f}",
                             **{k: f"{v:.6g}" for k, v in values.items()}})
            handle.flush()
            return on_eval(step, values, row, seconds)

        every = trial.eval_every
        checkpoint_every = trial.checkpoint_every

        class Hook(BaseCallback):
            """Evaluates at exact step counts and at the budget's end (in `_on_step`, before the step's transition
            is stored and trained on, as the legacy benchmark harness did) and checkpoints between steps at
            episode ends."""

            def _on_training_start(self) -> None:
                self.halted = False
                self.episode_ended = False
                self.last_checkpoint = (model.num_timesteps, time.monotonic())
                self.due = False

            def _on_step(self) -> bool:
                n = self.num_timesteps
                self.episode_ended = bool(self.locals["dones"][0])
                if (every and n % every == 0) or n == trial.steps:
                    self.due = True  # a checkpoint at every evaluation, as the fplc trainer's
                    if not record_eval(n):
                        self.halted = True
                        return False  # stopped at the threshold
                steps, since = self.last_checkpoint
                if (checkpoint_every and n - steps >= checkpoint_every) or time.monotonic() - since >= 60.0:
                    self.due = True
                if stop():
                    self.halted = True
                    return False  # the last checkpoint stands
                return True

            def _checkpoint(self) -> None:
                save_checkpoint(model, run_dir, wrapper, {"time_s": time.perf_counter() - started})
                self.last_checkpoint = (model.num_timesteps, time.monotonic())
                self.due = False

            def _on_rollout_start(self) -> None:  # between steps: the last one stored and trained on
                if self.due and self.episode_ended:
                    self._checkpoint()

            def _on_training_end(self) -> None:
                if not self.halted and self.episode_ended:  # the budget's end: a longer budget continues here
                    self._checkpoint()

        remaining = trial.steps - model.num_timesteps
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=Hook(), progress_bar=False,
                        reset_num_timesteps=checkpoint is None)
        if stop():
            last = read_checkpoint(run_dir)
            state["step"] = last["step"] if last is not None else 0  # where --resume continues
            return "interrupted", run_dir
        if state.get("stopped_at") is None and (state.get("last_eval") or {}).get("step") != trial.steps:
            record_eval(trial.steps)  # resumed from a checkpoint at the budget's end, made before this record
    model.save(str(run_dir / "model.zip"))
    model.get_env().close()
    state["step"] = trial.steps
    return "done", run_dir
