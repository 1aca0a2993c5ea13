"""MO-Gymnasium envs: signals named from the vector reward, for fplc.gym, `fplc check --env` and `fplc train`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

mo_gymnasium = pytest.importorskip("mo_gymnasium")
pytest.importorskip("mujoco")
import gymnasium as gym  # noqa: E402

import fplc  # noqa: E402
from fplc import mo  # noqa: E402
from fplc.runtime import adapters  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "examples" / "mo_hopper.fpl"


def test_signals_are_the_vector_reward_components_and_the_env_reward_is_gymnasiums():
    adapter = adapters.make("mo-hopper-v5")
    raw_mo, raw = mo_gymnasium.make("mo-hopper-v5"), gym.make("Hopper-v5")
    try:
        assert {"reward", "forward", "height", "energy", "body_velocity", "obs", "action"} <= set(adapter.signals)
        assert adapter.signals["reward"].size == 3 and adapter.signals["forward"].size is None
        adapter.reset(seed=4), raw_mo.reset(seed=4), raw.reset(seed=4)
        rng = np.random.default_rng(0)
        for _ in range(20):
            action = rng.uniform(-1, 1, 3).astype(np.float32)  # what the adapter hands the env
            step = adapter.step(action)
            _, vector, *_ = raw_mo.step(action)
            _, reward, *_ = raw.step(action)
            np.testing.assert_allclose(step.signals["reward"], vector)
            assert [float(step.signals[k]) for k in ("forward", "height", "energy")] == pytest.approx(vector.tolist())
            assert step.reward == pytest.approx(reward, rel=1e-6)  # the Gymnasium Hopper-v5 reward
    finally:
        adapter.close(), raw_mo.close(), raw.close()


def test_every_listed_env_has_as_many_names_as_reward_components():
    for env_id in ("mo-halfcheetah-v5", "mo-ant-2obj-v5", "mo-mountaincarcontinuous-v0",
                   "mo-lunar-lander-continuous-v3"):
        adapter = adapters.make(env_id)
        try:
            adapter.reset(seed=0)
            step = adapter.step(np.zeros(adapter.act_dim))
            names = [n.split("[")[0] for n in mo.OBJECTIVES[env_id]]
            assert np.concatenate([np.atleast_1d(step.signals[n]) for n in names]).tolist() == \
                pytest.approx(step.signals["reward"].tolist())
        finally:
            adapter.close()


def test_register_mo_refuses_names_that_do_not_cover_the_vector():
    mo.register_mo("mo-halfcheetah-v5", ("forward",))
    try:
        with pytest.raises(adapters.AdapterError, match="cover 1 components, the vector reward has 2"):
            adapters.make("mo-halfcheetah-v5")
    finally:
        mo.register_mo("mo-halfcheetah-v5", mo.OBJECTIVES["mo-halfcheetah-v5"])


def test_fulfillment_wrapper_on_an_mo_env():
    from fplc.gym import FulfillmentWrapper

    spec = fplc.load(SPEC)
    env = FulfillmentWrapper(mo_gymnasium.make("mo-hopper-v5"), spec)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    vector = info["env_vector_reward"]
    expected = spec.evaluate(signals={"forward": vector[0], "height": vector[1], "energy": vector[2]})["fulfillments"]
    np.testing.assert_allclose(r, [expected[leaf] for leaf in spec.leaves], rtol=1e-5)
    assert isinstance(info["env_reward"], float)


def test_train_and_check_find_the_mo_adapter_through_the_entry_point(tmp_path):
    def fplc_cli(*args):
        return subprocess.run([sys.executable, "-m", "fplc", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=600)

    check = fplc_cli("check", str(SPEC), "--env", "mo-hopper-v5")
    assert check.returncode == 0, check.stderr
    assert "signals match mo-hopper-v5" in check.stdout
    train = fplc_cli("train", str(SPEC), "--env", "mo-hopper-v5", "--steps", "200", "--eval-every", "200",
                     "--out", str(tmp_path), "--quiet")
    assert train.returncode == 0, train.stderr
    (run,) = tmp_path.iterdir()
    rows = (run / "metrics.csv").read_text().splitlines()
    assert rows[0].count("episode/fulfillment/") == 3 and any(r.startswith("eval,200,") for r in rows)


def test_a_discrete_mo_env_works_in_the_wrappers_once_registered():
    import gymnasium as gym

    from fplc.gym import ScalarizedWrapper

    adapter = mo.register_mo("mo-reacher-v5")  # Discrete(9) actions: not for the trainer, fine for the wrappers
    try:
        spec = fplc.loads("signal reward[4] in [-2, 2]\nsignal action[1] in [0, 8]\n"
                          "fulfillment near = ramp(reward[0], -2, 2)\nfulfillment low = 1 - action[0] / 8\n"
                          "utility = near ∧ low\n")
        env = ScalarizedWrapper(gym.make("mo-reacher-v5"), spec)
        env.reset(seed=0)
        _, reward, _, _, info = env.step(4)
        assert info["fulfillments"]["low"] == 0.5
        assert info["fulfillments"]["near"] == pytest.approx((info["env_vector_reward"][0] + 2) / 4, rel=1e-6)
        assert 0.0 <= reward <= 1.0
    finally:
        from fplc.runtime import adapters

        adapters._REGISTRY.pop("mo-reacher-v5", None)
        assert adapter is not None
