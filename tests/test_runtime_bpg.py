"""BPG's pieces on hand-computed batches: the RMS losses, TD and FV targets, the actor objective, polyak."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from torch import nn  # noqa: E402

from fplc.runtime import bpg  # noqa: E402
from fplc.runtime.bpg import Agent, BPGConfig  # noqa: E402


class Table(nn.Module):
    """A 'critic' that returns fixed FQ-values per sample (keyed by obs[:, 0]) plus a learnable offset."""

    def __init__(self, values):
        super().__init__()
        self.values = torch.as_tensor(values, dtype=torch.float32)
        self.offset = nn.Parameter(torch.zeros(()))

    def forward(self, obs, action):
        return self.values[obs[:, 0].long()] + self.offset


def hand_agent(fq, next_fq, gamma=0.9, alpha=0.75):
    config = BPGConfig(gamma=gamma, alpha_fv=alpha, actor_hidden=(4,), critic_hidden=(4,))
    agent = Agent(2, 1, 2, np.array([-1.0]), np.array([1.0]), config)
    agent.critic = Table(fq)
    agent.critic_target = Table(next_fq)
    return agent


BATCH = {
    "obs": torch.tensor([[0.0, 0.0], [1.0, 0.0]]),
    "next_obs": torch.tensor([[0.0, 0.0], [1.0, 0.0]]),
    "action": torch.zeros(2, 1),
    "reward": torch.tensor([[1.0, 0.0], [0.0, 1.0]]),
    "terminated": torch.tensor([[0.0], [1.0]]),
    "fv": torch.tensor([[0.6, 0.4], [0.1, 0.3]]),
}


def test_rms_per_objective_by_hand():
    error = torch.tensor([[0.3, 0.0], [-0.4, 0.0]], requires_grad=True)
    loss = bpg.rms_per_objective(error)
    # objective 0: sqrt((0.09 + 0.16) / 2); objective 1: exactly 0; then the mean over objectives
    assert float(loss.detach()) == pytest.approx(math.sqrt(0.125) / 2, rel=1e-6)
    loss.backward()
    assert torch.isfinite(error.grad).all()  # the zero objective's square root has a finite gradient
    assert torch.all(error.grad[:, 1] == 0)


def test_critic_loss_by_hand():
    # y = (1 − γ) r + γ (1 − terminated) FQ_targ(s′): γ = 0.9
    #   sample 0: 0.1·(1, 0) + 0.9·(0.5, 0.5) = (0.55, 0.45);  sample 1 (terminated): 0.1·(0, 1) = (0, 0.1)
    agent = hand_agent(fq=[[0.5, 0.5], [0.1, 0.1]], next_fq=[[0.5, 0.5], [0.8, 0.8]])
    loss, metrics = bpg.critic_loss(agent, BATCH, agent.config)
    td = (math.sqrt((0.05**2 + 0.1**2) / 2) + math.sqrt((0.05**2 + 0.0**2) / 2)) / 2
    fv = (math.sqrt((0.1**2 + 0.0**2) / 2) + math.sqrt((0.1**2 + 0.2**2) / 2)) / 2
    assert float(metrics["loss/td"].detach()) == pytest.approx(td, rel=1e-5)
    assert float(metrics["loss/fv"].detach()) == pytest.approx(fv, rel=1e-5)
    assert float(loss.detach()) == pytest.approx(td + 0.75 * fv, rel=1e-5)


def test_actor_objective_is_the_mean_utility_of_clipped_fq():
    import fplc

    agent = hand_agent(fq=[[1.3, 0.25], [-0.2, 0.81]], next_fq=[[0, 0], [0, 0]])
    utility = fplc.loads("fulfillment a, b\nutility = a ∧^0 b").compile("torch").utility
    loss, metrics = bpg.actor_loss(agent, BATCH, utility)
    # clip: (1, 0.25) -> sqrt(0.25) = 0.5 ; (0, 0.81) -> 0 ; the batch mean is 0.25
    assert float(metrics["utility"].detach()) == pytest.approx(0.25)
    assert float(loss.detach()) == pytest.approx(-0.25)
    loss.backward()
    assert torch.isfinite(agent.critic.offset.grad)


def test_soft_update_keeps_polyak_of_the_target():
    target, source = nn.Linear(3, 2), nn.Linear(3, 2)
    with torch.no_grad():
        for p in target.parameters():
            p.fill_(0.0)
        for p in source.parameters():
            p.fill_(1.0)
    bpg.soft_update(target, source, polyak=0.9)
    assert torch.allclose(target.weight, torch.full((2, 3), 0.1))
    bpg.soft_update(target, source, polyak=0.9)
    assert torch.allclose(target.bias, torch.full((2,), 0.19))


def small_agent(seed=0, head="sigmoid"):
    torch.manual_seed(seed)
    config = BPGConfig(actor_hidden=(8,), critic_hidden=(16, 16), critic_head=head, polyak=0.5)
    return Agent(3, 1, 2, np.array([-2.0]), np.array([2.0]), config)


def random_batch(seed=0, n=32):
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(n, 3, generator=g),
        "next_obs": torch.randn(n, 3, generator=g),
        "action": torch.rand(n, 1, generator=g) * 2 - 1,
        "reward": torch.rand(n, 2, generator=g),
        "terminated": (torch.rand(n, 1, generator=g) < 0.1).float(),
        "fv": torch.rand(n, 2, generator=g),
    }


def test_update_steps_both_networks_and_moves_targets_by_one_minus_polyak():
    agent = small_agent()
    batch = random_batch()
    actor_before = [p.clone() for p in agent.actor.parameters()]
    critic_before = [p.clone() for p in agent.critic.parameters()]
    target_before = [p.clone() for p in agent.critic_target.parameters()]
    metrics = bpg.update(agent, batch, lambda fq: torch.sqrt(fq[..., 0] * fq[..., 1]))
    assert all(math.isfinite(v) for k, v in metrics.items() if not isinstance(v, list))
    assert all(not torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters()))
    for before, now, target in zip(critic_before, agent.critic.parameters(), agent.critic_target.parameters()):
        # target = 0.5·old target + 0.5·new critic, and the target started equal to the critic
        assert torch.allclose(target, 0.5 * before + 0.5 * now, atol=1e-7)
    assert all(not torch.equal(a, b) for a, b in zip(target_before, agent.critic_target.parameters()))
    assert all(p.requires_grad for p in agent.critic.parameters())


def test_repeated_updates_fit_a_fixed_batch():
    agent = small_agent(1)
    batch = random_batch(1)
    # Every step terminal and FV_obs equal to the TD target: the critic has one consistent target to fit.
    batch["terminated"] = torch.ones(32, 1)
    batch["fv"] = (1 - agent.config.gamma) * batch["reward"]
    utility = lambda fq: torch.sqrt(fq[..., 0] * fq[..., 1])  # noqa: E731
    first = bpg.update(agent, batch, utility)["loss/critic"]
    for _ in range(200):
        last = bpg.update(agent, batch, utility)["loss/critic"]
    assert last < 0.2 * first


def test_sigmoid_critic_outputs_lie_in_the_unit_box():
    agent = small_agent()
    with torch.no_grad():
        fq = agent.critic(torch.randn(256, 3) * 100, torch.rand(256, 1) * 2 - 1)
    assert fq.min() >= 0 and fq.max() <= 1


def test_acting_with_parameter_noise_leaves_the_actor_untouched():
    agent = small_agent()
    before = [p.clone() for p in agent.actor.parameters()]
    obs = np.array([0.1, -0.2, 0.3])
    clean = bpg.act(agent.actor, obs)
    noisy = bpg.act(agent.actor, obs, noise_std=0.5, generator=torch.Generator().manual_seed(0))
    assert all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters()))
    assert not np.allclose(clean, noisy)
    np.testing.assert_allclose(clean, agent.actor(torch.as_tensor(obs, dtype=torch.float32)).detach().numpy(),
                               rtol=1e-6)
    assert np.all(np.abs(noisy) <= 1)
    assert agent.actor.to_env(torch.tensor([1.0, -1.0, 0.0])).tolist() == [2.0, -2.0, 0.0]


def test_noise_shrinks_with_utility():
    config = BPGConfig(param_noise=0.2)
    assert bpg.noise_std(config, None) == 0.2
    assert bpg.noise_std(config, 0.75) == pytest.approx(0.05)
    assert bpg.noise_std(config, 1.4) == 0.0


def test_noise_floor_holds_where_the_schedule_falls_below_it():
    config = BPGConfig(param_noise=0.2, param_noise_min=0.03)
    assert bpg.noise_std(config, None) == 0.2
    assert bpg.noise_std(config, 0.75) == pytest.approx(0.05)  # above the floor: the schedule's value
    assert bpg.noise_std(config, 0.9) == 0.03 and bpg.noise_std(config, 1.0) == 0.03
    assert bpg.noise_std(BPGConfig(param_noise=0.0, param_noise_min=0.03), None) == 0.03
    with pytest.raises(ValueError, match="param_noise_min"):
        BPGConfig(param_noise_min=-0.1).validate()


def test_config_from_a_train_table():
    config = BPGConfig.from_dict({"polyak": 0.9, "critic_hidden": [64, 64], "learning_starts": 500.0})
    assert config.polyak == 0.9 and config.critic_hidden == (64, 64) and config.learning_starts == 500
    with pytest.raises(ValueError, match="unknown hyperparameter.*polyack"):
        BPGConfig.from_dict({"polyack": 0.9})
    with pytest.raises(ValueError, match="integer"):
        BPGConfig.from_dict({"batch_size": 10.5})
    with pytest.raises(ValueError, match="critic_head"):
        BPGConfig.from_dict({"critic_head": "tanh"})


@pytest.mark.parametrize("head, actor_hidden, critic_hidden, obs_dim, act_dim", [
    ("sigmoid", (8,), (16, 16), 3, 1), ("linear", (8, 8), (16,), 3, 1), ("sigmoid", (4, 4, 4), (12, 8, 6), 5, 3)])
def test_written_out_backward_is_bit_identical_to_autograd(head, actor_hidden, critic_hidden, obs_dim, act_dim):
    """`update` writes the networks' backward passes out and calls Adam's functional kernel itself; it must give
    exactly autograd's numbers (`update_autograd`) and `Adam.step`'s (`reference_update`): weights, Adam's state
    and metrics."""
    config = BPGConfig(actor_hidden=actor_hidden, critic_hidden=critic_hidden, critic_head=head, polyak=0.5)
    agents = []
    for _ in range(3):
        torch.manual_seed(0)
        agents.append(Agent(obs_dim, act_dim, 2, -np.ones(act_dim), np.ones(act_dim), config))
    utility = (lambda fq: torch.sqrt(fq[..., 0].clamp(0, 1) * fq[..., 1].clamp(0, 1))) if head == "sigmoid" \
        else bpg.identity_utility
    g = torch.Generator().manual_seed(3)
    for _ in range(12):
        batch = {"obs": torch.randn(32, obs_dim, generator=g), "next_obs": torch.randn(32, obs_dim, generator=g),
                 "action": torch.rand(32, act_dim, generator=g) * 2 - 1, "reward": torch.rand(32, 2, generator=g),
                 "terminated": (torch.rand(32, 1, generator=g) < 0.2).float(), "fv": torch.rand(32, 2, generator=g)}
        metrics = bpg.update(agents[0], batch, utility)
        assert metrics == bpg.update_autograd(agents[1], batch, utility)
        assert metrics["loss/critic"] == reference_update(agents[2], batch, utility)
    for other in agents[1:]:
        for a, b in zip(agents[0].parameters(), other.parameters()):
            assert torch.equal(a, b)
        for opt in ("actor_opt", "critic_opt"):
            for a, b in zip(getattr(agents[0], opt).state.values(), getattr(other, opt).state.values()):
                assert all(torch.equal(a[key], b[key]) for key in ("step", "exp_avg", "exp_avg_sq"))


def reference_update(agent, batch, utility) -> float:
    """BPG's update as it was written before `bpg.update` wrote its backward passes out: autograd's backward,
    `clip_grad_norm_`'s arithmetic, `Adam.step()`. Returns the critic loss."""
    def step(optimizer, params, loss):
        for p in params:
            p.grad = None
        loss.backward(inputs=params)
        grads = [p.grad for p in params]
        total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        torch._foreach_mul_(grads, (agent.config.max_grad_norm / (total + 1e-6)).clamp(max=1.0))
        optimizer.step()

    loss_c, _ = bpg.critic_loss(agent, batch, agent.config)
    step(agent.critic_opt, agent.critic_params, loss_c)
    loss_a, _ = bpg.actor_loss(agent, batch, utility)
    step(agent.actor_opt, agent.actor_params, loss_a)
    bpg.soft_update(agent.actor_target_params, agent.actor_params, agent.config.polyak)
    bpg.soft_update(agent.critic_target_params, agent.critic_params, agent.config.polyak)
    return float(loss_c.detach())
