"""Train stable-baselines3's SAC on an FPL spec: Pendulum-v1 with the reward u(r_t) of specs/pendulum.fpl.

    .venv/bin/python examples/sb3_sac_with_fpl.py                          # 5000 steps, ~1 CPU-minute
    .venv/bin/python examples/sb3_sac_with_fpl.py --steps 20000            # ~5 CPU-minutes: swings up
    .venv/bin/python examples/sb3_sac_with_fpl.py --steps 300 --eval-episodes 1 -o /tmp/sac_pendulum.zip   # smoke

Any SB3 algorithm works the same way: `ScalarizedWrapper(gym.make(ID), SPEC)` is a Gymnasium env whose reward is
the spec's utility of the step's fulfillments. That is the *per-step scalarisation* the paper argues against
(SAC then maximises E[Σ γ^t u(r_t)], not u of the discounted fulfillments, so it may trade an objective away on
some steps); it is here as the ten-minute way in and as a baseline for `fplc train` (BPG).

Measured with seed 0 (5 evaluation episodes): after 5000 steps the env return went from −1377 (untrained) to
−1133 and u(r̄) from 0.255 to 0.476, not yet swung up; after 20000 steps the return is −138 and u(r̄) 0.895
(angle 0.929, actuation 0.925), a pendulum that swings up and stays.

Evaluation reports, over deterministic episodes, the env's own return (Pendulum's reward, untouched, from
`info["env_reward"]`), the mean fulfillment of each objective and u(r̄), the spec's utility of the episode's
mean fulfillments. Needs the `bench` extra (stable-baselines3).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "pendulum.fpl"


def make_env(spec_path: Path):
    import gymnasium as gym

    from fplc.gym import ScalarizedWrapper

    return ScalarizedWrapper(gym.make("Pendulum-v1"), spec_path)


def evaluate(model, env, episodes: int, seed: int) -> dict[str, float]:
    """Mean env return, mean per-leaf fulfillment and u(r̄) of the deterministic policy."""
    returns, utilities, means = [], [], []
    spec = env.fpl_spec
    compiled = spec.compile("numpy")
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + 1000 + episode)
        done, total, rows = False, 0.0, []
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            total += info["env_reward"]
            rows.append(info["vector_reward"])
            done = terminated or truncated
        mean = np.mean(rows, axis=0, dtype=np.float64)
        returns.append(total)
        means.append(mean)
        utilities.append(float(compiled.utility(mean)))
    out = {"env_return": float(np.mean(returns)), "utility_of_mean": float(np.mean(utilities))}
    out.update({f"fulfillment/{leaf}": float(v) for leaf, v in zip(spec.leaves, np.mean(means, axis=0))})
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000, help="environment steps of training")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--spec", type=Path, default=SPEC, help="an .fpl spec over Pendulum-v1's signals")
    parser.add_argument("-o", "--output", type=Path, default=None, help="save the trained model (.zip) here")
    args = parser.parse_args(argv)

    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    env = make_env(args.spec)
    print(f"spec {args.spec.name}: fulfillments {', '.join(env.fpl_spec.leaves)}; reward = per-step utility u(r_t)")
    model = SAC("MlpPolicy", env, seed=args.seed, learning_starts=min(1000, args.steps // 3), verbose=0)
    before = evaluate(model, make_env(args.spec), args.eval_episodes, args.seed)
    model.learn(total_timesteps=args.steps)
    after = evaluate(model, make_env(args.spec), args.eval_episodes, args.seed)
    print(f"{'':24s} {'untrained':>10s} {'after ' + str(args.steps):>12s}")
    for key in after:
        print(f"{key:24s} {before[key]:10.3f} {after[key]:12.3f}")
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        model.save(args.output)
        print(f"saved {args.output}")
    return after


if __name__ == "__main__":
    main()
