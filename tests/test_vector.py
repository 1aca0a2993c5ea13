"""fplc.gym under vector envs and stable-baselines3: batched rewards equal the single-env wrappers' step by step."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.gym import (FulfillmentWrapper, ScalarizedWrapper, SignalWrapper, VectorFulfillmentWrapper,  # noqa: E402
                      VectorScalarizedWrapper, make_vec)

PENDULUM = "specs/pendulum.fpl"
N = 3
EPISODE = 4  # short episodes, so that every run crosses several autoresets

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*(different from the unwrapped|symmetric and normalized|precision lowered).*:UserWarning")


def reference(n_steps: int, scalarize: bool, seed: int = 0, same_step: bool = False):
    """Per-env rewards from the single-env wrappers, stepping as a NEXT_STEP vector env does (a reset step after
    each episode's end, with reward 0), or as a SAME_STEP one (the reset right after the last step)."""
    cls = ScalarizedWrapper if scalarize else FulfillmentWrapper
    envs = [cls(gym.make("Pendulum-v1", max_episode_steps=EPISODE), PENDULUM) for _ in range(N)]
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    actions = np.random.default_rng(seed).uniform(-2, 2, (n_steps, N, 1)).astype(np.float32)
    done = [False] * N
    rewards = []
    for step in actions:
        row = []
        for i, env in enumerate(envs):
            if done[i]:
                env.reset()
                done[i] = False
                row.append(0.0 if scalarize else np.zeros(2, dtype=np.float32))
                continue
            _, r, terminated, truncated, _ = env.step(step[i])
            done[i] = terminated or truncated
            if same_step and done[i]:
                env.reset()
                done[i] = False
            row.append(r)
        rewards.append(np.array(row, dtype=np.float64))
    return actions, np.array(rewards)


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("scalarize", [False, True])
def test_make_vec_rewards_are_float32_and_match_the_single_env_wrappers(mode, scalarize):
    actions, expected = reference(3 * EPISODE + 2, scalarize)
    envs = make_vec("Pendulum-v1", PENDULUM, N, vectorization_mode=mode, scalarize=scalarize,
                    max_episode_steps=EPISODE)
    try:
        envs.reset(seed=0)
        ended = 0
        for t, step in enumerate(actions):
            _, rewards, terminated, truncated, infos = envs.step(step)
            assert rewards.dtype == np.float32
            assert rewards.shape == ((N,) if scalarize else (N, 2))
            np.testing.assert_allclose(rewards, expected[t], rtol=1e-5, atol=1e-7)
            assert set(infos["fulfillments"]) == {"angle", "actuation"}
            if (terminated | truncated).any():
                ended += 1
                mask = infos["fpl"]["_episode"]
                assert np.array_equal(mask, terminated | truncated)
                assert np.all(infos["fpl"]["episode"]["length"][mask] == EPISODE)
        assert ended >= 3
    finally:
        envs.close()


def test_same_step_autoreset_reads_the_final_signals():
    actions, expected = reference(3 * EPISODE, scalarize=True, same_step=True)
    envs = make_vec("Pendulum-v1", PENDULUM, N, scalarize=True, max_episode_steps=EPISODE,
                    vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    envs.reset(seed=0)
    for t, step in enumerate(actions):
        _, rewards, terminated, truncated, infos = envs.step(step)
        np.testing.assert_allclose(rewards, expected[t], rtol=1e-5, atol=1e-7)
        if t % EPISODE == EPISODE - 1:  # the last step: its reward is the final step's, not 0
            assert truncated.all() and np.all(rewards > 0) and infos["fpl"]["_episode"].all()
    envs.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_scalarized_wrapper_inside_gymnasium_make_vec(mode):
    envs = gym.make_vec("Pendulum-v1", 2, vectorization_mode=mode, wrappers=[partial(ScalarizedWrapper, spec=PENDULUM)])
    envs.reset(seed=0)
    _, rewards, _, _, infos = envs.step(np.zeros((2, 1), dtype=np.float32))
    assert rewards.shape == (2,) and np.all((rewards >= 0) & (rewards <= 1))
    np.testing.assert_allclose(rewards, infos["utility"])
    envs.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_fulfillment_wrapper_inside_gymnasium_make_vec_says_what_to_use(mode):
    with pytest.raises(ValueError, match="ScalarizedWrapper.*fplc.gym.make_vec"):
        gym.make_vec("Pendulum-v1", 2, vectorization_mode=mode, wrappers=[partial(FulfillmentWrapper, spec=PENDULUM)])


def test_vector_wrapper_without_signal_reporting_sub_envs_is_refused():
    envs = gym.make_vec("Pendulum-v1", 2, vectorization_mode="sync")
    with pytest.raises(ValueError, match="SignalWrapper"):
        VectorFulfillmentWrapper(envs, PENDULUM)
    envs = gym.make_vec("Pendulum-v1", 2, vectorization_mode="sync", wrappers=[partial(SignalWrapper, spec=PENDULUM)])
    wrapped = VectorScalarizedWrapper(envs, PENDULUM)
    wrapped.reset(seed=0)
    assert wrapped.step(np.zeros((2, 1), dtype=np.float32))[1].dtype == np.float32


def test_discrete_actions_cartpole():
    spec = fplc.loads("signal obs[4] in [-5, 5]\nsignal action[1] in [0, 1]\n"
                      "fulfillment upright = 1 - ramp(abs(obs[2]), 0, 0.21)\nfulfillment right = action[0]\n"
                      "utility = upright ∧ right\n")
    env = ScalarizedWrapper(gym.make("CartPole-v1"), spec)
    obs, _ = env.reset(seed=0)
    for action in (1, 0, np.int64(1)):
        obs, reward, _, _, info = env.step(action)
        assert info["fulfillments"]["right"] == float(action)
        assert info["fulfillments"]["upright"] == pytest.approx(1 - min(abs(obs[2]) / 0.21, 1.0), rel=1e-6)
    envs = make_vec("CartPole-v1", spec, 2, scalarize=True)
    envs.reset(seed=0)
    _, rewards, *_ , infos = envs.step(np.array([0, 1]))
    np.testing.assert_array_equal(infos["fulfillments"]["right"], [0.0, 1.0])
    assert rewards[0] == 0.0 and rewards[1] > 0.0  # ∧ with a zero operand is 0


def test_episode_summary_at_the_last_step():
    env = ScalarizedWrapper(gym.make("Pendulum-v1", max_episode_steps=6), PENDULUM)
    env.reset(seed=0)
    steps = [env.step(a) for a in np.random.default_rng(1).uniform(-2, 2, (6, 1)).astype(np.float32)]
    assert all("fpl" not in s[4] for s in steps[:-1])
    summary = steps[-1][4]["fpl"]["episode"]
    assert summary["length"] == 6
    for leaf in ("angle", "actuation"):
        values = [s[4]["fulfillments"][leaf] for s in steps]
        assert summary["mean"][leaf] == pytest.approx(np.mean(values))
        assert summary["min"][leaf] == pytest.approx(np.min(values))
    assert summary["utility_mean"] == pytest.approx(np.mean([s[1] for s in steps]))
    spec = fplc.load(PENDULUM)
    assert summary["utility_of_mean"] == pytest.approx(float(spec.evaluate(fulfillments=summary["mean"])["utility"]))


def test_sb3_says_to_use_the_scalarized_wrapper(tmp_path, monkeypatch):
    sb3 = pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))  # learn() without a logger makes its folder here, not in /tmp
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(FulfillmentWrapper(gym.make("Pendulum-v1"), PENDULUM))
    env.reset(seed=0)
    with pytest.raises(TypeError, match="vector of 2 fulfillments.*ScalarizedWrapper"):
        env.step(np.zeros(1, dtype=np.float32))
    model = sb3.SAC("MlpPolicy", FulfillmentWrapper(gym.make("Pendulum-v1"), PENDULUM), learning_starts=10)
    with pytest.raises(TypeError, match="ScalarizedWrapper"):
        model.learn(5)
    with pytest.raises(ValueError, match="stable-baselines3's VecEnv.*ScalarizedWrapper"):
        make_vec_env(lambda: FulfillmentWrapper(gym.make("Pendulum-v1"), PENDULUM), n_envs=1)


