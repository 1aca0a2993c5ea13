"""Balanced Policy Gradient (BPG): DDPG on a vector of fulfillment Q-values, composed by an FPL utility.

Read top to bottom: the hyperparameters, the networks, acting with parameter noise, `update` (one gradient step
of critic and actor on a batch) and `soft_update` (polyak targets). The loop that collects experience, evaluates
and checkpoints is `fplc.runtime.train`.

What the paper specifies, and where this file fills in what it leaves open (docs/training.md has the list):

* Critic: ONE network with n outputs, FQ(s, a) ∈ [0, 1]^n, squashed by a **sigmoid**. FQ-values are bounded by
  construction ((1 − γ)·Q of rewards in [0, 1]), so the head states that fact instead of relying on a clip: the
  TD target built from it stays in [0, 1], and at initialisation every FQ is ≈ 0.5, away from the zero at which a
  conjunction (p ≤ 0) of FQ-values is 0. A linear head clipped into [0, 1] would start with about half of its
  outputs at 0, where the utility is 0 whatever the other objectives do, so early actor gradients would only ever
  push up whichever objective happens to be clipped. (`critic_head = "linear"` selects the alternative;
  `--no-fpl` uses it, because env rewards are not fulfillments.)
* TD target y = (1 − γ) r + γ (1 − terminated) FQ_targ(s′, π_targ(s′)); truncated steps bootstrap.
* Losses: per objective the power mean p = 2 of |error| over the batch (the RMS), averaged over objectives, for
  L_TD and for L_FV against the observed fulfillment values FV_obs (see `fplc.runtime.replay`);
  critic loss = L_TD + α_FV · L_FV.
* Actor: maximise the batch mean of u_FPL(clip(FQ(s, π(s)), 0, 1)) — u_FPL is the spec compiled for torch, which
  clips its inputs into [0, 1] itself (a no-op for the sigmoid head).
  Actions are tanh-bounded in [-1, 1] (what the buffer and critic see) and scaled to the env's box for acting.
* Exploration: performance-based parameter noise — each env step acts with actor weights + N(0, σ(1 − u_last)),
  u_last the latest batch utility; the stored weights are never modified (no perturb-then-restore rounding).
  Departure, off by default: `param_noise_min` puts a floor under that std, which the paper does not have.
* Gradient-norm clipping on both networks; polyak-averaged targets after every update.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.optim.adam import adam

from . import learner as _learner_api
from .learner import LoopConfig, Problem


# ---------------------------------------------------------------------------------------------- hyperparameters
@dataclass
class BPGConfig(LoopConfig):
    """BPG's hyperparameters (the loop's `LoopConfig` fields first: gamma, batch_size, buffer_size,
    learning_starts, updates_per_step, eval_episodes). Defaults are the authors'; per-env overrides live next to
    the spec (`specs/<name>.train.toml`, table `[train]`)."""

    actor_lr: float = 3e-3  # Adam learning rate of the actor
    critic_lr: float = 3e-3  # Adam learning rate of the critic
    polyak: float = 0.99  # fraction of the target networks kept at each update (1 − τ)
    actor_hidden: tuple[int, ...] = (32, 32)  # actor hidden layers (ReLU)
    critic_hidden: tuple[int, ...] = (400, 300)  # critic hidden layers (ReLU)
    critic_head: str = "sigmoid"  # "sigmoid": FQ ∈ (0, 1) by construction; "linear": unbounded (no-fpl)
    alpha_fv: float = 0.75  # weight α_FV of the observed-value loss L_FV
    param_noise: float = 0.05  # σ: actor-weight noise std when utility is 0; scaled by (1 − u_last)
    param_noise_min: float = 0.0  # floor on σ(1 − u_last): 0 (the authors') lets exploration vanish as u → 1
    max_grad_norm: float = 1.0  # gradient-norm clip for actor and critic

    def validate(self) -> None:
        super().validate()
        if self.critic_head not in ("sigmoid", "linear"):
            raise ValueError(f"critic_head must be 'sigmoid' or 'linear', got {self.critic_head!r}")
        if not 0.0 <= self.polyak < 1.0:
            raise ValueError(f"polyak must lie in [0, 1), got {self.polyak}")
        for name in ("actor_lr", "critic_lr", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.alpha_fv < 0 or self.param_noise < 0 or self.param_noise_min < 0:
            raise ValueError("alpha_fv, param_noise and param_noise_min must be ≥ 0")


Config = BPGConfig  # the name every learner module exports (fplc.runtime.learner)


# ---------------------------------------------------------------------------------------------- networks
def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def mlp_forward(linears: list[nn.Linear], x: torch.Tensor) -> torch.Tensor:
    """The MLP without a module call per layer: with one thread, nn.Module's per-call machinery (hooks, dispatch)
    cost about as much as the small layers' arithmetic."""
    for layer in linears[:-1]:
        x = F.relu(F.linear(x, layer.weight, layer.bias))
    return F.linear(x, linears[-1].weight, linears[-1].bias)


