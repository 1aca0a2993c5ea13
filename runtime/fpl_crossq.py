"""FPL-CrossQ: CrossQ's critic on a vector of fulfillment Q-values, under the fpl-sac actor (`--algo fpl-crossq`).

Follows Bhatt et al., "CrossQ: Batch Normalization in Deep RL for Greater Sample Efficiency and Simplicity"
(ICLR 2024), as implemented in SBX (`sbx/crossq/`, `sbx/common/jax_layers.py`) and sb3-contrib
(`sb3_contrib/crossq/`, `sb3_contrib/common/torch_layers.py`), with BPG's FPL parts (see `fplc.runtime.bpg`) and
fpl-sac's actor, temperature and (1 − γ)-scaled soft target (see `fplc.runtime.fpl_sac` for that derivation):

* Critics: twin FQ networks, each BatchRenorm(input) → [Linear → ReLU → BatchRenorm] per hidden layer →
  Linear(n) → sigmoid head (`critic_head`; linear with `--no-fpl`), as SBX's `Critic` orders its layers.
* NO target networks. The critic is run once, in train mode, on the concatenation of (s, a) and (s′, a′ ~ π(s′)),
  so that its batch statistics are those of the mixture of both distributions (the paper's central point; the
  split halves give FQ(s, a) and FQ(s′, a′)); the target is the soft TD target of `fpl_sac.soft_td_target` built
  from the second half (detached; per-objective minimum of the twins; clipped into [0, 1] for the sigmoid head).
  a′ is sampled from the actor without gradient, as in SBX and sb3-contrib.
* The actor and α step every `policy_delay` = 3 critic steps (SBX and sb3-contrib's default), maximising
  u(min twins FQ(s, a)) − (1 − γ) α log π, with the critic in eval mode (running statistics), as both do.
* Adam with β1 = 0.5 for actor and critic (the paper's and SBX's choice; SBX's comment: "only little overall
  improvement"); α's Adam keeps the default β1 = 0.9, as in SBX. Learning rate 1e-3, batch 256 (SBX's defaults).
* `BatchRenorm1d` (Ioffe 2017, "Batch Renormalization"): in train mode x̂ = (x − μ_B)/σ_B · r + d with
  r = clip(σ_B/σ, 1/r_max, r_max), d = clip((μ_B − μ)/σ, −d_max, d_max), both without gradient, μ, σ the
  running statistics (momentum 0.01, torch's convention = SBX's 0.99, ε = 1e-3); eval mode normalises with the
  running statistics. For `renorm_warmup` train-mode steps r_max = 1 and d_max = 0 (plain BatchNorm), then
  r_max = 3, d_max = 5 — SBX's hard switch, its default warm-up of 100k steps. `renorm_relax` > 0 instead
  relaxes them linearly from (1, 0) to (3, 5) over that many steps, as Ioffe's paper does. Note: with 100k the
  renormalisation never starts within a 20k–60k-step budget, i.e. CrossQ is then BatchNorm throughout (exactly as
  SBX's CrossQ would be on that budget).

* The critic's last layer outputs on Q's scale: FQ = head((1 − γ)·z), z = the network's output
  (`critic_scale = "q"`, the default). This is a departure from BPG, whose network outputs FQ's logit directly
  (`"fq"`), and it is what makes CrossQ work under FQ = (1 − γ) Q: Adam moves every weight by about the learning
  rate whatever the loss's scale, so a last layer that outputs FQ directly moves the values 1/(1 − γ) = 100 times
  further per step, relative to the per-step reward (1 − γ) r, than CrossQ's own Q-scale critic does; without a
  target network to average that out, the TD target chases it. With "q" and a linear head, fpl-crossq on rewards r
  is exactly CrossQ on Q (tests/test_learners.py, `test_crossq_critic_scale_q_is_crossq_on_q_itself`).

Measured with benchmarks/crossq_probe.py (Pendulum-v1, one thread; returns of the deterministic policy):
with "fq" fpl-crossq did not learn Pendulum, with or without FPL (--no-fpl with sb3-contrib's settings: −1046 at
3k, where sb3-contrib's CrossQ reaches −168 at 4k on this loop's 1,000 warm-up steps). From the same weights,
on the same batches (benchmarks/crossq_compare.py), one update left fpl-crossq's "fq" critic 25 times its values'
size away from sb3-contrib's (4.9e-2 against values of 0.002); on Q's scale the two agreed to 1 % (0.3 % after 25
updates, the rest BatchRenorm's biased variance and rounding). The same --no-fpl run with rewards × 1/(1 − γ) and
α₀ × 1/(1 − γ) (`--reward-scale 100`) reached −147 at 4k. With "q", FPL on specs/pendulum.fpl, default settings:
seed 0 −496 / −741 / −195 at 4k / 5k / 6k, seed 1 −747 / −134 / −138.
The benchmark's numbers are in docs/benchmarks.md.

The initial temperature and exploration (measured on Hopper-v5; the numbers are in docs/training.md, "Which
learner"). With `alpha_init` = 0.1 (fpl-sac's reasoning: entropy must not swamp a [0, 1] utility) fpl-crossq
first settles on a policy that dives forward and falls after ~150 steps, and stays there for thousands of steps
or the whole run — with `--no-fpl` on the env's own reward as well, so the plateau is not the spec's alone.
α₀ = 1 (sb3-contrib's CrossQ value; `--set alpha_init=1`) lets entropy dominate for the first few thousand
steps, until log α's Adam has brought α down to where the target entropy holds it, and that early exploration is
what leaves the plateau sooner. It is not the learner's default (on Pendulum it costs steps): specs/hopper.train.toml
sets it for Hopper, and the benchmark's `fpl-crossq` rows use 0.1 on every env.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .fpl_sac import (SquashedGaussianActor, Temperature, actor_objective, bounded_log_std, soft_td_target,
                      validate_sac_fields)
from .fpl_td3 import (DeterministicPolicy, as_metrics, critic_head, critic_output_scale, fpl_critic_loss, gradient_step,
                      obs_tensor)
from .learner import Learner as LearnerBase
from .learner import LoopConfig, Problem


# ---------------------------------------------------------------------------------------------- hyperparameters
@dataclass
class Config(LoopConfig):
    """FPL-CrossQ's hyperparameters (the loop's fields come from `LoopConfig`)."""

    batch_size: int = 256  # transitions per gradient step (SBX: 256); the critic sees 2× this (joint pass)
    actor_lr: float = 1e-3  # Adam learning rate of the actor (SBX: 1e-3)
    critic_lr: float = 1e-3  # Adam learning rate of both twins (SBX: 1e-3)
    alpha_lr: float = 1e-3  # Adam learning rate of log α
    adam_beta1: float = 0.5  # Adam β1 of actor and critic (paper/SBX: 0.5)
    actor_hidden: tuple[int, ...] = (256, 256)  # actor hidden layers (ReLU; paper: 256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)  # hidden layers of each twin (paper 2048; see the docstring)
    critic_head: str = "sigmoid"  # "sigmoid": FQ ∈ (0, 1) by construction; "linear" (forced with --no-fpl)
    alpha_fv: float = 0.75  # weight α_FV of the observed-value loss L_FV (BPG's default)
    alpha_init: float = 0.1  # initial temperature α (fulfillment per step per nat; see fpl_sac)
    autotune: bool = True  # tune α to the target entropy; false: α stays alpha_init
    target_entropy_per_dim: float = -1.0  # target entropy H̄ = this × dim(A) (paper: −dim(A))
    policy_delay: int = 3  # critic updates per actor and α update (SBX: 3)
    renorm_momentum: float = 0.01  # BatchRenorm running-statistics step (SBX: momentum 0.99 = keep 99 %)
    renorm_warmup: int = 100_000  # train-mode steps of plain BatchNorm before renormalising (SBX: 100k)
    renorm_relax: int = 0  # steps over which r_max, d_max relax linearly to 3, 5; 0 = at once (SBX)
    max_grad_norm: float = 0.0  # gradient-norm clip for actor and critics; 0 = off (paper)
    actor_renorm: bool = True  # BatchRenorm in the actor too (SBX and sb3-contrib do; False: fpl-sac's plain actor)
    critic_scale: str = "q"  # "q": the last layer on Q's scale, FQ = head((1 − γ)·z) (docstring); "fq": head(z)

    def validate(self) -> None:
        super().validate()
        validate_sac_fields(self)
        if not 0.0 <= self.adam_beta1 < 1.0:
            raise ValueError(f"adam_beta1 must lie in [0, 1), got {self.adam_beta1}")
        if not 0.0 < self.renorm_momentum <= 1.0:
            raise ValueError(f"renorm_momentum must lie in (0, 1], got {self.renorm_momentum}")
        for name in ("renorm_warmup", "renorm_relax"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")


# ---------------------------------------------------------------------------------------------- networks
class BatchRenorm1d(nn.Module):
    """Batch renormalisation over the batch dimension of (batch, features); see the module docstring."""

    def __init__(self, num_features: int, momentum: float = 0.01, eps: float = 1e-3, r_max: float = 3.0,
                 d_max: float = 5.0, warmup: int = 100_000, relax: int = 0):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(num_features))
        self.bias = nn.Parameter(torch.zeros(num_features))
        self.register_buffer("running_mean", torch.zeros(num_features))
        self.register_buffer("running_var", torch.ones(num_features))
        self.register_buffer("steps", torch.tensor(0, dtype=torch.long))  # train-mode forward passes so far
        self.momentum, self.eps, self.r_max, self.d_max = momentum, eps, r_max, d_max
        self.warmup, self.relax = warmup, relax

    def limits(self) -> tuple[float, float]:
        """(r_max, d_max) now: (1, 0) — BatchNorm — during the warm-up, then relaxed to (r_max, d_max)."""
        t = int(self.steps) - self.warmup
        if t < 0:
            return 1.0, 0.0
        frac = 1.0 if self.relax == 0 else min(t / self.relax, 1.0)
        return 1.0 + (self.r_max - 1.0) * frac, self.d_max * frac

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            mean = x.mean(dim=0)
            var = x.var(dim=0, unbiased=False)
            std = (var + self.eps).sqrt()
            running_std = (self.running_var + self.eps).sqrt()
            r_lim, d_lim = self.limits()
            r = (std / running_std).detach().clamp(1.0 / r_lim, r_lim)
            d = ((mean - self.running_mean) / running_std).detach().clamp(-d_lim, d_lim)
            x_hat = (x - mean) / std * r + d
            with torch.no_grad():
                self.running_mean.lerp_(mean.detach(), self.momentum)
                self.running_var.lerp_(var.detach(), self.momentum)
                self.steps += 1
        else:
            x_hat = (x - self.running_mean) / (self.running_var + self.eps).sqrt()
        return x_hat * self.weight + self.bias


class RenormCritic(nn.Module):
    """FQ(s, a) with BatchRenorm on the input and after every hidden activation (SBX's layer order)."""

    def __init__(self, obs_dim: int, act_dim: int, n_objectives: int, hidden: tuple[int, ...], head: str, config):
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden]
        layers: list[nn.Module] = [renorm_layer(sizes[0], config)]
        for width_in, width_out in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(width_in, width_out), nn.ReLU(), renorm_layer(width_out, config)]
        layers.append(nn.Linear(sizes[-1], n_objectives))
        self.net = nn.Sequential(*layers)
        self.head = head
        self.scale = critic_output_scale(config)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out = self.net(torch.cat([obs, action], dim=-1)) * self.scale
        return torch.sigmoid(out) if self.head == "sigmoid" else out


