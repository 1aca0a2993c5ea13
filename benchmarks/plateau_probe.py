"""What holds a BPG policy on a Pendulum plateau: its critic, or its actor?

bpg-utd4's slow Pendulum seeds sit for thousands of steps on evaluation returns of about −120 or −235 (a swing-up
that takes one more swing from some starts); three noise schedules did not move seed 14 (docs/training.md). This
script asks the saved run what it believes and measures what is true, at states its own policy visits:

* along the plateau policy π's episodes from the evaluation starts, at every `--stride`-th state s, for a grid of
  torques a: the critic's utility u(FQ(s, a)) and the Monte-Carlo one, u of the discounted fulfillment of taking a
  and then following π (FQ's definition, (1 − γ) Σ γ^t r_t, over `--horizon` steps with the time limit lifted);
* where π's action is not the Monte-Carlo best, an improvement exists that BPG's actor (which climbs the critic)
  could take; whether the critic sees it says which of the two is stuck.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/plateau_probe.py RUN_DIR [--fast RUN_DIR] \
        [--starts-of RUN_DIR ... --run-seeds 0-14]

RUN_DIR: a finished `fplc train` / benchmark-trial run directory of BPG on Pendulum-v1 (its checkpoint.pt). With
`--fast`, a run that left the plateau: its policy's returns from the same starts, for comparison. With
`--starts-of`, the mean return of each listed run's policy on each run seed's ten evaluation starts
(`fplc.runtime.train.eval_seeds`: the starts a benchmark trial of that seed is scored on, the same for every
learner): how hard each seed's threshold is, whoever is evaluated, and which seeds no listed policy reaches −170
(or −200) on; `--episodes 0` does only that. Writes benchmarks/results/plateau_probe.json (or `--out`) and prints
a summary.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from fplc.runtime import adapters
from fplc.runtime.batched import parse_seeds
from fplc.runtime.train import SpecFunctions, action_map, eval_seeds, load_learner, load_run

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "plateau_probe.json"


def episode(env, learner, scale, bias, seed: int) -> tuple[float, list[np.ndarray]]:
    """π from reset(seed) for the env's 200 steps: the return and the (θ, θ̇) states visited."""
    obs = env.reset(seed=seed)
    total, states = 0.0, []
    for _ in range(200):
        states.append(np.array(env.unwrapped.state, dtype=np.float64))
        result = env.step(learner.act(obs) * scale + bias)
        total += result.reward
        obs = result.obs
    return total, states