class Actor(nn.Module):
    """π(s) ∈ [-1, 1]^m (tanh); `scale`/`bias` map it onto the env's action box and travel with the weights."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim])
        self.linears = [m for m in self.net if isinstance(m, nn.Linear)]
        self.register_buffer("scale", torch.as_tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("bias", torch.as_tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(mlp_forward(self.linears, obs))

    def to_env(self, action: torch.Tensor) -> torch.Tensor:
        return action * self.scale + self.bias


class Critic(nn.Module):
    """FQ(s, a): one network, one output per objective."""

    def __init__(self, obs_dim: int, act_dim: int, n_objectives: int, hidden: tuple[int, ...], head: str,
                 scale: float = 1.0):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, n_objectives])
        self.linears = [m for m in self.net if isinstance(m, nn.Linear)]
        self.head = head
        self.scale = scale  # the last layer's output × this before the head (the other learners' critic_scale)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out = mlp_forward(self.linears, torch.cat([obs, action], dim=-1))
        if self.scale != 1.0:
            out = out * self.scale
        return torch.sigmoid(out) if self.head == "sigmoid" else out


class Agent(nn.Module):
    """Actor, critic, their targets and optimisers: everything a checkpoint must hold about the learner."""

    def __init__(self, obs_dim, act_dim, n_objectives, low, high, config: BPGConfig):
        super().__init__()
        self.actor = Actor(obs_dim, act_dim, config.actor_hidden, low, high)
        self.critic = Critic(obs_dim, act_dim, n_objectives, config.critic_hidden, config.critic_head)
        self.actor_target = Actor(obs_dim, act_dim, config.actor_hidden, low, high)
        self.critic_target = Critic(obs_dim, act_dim, n_objectives, config.critic_hidden, config.critic_head)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        # Fixed lists: load_state_dict copies into these same tensors, and walking the modules on every update
        # (as .parameters() does) was a measurable share of an update.
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.actor_target_params = list(self.actor_target.parameters())
        self.critic_target_params = list(self.critic_target.parameters())
        # The fused kernel does Adam's elementwise work in one pass; with the per-tensor loop it was ~30 % of an
        # update (the critic has 120k weights).
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr, fused=True)
        self.config = config

    def state_dict_full(self) -> dict:
        return {
            "networks": self.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
        }

    def load_state_dict_full(self, state: dict) -> None:
        self.load_state_dict(state["networks"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])


# ---------------------------------------------------------------------------------------------- acting
@torch.no_grad()
def act(actor: Actor, obs: np.ndarray, noise_std: float = 0.0, generator: torch.Generator | None = None) -> np.ndarray:
    """The actor's action in [-1, 1]^m for one observation, with weights + N(0, noise_std²) when noise_std > 0.

    The perturbed weights exist only inside this call (a functional forward), so the actor is left exactly as
    it was — perturbing in place and subtracting the noise again would not restore float32 weights exactly.
    """
    x = torch.as_tensor(obs, dtype=torch.float32)
    linears = actor.linears
    for i, layer in enumerate(linears):
        weight, bias = layer.weight, layer.bias
        if noise_std > 0.0:
            weight = weight + noise_std * torch.randn(weight.shape, generator=generator)
            bias = bias + noise_std * torch.randn(bias.shape, generator=generator)
        x = F.linear(x, weight, bias)
        if i < len(linears) - 1:
            x = F.relu(x)
    return torch.tanh(x).numpy()


def noise_std(config: BPGConfig, u_last: float | None) -> float:
    """σ(1 − u_last), at least `param_noise_min`: explore less as the policy fulfils the spec better; σ when
    nothing is known yet. The floor is not the paper's (its default 0 keeps the authors' schedule, bit for bit)."""
    if u_last is None:
        return max(config.param_noise, config.param_noise_min)
    return max(config.param_noise * (1.0 - min(max(u_last, 0.0), 1.0)), config.param_noise_min)


# ---------------------------------------------------------------------------------------------- learning
def rms_per_objective(error: torch.Tensor) -> torch.Tensor:
    """Mean over objectives of M_2(|error|) over the batch: error (batch, n) -> scalar.

    d√m/de_i = e_i / (N·√m) is bounded for every m > 0; only m = 0 exactly gives 0/0, so a clamp far below any
    real error (it changes no loss value measurably) keeps the gradient finite there, and zero.
    """
    return error.square().mean(dim=0).clamp_min(1e-30).sqrt().mean()


def critic_loss(agent: Agent, batch: dict[str, torch.Tensor], config: BPGConfig) -> tuple[torch.Tensor, dict]:
    with torch.no_grad():
        next_action = agent.actor_target(batch["next_obs"])
        next_fq = agent.critic_target(batch["next_obs"], next_action)
        target = (1.0 - config.gamma) * batch["reward"] + config.gamma * (1.0 - batch["terminated"]) * next_fq
    fq = agent.critic(batch["obs"], batch["action"])
    loss_td = rms_per_objective(target - fq)
    loss_fv = rms_per_objective(batch["fv"] - fq)
    loss = loss_td + config.alpha_fv * loss_fv
    return loss, {"loss/td": loss_td, "loss/fv": loss_fv, "loss/critic": loss, "fq/mean": fq.mean()}


def actor_loss(agent: Agent, batch: dict[str, torch.Tensor], utility: Callable):
    """−mean u(FQ(s, π(s))). The compiled utility itself applies clip(FQ, 0, 1) — its documented input rule, with a
    straight-through gradient so an overshooting critic still tells the actor which way is better."""
    fq = agent.critic(batch["obs"], agent.actor(batch["obs"]))
    u = utility(fq)
    return -u.mean(), {"loss/actor": -u.mean(), "utility": u.mean(), "fq_pi": fq.mean(dim=0)}


def update(agent: Agent, batch: dict[str, torch.Tensor], utility: Callable) -> dict:
    """One gradient step of the critic, then of the actor, then the polyak targets. Returns float metrics.

    The networks' backward passes are written out (`mlp_forward_saved`, `mlp_backward`) with the kernels autograd
    would call, in its order, so the weights are bit for bit those of `update_autograd`, the same step through
    autograd (tests/test_runtime_bpg.py checks it); only the losses and the utility, which act on (batch, n)
    tensors, go through autograd. It saves autograd's graph of ≈ 40 nodes per backward pass and, with
    `adam_step`, `Adam.step`'s per-call bookkeeping (measured in docs/performance.md, "Training speed"). Agents
    whose networks are not this module's `Actor` and `Critic` (a test's stand-in) take `update_autograd`.
    Parameters' `.grad` is left unset: the gradients go to the optimiser directly."""
    if not (type(agent.actor) is Actor and type(agent.critic) is Critic and type(agent.actor_target) is Actor
            and type(agent.critic_target) is Critic):
        return update_autograd(agent, batch, utility)
    config = agent.config
    critic_w, critic_b = agent.critic_params[0::2], agent.critic_params[1::2]
    actor_w, actor_b = agent.actor_params[0::2], agent.actor_params[1::2]
    sigmoid = agent.critic.head == "sigmoid"
    obs = batch["obs"]

    # critic: forward with the layers' inputs kept, the losses through autograd from the head's input, backward
    with torch.no_grad():
        next_fq = agent.critic_target(batch["next_obs"], agent.actor_target(batch["next_obs"]))
        target = (1.0 - config.gamma) * batch["reward"] + config.gamma * (1.0 - batch["terminated"]) * next_fq
        z, inputs = mlp_forward_saved(critic_w, critic_b, torch.cat([obs, batch["action"]], dim=-1))
    z.requires_grad_(True)
    fq = torch.sigmoid(z) if sigmoid else z
    loss_td = rms_per_objective(target - fq)
    loss_fv = rms_per_objective(batch["fv"] - fq)
    loss_c = loss_td + config.alpha_fv * loss_fv
    (grad_z,) = torch.autograd.grad(loss_c, z)
    metrics = {"loss/td": loss_td, "loss/fv": loss_fv, "loss/critic": loss_c, "fq/mean": fq.mean()}
    clip_and_step(agent.critic_opt, agent.critic_params,
                  mlp_backward(critic_w, inputs, grad_z, weight_grads=True, input_grad=False)[0], config.max_grad_norm)

    # actor: π(s) and FQ(s, π(s)) forward, the utility through autograd, then back through the critic to the action
    # (no critic weight gradients) and into the actor's weights
    with torch.no_grad():
        za, actor_inputs = mlp_forward_saved(actor_w, actor_b, obs)
        action = torch.tanh(za)
        z, inputs = mlp_forward_saved(critic_w, critic_b, torch.cat([obs, action], dim=-1))
    z.requires_grad_(True)
    fq = torch.sigmoid(z) if sigmoid else z
    u = utility(fq)
    loss_a = -u.mean()
    (grad_z,) = torch.autograd.grad(loss_a, z)
    _, grad_in = mlp_backward(critic_w, inputs, grad_z, weight_grads=False, input_grad=True)
    with torch.no_grad():
        grad_za = torch.ops.aten.tanh_backward(grad_in.narrow(1, obs.shape[1], action.shape[1]), action)
    clip_and_step(agent.actor_opt, agent.actor_params,
                  mlp_backward(actor_w, actor_inputs, grad_za, weight_grads=True, input_grad=False)[0],
                  config.max_grad_norm)

    soft_update(agent.actor_target_params, agent.actor_params, config.polyak)
    soft_update(agent.critic_target_params, agent.critic_params, config.polyak)
    metrics.update({"loss/actor": loss_a, "utility": u.mean(), "fq_pi": fq.mean(dim=0)})
    return float_metrics(metrics)


