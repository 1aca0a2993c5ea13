"""The learner interface: everything the training loop (`fplc.runtime.train`) needs from an algorithm.

A learner owns its networks, optimisers, exploration noise and hyperparameters (one config dataclass), and
nothing else: the loop collects experience, keeps the replay buffer, samples batches, evaluates, logs and
checkpoints, for any learner, and knows nothing about any of them. Adding an algorithm is one file that defines
a config dataclass (a `LoopConfig` subclass) and a `Learner` subclass, plus its line in `ALGOS` below.

Conventions every learner follows:

* Actions are in [-1, 1]^m (what the replay buffer and the critic see); `Problem.action_low/high` give the env's
  box, which the loop maps to (`to_env`). A learner's policy network carries the same mapping for export.
* `update(batch)` takes one replay batch of float32 tensors — `obs`, `action`, `reward` (batch, n), `next_obs`,
  `terminated` (batch, 1), `fv` (batch, n: the observed discounted fulfillment FV_obs, see `fplc.runtime.replay`)
  — and returns float metrics (namespaced as the CSV columns: `loss/critic`, `loss/actor`, `utility`, ...; a
  per-objective metric is a list).
* `state_dict()` holds tensors and plain Python data only (dicts, lists, numbers, strings), so that checkpoints
  load with `torch.load(weights_only=True)`: nothing in a checkpoint can run code.
* Every random number a learner draws comes from its own `torch.Generator` (seeded from `Problem.seed`, saved in
  its state), so a resumed run continues exactly.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, fields
from typing import Any, Callable, ClassVar

import numpy as np

# --algo value -> module defining `Config` and `Learner`. The default comes first.
ALGOS: dict[str, str] = {
    "bpg": "fplc.runtime.bpg",
    "fpl-td3": "fplc.runtime.fpl_td3",
    "fpl-sac": "fplc.runtime.fpl_sac",
    "fpl-crossq": "fplc.runtime.fpl_crossq",
}
DEFAULT_ALGO = "bpg"


@dataclass
class LoopConfig:
    """The hyperparameters the loop reads; every learner's config dataclass extends this one."""

    gamma: float = 0.99  # discount factor γ (also FV_obs's, in the replay buffer)
    batch_size: int = 100  # transitions per gradient step
    buffer_size: int = 100_000  # replay capacity (transitions)
    learning_starts: int = 1000  # uniformly random actions before the first update
    updates_per_step: int = 1  # gradient steps per env step once learning has started
    eval_episodes: int = 10  # deterministic episodes per evaluation

    @classmethod
    def from_dict(cls, values: dict) -> "LoopConfig":
        """Build from a TOML table or `--set` values: unknown keys and values of the wrong type are errors that
        name the key (ValueError)."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"unknown hyperparameter(s) {', '.join(unknown)} for this learner; "
                             f"known: {', '.join(known)}")
        converted = {name: _convert(name, getattr(cls(), name), value) for name, value in values.items()}
        config = cls(**converted)
        config.validate()
        return config

    def validate(self) -> None:
        """Raise ValueError naming the first hyperparameter out of its range. Subclasses extend it."""
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {self.gamma}")
        for name in ("batch_size", "buffer_size", "updates_per_step", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be ≥ 0, got {self.learning_starts}")

    def to_dict(self) -> dict:
        """Plain data (tuples as lists) for config.json and checkpoints."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}


def _convert(name: str, default: Any, value: Any) -> Any:
    """`value` as the type of the field's default, or a ValueError that names the key and the expected type."""
    def bad(kind: str) -> ValueError:
        return ValueError(f"{name} must be {kind}, got {value!r}")

    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise bad("true or false")
    if isinstance(default, tuple):
        if isinstance(value, str):
            value = [v for v in value.replace("(", "").replace(")", "").replace("[", "").replace("]", "").split(",")
                     if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise bad("a list of integers")
        try:
            items = tuple(_convert(name, 0, v) for v in value)
        except ValueError:
            raise bad("a list of integers") from None
        if any(v < 1 for v in items):
            raise bad("a list of positive integers")
        return items
    if isinstance(default, int):
        if isinstance(value, str):
            try:
                value = float(value.replace("_", "")) if any(c in value for c in ".eE") else int(value)
            except ValueError:
                raise bad("an integer") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("an integer")
        if isinstance(value, float) and not value.is_integer():
            raise bad("an integer")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise bad("a number") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise bad("a finite number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad("a string")
        return value
    raise bad(type(default).__name__)  # pragma: no cover - every config field has one of the types above


@dataclass(frozen=True)
class Problem:
    """What a learner is built for: the env's shapes and action box, the objectives and how to compose them."""

    obs_dim: int
    act_dim: int
    n_objectives: int
    action_low: np.ndarray
    action_high: np.ndarray
    utility: Callable  # torch (batch, n) -> (batch,): the spec's utility, or the single Q-value with --no-fpl
    no_fpl: bool  # True: the one objective is the env's scalar reward (not a fulfillment; unbounded)
    seed: int


class Learner:
    """Base class of the learners; the methods below are the whole interface the loop uses."""

    algo: ClassVar[str]  # the --algo value
    # Scalar metrics of this learner's own, beyond the loop's fixed columns (loss/critic, utility, ...): the loop
    # gives each a column of metrics.csv (and a TensorBoard tag), filled from `update`'s metrics.
    extra_metrics: ClassVar[tuple[str, ...]] = ()
    config: LoopConfig

    def explore(self, obs: np.ndarray) -> np.ndarray:
        """The action to take in training for one observation, in [-1, 1]^m (exploration included)."""
        raise NotImplementedError

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic policy's action for one observation, in [-1, 1]^m (evaluation, rollout)."""
        raise NotImplementedError

    def update(self, batch: dict) -> dict:
        """One learning step on a replay batch; float metrics (lists for per-objective ones)."""
        raise NotImplementedError

    def policy(self):
        """The deterministic policy as an `nn.Module` obs -> action in the env's units (export, load_policy).
        It may be a snapshot of the current weights: call it again after further updates."""
        raise NotImplementedError

    def state_dict(self) -> dict:
        """Everything needed to continue exactly: weights, optimisers, generators, counters (tensors and plain
        data only)."""
        raise NotImplementedError

    def load_state_dict(self, state: dict) -> None:
        raise NotImplementedError

    def parameters(self):
        """Every tensor of the learner's networks (tests compare them bit for bit)."""
        raise NotImplementedError


def learner_module(algo: str):
    """The module of `--algo algo`; ValueError listing the known ones for an unknown name."""
    if algo not in ALGOS:
        raise ValueError(f"unknown --algo {algo!r}; known: {', '.join(ALGOS)}")
    return importlib.import_module(ALGOS[algo])


def config_class(algo: str) -> type[LoopConfig]:
    return learner_module(algo).Config


def make_learner(algo: str, problem: Problem, config: LoopConfig) -> Learner:
    return learner_module(algo).Learner(problem, config)
