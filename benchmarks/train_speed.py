"""Training speed: env steps per second at one gradient update per env step, BPG against stable-baselines3.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/train_speed.py            # full table (a few minutes)
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/train_speed.py --quick    # fewer, shorter repeats

Every learner runs in this one process with one torch thread, on the same machine, in the same run; the
measurements are interleaved (BPG, DDPG, SAC, BPG, ...) and each is repeated, and the median of the repeats is
reported. Each measurement starts after the learner's warm-up (random actions, no updates) and times `--steps`
env steps with one update each.

Two clocks: wall time (what a user waits on an idle machine) and this process's CPU time (`time.process_time`).
On a shared machine other processes steal the CPU in bursts, which makes wall-time rates noisy and unfair to
whichever learner ran during a burst; CPU time counts only the work each learner itself did, so the ratios are
computed from CPU time. The JSON has both.

Learners:
* `bpg` — `fplc train`'s loop (adapter signals, compiled spec, BPG update), the authors' defaults
  (batch 100, actor 32-32, critic 400-300, one critic of n outputs).
* `sb3_ddpg` — SB3's DDPG with its defaults (batch 256, actor and critic 400-300).
* `sb3_ddpg_bpg_sizes` — SB3's DDPG with BPG's batch and network sizes, to separate what the defaults cost from
  what the framework costs.
* `sb3_sac` — SB3's SAC with its defaults (batch 256, 256-256, two critics).
* `sb3_crossq_zoo` (only with `--learners`) — sb3-contrib's CrossQ with the settings the sample-efficiency sweep
  gives it on the env (benchmarks/sample_efficiency.py HYPERPARAMS: on MuJoCo the zoo's 2048-2048 critics), to
  size how long a CrossQ run of that sweep takes here.

Writes benchmarks/results/train_speed.json and prints a table with the ratios BPG / each baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
SPECS = {"Pendulum-v1": ROOT / "specs" / "pendulum.fpl", "Hopper-v5": ROOT / "specs" / "hopper.fpl"}
WARMUP = 1000  # random-action steps before learning, the same for every learner


class BPGLearner:
    def __init__(self, env_id: str, seed: int, out: Path):
        import fplc
        from fplc.runtime import train

        spec_path = SPECS[env_id]
        config, _ = train.load_config(spec_path, env_id)
        config.learning_starts = WARMUP
        options = train.RunOptions(spec_path=str(spec_path), env_id=env_id, steps=10**9, seed=seed, out=str(out),
                                   eval_every=0, threads=1)
        self.trainer = train.start(options, fplc.load(spec_path), config)
        self.trainer._open_metrics(None)

    def warm_up(self) -> None:
        # Until updates have begun: the warm-up plus the end of the episode in progress at that point.
        while self.trainer.step <= WARMUP or not self.trainer.last_metrics:
            self.trainer.collect()

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.trainer.collect()

    def close(self) -> None:
        self.trainer.close()


class SB3Learner:
    def __init__(self, algorithm: str, env_id: str, seed: int, bpg_sizes: bool = False):
        import gymnasium as gym
        from stable_baselines3 import DDPG, SAC

        env = gym.make(env_id)
        kwargs = dict(learning_starts=WARMUP, train_freq=1, gradient_steps=1, seed=seed, device="cpu", verbose=0)
        if algorithm == "crossq":
            from sb3_contrib import CrossQ

            sys.path.insert(0, str(ROOT / "benchmarks"))
            from sample_efficiency import HYPERPARAMS

            self.model = CrossQ("MlpPolicy", env, **{**HYPERPARAMS["crossq"][env_id], **kwargs})
        elif algorithm == "ddpg":
            if bpg_sizes:
                kwargs.update(batch_size=100, policy_kwargs={"net_arch": {"pi": [32, 32], "qf": [400, 300]}})
            self.model = DDPG("MlpPolicy", env, **kwargs)
        else:
            self.model = SAC("MlpPolicy", env, **kwargs)

    def warm_up(self) -> None:
        self.model.learn(WARMUP + 50)

    def run(self, steps: int) -> None:
        self.model.learn(steps, reset_num_timesteps=False)

    def close(self) -> None:
        self.model.env.close()


def make(name: str, env_id: str, seed: int, out: Path):
    if name == "bpg":
        return BPGLearner(env_id, seed, out)
    if name == "sb3_ddpg":
        return SB3Learner("ddpg", env_id, seed)
    if name == "sb3_ddpg_bpg_sizes":
        return SB3Learner("ddpg", env_id, seed, bpg_sizes=True)
    if name == "sb3_crossq_zoo":
        return SB3Learner("crossq", env_id, seed)
    return SB3Learner("sac", env_id, seed)


LEARNERS = ["bpg", "sb3_ddpg", "sb3_ddpg_bpg_sizes", "sb3_sac"]
OPTIONAL_LEARNERS = ["sb3_crossq_zoo"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", nargs="+", default=list(SPECS))
    parser.add_argument("--learners", nargs="+", default=LEARNERS, choices=LEARNERS + OPTIONAL_LEARNERS,
                        help="bpg first (the ratios are BPG over each other learner)")
    parser.add_argument("--quick", action="store_true", help="300 steps, 2 repeats")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "train_speed.json")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.repeats = 300, 2
    learner_names = ["bpg"] + [name for name in args.learners if name != "bpg"]

    import tempfile

    import torch

    torch.set_num_threads(1)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.envs:
            learners = {name: make(name, env_id, 0, Path(tmp)) for name in learner_names}
            for learner in learners.values():
                learner.warm_up()
            cpu_rates = {name: [] for name in learner_names}
            wall_rates = {name: [] for name in learner_names}
            for repeat in range(args.repeats):
                for name, learner in learners.items():
                    wall, cpu = time.perf_counter(), time.process_time()
                    learner.run(args.steps)
                    cpu_rates[name].append(args.steps / (time.process_time() - cpu))
                    wall_rates[name].append(args.steps / (time.perf_counter() - wall))
                    print(f"{env_id:12s} {name:20s} repeat {repeat}: {cpu_rates[name][-1]:7.1f} steps per CPU-s, "
                          f"{wall_rates[name][-1]:7.1f} per wall-s", file=sys.stderr)
            for learner in learners.values():
                learner.close()
            median = {name: statistics.median(values) for name, values in cpu_rates.items()}
            results[env_id] = {
                "steps_per_cpu_s": median,
                "steps_per_wall_s": {name: statistics.median(values) for name, values in wall_rates.items()},
                "all_repeats_cpu": cpu_rates,
                "all_repeats_wall": wall_rates,
                "ratio_bpg_over": {name: median["bpg"] / median[name] for name in learner_names if name != "bpg"},
            }

    import gymnasium
    import stable_baselines3

    report = {
        "command": "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/train_speed.py" + " ".join([""] + sys.argv[1:]),
        "steps_per_measurement": args.steps,
        "repeats": args.repeats,
        "torch_threads": torch.get_num_threads(),
        "machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "load_average_at_end": os.getloadavg()},
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "gymnasium": gymnasium.__version__, "stable_baselines3": stable_baselines3.__version__},
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")

    print(f"\nenv steps per CPU-second (per wall-second) at 1 update/step, one torch thread, "
          f"median of {args.repeats} × {args.steps} steps")
    print(f"{'env':14s}" + "".join(f"{name:>22s}" for name in learner_names))
    for env_id, result in results.items():
        cells = [f"{result['steps_per_cpu_s'][n]:.1f} ({result['steps_per_wall_s'][n]:.1f})" for n in learner_names]
        print(f"{env_id:14s}" + "".join(f"{cell:>22s}" for cell in cells))
    for env_id, result in results.items():
        ratios = ", ".join(f"{r:.2f}× {name}" for name, r in result["ratio_bpg_over"].items())
        print(f"BPG on {env_id}: {ratios}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
