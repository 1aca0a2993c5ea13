"""Many seeds in one process: K independent BPG runs whose updates are one batched computation.

Why: with one thread a BPG update is mostly the fixed cost of ≈200 small tensor operations (docs/performance.md);
stacking K seeds' networks along a leading seed axis pays that cost once for all K, and turns every matrix product
into a batched one (`torch.baddbmm`) that keeps the core busy.

What stays per seed — everything but the arithmetic's layout: each seed is an ordinary `Trainer` (its own env,
eval env, replay buffer, numpy and env random streams, run directory, metrics.csv, checkpoint and lock), and an
ordinary `bpg.Learner` (its own initial weights from `torch.manual_seed(seed)`, noise generator and u_last). The
`StackedBPG` below owns the stacked weights, and each seed's learner's parameters are *views* of its slice, so
acting, evaluation and export read the current weights with no copy. A checkpoint holds the seed's own unstacked
learner state in the single-seed format: any seed of a batch resumes, rolls out and plots like any run.

The update is the single-seed `bpg.update` written for a seed axis: per seed the same losses (RMS over that
seed's batch), the same gradient-norm clip (that seed's total norm) and Adam (torch's fused kernel with that
seed's step counts), and like `bpg.update` it writes the networks' backward passes out, here into buffers kept
between updates. The only difference is the order in which the batched matrix kernels sum, so a seed's weights
agree with the single-seed update's to float32 rounding, not bit for bit (tests/test_batched.py states the
tolerance).

One visible difference in the logs: `Trainer.collect` writes an episode's `train` row before the batched update
of that step has run (it needs every seed's batch), so the loss columns of a `train` row are those of the
update before the episode's last one. The algorithm — weights, actions, evaluations — is unaffected.

A batch on disk is a folder holding `batch.json` (the seeds and their run directories) and one ordinary run
directory per seed: `fplc train --resume FOLDER` resumes them together, `fplc train --resume FOLDER/<run>` one.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import torch
from torch.nn import functional as F
from torch.optim.adam import adam

from fplc.files import atomic_write

from . import bpg
from .learner import Learner
from .train import Progress, RunOptions, Trainer, TrainError, resume, safe_name, start, validate_options

BATCH_FILE = "batch.json"
BATCH_FORMAT = 1
NETWORKS = ("actor_params", "critic_params", "actor_target_params", "critic_target_params")


# ---------------------------------------------------------------------------------------------- seeds
def parse_seeds(text: str) -> list[int]:
    """`"0-7"`, `"0,3,5"`, `"0-3,8"` -> the seeds in the order given. ValueError (with the reason) for an empty
    list, a repeated or negative seed, or anything that is not integers and ranges."""
    items = [item.strip() for item in text.split(",")]
    if not text.strip() or any(not item for item in items):
        raise ValueError(f"--seeds {text!r}: give seeds as 0-7 or 0,3,5 (no empty items)")
    seeds: list[int] = []
    for item in items:
        if item.startswith("-"):
            raise ValueError(f"--seeds {text!r}: seeds are ≥ 0 ({item!r} is negative)")
        match = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", item)
        if not match:
            raise ValueError(f"--seeds {text!r}: {item!r} is neither a seed nor a range like 0-7")
        first, last = int(match[1]), int(match[2] if match[2] is not None else match[1])
        if last < first:
            raise ValueError(f"--seeds {text!r}: the range {item!r} is empty (write it low-high)")
        seeds.extend(range(first, last + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"--seeds {text!r}: seed {', '.join(map(str, repeated))} is given twice")
    if max(seeds) >= 2**32:
        raise ValueError(f"--seeds {text!r}: seeds must lie in [0, 2^32)")
    return seeds


# ---------------------------------------------------------------------------------------------- the stacked learner
def stacked_mlp(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """`bpg.mlp_forward` for K seeds: params [W0ᵀ, b0, W1ᵀ, b1, ...] with Wᵀ (K, in, out), b (K, out); x (K, B, in).

    The weights are stored transposed (as x @ Wᵀ reads them): the batched product reads both operands in order,
    and the weight gradient comes out contiguous, as the fused Adam kernel needs it (with (K, out, in) weights it
    came out transposed and was copied on every update). `vmap` of `F.linear` measured slower than either
    (benchmarks/train_speed.py --batched, "layer layouts")."""
    layers = len(params) // 2
    for i in range(layers):
        x = torch.baddbmm(params[2 * i + 1].unsqueeze(1), x, params[2 * i])
        if i < layers - 1:
            x = F.relu(x)
    return x


def stacked_forward_saved(params: list[torch.Tensor], x: torch.Tensor,
                          outs: list[torch.Tensor]) -> list[torch.Tensor]:
    """`stacked_mlp` (call it under no_grad) into the preallocated `outs` (K, B, width) of every layer, hidden
    ReLUs in place; `outs[-1]` is the head's input. Kept for `stacked_backward`.

    Preallocated because fresh (K, B, 400) tensors on every update were fresh pages from the OS (glibc returns
    blocks this large to it when they are freed): measured ≈ 2200 page faults and ≈ 3 ms of kernel time per
    K = 8 update, none with the buffers."""
    layers = len(params) // 2
    for i in range(layers):
        torch.baddbmm(params[2 * i + 1].unsqueeze(1), x, params[2 * i], out=outs[i])
        if i < layers - 1:
            outs[i].clamp_min_(0.0)
        x = outs[i]
    return outs


def stacked_backward(params: list[torch.Tensor], x: torch.Tensor, outs: list[torch.Tensor], grad: torch.Tensor,
                     weight_grads: list[torch.Tensor] | None, scratch: list[torch.Tensor]) -> torch.Tensor:
    """The backward pass of `stacked_forward_saved` (call it under no_grad) from `grad` (K, B, out) at the head:
    the weight gradients written into `weight_grads` ([dW0ᵀ, db0, ...] as the parameters, or None to skip them),
    the hidden layers' gradients into `scratch` (one (K, B, width) per hidden layer). Returns the gradient at
    the first hidden layer's output (scratch[0]) — the caller takes the input's own columns from it — or `grad`
    for a network without a hidden layer. The formulas are autograd's for baddbmm and relu."""
    layers = len(params) // 2
    for i in range(layers - 1, -1, -1):
        if weight_grads is not None:
            torch.bmm((x if i == 0 else outs[i - 1]).transpose(1, 2), grad, out=weight_grads[2 * i])
            torch.sum(grad, dim=1, out=weight_grads[2 * i + 1])
        if i > 0:
            below = scratch[i - 1]
            torch.bmm(grad, params[2 * i].transpose(1, 2), out=below)
            torch.ops.aten.threshold_backward.grad_input(below, outs[i - 1], 0.0, grad_input=below)
            grad = below
    return grad


