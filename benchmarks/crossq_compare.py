"""sb3-contrib's CrossQ against fplc's fpl-crossq (--no-fpl, linear head) from the same weights, on the same
batches, with zero sampling noise in both actors, SB3's clamped log σ and MSE critic loss patched into fpl-crossq:
prints, every few updates, the largest difference of the critics' values and of the deterministic actions on 64
probe states (the issue-12 investigation; runtime/fpl_crossq.py cites it).

    .venv/bin/python benchmarks/crossq_compare.py 1 30            # policy_delay 1, 30 updates, FQ's own scale
    SCALE=1 .venv/bin/python benchmarks/crossq_compare.py 1 30    # rewards / (1 − γ), α / (1 − γ): Q's scale

Both runs use fpl-crossq's old parametrisation, critic_scale "fq" (the critic's last layer outputs FQ itself).
With SCALE unset, fpl-crossq's critic starts as (1 − γ) × sb3's and is fed the env's rewards: the same function,
but Adam's steps are 1/(1 − γ) times larger relative to its values. With SCALE=1 it is a copy of sb3's fed
rewards / (1 − γ) and α₀ / (1 − γ), which is sb3-contrib's CrossQ step for step in exact arithmetic.
"""

from __future__ import annotations

import math
import os
import sys

import gymnasium as gym
import numpy as np
import torch
import torch.distributions as distributions
from sb3_contrib import CrossQ
from stable_baselines3.common.type_aliases import ReplayBufferSamples

import fplc.runtime.fpl_crossq as fc
from fplc.runtime.learner import Problem
from fplc.sweep.sb3 import silence_logger

GAMMA, BATCH, N_DATA = 0.99, 256, 4000


def patch_for_comparison() -> None:
    """Zero sampling noise in both libraries, and SB3's log-σ clamp and MSE critic loss in fpl-crossq."""
    def mean_sample(self, sample_shape=torch.Size()):
        return self.loc.expand(sample_shape + self.loc.shape) if len(sample_shape) else self.loc.clone()

    distributions.Normal.rsample = mean_sample  # SB3's squashed Gaussian
    torch.randn = lambda *shape, generator=None, **kw: torch.zeros(*shape, **kw)  # fpl-sac's actor.sample

    def clamped_forward(self, obs):
        mean, raw = self.net(obs).split(self.act_dim, dim=-1)
        return mean, raw.clamp(-20.0, 2.0)

    def mse(fq, target, fv, alpha_fv):  # SB3: 0.5 × the sum over twins of the MSE
        per_twin = torch.stack([0.5 * (target - q).square().mean() for q in fq])
        return per_twin.sum(), {"loss/critic": per_twin.mean()}

    fc.RenormActor.forward = clamped_forward
    fc.fpl_critic_loss = mse


def copy_weights(model: CrossQ, learner: fc.Learner, q_scale: bool) -> None:
    """sb3's critics and actor into fpl-crossq's (their layer orders are the same); on FQ's scale the critics'
    last layers are multiplied by (1 − γ), so that both start as the same function."""
    with torch.no_grad():
        def copy(dst, src, scale=1.0):
            if isinstance(dst, fc.BatchRenorm1d):
                dst.weight.copy_(src.scale), dst.bias.copy_(src.bias)
                dst.running_mean.copy_(src.ra_mean), dst.running_var.copy_(src.ra_var)
            elif isinstance(dst, torch.nn.Linear):
                dst.weight.copy_(src.weight * scale), dst.bias.copy_(src.bias * scale)

        for mine, theirs in ((learner.critic.q1.net, model.critic.qf0), (learner.critic.q2.net, model.critic.qf1)):
            assert len(mine) == len(theirs)
            for i, (dst, src) in enumerate(zip(mine, theirs)):
                copy(dst, src, 1.0 if q_scale or i < len(mine) - 1 else 1.0 - GAMMA)
        mine = list(learner.actor.net)
        for dst, src in zip(mine[:-1], model.actor.latent_pi):
            copy(dst, src)
        mine[-1].weight.copy_(torch.cat([model.actor.mu.weight, model.actor.log_std.weight]))
        mine[-1].bias.copy_(torch.cat([model.actor.mu.bias, model.actor.log_std.bias]))
        shift = math.log(1 / (1 - GAMMA)) if q_scale else 0.0  # α₀ / (1 − γ) on Q's scale
        learner.temperature.log_alpha.copy_(model.log_ent_coef.squeeze() + shift)


