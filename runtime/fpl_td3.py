"""FPL-TD3: Twin Delayed DDPG on a vector of fulfillment Q-values, composed by an FPL utility (`--algo fpl-td3`).

Follows Fujimoto, van Hoof & Meger, "Addressing Function Approximation Error in Actor-Critic Methods" (ICML 2018),
with BPG's FPL parts (see `fplc.runtime.bpg`) in place of TD3's scalar critic and scalar actor objective:

* Critics: TWO networks (twins), each with n outputs FQ_i(s, a) ∈ [0, 1]^n behind a sigmoid head (`critic_head`;
  always "linear" with `--no-fpl`, whose single objective is the env's unbounded reward), FQ = (1 − γ)·Q.
* Clipped double-Q target, per objective: y = (1 − γ) r + γ (1 − terminated) · min(FQ′_1, FQ′_2)(s′, ã′), the
  minimum taken separately for each objective (`td_target`). The paper's min is over one scalar; with n
  objectives the per-objective minimum is the pessimistic estimate of each fulfillment — the twin that is lower
  on "angle" need not be the one that is lower on "actuation". Truncated steps bootstrap, terminated ones do not.
* Target policy smoothing: ã′ = clip(π′(s′) + clip(ε, −c, c), −1, 1), ε ~ N(0, σ̃²) (paper: σ̃ = 0.2, c = 0.5).
* Critic loss per twin: L_TD + α_FV · L_FV, each the per-objective RMS over the batch averaged over objectives
  (`rms_per_objective`), L_FV against the observed fulfillment FV_obs of the batch; summed over the twins, so
  each twin gets exactly BPG's single-critic gradient. (Paper: MSE, no L_FV.) Metrics report the twins' mean.
* Delayed policy updates: every `policy_delay` (2) critic updates, one actor step maximising the batch mean of
  u(FQ_1(s, π(s))) — the first twin, as in the paper — then the polyak update of all targets (τ, below).
* Exploration: a = clip(π(s) + N(0, σ²), −1, 1) in the normalised action box, σ = 0.1 (paper).

Departures from the paper besides the FPL parts: target step τ = 0.05 instead of 0.005. With the paper's τ the FQ
critic hardly moved from the sigmoid's initial 0.5 (fq/mean 0.50 → 0.53 over 5k updates) and Pendulum-v1 stayed
at return −1176 after 6k steps (seed 0); τ = 0.02 gave −445, τ = 0.05 gave −207 (fpl-sac, whose targets move at
τ = 0.005 every step rather than every 2nd, reached −182). BPG's own targets move at 0.01 per step (0.1 on
Pendulum); 0.05 every 2nd step is between the two. One seed on one env: check it per env (`[train.fpl-td3]`).
Hidden layers (256, 256) for both networks (the paper's (400, 300); its later public code uses 256-256), batch
256 (paper: 100); uniform-random warm-up for
`learning_starts` = 1000 steps is the loop's (paper: 10k on MuJoCo, 1k in the first version); optional
gradient-norm clipping (`max_grad_norm`, off by default as in the paper; BPG clips at 1).
CleanRL's `td3_continuous_action.py` was checked for the standard details (noise on [-1, 1]-scaled actions,
target action clipped to the box, `global_step % policy_frequency` delay).

Shared FPL pieces for the other learners live here as public names: `FQCritic`, `TwinCritic`, `min_over_twins`,
`fpl_critic_loss`, `DeterministicPolicy`, `gradient_step`, `as_metrics`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .bpg import Critic, mlp, mlp_forward, rms_per_objective, soft_update
from .learner import Learner as LearnerBase
from .learner import LoopConfig, Problem


# ---------------------------------------------------------------------------------------------- hyperparameters
@dataclass
class Config(LoopConfig):
    """FPL-TD3's hyperparameters (the loop's fields come from `LoopConfig`)."""

    batch_size: int = 256  # transitions per gradient step (paper: 100; CleanRL/SB3: 256)
    actor_lr: float = 1e-3  # Adam learning rate of the actor (paper: 1e-3)
    critic_lr: float = 1e-3  # Adam learning rate of both twins (paper: 1e-3)
    tau: float = 0.05  # polyak step of the targets, at each delayed update (paper: 0.005; see the docstring)
    actor_hidden: tuple[int, ...] = (256, 256)  # actor hidden layers (ReLU)
    critic_hidden: tuple[int, ...] = (256, 256)  # hidden layers of each twin (ReLU)
    critic_head: str = "sigmoid"  # "sigmoid": FQ ∈ (0, 1) by construction; "linear" (forced with --no-fpl)
    critic_scale: str = "fq"  # "fq": the last layer outputs FQ's logit; "q": on Q's scale (see critic_output_scale)
    alpha_fv: float = 0.75  # weight α_FV of the observed-value loss L_FV (BPG's default)
    exploration_noise: float = 0.1  # std of the Gaussian action noise while training, in [-1, 1] units
    policy_noise: float = 0.2  # std σ̃ of target policy smoothing noise
    noise_clip: float = 0.5  # the smoothing noise is clipped to [−c, c]
    policy_delay: int = 2  # critic updates per actor (and target) update
    max_grad_norm: float = 0.0  # gradient-norm clip for actor and critics; 0 = off (paper)

    def validate(self) -> None:
        super().validate()
        validate_fpl_fields(self)
        for name in ("actor_lr", "critic_lr"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must lie in (0, 1], got {self.tau}")
        for name in ("exploration_noise", "policy_noise", "noise_clip"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be ≥ 1, got {self.policy_delay}")


def validate_fpl_fields(config) -> None:
    """The checks every FPL learner's config shares (head, α_FV, clip, layer sizes)."""
    if config.critic_head not in ("sigmoid", "linear"):
        raise ValueError(f"critic_head must be 'sigmoid' or 'linear', got {config.critic_head!r}")
    if config.alpha_fv < 0.0:
        raise ValueError(f"alpha_fv must be ≥ 0, got {config.alpha_fv}")
    if config.critic_scale not in ("q", "fq"):
        raise ValueError(f"critic_scale must be 'q' or 'fq', got {config.critic_scale!r}")
    if config.max_grad_norm < 0.0:
        raise ValueError(f"max_grad_norm must be ≥ 0 (0 = off), got {config.max_grad_norm}")
    for name in ("actor_hidden", "critic_hidden"):
        if not getattr(config, name) or min(getattr(config, name)) < 1:
            raise ValueError(f"{name} must be a non-empty list of positive integers, got {getattr(config, name)}")