def mlp_forward_saved(weights: list[torch.Tensor], biases: list[torch.Tensor],
                      x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """`mlp_forward` (call it under no_grad) that also returns every layer's input, for `mlp_backward`: the kernels
    of F.linear on a batch (addmm with the transposed weight) and of F.relu (clamp_min, here in place on the
    product's fresh output: the same values)."""
    inputs = [x]
    for weight, bias in zip(weights[:-1], biases[:-1]):
        x = torch.addmm(bias, x, weight.t()).clamp_min_(0.0)
        inputs.append(x)
    return torch.addmm(biases[-1], x, weights[-1].t()), inputs


@torch.no_grad()
def mlp_backward(weights: list[torch.Tensor], inputs: list[torch.Tensor], grad: torch.Tensor, weight_grads: bool,
                 input_grad: bool) -> tuple[list[torch.Tensor] | None, torch.Tensor | None]:
    """The backward pass of `mlp_forward_saved` from the gradient at its output: ([dW0, db0, dW1, db1, ...] in the
    parameters' order, or None) and the gradient at its input (or None).

    These are autograd's own formulas for addmm with a transposed weight and for relu (torch's
    FunctionsManual.cpp `mm_mat1_backward` / `mm_mat2_backward`, `threshold_backward`, and the bias gradient as
    the engine reduces a broadcast one, a sum over the batch), so each value is bit for bit what
    `loss.backward()` gives. (Under no_grad: the weights require gradients, and their products must not record
    a graph of their own.)"""
    grads: list[torch.Tensor] = []
    for i in range(len(weights) - 1, -1, -1):
        if weight_grads:
            grads.append(grad.sum(0))
            grads.append(torch.mm(grad.t(), inputs[i]))
        if i > 0:
            grad = torch.ops.aten.threshold_backward(torch.mm(grad, weights[i]), inputs[i], 0.0)
        elif input_grad:
            grad = torch.mm(grad, weights[0])
    return (grads[::-1] if weight_grads else None), (grad if input_grad else None)


def update_autograd(agent: Agent, batch: dict[str, torch.Tensor], utility: Callable) -> dict:
    """`update` through autograd: the reference the written-out backward passes are tested against bit for bit,
    and the path for agents with other networks."""
    config = agent.config
    loss_c, metrics = critic_loss(agent, batch, config)
    step(agent.critic_opt, agent.critic_params, loss_c, config.max_grad_norm)

    loss_a, actor_metrics = actor_loss(agent, batch, utility)
    # Only into the actor's weights: the gradient flows through the critic to the action, and autograd skips the
    # critic's weight gradients entirely (nothing is accumulated into them either).
    step(agent.actor_opt, agent.actor_params, loss_a, config.max_grad_norm)

    soft_update(agent.actor_target_params, agent.actor_params, config.polyak)
    soft_update(agent.critic_target_params, agent.critic_params, config.polyak)
    metrics.update(actor_metrics)
    return float_metrics(metrics)


def float_metrics(metrics: dict[str, torch.Tensor]) -> dict:
    out = {}
    for name, value in metrics.items():
        value = value.detach()
        out[name] = value.tolist() if value.ndim else float(value)
    return out


def step(optimizer: torch.optim.Optimizer, params: list[torch.Tensor], loss: torch.Tensor, max_norm: float) -> None:
    """Backward into `params` only, then `clip_and_step`."""
    for p in params:
        p.grad = None
    loss.backward(inputs=params)
    clip_and_step(optimizer, params, [p.grad for p in params], max_norm)


def clip_and_step(optimizer: torch.optim.Optimizer, params: list[torch.Tensor], grads: list[torch.Tensor],
                  max_norm: float) -> None:
    """Clip the norm of `params`' gradients `grads` to `max_norm`, then take the optimiser step.

    The clip is torch's `clip_grad_norm_` arithmetic (total 2-norm over all parameters, coefficient
    max_norm / (norm + 1e-6) capped at 1) without its per-call argument handling, which with one thread cost as
    much as the arithmetic on the small actor.
    """
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, (max_norm / (total + 1e-6)).clamp(max=1.0))
    adam_step(optimizer, params, grads)