class RenormActor(SquashedGaussianActor):
    """fpl-sac's squashed Gaussian actor with BatchRenorm on the input and after every hidden activation, as
    sb3-contrib's and SBX's CrossQ actors: BatchRenorm(obs) → [Linear → ReLU → BatchRenorm] per hidden layer →
    Linear(2m). Train mode (batch statistics) only for the actor's own loss; eval mode (running statistics) for
    acting and for a′ in the critic's target, as both references do."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], config):
        nn.Module.__init__(self)
        sizes = [obs_dim, *hidden]
        layers: list[nn.Module] = [renorm_layer(sizes[0], config)]
        for width_in, width_out in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(width_in, width_out), nn.ReLU(), renorm_layer(width_out, config)]
        layers.append(nn.Linear(sizes[-1], 2 * act_dim))
        self.net = nn.Sequential(*layers)
        self.act_dim = act_dim

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.net(obs).split(self.act_dim, dim=-1)
        return mean, bounded_log_std(raw)

    def folded(self) -> nn.Sequential:
        """The eval-mode network as a plain Linear/ReLU MLP: each BatchRenorm (a per-feature affine map with the
        running statistics) is folded into the Linear after it, so the exported policy has no custom layers."""
        out: list[nn.Module] = []
        pending = None  # (scale, shift) of a BatchRenorm waiting for its Linear
        for module in self.net:
            if isinstance(module, BatchRenorm1d):
                std = (module.running_var + module.eps).sqrt()
                scale = module.weight / std
                pending = (scale, module.bias - module.running_mean * scale)
            elif isinstance(module, nn.Linear):
                layer = nn.Linear(module.in_features, module.out_features)
                with torch.no_grad():
                    weight, bias = module.weight.clone(), module.bias.clone()
                    if pending is not None:
                        bias = bias + weight @ pending[1]
                        weight = weight * pending[0]
                    layer.weight.copy_(weight)
                    layer.bias.copy_(bias)
                out.append(layer)
                pending = None
            else:
                out.append(copy.deepcopy(module))
        return nn.Sequential(*out).requires_grad_(False)


def renorm_layer(width: int, config) -> BatchRenorm1d:
    return BatchRenorm1d(width, momentum=config.renorm_momentum, warmup=config.renorm_warmup,
                         relax=config.renorm_relax)


class TwinRenormCritic(nn.Module):
    """Two independently initialised renormalised critics; `forward` stacks them: (2, batch, n)."""

    def __init__(self, *args):
        super().__init__()
        self.q1, self.q2 = RenormCritic(*args), RenormCritic(*args)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.stack([self.q1(obs, action), self.q2(obs, action)])


# ---------------------------------------------------------------------------------------------- the learner
class Learner(LearnerBase):
    algo = "fpl-crossq"
    extra_metrics = ("alpha", "entropy", "loss/alpha")

    def __init__(self, problem: Problem, config: Config):
        config.validate()
        self.problem, self.config = problem, config
        obs_dim, act_dim, n = problem.obs_dim, problem.act_dim, problem.n_objectives
        self.head = critic_head(problem, config)
        if config.actor_renorm:
            self.actor = RenormActor(obs_dim, act_dim, config.actor_hidden, config).eval()
        else:
            self.actor = SquashedGaussianActor(obs_dim, act_dim, config.actor_hidden)
        self.critic = TwinRenormCritic(obs_dim, act_dim, n, config.critic_hidden, self.head, config).eval()
        self.temperature = Temperature(config, act_dim)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        betas = (config.adam_beta1, 0.999)
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=config.actor_lr, betas=betas, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic_params, lr=config.critic_lr, betas=betas, fused=True)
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
        return self.actor.sample(obs_tensor(obs), self.generator)[0].clamp(-1.0, 1.0).numpy()

    def policy(self) -> nn.Module:
        if isinstance(self.actor, RenormActor):
            body = self.actor.folded()
        else:
            body = copy.deepcopy(self.actor.net).requires_grad_(False)
        return DeterministicPolicy(body, self.problem.act_dim, self.problem.action_low, self.problem.action_high).eval()

    # ------------------------------------------------------------------ learning
    def joint_forward(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """FQ(s, a) and the soft target from ONE train-mode pass of the critic over [(s, a); (s′, a′)]."""
        c = self.config
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(batch["next_obs"], self.generator)
        size = len(batch["obs"])
        self.critic.train()
        fq_all = self.critic(torch.cat([batch["obs"], batch["next_obs"]]), torch.cat([batch["action"], next_action]))
        self.critic.eval()
        fq, next_fq = fq_all[:, :size], fq_all[:, size:].detach()
        target = soft_td_target(batch["reward"], batch["terminated"], next_fq, next_log_prob, c.gamma,
                                self.temperature.alpha, clip=self.head == "sigmoid")
        return fq, target

    def update(self, batch: dict) -> dict:
        c = self.config
        fq, target = self.joint_forward(batch)
        loss_c, metrics = fpl_critic_loss(fq, target, batch["fv"], c.alpha_fv)
        gradient_step(self.critic_opt, self.critic_params, loss_c, c.max_grad_norm)

        if self.updates % c.policy_delay == 0:
            # the critic is in eval mode here: running statistics, nothing updated by the actor's batch
            # the actor's BatchRenorm (if any) in train mode for its own loss only, as both references do
            self.actor.train()
            loss_a, log_prob, actor_metrics = actor_objective(self.actor, self.critic, batch["obs"], self.utility,
                                                              self.temperature.alpha, c.gamma, self.generator)
            self.actor.eval()
            gradient_step(self.actor_opt, self.actor_params, loss_a, c.max_grad_norm)
            actor_metrics["loss/alpha"] = self.temperature.update(log_prob)
            self.actor_metrics = as_metrics(actor_metrics)
        self.updates += 1
        return {**as_metrics(metrics), **self.actor_metrics, "alpha": float(self.temperature.alpha)}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "log_alpha": self.temperature.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.temperature.opt.state_dict(),
            "generator": self.generator.get_state(), "updates": self.updates,
            "actor_metrics": copy.deepcopy(self.actor_metrics),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        with torch.no_grad():
            self.temperature.log_alpha.copy_(state["log_alpha"])
        self.temperature.opt.load_state_dict(state["alpha_opt"])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])
        self.actor_metrics = copy.deepcopy(state["actor_metrics"])

    def parameters(self) -> list[torch.Tensor]:
        return [t for m in (self.actor, self.critic, self.temperature) for t in (*m.parameters(), *m.buffers())]


# ---------------------------------------------------------------------------------------------- critic width
def _time_updates(widths=(256, 512, 1024, 2048), updates: int = 30) -> None:
    """Print ms per update for each critic width (Pendulum's shapes, batch 256, one thread)."""
    import time

    torch.set_num_threads(1)
    for width in widths:
        problem = Problem(3, 1, 2, np.array([-2.0]), np.array([2.0]), lambda fq: fq.min(dim=-1).values, False, 0)
        learner = Learner(problem, Config(critic_hidden=(width, width)))
        rng = np.random.default_rng(0)
        batch = {k: torch.as_tensor(rng.uniform(0, 1, (256, d)), dtype=torch.float32)
                 for k, d in (("obs", 3), ("action", 1), ("reward", 2), ("next_obs", 3), ("terminated", 1), ("fv", 2))}
        learner.update(batch)
        start = time.perf_counter()
        for _ in range(updates):
            learner.update(batch)
        print(f"critic width {width:5d}: {1e3 * (time.perf_counter() - start) / updates:6.1f} ms per update")


if __name__ == "__main__":
    _time_updates()