def per_seed_rms(error: torch.Tensor) -> torch.Tensor:
    """`bpg.rms_per_objective` per seed: error (K, B, n) -> (K,)."""
    return error.square().mean(dim=1).clamp_min(1e-30).sqrt().mean(dim=-1)


def clip_per_seed(grads: list[torch.Tensor], max_norm: float) -> None:
    """`bpg.step`'s clip for each seed separately: that seed's total 2-norm over all its parameters."""
    k = grads[0].shape[0]
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(k, -1), dim=1) for g in grads])
    coef = (max_norm / (torch.linalg.vector_norm(norms, dim=0) + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef.view(k, *([1] * (g.dim() - 1))))


def _stacked_layout(tensor: torch.Tensor) -> torch.Tensor:
    """A weight matrix (out, in) as the stack keeps it, (in, out), and back (a transposed view); biases as they are."""
    return tensor.t() if tensor.dim() == 2 else tensor


class StackedBPG:
    """The networks, targets and Adam states of K `bpg.Learner`s stacked along a leading seed axis, and their
    update as one computation. The learners keep their parameters as views of their slice."""

    def __init__(self, learners: list[bpg.Learner], compile: bool = False):
        """`compile=True` runs the critic loss and the actor loss's networks (forward and backward) through
        `torch.compile` (inductor, which needs a C++ compiler). Off by default: it costs its compile time and
        measured no faster per update (docs/performance.md, `benchmarks/train_speed.py --compile`)."""
        if not learners:
            raise ValueError("a batch needs at least one learner")
        first = learners[0]
        shape = (first.problem.obs_dim, first.problem.act_dim, first.problem.n_objectives)
        for other in learners[1:]:
            if other.config != first.config or \
                    (other.problem.obs_dim, other.problem.act_dim, other.problem.n_objectives) != shape:
                raise ValueError("the seeds of a batch must share the hyperparameters, the env and the spec")
        self.learners = learners
        self.k = len(learners)
        self.config = first.config
        self.utility = first.problem.utility
        self.sigmoid = self.config.critic_head == "sigmoid"
        with torch.no_grad():
            self.nets = {name: [torch.stack([_stacked_layout(getattr(l.agent, name)[i].detach()) for l in learners])
                                .contiguous() for i in range(len(getattr(first.agent, name)))] for name in NETWORKS}
        for name in ("actor_params", "critic_params"):
            for tensor in self.nets[name]:
                tensor.requires_grad_(True)
        for k, learner in enumerate(learners):
            for name in NETWORKS:
                for param, stacked in zip(getattr(learner.agent, name), self.nets[name]):
                    param.data = _stacked_layout(stacked.detach()[k])  # a view: (in, out) read as (out, in)
        # Adam's state per optimiser: stacked moments and one step count per (seed, parameter), as a single-seed
        # fused Adam keeps it (counts as Python floats; see `_adam`); loaded from each learner's own optimiser (a
        # fresh or a resumed one).
        self.moments = {}
        for opt_name, net in (("actor_opt", "actor_params"), ("critic_opt", "critic_params")):
            shapes = self.nets[net]
            self.moments[opt_name] = ([torch.zeros_like(p, requires_grad=False) for p in shapes],
                                      [torch.zeros_like(p, requires_grad=False) for p in shapes],
                                      [[0.0 for _ in shapes] for _ in range(self.k)])
        for k, learner in enumerate(learners):
            self._load_optimisers(k, learner)
        self.queued: dict[int, list[dict]] = {}
        # the written-out passes' state: buffers for activations and gradients, kept between updates (see
        # `stacked_forward_saved`)
        self.grads = {name: [torch.zeros_like(p, requires_grad=False) for p in self.nets[name]]
                      for name in ("actor_params", "critic_params")}
        self.work: dict[tuple[str, int], list[torch.Tensor]] = {}
        self.autograd = compile  # the losses through autograd end to end: the path torch.compile can trace
        self._critic_loss, self._actor_loss, self._policy_fq = self.critic_loss, self.actor_loss, self.policy_fq
        if compile:
            self._critic_loss = torch.compile(self.critic_loss, dynamic=False)
            self._policy_fq = torch.compile(self.policy_fq, dynamic=False)

    # ------------------------------------------------------------------ one update for all seeds
    def critic(self, params, obs, action):
        out = stacked_mlp(params, torch.cat([obs, action], dim=-1))
        return torch.sigmoid(out) if self.sigmoid else out

    def actor(self, params, obs):
        return torch.tanh(stacked_mlp(params, obs))

    def update(self, batches: dict[int, dict[str, torch.Tensor]]) -> dict[int, dict]:
        """One `bpg.update` for each seed in `batches` (seed index -> its replay batch), as one computation.
        Seeds without a batch this step compute on a stand-in batch and are left exactly as they were.

        The networks' forward and backward passes are written out (`stacked_forward_saved`, `stacked_backward`)
        into buffers kept from one update to the next, as `bpg.update` writes them for one seed; only the losses
        and the utility, on (K, B, n) tensors, go through autograd. `compile=True` (or `autograd = True`) takes
        the path through autograd that torch.compile can trace (`critic_loss`, `actor_loss`)."""
        config, nets, k = self.config, self.nets, self.k
        active = sorted(batches)
        stand_in = batches[active[0]]
        batch = {name: torch.stack([batches.get(i, stand_in)[name] for i in range(k)]) for name in stand_in}
        critic_p, actor_p = nets["critic_params"], nets["actor_params"]

        if self.autograd:
            loss_c, loss_td, loss_fv, fq_mean = self._critic_loss(
                critic_p, nets["actor_target_params"], nets["critic_target_params"], batch["obs"], batch["action"],
                batch["reward"], batch["next_obs"], batch["terminated"], batch["fv"])
            self._step("critic_opt", critic_p, loss_c, config.critic_lr, active)
            loss_a, fq_pi = self._actor_loss(actor_p, critic_p, batch["obs"])
            self._step("actor_opt", actor_p, loss_a, config.actor_lr, active)
        else:
            loss_c, loss_td, loss_fv, fq_mean = self._critic_step(batch, active)
            loss_a, fq_pi = self._actor_step(batch["obs"], active)

        with torch.no_grad():
            for target_name, source_name in (("actor_target_params", "actor_params"),
                                             ("critic_target_params", "critic_params")):
                targets, sources = nets[target_name], nets[source_name]
                if len(active) < k:
                    targets = [t[i] for t in targets for i in active]
                    sources = [s.detach()[i] for s in sources for i in active]
                torch._foreach_lerp_(targets, [s.detach() for s in sources], 1.0 - config.polyak)
            scalars = torch.stack([loss_td, loss_fv, loss_c, fq_mean, loss_a, -loss_a], dim=1)
            table = torch.cat([scalars, fq_pi], dim=1).tolist()
        names = ("loss/td", "loss/fv", "loss/critic", "fq/mean", "loss/actor", "utility")
        out = {}
        for i in active:
            row = table[i]
            out[i] = {**dict(zip(names, row[:6])), "fq_pi": row[6:]}
            self.learners[i].u_last = out[i]["utility"]
        return out

    # ------------------------------------------------------------------ the written-out passes
    def _buffers(self, name: str, params: list[torch.Tensor], rows: int) -> list[torch.Tensor]:
        """One (K, rows, width) buffer per layer of the network `params`, made on first use and kept."""
        key = (name, rows)
        if key not in self.work:
            self.work[key] = [torch.empty(self.k, rows, params[2 * i].shape[2]) for i in range(len(params) // 2)]
        return self.work[key]

    def _critic_step(self, batch: dict[str, torch.Tensor], active: list[int]):
        """`bpg.critic_loss` and the critic's `bpg.step` per seed: (L_TD + α_FV·L_FV, L_TD, L_FV, mean FQ), (K,)."""
        config, nets = self.config, self.nets
        critic_p, rows = nets["critic_params"], batch["obs"].shape[1]
        outs = self._buffers("critic", critic_p, rows)
        with torch.no_grad():
            next_obs = batch["next_obs"]
            next_action = torch.tanh(stacked_forward_saved(nets["actor_target_params"], next_obs, self._buffers(
                "actor", nets["actor_params"], rows))[-1])
            next_z = stacked_forward_saved(nets["critic_target_params"], torch.cat([next_obs, next_action], dim=-1),
                                           outs)[-1]
            next_fq = torch.sigmoid(next_z) if self.sigmoid else next_z
            target = (1.0 - config.gamma) * batch["reward"] + config.gamma * (1.0 - batch["terminated"]) * next_fq
            x = torch.cat([batch["obs"], batch["action"]], dim=-1)
            stacked_forward_saved(critic_p, x, outs)
        z = outs[-1].detach().requires_grad_(True)
        fq = torch.sigmoid(z) if self.sigmoid else z
        loss_td, loss_fv = per_seed_rms(target - fq), per_seed_rms(batch["fv"] - fq)
        loss_c = loss_td + config.alpha_fv * loss_fv
        (grad_z,) = torch.autograd.grad(loss_c.sum(), z)
        with torch.no_grad():
            stacked_backward(critic_p, x, outs, grad_z, self.grads["critic_params"],
                             self._buffers("critic_grad", critic_p, rows))
        self._clip_and_adam("critic_opt", critic_p, self.grads["critic_params"], config.critic_lr, active)
        return loss_c.detach(), loss_td.detach(), loss_fv.detach(), fq.detach().mean(dim=(1, 2))

    def _actor_step(self, obs: torch.Tensor, active: list[int]):
        """`bpg.actor_loss` and the actor's `bpg.step` per seed: (−mean u(FQ(s, π(s))) (K,), mean FQ(s, π(s)))."""
        nets = self.nets
        critic_p, actor_p, rows = nets["critic_params"], nets["actor_params"], obs.shape[1]
        actor_outs, outs = self._buffers("actor", actor_p, rows), self._buffers("critic", critic_p, rows)
        with torch.no_grad():
            action = torch.tanh(stacked_forward_saved(actor_p, obs, actor_outs)[-1])
            x = torch.cat([obs, action], dim=-1)
            stacked_forward_saved(critic_p, x, outs)
        z = outs[-1].detach().requires_grad_(True)
        fq = torch.sigmoid(z) if self.sigmoid else z
        u = self.utility(fq.reshape(-1, fq.shape[-1])).reshape(fq.shape[0], -1)
        loss_a = -u.mean(dim=1)
        (grad_z,) = torch.autograd.grad(loss_a.sum(), z)
        with torch.no_grad():
            grad_h = stacked_backward(critic_p, x, outs, grad_z, None, self._buffers("critic_grad", critic_p, rows))
            # through the critic's first layer to its whole input, then the action's columns, as autograd does (a
            # product over the action's rows alone sums differently: K = 1 would no longer be the single run's)
            grad_x = torch.bmm(grad_h, critic_p[0].transpose(1, 2))
            grad_za = torch.ops.aten.tanh_backward(grad_x.narrow(2, obs.shape[-1], action.shape[-1]), action)
            stacked_backward(actor_p, obs, actor_outs, grad_za, self.grads["actor_params"],
                             self._buffers("actor_grad", actor_p, rows))
        self._clip_and_adam("actor_opt", actor_p, self.grads["actor_params"], self.config.actor_lr, active)
        return loss_a.detach(), fq.detach().mean(dim=1)

    def _clip_and_adam(self, opt_name: str, params: list[torch.Tensor], grads: list[torch.Tensor], lr: float,
                       active: list[int]) -> None:
        """`bpg.clip_and_step` per seed: that seed's clip, then `_adam`."""
        clip_per_seed(grads, self.config.max_grad_norm)
        self._adam(opt_name, params, grads, lr, active)

    def critic_loss(self, critic_p, actor_target_p, critic_target_p, obs, action, reward, next_obs, terminated, fv):
        """`bpg.critic_loss` per seed: (L_TD + α_FV·L_FV, L_TD, L_FV, mean FQ), each of shape (K,)."""
        config = self.config
        with torch.no_grad():
            next_fq = self.critic(critic_target_p, next_obs, self.actor(actor_target_p, next_obs))
            target = (1.0 - config.gamma) * reward + config.gamma * (1.0 - terminated) * next_fq
        fq = self.critic(critic_p, obs, action)
        loss_td, loss_fv = per_seed_rms(target - fq), per_seed_rms(fv - fq)
        return loss_td + config.alpha_fv * loss_fv, loss_td, loss_fv, fq.detach().mean(dim=(1, 2))

    def policy_fq(self, actor_p, critic_p, obs):
        """FQ(s, π(s)) for every seed: the networks part of the actor loss (what `compile=True` compiles)."""
        return self.critic(critic_p, obs, self.actor(actor_p, obs))

    def actor_loss(self, actor_p, critic_p, obs):
        """`bpg.actor_loss` per seed: (−mean u(FQ(s, π(s))) of shape (K,), FQ(s, π(s)) averaged over the batch).

        The utility runs eagerly even with `compile=True`: dynamo cannot trace into the compiled spec's functions
        (their module, `fplc_compiled_torch`, is not importable, which dynamo needs for their globals)."""
        fq = self._policy_fq(actor_p, critic_p, obs)
        u = self.utility(fq.reshape(-1, fq.shape[-1])).reshape(fq.shape[0], -1)
        return -u.mean(dim=1), fq.detach().mean(dim=1)

    def _step(self, opt_name: str, params: list[torch.Tensor], loss: torch.Tensor, lr: float,
              active: list[int]) -> None:
        """`bpg.step` per seed: gradients of each seed's loss, that seed's clip, Adam over that seed's slices."""
        grads = list(torch.autograd.grad(loss.sum(), params))
        clip_per_seed(grads, self.config.max_grad_norm)
        self._adam(opt_name, params, grads, lr, active)

    def _adam(self, opt_name: str, params: list[torch.Tensor], grads: list[torch.Tensor], lr: float,
              active: list[int]) -> None:
        """Torch's fused Adam for each active seed: its slices of the stacked weights, moments and gradients, with
        its own step counts. When every seed takes this step at the same count (the usual case) Adam runs over
        the stacked tensors whole — the same elementwise arithmetic with the same count, in 2·P tensors instead
        of 2·K·P: on CPU the fused kernel reads each tensor's count and `_foreach_add_` falls back to one `add_`
        per count, which with K·P slices were ≈ 100 small operations per step."""
        exp_avgs, exp_avg_sqs, counts = self.moments[opt_name]
        first = counts[active[0]][0]
        if len(active) == self.k and all(c == first for seed in counts for c in seed):
            tensors = ([p.detach() for p in params], grads, exp_avgs, exp_avg_sqs,
                       [torch.tensor(first) for _ in params])
        else:
            tensors = ([p.detach()[i] for i in active for p in params], [g[i] for i in active for g in grads],
                       [m[i] for i in active for m in exp_avgs], [v[i] for i in active for v in exp_avg_sqs],
                       [torch.tensor(c) for i in active for c in counts[i]])
        adam(tensors[0], tensors[1], tensors[2], tensors[3], [], tensors[4], fused=True, amsgrad=False, beta1=0.9,
             beta2=0.999, lr=lr, weight_decay=0.0, eps=1e-8, maximize=False)
        for i in active:  # as Adam's float32 count does (it stops growing at 2^24)
            counts[i] = [float(np.float32(c) + np.float32(1.0)) for c in counts[i]]

    # ------------------------------------------------------------------ queued updates (driven by Trainer.collect)
    def queue(self, index: int, batch: dict) -> None:
        self.queued.setdefault(index, []).append(batch)

    def flush(self) -> dict[int, dict]:
        """Run the queued updates (`updates_per_step` rounds, in order); the latest metrics of each seed."""
        latest: dict[int, dict] = {}
        round_ = 0
        while True:
            batches = {i: queue[round_] for i, queue in self.queued.items() if len(queue) > round_}
            if not batches:
                break
            latest.update(self.update(batches))
            round_ += 1
        self.queued = {}
        return latest

    # ------------------------------------------------------------------ one seed's state, single-seed format
    def state_dict(self, index: int) -> dict:
        """Seed `index`'s learner state exactly as `bpg.Learner.state_dict` writes it (unstacked copies)."""
        learner = self.learners[index]
        state = learner.state_dict()
        state["networks"] = {name: tensor.clone(memory_format=torch.contiguous_format)
                             for name, tensor in state["networks"].items()}
        for opt_name in ("actor_opt", "critic_opt"):
            exp_avgs, exp_avg_sqs, counts = self.moments[opt_name]
            seed_steps = counts[index]
            state[opt_name] = {
                "state": {} if seed_steps[0] == 0 else {
                    i: {"step": torch.tensor(seed_steps[i]),
                        "exp_avg": _stacked_layout(exp_avgs[i][index]).contiguous(),
                        "exp_avg_sq": _stacked_layout(exp_avg_sqs[i][index]).contiguous()}
                    for i in range(len(seed_steps))},
                "param_groups": state[opt_name]["param_groups"]}
        return state

    def load_state_dict(self, index: int, state: dict) -> None:
        learner = self.learners[index]
        learner.load_state_dict(state)  # the weights go into this seed's slice (its parameters are views)
        self._load_optimisers(index, learner)

    def _load_optimisers(self, index: int, learner: bpg.Learner) -> None:
        for opt_name in ("actor_opt", "critic_opt"):
            exp_avgs, exp_avg_sqs, counts = self.moments[opt_name]
            saved = getattr(learner.agent, opt_name).state_dict()["state"]
            for i in range(len(exp_avgs)):
                entry = saved.get(i)
                exp_avgs[i][index] = 0.0 if entry is None else _stacked_layout(entry["exp_avg"])
                exp_avg_sqs[i][index] = 0.0 if entry is None else _stacked_layout(entry["exp_avg_sq"])
                counts[index][i] = 0.0 if entry is None else float(entry["step"])


def _row_major(tensor: torch.Tensor) -> torch.Tensor:
    """A copy with the standard strides of its shape (what nn.Linear's own weights have)."""
    return torch.empty(tensor.shape, dtype=tensor.dtype).copy_(tensor)


class _Layer(NamedTuple):
    weight: torch.Tensor
    bias: torch.Tensor


class _ActingActor(NamedTuple):
    """What `bpg.act` reads of an actor: its linear layers."""

    linears: list[_Layer]


class SeedLearner(Learner):
    """One seed of a batch behind the learner interface, for its `Trainer`: acting is that seed's own
    `bpg.Learner` (whose weights are views of the stack), `update` queues the batch for the stacked update, and
    the state is that seed's, in the single-seed format."""

    algo = "bpg"

    def __init__(self, stack: StackedBPG, index: int):
        self.stack, self.index = stack, index
        self.inner = stack.learners[index]
        self.config = self.inner.config
        self.latest: dict = {}

    @property
    def agent(self):
        return self.inner.agent

    def explore(self, obs):
        """`bpg.Learner.explore` (the same noise scale, the seed's own generator) with the actor's weights in the
        single-seed layout (`actor`)."""
        return self.inner.explore(obs, self.actor())

    def act(self, obs):
        return self.inner.act(obs, self.actor())

    def actor(self) -> "_ActingActor":
        """The seed's actor weights as contiguous (out, in) copies: its parameters are transposed views of the
        stack, and a matrix-vector product over a transposed matrix sums in another order, so acting on the views
        gave actions that differed from the single-seed run's at float32 rounding. The copies are the actor's few
        thousand weights, per call. Not `.contiguous()`: a one-output layer's (1, in) view counts as contiguous with
        strides (1, 1) and is returned as it is, and F.linear then takes the transposed kernel — the deterministic
        actions (evaluation) of a batch of one differed from the single run's in the last bits."""
        return _ActingActor([_Layer(_row_major(layer.weight.detach()), layer.bias.detach())
                             for layer in self.inner.agent.actor.linears])

    def update(self, batch: dict) -> dict:
        self.stack.queue(self.index, batch)
        return self.latest  # the previous update's metrics; the batch loop sets this step's after the update and
        # only then writes an ended episode's row (Trainer.defer_episode_log), so rows show this step's losses

    def policy(self):
        return self.inner.policy()

    def parameters(self):
        return self.inner.parameters()

    def state_dict(self) -> dict:
        return self.stack.state_dict(self.index)

    def load_state_dict(self, state: dict) -> None:
        self.stack.load_state_dict(self.index, state)


# ---------------------------------------------------------------------------------------------- the batch loop
class BatchedTrainer:
    """K seeds' `Trainer`s driven in lock step: each collects its env step (queueing its replay batch), then one
    stacked update serves all of them; evaluation, logging and checkpoints are each trainer's own."""

    def __init__(self, trainers: list[Trainer], folder: Path, torch_rng: list[torch.Tensor], compile: bool = False):
        algos = sorted({t.options.algo for t in trainers})
        if algos != ["bpg"]:
            for t in trainers:
                t.close()
            raise TrainError(f"a batch of seeds runs --algo bpg only for now (got {', '.join(algos)})")
        steps = {t.step for t in trainers}
        totals = {t.options.steps for t in trainers}
        if len(steps) > 1 or len(totals) > 1:
            for t in trainers:
                t.close()
            where = ", ".join(f"{t.run_dir.name} at {t.step}/{t.options.steps}" for t in trainers)
            raise TrainError(f"the seeds of a batch must be at the same step of the same length to run together "
                             f"({where}); resume them one by one with `fplc train --resume RUN`")
        self.trainers, self.folder = trainers, folder
        self.torch_rng = torch_rng  # torch's global generator state of each seed's own run (saved with it)
        self.stack = StackedBPG([t.learner for t in trainers], compile=compile)
        self.seeds = [SeedLearner(self.stack, i) for i in range(len(trainers))]
        for trainer, seed in zip(trainers, self.seeds):
            seed.latest = trainer.last_metrics
            trainer.learner = seed
            trainer.defer_episode_log = True  # an episode's row waits for this step's stacked update
        self._can_snapshot = [t.env.snapshot() is not None for t in trainers]
        self._stop = False
        self.notices = [notice for t in trainers for notice in t.notices]
        # The seeds still training (indices into `trainers`); `run`'s callback can end one early ("stopped":
        # checkpointed and closed) while the others go on. The stacked update serves whichever seeds queued a batch.
        self.active = list(range(len(trainers)))
        self.stopped: list[int] = []

    @property
    def step(self) -> int:
        return self.trainers[self.active[0] if self.active else 0].step

    @property
    def finished(self) -> bool:
        return all(t.finished for t in self.trainers)

    def request_stop(self) -> None:
        self._stop = True

    def save(self, which: list[int] | None = None) -> None:
        for i in range(len(self.trainers)) if which is None else which:
            torch.set_rng_state(self.torch_rng[i])
            self.trainers[i].save()

    def collect(self) -> list[bool]:
        """One env step of every active seed, then their queued updates as one; which seeds' episodes ended (False
        for a seed that no longer trains)."""
        ended = [False] * len(self.trainers)
        for i in self.active:
            ended[i] = self.trainers[i].collect()
        for i, metrics in self.stack.flush().items():
            self.seeds[i].latest = self.trainers[i].last_metrics = metrics
        for i in self.active:
            self.trainers[i].log_pending_episode()
        return ended

    def evaluate(self) -> None:
        for i in self.active:
            self.trainers[i].evaluate()

    def stop_seed(self, index: int) -> None:
        """End seed `index` here, as `Trainer.run` ends a run whose callback returned False: a checkpoint at this
        step, then its files closed; the batch goes on with the others."""
        if index in self.active:
            self.save([index])
            self.trainers[index].close()
            self.active.remove(index)
            self.stopped.append(index)

    def progress(self) -> Progress:
        """The batch as one run for the CLI's display: the first active seed's clock, the mean over seeds of the
        latest evaluation and utility."""
        first = self.trainers[self.active[0] if self.active else 0].progress()
        evals = [t.last_eval for t in self.trainers if t.last_eval is not None]
        if evals and len(evals) == len(self.trainers):
            key = tuple(id(e) for e in evals)
            if getattr(self, "_eval_key", None) != key:
                self._eval_key = key
                self._eval_mean = {name: float(np.mean([e[name] for e in evals])) for name in evals[0]}
            first.last_eval = self._eval_mean
        utilities = [t.u_last for t in self.trainers if t.u_last is not None]
        first.utility = float(np.mean(utilities)) if utilities else None
        return first

    def run(self, progress: Callable[[Progress], None] | None = None, progress_every: float = 0.25,
            callback: Callable[[int, Trainer], bool | None] | None = None) -> str:
        """Train every seed to its `options.steps`: "done", "interrupted" (checkpoints saved) or "finished";
        "stopped" when `callback` ended every seed.

        `callback(index, trainer)` is called after every env step for each seed still training (as `Trainer.run`'s
        with `callback_every=1`; the sweep evaluates and stops at a threshold through it): returning False ends that
        seed there (`stop_seed`: listed in `stopped`), and the others go on."""
        options = self.trainers[0].options
        if self.finished:
            self.close()
            return "finished"
        status, next_report = "done", 0.0
        last_saved, last_time = self.step, time.monotonic()
        due = [False] * len(self.trainers)
        try:
            while self.step < options.steps:
                if self._stop:
                    status = "interrupted"
                    break
                ended = self.collect()
                if options.eval_every > 0 and self.step % options.eval_every == 0 and self.step < options.steps:
                    self.evaluate()
                    due = [True] * len(due)
                if callback is not None:
                    for i in list(self.active):
                        if callback(i, self.trainers[i]) is False:
                            self.stop_seed(i)
                            due[i] = False
                    if not self.active:
                        status = "stopped"
                        break
                if (options.checkpoint_every and self.step - last_saved >= options.checkpoint_every) or \
                        (options.checkpoint_seconds and time.monotonic() - last_time >= options.checkpoint_seconds):
                    due = [True] * len(due)
                    last_saved, last_time = self.step, time.monotonic()
                ready = [i for i in self.active if due[i] and (ended[i] or self._can_snapshot[i])]
                if ready:
                    self.save(ready)
                    for i in ready:
                        due[i] = False
                if progress is not None and time.perf_counter() >= next_report:
                    progress(self.progress())
                    next_report = time.perf_counter() + progress_every
            if status == "done":
                self.evaluate()
            self.save(list(self.active))
        finally:
            self.close()
        if progress is not None:
            progress(self.progress())
        return status

    def close(self) -> None:
        for t in self.trainers:
            t.close()


def write_batch_file(folder: Path, trainers: list[Trainer]) -> None:
    first = trainers[0].options
    atomic_write(folder / BATCH_FILE, json.dumps({
        "fplc_batch": BATCH_FORMAT, "spec_path": first.spec_path, "env_id": first.env_id, "algo": first.algo,
        "seeds": [t.options.seed for t in trainers], "runs": [t.run_dir.name for t in trainers]}, indent=2))


def start_batch(options: RunOptions, seeds: list[int], spec, config=None, compile: bool = False) -> BatchedTrainer:
    """A new batch folder `<out>/<spec>-<env>-seeds<first>-<last>-<time>/` holding `batch.json` and one run
    directory per seed (each exactly what `start` writes for that seed), and its batched trainer."""
    validate_options(options)
    out = Path(options.out)
    base = (f"{safe_name(Path(options.spec_path).stem)}-{safe_name(options.env_id)}-seeds{seeds[0]}-{seeds[-1]}-"
            f"{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
        folder, suffix = out / base, 1
        while True:
            try:
                folder.mkdir()
                break
            except FileExistsError:
                suffix += 1
                folder = out / f"{base}-{suffix}"
    except OSError as error:
        raise TrainError(f"cannot write the batch folder under {out}: {error.strerror or error}") from None
    trainers, rngs = [], []
    try:
        for seed in seeds:
            trainers.append(start(replace(options, seed=seed, out=str(folder)), spec, config))
            rngs.append(torch.get_rng_state())
        write_batch_file(folder, trainers)
    except BaseException:
        for t in trainers:
            t.close()
        if not any(folder.iterdir()):  # the first seed failed its checks: leave nothing behind, as `start` does
            folder.rmdir()
        raise
    return BatchedTrainer(trainers, folder, rngs, compile=compile)


def read_batch_file(folder: Path) -> dict:
    try:
        data = json.loads((folder / BATCH_FILE).read_text(encoding="utf-8"))
        if data.get("fplc_batch") != BATCH_FORMAT or not isinstance(data.get("runs"), list) or \
                not all(isinstance(name, str) and name and "/" not in name and name not in (".", "..")
                        for name in data["runs"]):
            raise ValueError("not an fplc batch file of this format")
    except (OSError, ValueError, AttributeError) as error:
        raise TrainError(f"{folder / BATCH_FILE}: damaged ({error})") from None
    return data


def batch_runs(folder: str | Path) -> list[Path]:
    """The run directories a batch folder lists (present or not), in seed order."""
    folder = Path(folder)
    return [folder / name for name in read_batch_file(folder)["runs"]]


def resume_batch(folder: str | Path, partial: bool = False, steps: int | None = None, threads: int | None = None,
                 **changes) -> BatchedTrainer:
    """The batch in `folder` as its checkpoints left it. A seed whose run directory (or checkpoint) is gone is
    named, and the others resume only with `partial=True`."""
    folder = Path(folder)
    runs = batch_runs(folder)
    missing = [run for run in runs if not (run / "checkpoint.pt").is_file()]
    present = [run for run in runs if run not in missing]
    if missing and (not partial or not present):
        names = ", ".join(run.name for run in missing)
        rest = (f"; pass --partial to resume the other {len(present)} seed(s) without them" if present
                else "; nothing is left to resume")
        raise TrainError(f"{folder}: {len(missing)} of the batch's {len(runs)} run directories are missing or "
                         f"have no checkpoint: {names}{rest}")
    trainers, rngs = [], []
    try:
        for run in present:
            trainers.append(resume(run, steps=steps, threads=threads, **changes))
            rngs.append(torch.get_rng_state())
    except BaseException:
        for t in trainers:
            t.close()
        raise
    notices = [f"{run} is missing; resuming the batch without it" for run in missing]
    if not all(t.finished for t in trainers):  # a seed finished on its own (resumed alone) stays as it is
        for t in [t for t in trainers if t.finished]:
            notices.append(f"{t.run_dir} has already reached its {t.options.steps} steps; left as it is")
            t.close()
        rngs = [rng for t, rng in zip(trainers, rngs) if not t.finished]
        trainers = [t for t in trainers if not t.finished]
    batch = BatchedTrainer(trainers, folder, rngs)
    batch.notices.extend(notices)
    return batch