# ---------------------------------------------------------------------------------------------- networks
FQCritic = Critic  # BPG's FQ critic (one network, n outputs, sigmoid or linear head), as each twin


class TwinCritic(nn.Module):
    """Two independently initialised FQ critics; `forward` stacks them: (2, batch, n)."""

    def __init__(self, obs_dim: int, act_dim: int, n_objectives: int, hidden: tuple[int, ...], head: str,
                 scale: float = 1.0):
        super().__init__()
        self.q1 = FQCritic(obs_dim, act_dim, n_objectives, hidden, head, scale)
        self.q2 = FQCritic(obs_dim, act_dim, n_objectives, hidden, head, scale)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.stack([self.q1(obs, action), self.q2(obs, action)])


def min_over_twins(fq: torch.Tensor) -> torch.Tensor:
    """(2, batch, n) -> (batch, n): the lower twin, chosen separately for every sample and objective."""
    return torch.minimum(fq[0], fq[1])


class DeterministicPolicy(nn.Module):
    """obs -> tanh(body(obs)[..., :act_dim]) mapped onto the env's box; the exported policy (script/trace/ONNX).

    `body` is a copy of the actor's network: TD3's outputs exactly the action, SAC's the mean then log std."""

    def __init__(self, body: nn.Module, act_dim: int, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.body = body
        self.act_dim = act_dim
        self.register_buffer("scale", torch.as_tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("bias", torch.as_tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.body(obs)[..., : self.act_dim]) * self.scale + self.bias


# ---------------------------------------------------------------------------------------------- learning
def td_target(reward: torch.Tensor, terminated: torch.Tensor, next_fq: torch.Tensor, gamma: float) -> torch.Tensor:
    """(1 − γ) r + γ (1 − terminated) · min over the twins of FQ′(s′, ã′), per objective. next_fq: (2, batch, n)."""
    return (1.0 - gamma) * reward + gamma * (1.0 - terminated) * min_over_twins(next_fq)


def fpl_critic_loss(fq: torch.Tensor, target: torch.Tensor, fv: torch.Tensor, alpha_fv: float):
    """Twins' loss Σ_i [L_TD(i) + α_FV · L_FV(i)] (each twin gets BPG's gradient) and metrics (twins' mean).

    fq: (2, batch, n) online values; target, fv: (batch, n), no gradient."""
    loss_td = torch.stack([rms_per_objective(target - q) for q in fq])
    loss_fv = torch.stack([rms_per_objective(fv - q) for q in fq])
    per_twin = loss_td + alpha_fv * loss_fv
    metrics = {"loss/critic": per_twin.mean(), "loss/td": loss_td.mean(), "loss/fv": loss_fv.mean(),
               "fq/mean": fq.mean(), "fq/target_mean": target.mean()}
    return per_twin.sum(), metrics


def gradient_step(optimizer: torch.optim.Optimizer, params: list[torch.Tensor], loss: torch.Tensor,
                  max_norm: float) -> None:
    """Backward into `params` only (the actor's loss does not touch the critic's .grad), optional norm clip, step."""
    for p in params:
        p.grad = None
    loss.backward(inputs=params)
    if max_norm > 0.0:
        torch.nn.utils.clip_grad_norm_(params, max_norm)
    optimizer.step()


def as_metrics(metrics: dict) -> dict:
    """Tensors -> floats (per-objective ones -> lists), as the loop writes them."""
    out = {}
    for name, value in metrics.items():
        if isinstance(value, torch.Tensor):
            value = value.detach()
            value = value.tolist() if value.ndim else float(value)
        out[name] = value
    return out


def obs_tensor(obs) -> torch.Tensor:
    return torch.as_tensor(np.asarray(obs), dtype=torch.float32)


def critic_output_scale(config) -> float:
    """critic_scale "q": the critic's last layer outputs on Q's scale, FQ = head((1 − γ)·z), so that Adam's
    per-step change of the values relative to the reward is CrossQ's/SAC's own (see fpl_crossq's docstring);
    "fq": FQ = head(z), BPG's parametrisation."""
    return 1.0 - config.gamma if config.critic_scale == "q" else 1.0


def critic_head(problem: Problem, config) -> str:
    """--no-fpl's objective is the env's reward, not a fulfillment: it always gets the linear head."""
    return "linear" if problem.no_fpl else config.critic_head


# ---------------------------------------------------------------------------------------------- the learner
class Learner(LearnerBase):
    algo = "fpl-td3"
    extra_metrics = ("fq/target_mean",)

    def __init__(self, problem: Problem, config: Config):
        config.validate()
        self.problem, self.config = problem, config
        obs_dim, act_dim, n = problem.obs_dim, problem.act_dim, problem.n_objectives
        head = critic_head(problem, config)
        self.actor = mlp([obs_dim, *config.actor_hidden, act_dim])
        self.actor_linears = [m for m in self.actor if isinstance(m, nn.Linear)]
        self.critic = TwinCritic(obs_dim, act_dim, n, config.critic_hidden, head, critic_output_scale(config))
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_target_linears = [m for m in self.actor_target if isinstance(m, nn.Linear)]
        self.critic_target = copy.deepcopy(self.critic)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=config.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic_params, lr=config.critic_lr, fused=True)
        self.utility = problem.utility
        # Every random number after construction (exploration, smoothing noise) comes from here.
        self.generator = torch.Generator().manual_seed(int(problem.seed))
        self.updates = 0
        self.actor_metrics: dict = {}  # the latest actor step's metrics, reported between delayed steps

    # ------------------------------------------------------------------ acting
    def _pi(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(mlp_forward(self.actor_linears, obs))

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._pi(obs_tensor(obs)).numpy()

    @torch.no_grad()
    def explore(self, obs: np.ndarray) -> np.ndarray:
        action = self._pi(obs_tensor(obs))
        noise = self.config.exploration_noise * torch.randn(action.shape, generator=self.generator)
        return (action + noise).clamp(-1.0, 1.0).numpy()

    def policy(self) -> nn.Module:
        body = copy.deepcopy(self.actor).requires_grad_(False)
        return DeterministicPolicy(body, self.problem.act_dim, self.problem.action_low, self.problem.action_high).eval()

    # ------------------------------------------------------------------ learning
    def target(self, batch: dict) -> torch.Tensor:
        """The smoothed clipped-double-Q target of `td_target` for a batch (draws the smoothing noise)."""
        c = self.config
        with torch.no_grad():
            next_obs = batch["next_obs"]
            pi_next = torch.tanh(mlp_forward(self.actor_target_linears, next_obs))
            noise = (c.policy_noise * torch.randn(pi_next.shape, generator=self.generator)).clamp(-c.noise_clip,
                                                                                                    c.noise_clip)
            next_action = (pi_next + noise).clamp(-1.0, 1.0)
            return td_target(batch["reward"], batch["terminated"], self.critic_target(next_obs, next_action), c.gamma)

    def update(self, batch: dict) -> dict:
        c = self.config
        target = self.target(batch)
        loss_c, metrics = fpl_critic_loss(self.critic(batch["obs"], batch["action"]), target, batch["fv"], c.alpha_fv)
        gradient_step(self.critic_opt, self.critic_params, loss_c, c.max_grad_norm)

        if self.updates % c.policy_delay == 0:
            fq_pi = self.critic.q1(batch["obs"], self._pi(batch["obs"]))
            u = self.utility(fq_pi)
            loss_a = -u.mean()
            # Only into the actor's weights: the gradient flows through the critic to the action.
            gradient_step(self.actor_opt, self.actor_params, loss_a, c.max_grad_norm)
            soft_update(list(self.actor_target.parameters()), self.actor_params, 1.0 - c.tau)
            soft_update(list(self.critic_target.parameters()), self.critic_params, 1.0 - c.tau)
            self.actor_metrics = as_metrics({"loss/actor": loss_a, "utility": u.mean(), "fq_pi": fq_pi.mean(dim=0)})
        self.updates += 1
        return {**as_metrics(metrics), **self.actor_metrics}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "generator": self.generator.get_state(), "updates": self.updates,
            "actor_metrics": copy.deepcopy(self.actor_metrics),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])
        self.actor_metrics = copy.deepcopy(state["actor_metrics"])

    def parameters(self) -> list[torch.Tensor]:
        return [t for m in (self.actor, self.critic, self.actor_target, self.critic_target)
                for t in (*m.parameters(), *m.buffers())]