def pendulum_data(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Transitions with Pendulum's observation layout and reward, uniformly spread (not from a policy)."""
    theta, theta_dot = rng.uniform(-np.pi, np.pi, N_DATA), rng.uniform(-8, 8, N_DATA)
    action = rng.uniform(-1, 1, (N_DATA, 1))
    reward = -(theta**2 + 0.1 * theta_dot**2 + 0.001 * (2 * action[:, 0]) ** 2)
    next_theta = theta + theta_dot * 0.05
    data = {"obs": np.stack([np.cos(theta), np.sin(theta), theta_dot], 1), "action": action,
            "reward": reward[:, None], "next_obs": np.stack([np.cos(next_theta), np.sin(next_theta), theta_dot], 1)}
    return {k: v.astype(np.float32) for k, v in data.items()}


class FixedBatches:
    """A stand-in for SB3's replay buffer that returns the rows `index` selects."""

    def __init__(self, data):
        self.data, self.index = data, None

    def sample(self, batch_size, env=None):
        d, i = {k: torch.as_tensor(v[self.index]) for k, v in self.data.items()}, self.index
        return ReplayBufferSamples(d["obs"], d["action"], d["next_obs"], torch.zeros(len(i), 1), d["reward"], None)


def main(policy_delay: int, updates: int, q_scale: bool) -> None:
    torch.set_num_threads(1)
    patch_for_comparison()
    torch.manual_seed(0)
    model = CrossQ("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=0, policy_delay=policy_delay,
                   policy_kwargs=dict(net_arch=[256, 256]), seed=0, batch_size=BATCH, gamma=GAMMA)
    problem = Problem(3, 1, 1, np.array([-2.0]), np.array([2.0]), lambda fq: fq[..., 0], True, 0)
    config = fc.Config(critic_scale="fq", alpha_init=1.0 / (1 - GAMMA) if q_scale else 1.0, alpha_fv=0.0,
                       policy_delay=policy_delay, gamma=GAMMA, learning_starts=0)
    learner = fc.Learner(problem, config)
    copy_weights(model, learner, q_scale)

    rng = np.random.default_rng(0)
    data = pendulum_data(rng)
    model.replay_buffer = buffer = FixedBatches(data)
    silence_logger(model)  # train() records to it; it writes nothing
    probe_obs, probe_action = torch.as_tensor(data["obs"][:64]), torch.as_tensor(data["action"][:64])
    value_scale = 1.0 if q_scale else 1.0 - GAMMA  # sb3's Q × this is what fpl-crossq's critic should output

    def differences():
        with torch.no_grad():
            model.critic.set_bn_training_mode(False), model.actor.set_bn_training_mode(False)
            q_sb3 = model.critic(probe_obs, probe_action)[0][:, 0] * value_scale
            q_fplc = learner.critic.q1(probe_obs, probe_action)[:, 0]
            a_sb3 = torch.tanh(model.actor.mu(model.actor.latent_pi(probe_obs)))[:, 0]
            a_fplc = learner.actor.deterministic(probe_obs)[:, 0]
        return (q_sb3 - q_fplc).abs().max().item(), q_sb3.abs().mean().item(), (a_sb3 - a_fplc).abs().max().item()

    dq, size, da = differences()
    print(f"before: dQ {dq:.2e} (|Q| {size:.3f}) dA {da:.2e}")
    for step in range(updates):
        buffer.index = rng.integers(0, N_DATA, BATCH)
        model.train(1, BATCH)
        batch = {k: torch.as_tensor(v[buffer.index]) for k, v in data.items()}
        batch["reward"] = batch["reward"] / (1 - GAMMA) if q_scale else batch["reward"]
        batch["terminated"], batch["fv"] = torch.zeros(BATCH, 1), torch.zeros(BATCH, 1)
        learner.update(batch)
        if step % 5 == 0 or step < 5:
            dq, size, da = differences()
            alpha_fplc = learner.temperature.alpha.item() * ((1 - GAMMA) if q_scale else 1.0)
            print(f"{step} dQ {dq:.2e} (|Q| {size:.3f}) dA {da:.2e} "
                  f"alpha sb {model.log_ent_coef.exp().item():.4f} me {alpha_fplc:.4f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3, int(sys.argv[2]) if len(sys.argv) > 2 else 30,
         bool(float(os.environ.get("SCALE") or "0")))
