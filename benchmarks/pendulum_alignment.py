"""Does `specs/pendulum.fpl` rank Pendulum policies as the env's return does? Measured on saved policies.

The benchmark scores every learner by Pendulum-v1's return, −(θ² + 0.1 θ̇² + 0.001 τ²) per step, while the fplc
learners maximise the spec's utility, angle² ∧^0 actuation with actuation = 1 − |τ|/2: full torque zeroes a step's
actuation, where the env charges it 0.004 against up to 9.9 for hanging down. Swinging up with less torque (one
more swing from some starts, returns of about −235 instead of −120) can then be what the spec prefers. Two
explanations of BPG's slow Pendulum seeds predict different numbers here:

* the learner is stuck: then a policy with the higher return from the same starts also has the higher utility;
* the spec prefers the slower swing-up: then, from the same starts, higher return often comes with *lower* utility.

Every policy given is run on each `--run-seeds` seed's ten evaluation starts (`fplc.runtime.train.eval_seeds`,
the starts a benchmark trial of that seed is scored on) by the trainer's own evaluator on the spec's adapter env
(`Trainer.evaluate_policy`). Per episode: its return and, for every `--spec` (repeatable; all scored from the same
steps' signals), the utility of the episode's mean fulfillment (the trainer's evaluation rule) and of its
discounted one from the start, Σ_t γ^t f_t / Σ_t γ^t over the episode's 200 steps (FQ at the start state, what
BPG's critic estimates, but over the episode only and normalised). Then, over every pair of policies on the same
start whose returns differ by more than `--margin`, the share where the higher return has the higher utility.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pendulum_alignment.py RUN_DIR ... [--run-seeds 0-14]

RUN_DIR: an `fplc train` / benchmark-trial run directory of any fplc learner on Pendulum-v1 (its checkpoint.pt),
or a benchmark SB3 baseline's run directory (the model made from its trial's trial.json, as the sweep makes it,
with the weights of its model.zip's policy.pth or of its last checkpoint, read with torch.load(weights_only=True)). The committed results score the runs recorded in benchmarks/results/cpu-epyc/ and
benchmarks/results/runs/Pendulum-v1__crossq__s14.json (their folders, with the weights, are not committed).
Writes benchmarks/results/pendulum_alignment.json (or `--out`) and prints a summary.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"
OUT = ROOT / "benchmarks" / "results" / "pendulum_alignment.json"
ENV = "Pendulum-v1"


def scorer_for(seed: int, spec: Path):
    """A one-step trainer of the run seed `seed`: its evaluation env, spec functions and evaluation starts."""
    import fplc
    from fplc.runtime import train as training

    options = training.RunOptions(spec_path=str(spec), env_id=ENV, steps=1, seed=seed, eval_every=1,
                                  checkpoint_every=0, checkpoint_seconds=0)
    return training.start(options, fplc.load(spec), write=False)


def fplc_policy(run_dir: Path, scorer):
    from fplc.runtime.train import load_learner, load_run

    learner = load_learner(load_run(run_dir), scorer.eval_env)
    return lambda obs: scorer.env_action(learner.act(obs))


def sb3_policy(run_dir: Path):
    """The SB3 model of a benchmark baseline's run directory at its end: the policy weights of its model.zip (SB3's
    own file, written when the trial ends; only its policy.pth is read, with torch.load(weights_only=True)), or
    of its last checkpoint when there is no model.zip."""
    import io
    import zipfile

    import gymnasium as gym
    import torch

    from fplc.sweep import sb3
    from fplc.sweep.config import Trial
    from fplc.sweep.trial import read_state

    # the model as the trial made it: its trial.json (the folder above the run directory) and the sweep's make_model
    recorded = read_state(run_dir.parent)
    if recorded is None:
        raise SystemExit(f"{run_dir}: no readable trial.json in {run_dir.parent}: give a benchmark trial's run "
                         f"directory")
    model = sb3.make_model(Trial.from_dict(recorded["trial"]), gym.make(ENV))
    if (run_dir / "model.zip").is_file():
        with zipfile.ZipFile(run_dir / "model.zip") as archive:
            weights = torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
        model.policy.load_state_dict(weights)
    else:
        checkpoint = sb3.read_checkpoint(run_dir)
        model.set_parameters(torch.load(run_dir / checkpoint["model"], weights_only=True)["parameters"],
                             exact_match=True)
    return lambda obs: model.predict(obs, deterministic=True)[0]


def score(scorer, act, gamma: float, scorings: dict) -> list[dict]:
    """Per evaluation episode of `scorer`'s run seed: its return and, for every spec in `scorings` (name ->
    `SpecFunctions`), the utility of the episode's mean fulfillment and of its discounted one, computed from the
    same steps' signals."""
    from fplc.runtime.train import episode_mean

    episodes: list[list[dict]] = [[]]

    def on_step(result):
        episodes[-1].append({k: np.array(v, copy=True) for k, v in result.signals.items()})
        if result.terminated or result.truncated:
            episodes[-1] = (episodes[-1], bool(result.terminated))
            episodes.append([])

    returns, _ = scorer.evaluate_policy(act, 10, on_step=on_step)
    rows = []
    for ret, (signals, terminated) in zip(returns, episodes[:-1]):
        row = {"return": round(float(ret), 3)}
        weights = gamma ** np.arange(len(signals))
        for name, fns in scorings.items():
            f = np.stack([fns.fulfillments(sig) for sig in signals])
            mean = episode_mean(f.sum(0), len(signals), terminated, scorer.horizon)
            discounted = (weights[:, None] * f).sum(0) / weights.sum()  # normalised to [0, 1] over the steps taken
            row[name] = {"utility": round(float(fns.utility(mean)), 5),
                         "discounted_utility": round(float(fns.utility(discounted)), 5)}
        rows.append(row)
    return rows


