"""Many seeds at once (fplc.runtime.batched): the stacked update agrees with K single-seed BPG updates; a batched
run writes ordinary run directories that resume on their own or as a batch; `--seeds` input errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.runtime import batched, bpg  # noqa: E402
from fplc.runtime.learner import Problem  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"
# Float32 agreement, not bit equality: the batched products (baddbmm) sum in a different order from F.linear's
# GEMM, so each forward/backward value differs by a few ulps (relative ≈ 1e-7); Adam's step m/√v passes a
# gradient's relative error on to a step of size ≈ lr = 3e-3, so the weights drift apart by ≈ lr · 1e-7 per update.
# Measured here: 1.9e-7 on the weights after 6 updates of 3 seeds, losses within 1.5e-7 relative (with K = 1 the
# kernels are the same and the result is bit-identical; the full 400-300 critic after 20 updates: 8.3e-6).
# The bounds leave a 10x margin.
WEIGHT_ATOL, METRIC_RTOL = 2e-6, 1e-5


def learner(seed: int, utility, config: bpg.BPGConfig) -> bpg.Learner:
    torch.manual_seed(seed)  # as Trainer does: network initialisation from the global generator
    problem = Problem(3, 1, 2, np.array([-2.0]), np.array([2.0]), utility, False, seed)
    return bpg.Learner(problem, config)


def random_batch(gen: torch.Generator, size: int) -> dict[str, torch.Tensor]:
    return {"obs": torch.randn(size, 3, generator=gen), "action": torch.rand(size, 1, generator=gen) * 2 - 1,
            "reward": torch.rand(size, 2, generator=gen), "next_obs": torch.randn(size, 3, generator=gen),
            "terminated": (torch.rand(size, 1, generator=gen) < 0.1).float(), "fv": torch.rand(size, 2, generator=gen)}


@pytest.mark.parametrize("k", [1, 3])
def test_batched_updates_agree_with_single_seed_updates(k):
    utility = fplc.load(SPEC).compile("torch").utility
    config = bpg.BPGConfig(batch_size=64, critic_hidden=(64, 48))
    singles = [learner(seed, utility, config) for seed in range(k)]
    stack = batched.StackedBPG([learner(seed, utility, config) for seed in range(k)])
    assert all(torch.equal(a, b) for s, l in zip(singles, stack.learners)
               for a, b in zip(s.parameters(), l.parameters())), "the same initial weights"
    gen = torch.Generator().manual_seed(7)
    worst = 0.0
    for _ in range(6):
        batches = {i: random_batch(gen, config.batch_size) for i in range(k)}
        got = stack.update(batches)
        for i, single in enumerate(singles):
            want = single.update(batches[i])
            assert set(got[i]) == set(want)
            for name, value in want.items():
                np.testing.assert_allclose(got[i][name], value, rtol=METRIC_RTOL, atol=1e-7, err_msg=name)
            assert stack.learners[i].u_last == got[i]["utility"]
    for single, stacked in zip(singles, stack.learners):
        for a, b in zip(single.parameters(), stacked.parameters()):
            worst = max(worst, float((a - b).detach().abs().max()))
    assert worst <= WEIGHT_ATOL
    # Each seed's state is the single-seed format: a fresh bpg.Learner loads it and continues like the single run.
    for i, single in enumerate(singles):
        state = stack.state_dict(i)
        reference = single.state_dict()
        assert set(state) == set(reference)
        assert state["actor_opt"]["param_groups"] == reference["actor_opt"]["param_groups"]
        for opt in ("actor_opt", "critic_opt"):
            for j, entry in reference[opt]["state"].items():
                assert torch.equal(state[opt]["state"][j]["step"], entry["step"])
                assert torch.allclose(state[opt]["state"][j]["exp_avg"], entry["exp_avg"], atol=1e-6)
        fresh = learner(100 + i, utility, config)
        fresh.load_state_dict(state)
        assert all(torch.equal(a, b) for a, b in zip(fresh.parameters(), stack.learners[i].parameters()))


def test_a_seed_without_a_batch_is_left_exactly_as_it_was():
    utility = fplc.load(SPEC).compile("torch").utility
    config = bpg.BPGConfig(batch_size=32, critic_hidden=(32, 32))
    stack = batched.StackedBPG([learner(seed, utility, config) for seed in range(3)])
    gen = torch.Generator().manual_seed(1)
    before = [p.clone() for p in stack.learners[1].parameters()]
    stack.update({0: random_batch(gen, 32), 2: random_batch(gen, 32)})
    assert all(torch.equal(a, b) for a, b in zip(before, stack.learners[1].parameters()))
    assert stack.state_dict(1)["critic_opt"]["state"] == {}
    assert not torch.equal(stack.learners[0].parameters()[0], learner(0, utility, config).parameters()[0])
    # a seed that joins later runs Adam with its own step count, as its own single run would
    single = learner(1, utility, config)
    batch = random_batch(gen, 32)
    want = single.update(batch)
    got = stack.update({0: random_batch(gen, 32), 1: batch, 2: random_batch(gen, 32)})[1]
    np.testing.assert_allclose(got["loss/critic"], want["loss/critic"], rtol=METRIC_RTOL)
    assert float(stack.state_dict(1)["critic_opt"]["state"][0]["step"]) == 1.0
    assert max(float((a - b).abs().max()) for a, b in zip(single.parameters(), stack.learners[1].parameters())) \
        <= WEIGHT_ATOL


@pytest.mark.parametrize("text, seeds", [("0-3", [0, 1, 2, 3]), ("0,3,5", [0, 3, 5]), ("7", [7]),
                                         ("0-1, 4", [0, 1, 4])])
def test_parse_seeds(text, seeds):
    assert batched.parse_seeds(text) == seeds


@pytest.mark.parametrize("text, reason", [("", "no empty"), ("0,,1", "no empty"), ("0,1,1", "given twice"),
                                          ("0-3,2", "given twice"), ("-1", "negative"), ("a", "neither"),
                                          ("3-1", "empty")])
def test_parse_seeds_refuses(text, reason):
    with pytest.raises(ValueError, match=reason):
        batched.parse_seeds(text)
