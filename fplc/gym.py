"""FPL rewards for any Gymnasium env, so any RL library (stable-baselines3, CleanRL, ...) can train on a spec.

    import gymnasium as gym
    import numpy as np
    from fplc.gym import FulfillmentWrapper, ScalarizedWrapper

    env = FulfillmentWrapper(gym.make("Pendulum-v1"), "specs/pendulum.fpl")
    obs, info = env.reset(seed=0)
    obs, r, terminated, truncated, info = env.step(np.array([1.0], dtype=np.float32))
    r                          # array([0.7219668, 0.5], dtype=float32): the fulfillments, in spec.leaves order
    info["fulfillments"]       # {'angle': 0.7219668124188472, 'actuation': 0.5}
    info["env_reward"]         # -0.7627553093214321: the env's own reward, untouched

    env = ScalarizedWrapper(gym.make("Pendulum-v1"), "specs/pendulum.fpl")   # reward = u(r) = 0.5105076… here

`FulfillmentWrapper` follows the MO-Gymnasium convention: the reward is an `np.ndarray` (float32) and the
wrapper has a `reward_space` (a Box in [0, 1]^n, also set on `env.unwrapped`, where MO-Gymnasium's own wrappers
look for it), so `mo_gymnasium.wrappers.LinearReward`, `MORecordEpisodeStatistics` and the multi-objective
libraries built on MO-Gymnasium accept it.
`ScalarizedWrapper` is the counterpart of MO-Gymnasium's `LinearReward`: the reward is one float and, as there,
the vector is kept in `info["vector_reward"]`.

**`ScalarizedWrapper` is the per-step scalarisation the paper argues against.** It rewards u(r_t) at every step,
and E[Σ γ^t u(r_t)] is not u of the expected fulfillments: a policy can score well by trading one objective
completely away on some steps for another on others, which u(FQ) — what `fplc train` (BPG) optimises, the
utility of the *discounted fulfillment values* — would not accept. Use it as a baseline, or to try a spec with an
algorithm you already have; use `fplc train` for the paper's method.

Signals come from the trainer's environment adapters (`fplc.runtime.adapters`): the generic `obs[N]` and
`action[M]` for every Box env, and the named signals of the adapted envs (`fplc check SPEC --env ID` lists them).
Each signal is clipped to the range the spec declares before the fulfillments are computed (the range proof
assumed it), with the spec's compiled numpy functions. Episode ends are the adapter's (for the lunar lander, a
lander at rest is truncated rather than terminated).

MO-Gymnasium envs (`pip install 'fplc[mo]'`, see `fplc.mo`) work too: their vector reward provides the signals,
`info["env_reward"]` is the scalar reward of the original Gymnasium env and `info["env_vector_reward"]` the
env's own reward vector.

Wrap the env as `gym.make` returns it, *before* wrappers that change observations or actions (normalisation,
frame stacks, rescaling): the adapter reads the physics of the env it was written for, and the wrapper checks that
the spaces it sees are that env's.

This module imports gymnasium; `import fplc` does not import it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from .spec import Spec

__all__ = ["FulfillmentWrapper", "ScalarizedWrapper"]


def _as_spec(spec: Spec | str | Path) -> Spec:
    if isinstance(spec, Spec):
        return spec
    import fplc

    return fplc.load(spec)


class _SpecRewards:
    """The adapter bound to the user's env, and the spec's compiled signals -> fulfillments -> utility."""

    def __init__(self, env: gym.Env, spec: Spec):
        from .runtime import adapters

        if not spec.computed:
            supplied = ", ".join(n for n, f in spec.fulfillments.items() if f.definition is None)
            raise ValueError(f"{spec.filename}: fulfillments {supplied} have no definition, so an env cannot provide "
                             "them; define each from signals (`fulfillment f = ...`)")
        env_spec = env.spec
        if env_spec is None or not env_spec.id:
            raise ValueError("FulfillmentWrapper needs an env made by gymnasium.make (its env.spec.id names the "
                             "adapter that provides the signals); register custom envs with gymnasium.register")
        # The adapter is made for the same id, then pointed at the user's env: its signal code reads the env it
        # is given (env.unwrapped's physics), and the copy it made only served to build its signal table.
        kwargs = {k: v for k, v in (env_spec.kwargs or {}).items() if k != "render_mode"}  # no second window
        adapter = adapters.make(env_spec.id, **kwargs)
        adapter.env.close()
        if adapter.observation_space != env.observation_space or adapter.action_space != env.action_space:
            raise ValueError(f"{env_spec.id}: the env's spaces differ from the ones {env_spec.id} is made with; wrap the "
                             "env before any wrapper that changes observations or actions")
        bind = getattr(adapter, "bind", None)  # an adapter that must wrap the env itself (fplc.mo) says so
        if bind is not None:
            bind(env)
        else:
            adapter.env = env
        problems = adapters.check_signals_against(spec, adapter.signals, env_spec.id)
        if problems:
            raise ValueError("; ".join(problems))
        self.adapter = adapter
        self.spec = spec
        self.bounds = adapters.spec_signal_bounds(spec)
        self.compiled = spec.compile("numpy")

    def fulfillments(self, signals: dict[str, np.ndarray]) -> np.ndarray:
        inputs = {name: np.clip(signals[name], lo, hi) for name, (lo, hi) in self.bounds.items()}
        return np.asarray(self.compiled.fulfillments(inputs), dtype=np.float64).reshape(-1)

    def utility(self, r: np.ndarray) -> float:
        return float(self.compiled.utility(r))

    def step(self, env: gym.Env, action) -> tuple[Any, np.ndarray, bool, bool, dict, float]:
        result = self.adapter.step(np.asarray(action))
        space = env.observation_space
        obs = np.asarray(result.obs, dtype=space.dtype).reshape(space.shape)
        info = dict(result.info)
        if "vector_reward" in info:  # an MO-Gymnasium env's own vector, kept apart from the fulfillments
            info["env_vector_reward"] = info.pop("vector_reward")
        return obs, self.fulfillments(result.signals), result.terminated, result.truncated, info, result.reward

    def describe(self, r: np.ndarray) -> dict[str, float]:
        return {leaf: float(value) for leaf, value in zip(self.spec.leaves, r)}


class FulfillmentWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reward = the fulfillment vector r ∈ [0, 1]^n of `spec` (float32, in `spec.leaves` order).

    `info["fulfillments"]` has r by leaf name, `info["env_reward"]` the env's own reward. `spec` is a `Spec` or
    the path of an `.fpl` file; every fulfillment must be defined from signals the env's adapter provides.
    """

    def __init__(self, env: gym.Env, spec: Spec | str | Path):
        # Recorded so that env.spec can re-make the wrapped env (gymnasium's check_env and vector envs do).
        gym.utils.RecordConstructorArgs.__init__(self, spec=spec)
        gym.Wrapper.__init__(self, env)
        self._rewards = _SpecRewards(env, _as_spec(spec))
        self.fpl_spec = self._rewards.spec
        self.reward_space = gym.spaces.Box(0.0, 1.0, (len(self.fpl_spec.leaves),), dtype=np.float32)
        self.reward_dim = len(self.fpl_spec.leaves)
        base = env.unwrapped
        if not hasattr(base, "reward_space"):
            # MO-Gymnasium's wrappers (LinearReward, MORecordEpisodeStatistics, ...) read env.unwrapped.reward_space.
            # An MO env keeps its own (that of its vector reward): its wrappers then belong inside this one.
            base.reward_space, base.reward_dim = self.reward_space, self.reward_dim

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._rewards.adapter.on_reset()
        return obs, info

    def step(self, action):
        obs, r, terminated, truncated, info, env_reward = self._rewards.step(self.env, action)
        info = {**info, "fulfillments": self._rewards.describe(r), "env_reward": env_reward}
        return obs, r.astype(np.float32), terminated, truncated, info


class ScalarizedWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reward = u(r_t), the spec's utility of this step's fulfillments — the per-step scalarisation (a baseline).

    `info["vector_reward"]` is r (MO-Gymnasium's `LinearReward` key), `info["fulfillments"]` r by leaf name and
    `info["env_reward"]` the env's own reward. See the module docstring for why this is not what BPG optimises.
    """

    def __init__(self, env: gym.Env, spec: Spec | str | Path):
        # Recorded so that env.spec can re-make the wrapped env (gymnasium's check_env and vector envs do).
        gym.utils.RecordConstructorArgs.__init__(self, spec=spec)
        gym.Wrapper.__init__(self, env)
        self._rewards = _SpecRewards(env, _as_spec(spec))
        self.fpl_spec = self._rewards.spec

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._rewards.adapter.on_reset()
        return obs, info

    def step(self, action) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, r, terminated, truncated, info, env_reward = self._rewards.step(self.env, action)
        info = {**info, "vector_reward": r.astype(np.float32), "fulfillments": self._rewards.describe(r),
                "env_reward": env_reward}
        return obs, self._rewards.utility(r), terminated, truncated, info