def adam_step(optimizer: torch.optim.Optimizer, params: list[torch.Tensor], grads: list[torch.Tensor]) -> None:
    """`optimizer.step()` with `grads` as the gradients of `params`, for an Adam of one parameter group.

    Once Adam's state exists this calls the functional `torch.optim.adam.adam` itself, with the arguments
    `Adam.step` passes it (read from the group, so a loaded or changed optimiser is honoured): the same kernels
    on the same tensors, without `step`'s per-call bookkeeping (profiler scope, grad-mode switch, the state
    walk of `_init_group`), which cost more than the fused kernel on the actor. The first step, and any other
    kind of optimiser, go through `step()`."""
    group = optimizer.param_groups[0] if len(optimizer.param_groups) == 1 else None
    state = optimizer.state
    if group is None or not isinstance(optimizer, torch.optim.Adam) or group["amsgrad"] or \
            len(group["params"]) != len(params) or any(a is not b for a, b in zip(group["params"], params)) or \
            not all(p in state for p in params):
        for p, g in zip(params, grads):
            p.grad = g
        optimizer.step()
        for p in params:
            p.grad = None  # as the later steps leave it: no stale gradient held
        return
    entries = [state[p] for p in params]
    beta1, beta2 = group["betas"]
    adam(params, grads, [e["exp_avg"] for e in entries], [e["exp_avg_sq"] for e in entries], [],
         [e["step"] for e in entries], amsgrad=False, has_complex=False, beta1=beta1, beta2=beta2, lr=group["lr"],
         weight_decay=group["weight_decay"], eps=group["eps"], maximize=group["maximize"], foreach=group["foreach"],
         capturable=group["capturable"], differentiable=group["differentiable"], fused=group["fused"],
         grad_scale=getattr(optimizer, "grad_scale", None), found_inf=getattr(optimizer, "found_inf", None),
         decoupled_weight_decay=group["decoupled_weight_decay"])


