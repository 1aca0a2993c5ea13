"""Where one BPG update spends its CPU time (the profile behind docs/performance.md, "Training speed").

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/profile_update.py

Times, in CPU milliseconds of this process (`time.process_time`, robust to other jobs on a shared machine), the
parts of `fplc.runtime.bpg.update` on a Pendulum-sized batch with the authors' defaults, by running the same steps
as `update` one part at a time; then the whole `update` for three critic sizes (the fixed cost of the small
operations shows as the time a tiny critic still takes), next to the same update through autograd
(`bpg.update_autograd`, the arithmetic before the backward passes were written out); then the compiled torch
utility against the same formula written by hand; the single-thread rate of the critic's largest matrix product;
the losses' forward against their forward + backward and `Adam.step()` against `bpg.adam_step`; and what one env
step of the training loop costs besides the update (acting, env, spec, replay).
"""

from __future__ import annotations

import collections
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

import fplc  # noqa: E402
from fplc.runtime import bpg  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLOCK = time.process_time


def batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(100, 3, generator=g), "next_obs": torch.randn(100, 3, generator=g),
            "action": torch.rand(100, 1, generator=g) * 2 - 1, "reward": torch.rand(100, 2, generator=g),
            "terminated": torch.zeros(100, 1), "fv": torch.rand(100, 2, generator=g)}


def agent(hidden=(400, 300)) -> bpg.Agent:
    torch.manual_seed(0)
    return bpg.Agent(3, 1, 2, np.array([-2.0]), np.array([2.0]), bpg.BPGConfig(critic_hidden=hidden))


def parts(utility, n: int = 300) -> dict[str, float]:
    """`bpg.update`'s steps one at a time (the same calls, in its order), CPU ms each."""
    a, b, times = agent(), batch(), collections.defaultdict(float)
    config = a.config
    critic_w, critic_b = a.critic_params[0::2], a.critic_params[1::2]
    actor_w, actor_b = a.actor_params[0::2], a.actor_params[1::2]
    for _ in range(n):
        t = CLOCK()

        def lap(name):
            nonlocal t
            now = CLOCK()
            times[name] += now - t
            t = now

        with torch.no_grad():
            next_fq = a.critic_target(b["next_obs"], a.actor_target(b["next_obs"]))
            target = (1 - config.gamma) * b["reward"] + config.gamma * (1 - b["terminated"]) * next_fq
        lap("target (actor_target + critic_target forward)")
        with torch.no_grad():
            z, inputs = bpg.mlp_forward_saved(critic_w, critic_b, torch.cat([b["obs"], b["action"]], dim=-1))
        lap("critic forward")
        z.requires_grad_(True)
        fq = torch.sigmoid(z)
        loss = bpg.rms_per_objective(target - fq) + config.alpha_fv * bpg.rms_per_objective(b["fv"] - fq)
        (grad_z,) = torch.autograd.grad(loss, z)
        lap("TD and FV losses, forward + backward (autograd)")
        grads = bpg.mlp_backward(critic_w, inputs, grad_z, weight_grads=True, input_grad=False)[0]
        lap("critic backward (written out)")
        bpg.clip_and_step(a.critic_opt, a.critic_params, grads, config.max_grad_norm)
        lap("critic clip + Adam")
        with torch.no_grad():
            za, actor_inputs = bpg.mlp_forward_saved(actor_w, actor_b, b["obs"])
            action = torch.tanh(za)
            z, inputs = bpg.mlp_forward_saved(critic_w, critic_b, torch.cat([b["obs"], action], dim=-1))
        lap("actor loss forward: actor, critic")
        z.requires_grad_(True)
        u = utility(torch.sigmoid(z))
        (grad_z,) = torch.autograd.grad(-u.mean(), z)
        lap("actor loss: utility forward + backward (autograd)")
        _, grad_in = bpg.mlp_backward(critic_w, inputs, grad_z, weight_grads=False, input_grad=True)
        with torch.no_grad():
            grad_za = torch.ops.aten.tanh_backward(grad_in.narrow(1, 3, 1), action)
        grads = bpg.mlp_backward(actor_w, actor_inputs, grad_za, weight_grads=True, input_grad=False)[0]
        lap("actor backward through critic and actor (written out)")
        bpg.clip_and_step(a.actor_opt, a.actor_params, grads, config.max_grad_norm)
        lap("actor clip + Adam")
        bpg.soft_update(a.actor_target_params, a.actor_params, config.polyak)
        bpg.soft_update(a.critic_target_params, a.critic_params, config.polyak)
        lap("polyak targets")
    return {name: value / n * 1e3 for name, value in times.items()}


def per_call(fn, n: int) -> float:
    fn()
    start = CLOCK()
    for _ in range(n):
        fn()
    return (CLOCK() - start) / n * 1e3


