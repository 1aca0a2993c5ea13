"""FV_obs (hand-computed, with and without truncation) and the replay buffer's pending/ready bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from fplc.runtime.replay import ReplayBuffer, observed_values

REWARDS = np.array([[1.0, 0.0], [0.5, 1.0], [0.0, 1.0]])


def test_observed_values_terminated_by_hand():
    # γ = 0.5: FV_2 = 0.5·r_2; FV_1 = 0.5·r_1 + 0.5·FV_2; FV_0 = 0.5·r_0 + 0.5·FV_1.
    values = observed_values(REWARDS, gamma=0.5, truncated=False)
    np.testing.assert_allclose(values, [[0.625, 0.375], [0.25, 0.75], [0.0, 0.5]])


def test_observed_values_truncated_by_hand():
    # The last fulfillment r_2 = (0, 1) persists: tail G_3 = r_2, so FV_2 = 0.5·r_2 + 0.5·r_2 = r_2.
    values = observed_values(REWARDS, gamma=0.5, truncated=True)
    np.testing.assert_allclose(values, [[0.625, 0.5], [0.25, 1.0], [0.0, 1.0]])


def test_observed_values_match_the_papers_closed_form():
    rng = np.random.default_rng(0)
    rewards = rng.uniform(size=(7, 3))
    gamma = 0.9
    for truncated in (False, True):
        values = observed_values(rewards, gamma, truncated)
        for t in range(len(rewards)):
            rest = rewards[t:]
            m = len(rest)
            want = (1 - gamma) * sum(gamma**k * rest[k] for k in range(m)) + truncated * gamma**m * rewards[-1]
            np.testing.assert_allclose(values[t], want, rtol=1e-12)


def test_a_constant_fulfillment_truncated_is_its_own_value():
    values = observed_values(np.full((50, 1), 0.3), gamma=0.99, truncated=True)
    np.testing.assert_allclose(values, 0.3, rtol=1e-12)


def _fill(buffer, rewards, terminated_last):
    for i, r in enumerate(rewards):
        last = i == len(rewards) - 1
        buffer.add(np.full(2, i), np.zeros(1), r, np.full(2, i + 1), terminated_last and last)


def test_pending_steps_are_not_sampled_until_their_episode_ends():
    buffer = ReplayBuffer(capacity=10, obs_dim=2, act_dim=1, n_objectives=2, gamma=0.5)
    _fill(buffer, REWARDS, terminated_last=False)
    assert buffer.ready == 0 and buffer.pending == 3
    buffer.end_episode(truncated=True)
    assert buffer.ready == 3
    np.testing.assert_allclose(buffer.fv[:3], observed_values(REWARDS, 0.5, True))
    _fill(buffer, REWARDS[:2], terminated_last=False)  # a second episode in progress
    rng = np.random.default_rng(1)
    idx = buffer.sample_indices(1000, rng)
    assert set(idx.tolist()) == {0, 1, 2}


def test_ring_wraps_and_samples_only_completed_steps():
    buffer = ReplayBuffer(capacity=5, obs_dim=2, act_dim=1, n_objectives=2, gamma=0.5)
    _fill(buffer, REWARDS, terminated_last=True)
    buffer.end_episode(truncated=False)
    _fill(buffer, REWARDS, terminated_last=False)  # overwrites slot 0, lands in 3, 4, 0
    assert buffer.size == 5 and buffer.pending == 3 and buffer.ready == 2
    assert set(buffer.sample_indices(500, np.random.default_rng(2)).tolist()) == {1, 2}
    buffer.end_episode(truncated=True)
    np.testing.assert_allclose(buffer.fv[[3, 4, 0]], observed_values(REWARDS, 0.5, True), rtol=1e-6)
    assert set(buffer.sample_indices(500, np.random.default_rng(3)).tolist()) == {0, 1, 2, 3, 4}


def test_terminated_flag_and_sample_fields():
    buffer = ReplayBuffer(capacity=8, obs_dim=2, act_dim=1, n_objectives=2, gamma=0.5)
    _fill(buffer, REWARDS, terminated_last=True)
    buffer.end_episode(truncated=False)
    batch = buffer.sample(64, np.random.default_rng(0))
    assert set(batch) == set(ReplayBuffer.FIELDS)
    last = batch["obs"][:, 0] == 2
    assert np.all(batch["terminated"][last] == 1) and np.all(batch["terminated"][~last] == 0)
    np.testing.assert_array_equal(batch["next_obs"], batch["obs"] + 1)


def test_state_dict_round_trip():
    buffer = ReplayBuffer(capacity=6, obs_dim=2, act_dim=1, n_objectives=2, gamma=0.5)
    _fill(buffer, REWARDS, terminated_last=True)
    buffer.end_episode(truncated=False)
    _fill(buffer, REWARDS[:1], terminated_last=False)
    copy = ReplayBuffer(capacity=6, obs_dim=2, act_dim=1, n_objectives=2, gamma=0.5)
    copy.load_state_dict(buffer.state_dict())
    for name in ReplayBuffer.FIELDS:
        np.testing.assert_array_equal(getattr(copy, name), getattr(buffer, name))
    assert (copy.ptr, copy.size, copy.pending) == (buffer.ptr, buffer.size, buffer.pending)
    with pytest.raises(ValueError, match="holds 6"):
        ReplayBuffer(capacity=7, obs_dim=2, act_dim=1, n_objectives=2, gamma=0.5).load_state_dict(buffer.state_dict())
