"""FPL-SAC: Soft Actor-Critic on a vector of fulfillment Q-values, composed by an FPL utility (`--algo fpl-sac`).

Follows Haarnoja et al., "Soft Actor-Critic Algorithms and Applications" (arXiv:1812.05905, 2018): twin
critics, a tanh-squashed Gaussian actor, the temperature α tuned to a target entropy — with BPG's FPL parts
(`fplc.runtime.bpg`) in place of the scalar critic and the scalar actor objective.

The (1 − γ) scale of the entropy terms. SAC's soft Q-value is Q(s, a) = r + γ E[Q(s′, a′) − α log π(a′|s′)];
an FQ-value is FQ = (1 − γ)·Q, so multiplying through by (1 − γ):

    FQ(s, a) = (1 − γ) r + γ E[FQ(s′, a′) − (1 − γ) α log π(a′|s′)]            (soft TD target, per objective)

and SAC's actor objective E[Q(s, a) − α log π(a|s)], in FQ units, is E[FQ(s, a) − (1 − γ) α log π(a|s)]; the
utility takes the place of the scalar Q:

    maximise  E_{a~π}[ u(min(FQ_1, FQ_2)(s, a)) − (1 − γ) α log π(a|s) ]           (actor)

So α keeps SAC's meaning — reward per nat — but measured in fulfillment per step: an entropy of H nats held
forever adds α·H to each (soft) FQ, the discounted average of α·H per step, so α·H is on the same [0, 1] scale
as a fulfillment and hence as the utility, a mean of fulfillments. α = 0.1 with H ≈ 1 nat is worth a tenth of
full fulfillment. In SAC on an env whose rewards span R per step, α weighs α/R of that span; here R = 1, so the
same α weighs entropy R times more: SB3's initial α = 1 against Pendulum's rewards (a span of ~16 per step) is
~0.06 of the span. Hence `alpha_init` = 0.1: SAC's 1.0 would let entropy dominate a [0, 1] utility for the
thousands of steps that log α's Adam needs to bring it down. With `--no-fpl` the same equations hold for the
env's scalar reward (FQ = (1 − γ)Q is just a scaled Q), and α is in reward units as in SAC.

The sigmoid head and the soft target. FQ_i ∈ (0, 1), but the entropy term can push the target outside [0, 1]
(−log π of a narrow density is negative, of a wide one positive; FQ′ near 1 plus a bonus exceeds 1). A sigmoid
chasing an unreachable target saturates and its gradient vanishes, so with the sigmoid head the target is
clipped into [0, 1] (`soft_td_target`, clip=True): the learned value is the soft fulfillment, kept a
fulfillment. With the linear head (`--no-fpl`, or `critic_head = "linear"`) it is not clipped. L_FV regresses
the critic towards the observed *hard* fulfillment FV_obs (the buffer does not record log π of the acting
policy), so with α_FV > 0 the critic is pulled between the soft and the hard value; they differ by about
γ·α·H (the discounted entropy bonus of the steps after this one), which shrinks as α is tuned down.

Departures from the paper besides the FPL parts: the per-objective minimum of the twins (the paper's min is over
one scalar); log α is optimised with the loss −log α·(log π + H̄) (SB3's and softlearning's form; the paper
writes it with α); log std is bounded by a tanh into [−5, 2] (CleanRL, from SpinUp/Yarats) instead of a clamp;
initial α 0.1 instead of 1 (see above); learning rates 1e-3 (paper 3e-4; the zoo uses 1e-3 for the short
Pendulum budget); the loop's 1000 uniform warm-up steps (paper: 10k on MuJoCo); optional gradient-norm
clipping (off). `policy_delay` > 1 (actor and α every k-th critic step) is CrossQ's option; SAC's default is 1.
CleanRL's `sac_continuous_action.py` and SB3's SAC were checked for the standard details (tanh correction,
target entropy −dim(A), detached α in the actor and critic losses).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .bpg import mlp, mlp_forward, soft_update
from .fpl_td3 import (DeterministicPolicy, TwinCritic, as_metrics, critic_head, critic_output_scale, fpl_critic_loss,
                      gradient_step, min_over_twins, obs_tensor, validate_fpl_fields)
from .learner import Learner as LearnerBase
from .learner import LoopConfig, Problem

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


# ---------------------------------------------------------------------------------------------- hyperparameters
@dataclass
class Config(LoopConfig):
    """FPL-SAC's hyperparameters (the loop's fields come from `LoopConfig`)."""

    batch_size: int = 256  # transitions per gradient step (paper: 256)
    actor_lr: float = 1e-3  # Adam learning rate of the actor (paper: 3e-4)
    critic_lr: float = 1e-3  # Adam learning rate of both twins (paper: 3e-4)
    alpha_lr: float = 1e-3  # Adam learning rate of log α (paper: 3e-4)
    tau: float = 0.005  # polyak step of the target critics, every update (paper: 0.005)
    actor_hidden: tuple[int, ...] = (256, 256)  # actor hidden layers (ReLU; paper: 256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)  # hidden layers of each twin (ReLU; paper: 256, 256)
    critic_head: str = "sigmoid"  # "sigmoid": FQ ∈ (0, 1) by construction; "linear" (forced with --no-fpl)
    critic_scale: str = "fq"  # "fq": the last layer outputs FQ's logit; "q": on Q's scale (fpl_td3.critic_output_scale)
    alpha_fv: float = 0.75  # weight α_FV of the observed-value loss L_FV (BPG's default)
    alpha_init: float = 0.1  # initial temperature α (fulfillment per step per nat; see the docstring)
    autotune: bool = True  # tune α to the target entropy; false: α stays alpha_init
    target_entropy_per_dim: float = -1.0  # target entropy H̄ = this × dim(A) (paper: −dim(A))
    policy_delay: int = 1  # critic updates per actor and α update (SAC: 1)
    max_grad_norm: float = 0.0  # gradient-norm clip for actor and critics; 0 = off (paper)

    def validate(self) -> None:
        super().validate()
        validate_sac_fields(self)


def validate_sac_fields(config) -> None:
    """The checks fpl-sac and fpl-crossq share."""
    validate_fpl_fields(config)
    for name in ("actor_lr", "critic_lr", "alpha_lr", "alpha_init"):
        if getattr(config, name) <= 0.0:
            raise ValueError(f"{name} must be > 0, got {getattr(config, name)}")
    if config.policy_delay < 1:
        raise ValueError(f"policy_delay must be ≥ 1, got {config.policy_delay}")
    if hasattr(config, "tau") and not 0.0 < config.tau <= 1.0:
        raise ValueError(f"tau must lie in (0, 1], got {config.tau}")


# ---------------------------------------------------------------------------------------------- networks
def bounded_log_std(raw: torch.Tensor) -> torch.Tensor:
    """The actor's raw output mapped into [LOG_STD_MIN, LOG_STD_MAX] by a tanh: a smooth bound instead of a clamp,
    so the gradient never switches off at the edge."""
    return LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)


class SquashedGaussianActor(nn.Module):
    """π(·|s) = tanh(N(μ(s), σ(s)²)): one MLP whose outputs are μ (first act_dim) and the raw log σ."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, 2 * act_dim])
        self.linears = [m for m in self.net if isinstance(m, nn.Linear)]
        self.act_dim = act_dim

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = mlp_forward(self.linears, obs).split(self.act_dim, dim=-1)
        return mean, bounded_log_std(raw)

    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action a = tanh(μ + σ ε) in (−1, 1)^m and its log density log π(a|s) (batch,)."""
        mean, log_std = self(obs)
        eps = torch.randn(mean.shape, generator=generator)
        pre = mean + log_std.exp() * eps
        gaussian = (-0.5 * eps.square() - log_std - 0.5 * math.log(2.0 * math.pi)).sum(dim=-1)
        # log(1 − tanh(x)²) = 2 (log 2 − x − softplus(−2x)): exact and finite where tanh saturates.
        squash = (2.0 * (math.log(2.0) - pre - F.softplus(-2.0 * pre))).sum(dim=-1)
        return torch.tanh(pre), gaussian - squash

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(obs)[0])


class Temperature(nn.Module):
    """log α, its Adam, and the target entropy; `alpha` is a detached value for the other losses."""

    def __init__(self, config, act_dim: int):
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(config.alpha_init)))
        self.target_entropy = config.target_entropy_per_dim * act_dim
        self.autotune = config.autotune
        self.opt = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def update(self, log_prob: torch.Tensor) -> torch.Tensor:
        """One step on −log α·(log π + H̄): α grows while the entropy −log π is below the target H̄."""
        loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        if self.autotune:
            gradient_step(self.opt, [self.log_alpha], loss, 0.0)
        return loss


# ---------------------------------------------------------------------------------------------- learning
def soft_td_target(reward: torch.Tensor, terminated: torch.Tensor, next_fq: torch.Tensor,
                   next_log_prob: torch.Tensor, gamma: float, alpha: torch.Tensor | float, clip: bool) -> torch.Tensor:
    """(1 − γ) r + γ (1 − terminated) (min over twins FQ′ − (1 − γ) α log π(a′|s′)), per objective; clipped into
    [0, 1] when `clip` (the sigmoid head). next_fq: (2, batch, n), next_log_prob: (batch,)."""
    soft_next = min_over_twins(next_fq) - (1.0 - gamma) * alpha * next_log_prob[:, None]
    target = (1.0 - gamma) * reward + gamma * (1.0 - terminated) * soft_next
    return target.clamp(0.0, 1.0) if clip else target


def actor_objective(actor: SquashedGaussianActor, critic: nn.Module, obs: torch.Tensor, utility, alpha, gamma: float,
                    generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Loss −mean[u(min twins FQ(s, a)) − (1 − γ) α log π(a|s)], a ~ π; returns (loss, log π, metrics)."""
    action, log_prob = actor.sample(obs, generator)
    fq_pi = min_over_twins(critic(obs, action))
    u = utility(fq_pi)
    loss = (-u + (1.0 - gamma) * alpha * log_prob).mean()
    metrics = {"loss/actor": loss, "utility": u.mean(), "fq_pi": fq_pi.mean(dim=0), "entropy": -log_prob.mean()}
    return loss, log_prob, metrics