def small_parts(utility, n: int = 1000) -> dict[str, float]:
    """CPU µs of the pieces of an update that stay small whatever the networks: the TD/FV losses from the head's
    output (forward alone, and forward + backward through autograd), and the critic's Adam step through
    `Adam.step()` against `bpg.adam_step` (the functional kernel with the same arguments)."""
    g = torch.Generator().manual_seed(0)
    z0, target, fv = torch.randn(100, 2, generator=g), torch.rand(100, 2, generator=g), torch.rand(100, 2, generator=g)

    def losses(z):
        fq = torch.sigmoid(z)
        return bpg.rms_per_objective(target - fq) + 0.75 * bpg.rms_per_objective(fv - fq)

    def losses_backward():
        z = z0.clone().requires_grad_(True)
        torch.autograd.grad(losses(z), z)

    a, r = agent(), agent()
    for one in (a, r):  # Adam's state exists after a first step
        bpg.update(one, batch(), utility)
    grads = [torch.randn_like(p) for p in a.critic_params]

    def step():
        for p, grad in zip(r.critic_params, grads):
            p.grad = grad
        r.critic_opt.step()

    work = {"TD/FV losses forward": lambda: losses(z0), "TD/FV losses forward + backward (autograd)": losses_backward,
            "critic Adam: Adam.step()": step,
            "critic Adam: bpg.adam_step": lambda: bpg.adam_step(a.critic_opt, a.critic_params, grads)}
    times = {name: [] for name in work}
    for _ in range(10):
        for name, fn in work.items():
            times[name].append(per_call(fn, n // 10) * 1e3)
    return {name: statistics.median(values) for name, values in times.items()}


def loop_parts(n: int = 2000) -> dict[str, float]:
    """CPU µs of what `Trainer.collect` does besides the update, one call each, on a Pendulum trainer after its
    warm-up (no run directory): what batching the K seeds' loops could share at most."""
    from fplc.runtime import train

    spec_path = os.path.join(ROOT, "specs", "pendulum.fpl")
    config, _ = train.load_config(spec_path, "Pendulum-v1")
    trainer = train.start(train.RunOptions(spec_path=spec_path, env_id="Pendulum-v1", steps=10**6, eval_every=0),
                          fplc.load(spec_path), config, write=False)
    try:
        while trainer.step <= config.learning_starts:
            trainer.collect()
        obs, action = trainer.obs, np.zeros(trainer.env.act_dim)
        result = trainer.env.step(trainer.env_action(action))
        reward = trainer.fns.fulfillments(result.signals)
        work = {
            "acting with parameter noise (learner.explore)": lambda: trainer.learner.explore(obs),
            "env step (adapter, signals)": lambda: trainer.env.step(trainer.env_action(action)),
            "the spec's fulfillments (numpy)": lambda: trainer.fns.fulfillments(result.signals),
            "replay add": lambda: trainer.buffer.add(obs, action, reward, result.obs, False),
            "replay sample + to_torch": lambda: bpg.to_torch(trainer.buffer.sample(config.batch_size, trainer.rng)),
        }
        return {name: per_call(fn, n) * 1e3 for name, fn in work.items()}
    finally:
        trainer.close()


def main() -> None:
    torch.set_num_threads(1)
    utility = fplc.load(os.path.join(ROOT, "specs", "pendulum.fpl")).compile("torch").utility
    print("one update, by part (CPU ms):")
    for name, ms in parts(utility).items():
        print(f"  {name:48s} {ms:6.3f}")
    b = batch()
    print("whole update by critic size (CPU ms), written-out backward (bpg.update) and through autograd "
          "(bpg.update_autograd), interleaved:")
    for hidden in [(400, 300), (200, 150), (40, 30)]:
        a, r = agent(hidden), agent(hidden)
        written, through = [], []
        for _ in range(10):
            written.append(per_call(lambda: bpg.update(a, b, utility), 20))
            through.append(per_call(lambda: bpg.update_autograd(r, b, utility), 20))
        print(f"  critic {hidden}: {statistics.median(written):6.3f} written out, {statistics.median(through):6.3f} "
              f"autograd")
    x = torch.rand(100, 2, requires_grad=True)

    def compiled():
        utility(x).mean().backward()

    def by_hand():
        y = x.clamp(0, 1)
        (y[:, 0].square() * y[:, 1]).clamp_min(1e-30).sqrt().mean().backward()

    print(f"utility angle^2 ∧^0 actuation, 100 rows, forward + backward (CPU ms): compiled "
          f"{per_call(compiled, 2000):.3f}, by hand {per_call(by_hand, 2000):.3f}")
    h, w = torch.randn(100, 400), torch.randn(300, 400)
    ms = per_call(lambda: torch.nn.functional.linear(h, w), 500)
    print(f"100×400 @ 400×300 product: {ms:.3f} CPU ms = {100 * 400 * 300 / ms / 1e6:.0f} GMAC/s")
    print("small parts, interleaved (CPU µs):")
    for name, us in small_parts(utility).items():
        print(f"  {name:48s} {us:6.1f}")
    print("the loop besides the update, per env step (CPU µs):")
    for name, us in loop_parts().items():
        print(f"  {name:48s} {us:6.1f}")


if __name__ == "__main__":
    main()