def test_sb3_callback_records_fulfillments_and_utility(tmp_path):
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.logger import configure

    from fplc.sb3 import FulfillmentCallback

    env = ScalarizedWrapper(gym.make("CartPole-v1"), fplc.loads(
        "signal obs[4] in [-5, 5]\nfulfillment upright = 1 - ramp(abs(obs[2]), 0, 0.21)\n"
        "fulfillment centred = 1 - ramp(abs(obs[0]), 0, 2.4)\nutility = upright ∧ centred\n"))
    model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(128, callback=FulfillmentCallback())
    import csv

    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert rows
    for key in ("fulfillment/upright", "fulfillment/centred", "utility", "episode/fulfillment/upright",
                "episode/utility_of_mean"):
        values = [float(r[key]) for r in rows if r.get(key)]
        assert values and all(0.0 <= v <= 1.0 for v in values), key


def test_monitor_records_what_is_inside_it_as_the_wrappers_page_says():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.monitor import Monitor

    outside = Monitor(ScalarizedWrapper(gym.make("Pendulum-v1", max_episode_steps=20), PENDULUM))
    inside = ScalarizedWrapper(Monitor(gym.make("Pendulum-v1", max_episode_steps=20)), PENDULUM)
    recorded = []
    for env in (outside, inside):
        env.reset(seed=0)
        utilities, env_rewards = [], []
        for _ in range(20):
            _, reward, _, _, info = env.step(np.zeros(1, dtype=np.float32))
            utilities.append(reward)
            env_rewards.append(info["env_reward"])
        recorded.append(info["episode"]["r"])
    assert recorded[0] == pytest.approx(sum(utilities), abs=1e-5) and recorded[0] == pytest.approx(8.88, abs=0.005)
    assert recorded[1] == pytest.approx(sum(env_rewards), abs=1e-5) and recorded[1] == pytest.approx(-114.7, abs=0.05)