@torch.no_grad()
def soft_update(target, source, polyak: float) -> None:
    """target ← polyak · target + (1 − polyak) · source, for every parameter (one fused call).

    `target` and `source` are modules or equally ordered lists of their parameters."""
    if isinstance(target, nn.Module):
        target, source = list(target.parameters()), list(source.parameters())
    torch._foreach_lerp_(target, source, 1.0 - polyak)


def to_torch(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {name: torch.from_numpy(value) for name, value in batch.items()}


def identity_utility(fq: torch.Tensor) -> torch.Tensor:
    """The `--no-fpl` ablation's utility: the single (scaled) Q-value of the env's reward."""
    return fq[..., 0]


# ---------------------------------------------------------------------------------------------- the learner
class Policy(nn.Module):
    """The deterministic policy in the env's units: obs -> actor(obs) · scale + bias (export, load_policy)."""

    def __init__(self, actor: Actor):
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor.to_env(self.actor(obs))


class Learner(_learner_api.Learner):
    """BPG behind the learner interface: `Agent` + parameter-noise exploration + `update`, as in the paper."""

    algo = "bpg"

    def __init__(self, problem: Problem, config: BPGConfig):
        if problem.no_fpl and config.critic_head == "sigmoid":
            config = replace(config, critic_head="linear")  # env rewards are not fulfillments: unbounded FQ
        self.config, self.problem = config, problem
        self.agent = Agent(problem.obs_dim, problem.act_dim, problem.n_objectives, problem.action_low,
                           problem.action_high, config)
        self.noise_gen = torch.Generator().manual_seed(problem.seed + 1)
        self.u_last: float | None = None  # the latest batch utility: parameter noise shrinks as it grows

    def explore(self, obs: np.ndarray, actor: Actor | None = None) -> np.ndarray:
        """Parameter-noise exploration; `actor`: the same weights in another layout (a batched seed's copies)."""
        u_last = None if self.problem.no_fpl else self.u_last
        return act(self.agent.actor if actor is None else actor, obs, noise_std(self.config, u_last), self.noise_gen)

    def act(self, obs: np.ndarray, actor: Actor | None = None) -> np.ndarray:
        return act(self.agent.actor if actor is None else actor, obs)

    def update(self, batch: dict) -> dict:
        metrics = update(self.agent, batch, self.problem.utility)
        self.u_last = metrics["utility"]
        return metrics

    def policy(self) -> nn.Module:
        return Policy(self.agent.actor)

    def parameters(self):
        return list(self.agent.parameters())

    def state_dict(self) -> dict:
        return {**self.agent.state_dict_full(), "noise_gen": self.noise_gen.get_state(), "u_last": self.u_last}

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict_full(state)
        self.noise_gen.set_state(state["noise_gen"])
        self.u_last = state["u_last"]