# ---------------------------------------------------------------------------------------------- the learner
class Learner(LearnerBase):
    algo = "fpl-sac"
    extra_metrics = ("alpha", "entropy", "loss/alpha")

    def __init__(self, problem: Problem, config: Config):
        config.validate()
        self.problem, self.config = problem, config
        obs_dim, act_dim, n = problem.obs_dim, problem.act_dim, problem.n_objectives
        self.head = critic_head(problem, config)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.actor_hidden)
        self.critic = TwinCritic(obs_dim, act_dim, n, config.critic_hidden, self.head,
                                 critic_output_scale(config))
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.temperature = Temperature(config, act_dim)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.critic_target_params = list(self.critic_target.parameters())
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=config.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic_params, lr=config.critic_lr, fused=True)
        self.utility = problem.utility
        # Every random number after construction (exploration, the actor's samples) comes from here.
        self.generator = torch.Generator().manual_seed(int(problem.seed))
        self.updates = 0
        self.actor_metrics: dict = {}  # the latest actor step's metrics, reported between delayed steps

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.actor.deterministic(obs_tensor(obs)).numpy()

    @torch.no_grad()
    def explore(self, obs: np.ndarray) -> np.ndarray:
        # tanh can round to ±1 in float32; the clamp only states the box
        return self.actor.sample(obs_tensor(obs), self.generator)[0].clamp(-1.0, 1.0).numpy()

    def policy(self) -> nn.Module:
        body = copy.deepcopy(self.actor.net).requires_grad_(False)
        return DeterministicPolicy(body, self.problem.act_dim, self.problem.action_low, self.problem.action_high).eval()

    # ------------------------------------------------------------------ learning
    def target(self, batch: dict) -> torch.Tensor:
        """The soft TD target of `soft_td_target` for a batch (draws a′ ~ π(·|s′))."""
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(batch["next_obs"], self.generator)
            next_fq = self.critic_target(batch["next_obs"], next_action)
            return soft_td_target(batch["reward"], batch["terminated"], next_fq, next_log_prob, self.config.gamma,
                                  self.temperature.alpha, clip=self.head == "sigmoid")

    def update(self, batch: dict) -> dict:
        c = self.config
        target = self.target(batch)
        loss_c, metrics = fpl_critic_loss(self.critic(batch["obs"], batch["action"]), target, batch["fv"], c.alpha_fv)
        gradient_step(self.critic_opt, self.critic_params, loss_c, c.max_grad_norm)

        if self.updates % c.policy_delay == 0:
            alpha = self.temperature.alpha
            loss_a, log_prob, actor_metrics = actor_objective(self.actor, self.critic, batch["obs"], self.utility,
                                                              alpha, c.gamma, self.generator)
            gradient_step(self.actor_opt, self.actor_params, loss_a, c.max_grad_norm)
            actor_metrics["loss/alpha"] = self.temperature.update(log_prob)
            self.actor_metrics = as_metrics(actor_metrics)
        soft_update(self.critic_target_params, self.critic_params, 1.0 - c.tau)
        self.updates += 1
        return {**as_metrics(metrics), **self.actor_metrics, "alpha": float(self.temperature.alpha)}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(), "log_alpha": self.temperature.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.temperature.opt.state_dict(),
            "generator": self.generator.get_state(), "updates": self.updates,
            "actor_metrics": copy.deepcopy(self.actor_metrics),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        with torch.no_grad():
            self.temperature.log_alpha.copy_(state["log_alpha"])
        self.temperature.opt.load_state_dict(state["alpha_opt"])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])
        self.actor_metrics = copy.deepcopy(state["actor_metrics"])

    def parameters(self) -> list[torch.Tensor]:
        return [t for m in (self.actor, self.critic, self.critic_target, self.temperature)
                for t in (*m.parameters(), *m.buffers())]