def concordance(rows: dict[str, list[dict]], spec: str, key: str, margin: float) -> tuple[int, int]:
    """Over pairs of policies on the same start with returns more than `margin` apart: (pairs, how many of them
    have the higher `key` utility under `spec` on the higher return)."""
    agree = pairs = 0
    for a, b in itertools.combinations(rows.values(), 2):
        for ea, eb in zip(a, b):
            if abs(ea["return"] - eb["return"]) <= margin or ea[spec][key] == eb[spec][key]:
                continue
            hi, lo = (ea, eb) if ea["return"] > eb["return"] else (eb, ea)
            pairs += 1
            agree += hi[spec][key] > lo[spec][key]
    return pairs, agree


def spec_name(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--run-seeds", default="0-14")
    parser.add_argument("--spec", type=Path, action="append",
                        help="a spec with Pendulum's signals (theta, torque) to score by; repeat for several "
                             "(default specs/pendulum.fpl)")
    parser.add_argument("--margin", type=float, default=20.0, help="returns closer than this are a tie")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    import torch

    import fplc
    from fplc.runtime.batched import parse_seeds
    from fplc.runtime.train import SpecFunctions

    torch.set_num_threads(1)
    start = time.process_time()
    seeds = parse_seeds(args.run_seeds)
    specs = args.spec or [SPEC]
    # each spec is named by its file's stem in the results (the full paths are under "specs")
    if len({p.stem for p in specs}) < len(specs):
        parser.error("--spec: give specs with different file names")
    scorings = {p.stem: SpecFunctions(fplc.load(p), training=None) for p in specs}
    first = next(iter(scorings))
    # a benchmark trial's run directory is named by its trial (Pendulum-v1__crossq__s14/sb3-crossq-...)
    names = {run: run.parent.name if "__" in run.parent.name else run.name for run in args.runs}
    per_seed: dict[int, dict[str, list[dict]]] = {}
    for seed in seeds:
        scorer = scorer_for(seed, SPEC)
        per_seed[seed] = {}
        for run in args.runs:
            act = sb3_policy(run) if (run / "checkpoint.json").exists() else fplc_policy(run, scorer)
            per_seed[seed][names[run]] = score(scorer, act, scorer.config.gamma, scorings)
        scorer.close()
        line = "  ".join(f"{n.split('__')[1] if '__' in n else n}/{n.rsplit('__', 1)[-1]}: "
                         f"{np.mean([e['return'] for e in r]):7.1f} {np.mean([e[first]['utility'] for e in r]):.4f}"
                         for n, r in per_seed[seed].items())
        print(f"starts of seed {seed:2d}: {line}", flush=True)
    summary: dict[str, dict] = {}
    for spec in scorings:
        summary[spec] = {}
        for key in ("utility", "discounted_utility"):
            pairs = agree = 0
            for by in per_seed.values():
                p, a = concordance(by, spec, key, args.margin)
                pairs, agree = pairs + p, agree + a
            summary[spec][key] = {"pairs": pairs, "higher_return_higher_utility": agree,
                                  "share": round(agree / pairs, 4) if pairs else None}
            print(f"{spec} {key}: of {pairs} pairs (same start, returns > {args.margin:g} apart) the higher return "
                  f"has the higher utility in {agree} ({summary[spec][key]['share']})")
    policies = {}
    for run in args.runs:
        rows = [e for by in per_seed.values() for e in by[names[run]]]
        policies[names[run]] = {"return": round(float(np.mean([e["return"] for e in rows])), 3),
                                **{spec: {k: round(float(np.mean([e[spec][k] for e in rows])), 5)
                                          for k in ("utility", "discounted_utility")} for spec in scorings}}
    command = "benchmarks/pendulum_alignment.py " + " ".join(sys.argv[1:] if argv is None else argv)
    head = json.dumps({"command": command, "env": ENV, "specs": {p.stem: spec_name(p) for p in specs},
                       "margin": args.margin,
                       "run_seeds": seeds, "cpu_s": round(time.process_time() - start, 1), "summary": summary,
                       "policies": policies}, indent=1)
    # the episodes, one line per (start set, policy): "<run seed>/<policy>": [its ten episodes]
    episodes = ",\n".join(f"  {json.dumps(f'{s}/{n}')}: {json.dumps(rows, separators=(',', ':'))}"
                           for s, by in per_seed.items() for n, rows in by.items())
    args.out.write_text(head[:-2] + ',\n "episodes": {\n' + episodes + "\n }\n}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