def _flatten(value, prefix=""):
    if isinstance(value, dict):
        out = {}
        for key, inner in value.items():
            out.update(_flatten(inner, f"{prefix}/{key}"))
        return out
    return {prefix: np.asarray(value)}


@pytest.mark.parametrize("autoreset", ["NextStep", "SameStep"])
@pytest.mark.parametrize("scalarize", [False, True])
def test_packed_signals_give_the_dict_forms_rewards_and_infos(autoreset, scalarize):
    # make_vec's sub-envs send their signals as one packed array; a SignalWrapper made by hand sends the dict.
    # Both give the same rewards and infos, bit for bit, episode summaries included.
    mode = gym.vector.AutoresetMode(autoreset)
    cls = VectorScalarizedWrapper if scalarize else VectorFulfillmentWrapper
    packed = make_vec("Pendulum-v1", PENDULUM, N, scalarize=scalarize, max_episode_steps=EPISODE,
                      vector_kwargs={"autoreset_mode": mode})
    by_hand = cls(gym.make_vec("Pendulum-v1", N, vector_kwargs={"autoreset_mode": mode}, max_episode_steps=EPISODE,
                               wrappers=[partial(SignalWrapper, spec=PENDULUM)]), PENDULUM)
    packed.reset(seed=0), by_hand.reset(seed=0)
    for step in np.random.default_rng(3).uniform(-2, 2, (4 * EPISODE, N, 1)).astype(np.float32):
        a, b = packed.step(step), by_hand.step(step)
        for x, y in zip(a[1:4], b[1:4]):
            np.testing.assert_array_equal(x, y)
        flat_a, flat_b = _flatten({k: v for k, v in a[4].items() if k != "final_info"}), _flatten(
            {k: v for k, v in b[4].items() if k != "final_info"})
        assert flat_a.keys() == flat_b.keys()
        for key in flat_a:
            x, y = flat_a[key], flat_b[key]
            for p, q in zip(x, y) if x.dtype == object else [(x, y)]:  # final_obs: an array of arrays
                np.testing.assert_array_equal(p, q, err_msg=key)
    assert "fpl_signals" not in a[4] and "fpl_signal_row" not in a[4]
    packed.close(), by_hand.close()
