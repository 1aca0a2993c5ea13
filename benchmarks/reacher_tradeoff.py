"""Why no fplc learner reaches Reacher's −3.75: the learner, or the spec's trade-off? Measured side by side.

Reacher-v5's return is −distance − ‖torque‖² per step. On `specs/reacher.fpl` every fplc learner ends closer to the
target than the baselines (reward_dist −2.6 against −3.5 to −4.1 per episode) but spends far more torque
(reward_ctrl −10 to −60 against −0.7; docs/benchmarks.md, "Where the return goes"). Two explanations predict
different numbers here:

* the learner fails to optimise the spec (say, its critic does not resolve torque's small per-step price): then a
  policy trained on the env's reward (SB3 SAC, or the same core with --no-fpl) scores *higher on the spec's own
  utility* than the FPL policy;
* the spec prefers that trade-off (it values the last centimetres more than the env's linear distance term does):
  then the FPL policy has the higher utility and the lower return.

Each arm trains `--steps` env steps on one seed, in memory: `fpl-td3` on the spec, `fpl-td3 --no-fpl` (env
reward, same core), and SB3 SAC with the benchmark's Reacher settings (`benchmarks/sample_efficiency.py`,
HYPERPARAMS["sac"]). Every policy is then scored on the same `--episodes` evaluation episodes (fixed seeds) by
the env's return, its reward terms, and the spec's utility of each episode's mean fulfillment (the trainer's
evaluation rule, `fplc.runtime.train.episode_mean`). For the FPL arm, the actor's gradient ∂u(FQ(s, a))/∂a at
a = π(s) is also split by objective (∂u/∂FQ_i · ∂FQ_i/∂a) and projected on the direction that lowers torque: which
objective pulls the torque up, and whether the critic sees the torque's immediate price (1 − γ)·∂calm/∂a at all.

An arm `still` (zero torque on every step, no training) is the policy that does nothing: the floor a learner
that settles on doing little sits at. `--spec` scores (and trains the FPL arms) on another spec with Reacher's
signals, e.g. benchmarks/specs/reacher_matched.fpl.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reacher_tradeoff.py --seeds 0 --steps 30000
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reacher_tradeoff.py --seeds 0 --steps 30000 --arms still,sac \
        --spec benchmarks/specs/reacher_matched.fpl --out benchmarks/results/reacher_tradeoff_matched.json

writes benchmarks/results/reacher_tradeoff.json (or --out) and prints the table.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "reacher.fpl"
OUT = ROOT / "benchmarks" / "results" / "reacher_tradeoff.json"
ENV = "Reacher-v5"


def fplc_trainer(seed: int, steps: int, no_fpl: bool, algo: str = "fpl-td3", spec: Path = SPEC):
    import fplc
    from fplc.runtime import train as training

    options = training.RunOptions(spec_path=str(spec), env_id=ENV, steps=steps, seed=seed, no_fpl=no_fpl, algo=algo,
                                  eval_every=max(steps, 1), checkpoint_every=0, checkpoint_seconds=0)
    return training.start(options, fplc.load(spec), write=False)


def sac_model(seed: int, steps: int):
    spec = importlib.util.spec_from_file_location("fplc_bench_sample_efficiency", ROOT / "benchmarks" /
                                                  "sample_efficiency.py")
    harness = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = harness
    spec.loader.exec_module(harness)
    import gymnasium as gym
    from stable_baselines3 import SAC

    params = dict(harness.HYPERPARAMS["sac"][ENV])
    from fplc.sweep.sb3 import silence_logger

    model = SAC("MlpPolicy", gym.make(ENV), seed=seed, device="cpu", verbose=0, **params)
    silence_logger(model)  # no tempdir/SB3-<date> folder per learn()
    model.learn(total_timesteps=steps)
    return model, params


def score(scorer, act, episodes: int) -> dict:
    """Return, reward terms and spec utility of deterministic `act` (obs -> env action) on the run seed's fixed
    evaluation episodes, stepped on `scorer`'s evaluation env (which reports the spec's signals and the env's
    info) by the trainer's own evaluation (`Trainer.evaluate_policy`)."""
    terms: dict[str, float] = {}

    def add_terms(result):
        for name, value in result.info.items():
            if name.startswith("reward_") and np.ndim(value) == 0:
                terms[name] = terms.get(name, 0.0) + float(value) / episodes

    returns, means = scorer.evaluate_policy(act, episodes, on_step=add_terms)
    return {"return": float(np.mean(returns)), "utility": float(np.mean([scorer.fns.utility(m) for m in means])),
            "terms": {k: round(v, 3) for k, v in sorted(terms.items())}}


