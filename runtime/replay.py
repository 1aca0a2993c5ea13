"""Replay buffer for BPG: transitions with their fulfillment vector and the observed fulfillment value FV_obs.

FV_obs of a step is only known when its episode ends, so the steps of the episode in progress are *pending*: they
are stored (in order, in the ring) but not sampled until `end_episode` has written their FV_obs. Sampling draws
uniformly from the completed steps.

For the step t of an episode whose last stored step is T (rewards r_t … r_T):

    FV_obs_t = (1 − γ) Σ_{k=0}^{T−t} γ^k r_{t+k}  +  truncated · γ^{T−t+1} r_T

i.e. the paper's observed discounted fulfillment, where a truncated episode's last fulfillment is assumed to
persist forever ((1 − γ) Σ_k γ^k r_T = r_T); a terminated episode has no tail. It is computed backwards with
G_{T+1} = truncated · r_T and G_t = (1 − γ) r_t + γ G_{t+1}.
"""

from __future__ import annotations

import numpy as np


def observed_values(rewards: np.ndarray, gamma: float, truncated: bool) -> np.ndarray:
    """FV_obs for every step of one episode, `rewards` of shape (T, n) in step order."""
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.empty_like(rewards)
    g = rewards[-1].copy() if truncated else np.zeros(rewards.shape[1:])
    for t in range(len(rewards) - 1, -1, -1):
        g = (1.0 - gamma) * rewards[t] + gamma * g
        values[t] = g
    return values


class ReplayBuffer:
    """A ring of `capacity` transitions (obs, action in [-1, 1], r ∈ R^n, next_obs, terminated, fv)."""

    FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "fv")

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, n_objectives: int, gamma: float):
        self.capacity = int(capacity)
        self.gamma = float(gamma)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros((capacity, n_objectives), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.terminated = np.zeros((capacity, 1), np.float32)
        self.fv = np.zeros((capacity, n_objectives), np.float32)
        self.ptr = 0  # where the next transition goes
        self.size = 0  # stored transitions, pending included
        self.pending = 0  # transitions of the episode in progress (the `pending` most recent ones)

    @property
    def ready(self) -> int:
        """How many transitions can be sampled (their episode has ended)."""
        return self.size - self.pending

    def add(self, obs, action, reward, next_obs, terminated: bool) -> None:
        i = self.ptr
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = float(terminated)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        # An episode longer than the ring overwrites its own first steps; FV_obs of the kept ones is still exact
        # because it depends only on later rewards.
        self.pending = min(self.pending + 1, self.capacity)

    def end_episode(self, truncated: bool) -> None:
        """Write FV_obs for the pending steps and make them sampleable."""
        if self.pending == 0:
            return
        idx = (self.ptr - self.pending + np.arange(self.pending)) % self.capacity
        self.fv[idx] = observed_values(self.reward[idx], self.gamma, truncated)
        self.pending = 0

    def sample_indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        # The completed steps are the `ready` ones just before the pending run, going back from it.
        back = rng.integers(0, self.ready, size=batch_size)
        return (self.ptr - self.pending - 1 - back) % self.capacity

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = self.sample_indices(batch_size, rng)
        return {name: getattr(self, name)[idx] for name in self.FIELDS}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        # Only the filled part: a checkpoint early in training stays small.
        n = self.size
        state = {name: getattr(self, name)[:n].copy() for name in self.FIELDS}
        state.update(capacity=self.capacity, gamma=self.gamma, ptr=self.ptr, size=self.size, pending=self.pending)
        return state

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"checkpoint buffer holds {state['capacity']} transitions, this one {self.capacity}")
        n = state["size"]
        for name in self.FIELDS:
            getattr(self, name)[:n] = state[name]
        self.ptr, self.size, self.pending = state["ptr"], state["size"], state["pending"]
