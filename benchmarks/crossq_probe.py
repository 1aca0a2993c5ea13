"""The fpl-crossq investigation (issue 12): sb3-contrib's CrossQ and `--algo fpl-crossq` with single changes, on
Pendulum-v1, printing the deterministic evaluation return every 1,000 steps. The numbers quoted in the docstring
of `runtime/fpl_crossq.py` come from runs of this script (seed 0, one thread):

    .venv/bin/python benchmarks/crossq_probe.py sb3 --learning-starts 1000 --steps 4000
    .venv/bin/python benchmarks/crossq_probe.py fplc --steps 4000 -- --no-fpl --set policy_delay=2 \
        --set alpha_init=1.0 --set learning_starts=100 [--set alpha_fv=0] [--set actor_renorm=false]
    .venv/bin/python benchmarks/crossq_probe.py fplc --mse ...          # MSE instead of the RMS critic loss
    .venv/bin/python benchmarks/crossq_probe.py fplc --clamped-log-std ...   # SB3's clamp(log σ, -20, 2)

`fplc` mode runs `fplc train` in-process (run folder under --out) with the chosen change patched in; everything
after `--` is passed to `fplc train`.
"""

from __future__ import annotations

import argparse
import csv
import glob
import sys
import tempfile


def sb3(steps: int, learning_starts: int, seed: int) -> None:
    import gymnasium as gym
    import numpy as np
    import torch
    from sb3_contrib import CrossQ

    torch.set_num_threads(1)
    model = CrossQ("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=learning_starts, policy_delay=2,
                   policy_kwargs=dict(net_arch=[256, 256]), seed=seed)  # the zoo's Pendulum entry
    from fplc.sweep.sb3 import silence_logger

    silence_logger(model)  # no tempdir/SB3-<date> folder per learn()
    for k in range(steps // 1000):
        model.learn(1000, reset_num_timesteps=False)
        env, returns = gym.make("Pendulum-v1"), []
        for i in range(10):
            obs, _ = env.reset(seed=1000 + i)
            done, total = False, 0.0
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = env.step(action)
                total, done = total + reward, terminated or truncated
            returns.append(total)
        print(f"{k + 1}k: {np.mean(returns):.0f}", flush=True)


def fplc(steps: int, seed: int, mse: bool, clamped: bool, reward_scale: float, out: str, extra: list[str]) -> None:
    import torch

    import fplc.runtime.fpl_crossq as crossq

    if reward_scale != 1.0:
        # rewards × this in the TD target only: with --no-fpl, 1/(1 − γ) and --set alpha_init=1/(1 − γ) make the
        # critic learn Q itself instead of FQ = (1 − γ) Q, i.e. sb3-contrib's CrossQ on its own scale
        target = crossq.soft_td_target
        crossq.soft_td_target = lambda reward, *rest, **kw: target(reward * reward_scale, *rest, **kw)

    if mse:
        def mse_loss(fq, target, fv, alpha_fv):
            td = torch.stack([0.5 * (target - q).square().mean() for q in fq])
            obs = torch.stack([0.5 * (fv - q).square().mean() for q in fq])
            per_twin = td + alpha_fv * obs
            return per_twin.sum(), {"loss/critic": per_twin.mean(), "loss/td": td.mean(), "loss/fv": obs.mean(),
                                    "fq/mean": fq.mean(), "fq/target_mean": target.mean()}
        crossq.fpl_critic_loss = mse_loss
    if clamped:
        def forward(self, obs):
            mean, raw = self.net(obs).split(self.act_dim, dim=-1)
            return mean, raw.clamp(-20.0, 2.0)
        crossq.RenormActor.forward = forward
    from fplc.cli import main

    sys.argv = ["fplc", "train", "specs/pendulum.fpl", "--env", "Pendulum-v1", "--algo", "fpl-crossq", "--steps",
                str(steps), "--seed", str(seed), "--eval-every", "1000", "--quiet", "--out", out, *extra]
    try:
        main()
    except SystemExit:
        pass
    path = glob.glob(f"{out}/*/metrics.csv")[-1]
    for row in csv.DictReader(open(path, newline="")):
        if row["phase"] == "eval":
            print(f"{int(row['step']) // 1000}k: {float(row['eval/return']):.0f}")


if __name__ == "__main__":
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=("sb3", "fplc"))
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--mse", action="store_true")
    parser.add_argument("--clamped-log-std", action="store_true")
    parser.add_argument("--reward-scale", type=float, default=1.0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.mode == "sb3":
        sb3(args.steps, args.learning_starts, args.seed)
    else:
        fplc(args.steps, args.seed, args.mse, args.clamped_log_std, args.reward_scale, args.out or tempfile.mkdtemp(), extra)