def actor_gradient(trainer, episodes: int) -> dict:
    """The FPL actor's gradient at a = π(s), split by objective, along the direction that lowers torque."""
    import torch

    learner, spec, gamma = trainer.learner, trainer.spec, trainer.config.gamma
    obs_rows, act_rows = [], []

    def act(obs):  # the learner's deterministic policy on the evaluation episodes, recording where it acts
        action = np.asarray(learner.act(obs), dtype=np.float32)
        obs_rows.append(np.asarray(obs, dtype=np.float32))
        act_rows.append(action)
        return trainer.env_action(action)

    trainer.evaluate_policy(act, episodes)
    S = torch.as_tensor(np.stack(obs_rows))
    A = torch.as_tensor(np.stack(act_rows)).requires_grad_(True)
    fq = learner.critic.q1(S, A)
    u = trainer.fns.torch_utility(fq)
    (du_dfq,) = torch.autograd.grad(u.sum(), fq, retain_graph=True)
    # the immediate price of torque in each calm objective: (1 − γ)·∂calm_j/∂a, by autograd through the spec
    Ad = A.detach().clone().requires_grad_(True)
    f = spec.compile("torch").fulfillments({"distance": torch.zeros(len(act_rows)), "torque": Ad})
    down = -A.detach().double()  # the direction that lowers every joint's torque
    down = down / down.norm(dim=1, keepdim=True).clamp_min(1e-12)
    out = {"states": len(act_rows), "objectives": {}}
    for i, leaf in enumerate(spec.leaves):
        (g,) = torch.autograd.grad(fq[:, i].sum(), A, retain_graph=True)
        g = g.double()
        pull = du_dfq[:, i].double()[:, None] * g  # this objective's part of ∂u/∂a
        row = {"du_dfq_mean": float(du_dfq[:, i].mean()), "critic_grad_norm_mean": float(g.norm(dim=1).mean()),
               "utility_pull_along_lower_torque_mean": float((pull * down).sum(1).mean())}
        (df,) = torch.autograd.grad(f[..., i].sum(), Ad, retain_graph=True)
        h = (1.0 - gamma) * df.double()
        if float(h.abs().max()) > 0.0:
            keep = h.norm(dim=1) > 1e-12
            row["immediate_norm_mean"] = float(h.norm(dim=1).mean())
            row["cos_critic_immediate_mean"] = float(torch.nn.functional.cosine_similarity(g[keep], h[keep], dim=1)
                                                     .mean())
        out["objectives"][leaf] = row
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--arms", default="fpl,no-fpl,sac", help="any of fpl, no-fpl, sac, still")
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--spec", default=str(SPEC), help="the spec the FPL arms train on and every arm is scored by")
    args = parser.parse_args(argv)
    unknown = set(args.arms.split(",")) - {"fpl", "no-fpl", "sac", "still"}
    if unknown:
        parser.error(f"unknown --arms {', '.join(sorted(unknown))}: choose from fpl, no-fpl, sac, still")
    import torch

    torch.set_num_threads(1)
    results = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        spec_path = Path(args.spec).resolve()
        # the adapter env and compiled spec every policy is scored by
        scorer = fplc_trainer(seed, 1, no_fpl=False, spec=spec_path)
        for arm in args.arms.split(","):
            start = time.process_time()
            row = {"arm": arm, "seed": seed, "steps": args.steps}
            if arm == "still":
                row.update(score(scorer, lambda o: np.zeros(2, dtype=np.float32), args.episodes))
            elif arm == "sac":
                model, row["hyperparameters"] = sac_model(seed, args.steps)
                row.update(score(scorer, lambda o: model.predict(o, deterministic=True)[0], args.episodes))
            else:
                trainer = fplc_trainer(seed, args.steps, no_fpl=arm == "no-fpl", spec=spec_path)
                trainer.run()
                learner = trainer.learner
                row.update(score(scorer, lambda o: trainer.env_action(learner.act(o)), args.episodes))
                if arm == "fpl":
                    row["actor_gradient"] = actor_gradient(trainer, args.episodes)
                trainer.close()
            row["cpu_s"] = round(time.process_time() - start, 1)
            results.append(row)
            print(f"{arm:7s} seed {seed}: return {row['return']:8.2f}  utility {row['utility']:.4f}  {row['terms']}",
                  flush=True)
            for leaf, o in row.get("actor_gradient", {}).get("objectives", {}).items():
                print(f"    {leaf:8s} du/dFQ {o['du_dfq_mean']:.3f} |dFQ/da| {o['critic_grad_norm_mean']:.5f} "
                      f"pull along lower torque {o['utility_pull_along_lower_torque_mean']:+.6f}"
                      + (f"  immediate |h| {o['immediate_norm_mean']:.5f} cos {o['cos_critic_immediate_mean']:+.3f}"
                         if "immediate_norm_mean" in o else ""), flush=True)
        scorer.close()
    command = "benchmarks/reacher_tradeoff.py " + " ".join(sys.argv[1:] if argv is None else argv)
    spec = Path(args.spec).resolve()
    spec_name = str(spec.relative_to(ROOT)) if spec.is_relative_to(ROOT) else args.spec
    Path(args.out).write_text(json.dumps({"command": command, "env": ENV, "spec": spec_name,
                                          "results": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