def mc_fulfillment(env, learner, fns, scale, bias, state: np.ndarray, first: np.ndarray, gamma: float,
                   horizon: int) -> np.ndarray:
    """(1 − γ) Σ_t γ^t r_t for: from `state`, the action `first` ([-1, 1]), then π; `horizon` steps."""
    env.reset(seed=0)
    env.unwrapped.state = state.copy()
    obs = None
    acc, discount = np.zeros(len(fns.leaves)), 1.0
    for t in range(horizon):
        action = first if t == 0 else learner.act(obs)
        result = env.step(np.asarray(action) * scale + bias)
        acc += discount * fns.fulfillments(result.signals)
        discount *= gamma
        obs = result.obs
    return (1.0 - gamma) * acc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir")
    parser.add_argument("--fast", default=None, help="a run that left the plateau, for its returns")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--stride", type=int, default=10, help="probe every N-th state of an episode")
    parser.add_argument("--actions", type=int, default=21, help="torques on a grid over [-1, 1]")
    parser.add_argument("--horizon", type=int, default=400)
    parser.add_argument("--starts-of", nargs="*", default=[], help="runs whose policies score every seed's starts")
    parser.add_argument("--run-seeds", default="0-14", help="the run seeds whose evaluation starts they score")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    torch.set_num_threads(1)
    started = time.process_time()

    saved = load_run(args.run_dir)
    gamma = saved.config.gamma
    fns = SpecFunctions(saved.spec, training="fpl")
    env = adapters.make(saved.options.env_id, max_episode_steps=args.horizon + 1)
    learner = load_learner(saved, env)
    scale, bias = action_map(env)
    fast = None
    if args.fast:
        fast = load_learner(load_run(args.fast), env)
    grid = np.linspace(-1.0, 1.0, args.actions)
    seeds = [3_000_000 + i for i in range(args.episodes)]

    episodes, probes = [], []
    for seed in seeds:
        ret, states = episode(env, learner, scale, bias, seed)
        row = {"seed": seed, "return": round(ret, 2)}
        if fast is not None:
            row["fast_return"] = round(episode(env, fast, scale, bias, seed)[0], 2)
        episodes.append(row)
        for k in range(0, len(states), args.stride):
            state = states[k]
            obs = np.array([np.cos(state[0]), np.sin(state[0]), state[1]], dtype=np.float32)
            own = float(np.clip(learner.act(obs)[0], -1, 1))
            actions = np.concatenate([[own], grid])
            with torch.no_grad():
                fq = learner.agent.critic(torch.as_tensor(np.repeat(obs[None], len(actions), 0)),
                                          torch.as_tensor(actions[:, None], dtype=torch.float32))
                critic_u = fns.torch_utility(fq).numpy().astype(float)
            mc = np.array([mc_fulfillment(env, learner, fns, scale, bias, state, np.array([a]), gamma, args.horizon)
                           for a in actions])
            mc_u = np.array([fns.utility(v) for v in mc])
            best = int(np.argmax(mc_u[1:])) + 1
            probes.append({"seed": seed, "t": k, "theta": float(state[0]), "theta_dot": float(state[1]),
                           "own_action": own, "critic_u_own": float(critic_u[0]), "mc_u_own": float(mc_u[0]),
                           "best_action": float(actions[best]), "mc_u_best": float(mc_u[best]),
                           "critic_u_at_best": float(critic_u[best]),
                           "critic_prefers_best": bool(critic_u[best] > critic_u[0]),
                           "critic_best_action": float(actions[1 + int(np.argmax(critic_u[1:]))])})

    summary: dict = {"probes": len(probes)}
    if probes:  # --episodes 0 scores start sets only
        gains = np.array([p["mc_u_best"] - p["mc_u_own"] for p in probes])
        improvable = [p for p, g in zip(probes, gains) if g > 1e-3]
        errors = np.array([p["critic_u_own"] - p["mc_u_own"] for p in probes])
        summary.update({
            "episode_returns": [e["return"] for e in episodes],
            "fast_returns": [e.get("fast_return") for e in episodes] if fast is not None else None,
            "improvable_states": len(improvable),
            "mean_gain_where_improvable": float(np.mean([g for g in gains if g > 1e-3])) if improvable else 0.0,
            "critic_sees_the_improvement": sum(p["critic_prefers_best"] for p in improvable),
            "critic_minus_mc_utility_of_own_action": {"mean": float(errors.mean()),
                                                       "abs_mean": float(np.abs(errors).mean()),
                                                       "max_abs": float(np.abs(errors).max())},
        })
    starts = {}
    if args.starts_of:
        run_seeds = parse_seeds(args.run_seeds)
        for run in args.starts_of:
            policy = load_learner(load_run(run), env)
            starts[run] = {}
            for seed in run_seeds:
                episodes_of_seed = eval_seeds(seed, 10)
                returns = [episode(env, policy, scale, bias, s)[0] for s in episodes_of_seed]
                starts[run][seed] = round(float(np.mean(returns)), 1)
        summary["mean_return_on_each_seeds_eval_starts"] = {
            seed: {Path(run).name: starts[run][seed] for run in starts} for seed in run_seeds}
        best = {seed: max(starts[run][seed] for run in starts) for seed in run_seeds}
        summary["seeds_where_no_policy_reaches"] = {
            str(level): [seed for seed in run_seeds if best[seed] < level] for level in (-170.0, -200.0)}
    out = {"run_dir": str(args.run_dir), "fast": args.fast, "gamma": gamma, "horizon": args.horizon,
           "actions": args.actions, "stride": args.stride, "summary": summary, "episodes": episodes,
           "probes": probes, "cpu_s": round(time.process_time() - started, 1)}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
