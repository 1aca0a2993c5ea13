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
* `bpg_k1` … `bpg_k16` (with `--batched`) — `fplc train --seeds`'s loop (fplc.runtime.batched): K seeds, each its
  own env and buffer, one stacked update for all K. Their rate is the *aggregate* (K × env steps per CPU-second).
  `--batched` also measures this process's single-thread matmul rate (the critic's 100×400 @ 400×300 product),
  counts the multiply-adds of one BPG update from the network sizes, and reports the limit they imply (matmul
  rate / multiply-adds per update = seed-steps per second if an update were nothing but its products) and each
  learner's fraction of it; and it times one critic layer forward + backward for K = 8 written three ways
  (baddbmm on (K, in, out) weights, baddbmm on transposed (K, out, in) weights, vmap of F.linear; gradients made
  contiguous, as the fused Adam step needs them), which is how runtime/batched.py's layout was chosen; and it times
  the update alone on fixed batches, one seed and K seeds, next to the same updates through autograd
  (`bpg.update_autograd`, the stack with `autograd = True`). Written to benchmarks/results/train_speed_batched.json.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/train_speed.py --batched --envs Pendulum-v1 --steps 300

For BPG and the batched learners the JSON also splits each seed-step's CPU time into the update (`learner.update`;
a batch's stacked update) and the rest of the loop (env, acting, the spec's fulfillments, replay).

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
        self.trainer = train.start(options, fplc.load(spec_path), config)  # metrics.csv opened by start
        self.update_cpu = timed(self.trainer.learner, "update")

    def warm_up(self) -> None:
        # Until updates have begun: the warm-up plus the end of the episode in progress at that point.
        while self.trainer.step <= WARMUP or not self.trainer.last_metrics:
            self.trainer.collect()

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.trainer.collect()

    def close(self) -> None:
        self.trainer.close()


def timed(owner, method: str) -> list[float]:
    """Wrap `owner.method` (an instance attribute shadowing the class's) so that the CPU seconds spent in it add
    up in the returned one-element list: how a run's time splits between the update and the rest of the loop."""
    spent = [0.0]
    inner = getattr(owner, method)

    def wrapper(*args, **kwargs):
        start = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[0] += time.process_time() - start

    setattr(owner, method, wrapper)
    return spent


class BatchedBPGLearner:
    """K BPG seeds through `fplc train --seeds`'s loop (BatchedTrainer.collect: every seed's env step, then one
    stacked update)."""

    def __init__(self, env_id: str, k: int, out: Path):
        import fplc
        from fplc.runtime import batched, train

        spec_path = SPECS[env_id]
        config, _ = train.load_config(spec_path, env_id)
        config.learning_starts = WARMUP
        options = train.RunOptions(spec_path=str(spec_path), env_id=env_id, steps=10**9, seed=0, out=str(out),
                                   eval_every=0, threads=1, checkpoint_every=0, checkpoint_seconds=0)
        self.seeds = k
        self.batch = batched.start_batch(options, list(range(k)), fplc.load(spec_path), config)
        self.config = config
        self.update_cpu = timed(self.batch.stack, "flush")  # the stacked update of every seed's queued batch

    def warm_up(self) -> None:
        while self.batch.step <= WARMUP or not all(t.last_metrics for t in self.batch.trainers):
            self.batch.collect()

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.batch.collect()

    def close(self) -> None:
        self.batch.close()


def update_macs(obs_dim: int, act_dim: int, n_objectives: int, config) -> int:
    """Multiply-adds of the matrix products of one BPG update (bpg.update) for one seed.

    With C = Σ in·out over the critic's layers and A over the actor's, per batch row: the target (actor' and
    critic' forward) A + C; the critic loss C; its backward C for the weight gradients and C − (obs+act)·h₁ for
    the inputs' (the batch needs none); the actor loss A + C; its backward C through the critic to the action
    (no weight gradients), A for the actor's weights and A − obs·h₁ for its inputs'."""
    critic = [obs_dim + act_dim, *config.critic_hidden, n_objectives]
    actor = [obs_dim, *config.actor_hidden, act_dim]
    c = sum(a * b for a, b in zip(critic, critic[1:]))
    a = sum(x * y for x, y in zip(actor, actor[1:]))
    per_row = (a + c) + c + c + (c - critic[0] * critic[1]) + (a + c) + c + a + (a - actor[0] * actor[1])
    return config.batch_size * per_row


def matmul_rate(repeats: int = 200) -> float:
    """Single-thread multiply-adds per CPU-second of the critic's largest product, 100×400 @ 400×300."""
    import torch

    x, w = torch.randn(100, 400), torch.randn(400, 300)
    for _ in range(20):
        x @ w
    best = float("inf")
    for _ in range(5):
        start = time.process_time()
        for _ in range(repeats):
            x @ w
        best = min(best, (time.process_time() - start) / repeats)
    return 100 * 400 * 300 / best


def layer_layouts(k: int = 8, repeats: int = 30) -> dict[str, float]:
    """CPU ms of one 400→300 layer's forward + backward for K seeds (batch 100), three ways."""
    import torch
    from torch.nn import functional as F

    x = torch.randn(k, 100, 400, requires_grad=True)
    w = torch.randn(k, 300, 400, requires_grad=True)
    wt = w.detach().transpose(1, 2).contiguous().requires_grad_(True)
    b = torch.randn(k, 300, requires_grad=True)
    grad = torch.randn(k, 100, 300)
    linear = torch.vmap(F.linear)
    ways = {"baddbmm (K, in, out)": (lambda: torch.baddbmm(b.unsqueeze(1), x, wt), wt),
            "baddbmm (K, out, in) transposed": (lambda: torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2)), w),
            "vmap(F.linear)": (lambda: linear(x, w, b), w)}
    out = {}
    for name, (forward, weight) in ways.items():
        def once():
            # contiguous: what the fused Adam step needs (a no-op for the (K, in, out) layout)
            [g.contiguous() for g in torch.autograd.grad(forward(), (x, weight, b), grad)]
        for _ in range(5):
            once()
        start = time.process_time()
        for _ in range(repeats):
            once()
        out[name] = (time.process_time() - start) / repeats * 1000
    return out


def pendulum_learners(k: int):
    """K fresh Pendulum BPG learners (the spec's hyperparameters, seeds 0..K-1) and a fixed random batch each."""
    import numpy as np
    import torch

    import fplc
    from fplc.runtime import bpg, train
    from fplc.runtime.learner import Problem

    config, _ = train.load_config(SPECS["Pendulum-v1"], "Pendulum-v1")
    utility = fplc.load(SPECS["Pendulum-v1"]).compile("torch").utility
    learners = []
    for seed in range(k):
        torch.manual_seed(seed)
        learners.append(bpg.Learner(Problem(3, 1, 2, np.array([-2.0]), np.array([2.0]), utility, False, seed), config))
    gen = torch.Generator().manual_seed(0)
    size = config.batch_size
    batches = {i: {"obs": torch.randn(size, 3, generator=gen), "action": torch.rand(size, 1, generator=gen) * 2 - 1,
                   "reward": torch.rand(size, 2, generator=gen), "next_obs": torch.randn(size, 3, generator=gen),
                   "terminated": torch.zeros(size, 1), "fv": torch.rand(size, 2, generator=gen)} for i in range(k)}
    return learners, batches


def pendulum_stack(k: int, compile: bool = False):
    from fplc.runtime import batched

    learners, batches = pendulum_learners(k)
    return batched.StackedBPG(learners, compile=compile), batches


def update_times(ks: list[int], updates: int) -> dict[str, float]:
    """CPU ms of the update alone, no env: `bpg.update` of one seed, and the stacked update of K seeds (per
    update, all K), interleaved in blocks of 10 updates (the order reversed every other block), medians. Also, side by side, the same updates through
    autograd — `bpg.update_autograd` (one seed) and the stack with `autograd = True` (K = 8) — the arithmetic
    both ran before their backward passes were written out."""
    stacks = {f"bpg_k{k}": pendulum_stack(k) for k in ks}
    stacks["bpg_k8_autograd"] = pendulum_stack(8)
    stacks["bpg_k8_autograd"][0].autograd = True
    (single,), batch = pendulum_learners(1)
    (reference,), _ = pendulum_learners(1)
    from fplc.runtime import bpg

    runs = {"bpg": lambda: single.update(batch[0]),
            "bpg_autograd": lambda: bpg.update_autograd(reference.agent, batch[0], reference.problem.utility),
            **{name: (lambda s=s, b=b: s.update(b)) for name, (s, b) in stacks.items()}}
    times = {name: [] for name in runs}
    for name, run in runs.items():
        for _ in range(3):
            run()
    order = list(runs.items())
    for block in range(max(1, updates // 10)):
        # every other block in reverse, so that no learner always runs right after the large K's (whose working set
        # leaves the caches cold for whatever comes next)
        for name, run in order if block % 2 == 0 else order[::-1]:
            start = time.process_time()
            for _ in range(10):
                run()
            times[name].append((time.process_time() - start) / 10 * 1000)
    return {name: statistics.median(values) for name, values in times.items()}


def seeds_of(name: str) -> int:
    """bpg_k8 / bpg_k8_autograd -> 8; bpg / bpg_autograd -> 1."""
    return int(name.removeprefix("bpg_k").split("_")[0]) if name.startswith("bpg_k") else 1


def compile_cost(k: int, updates: int) -> dict:
    """torch.compile of the stacked update (StackedBPG(compile=True)) against eager, K seeds, Pendulum's sizes, on
    fixed random batches: the compile time (CPU-seconds of this process *and its children* — inductor compiles
    its C++ in worker processes — and wall seconds, for the first 3 updates) and the steady CPU ms per update of
    each, measured interleaved in blocks of 20 updates."""
    def cpu() -> float:
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    out = {}
    stacks = {}
    for name, flag in (("eager", False), ("compiled", True)):
        stacks[name], batches = pendulum_stack(k, flag)
        c, w = cpu(), time.perf_counter()
        for _ in range(3):
            stacks[name].update(batches)
        out[f"{name}_first_3_updates_cpu_s"] = cpu() - c
        out[f"{name}_first_3_updates_wall_s"] = time.perf_counter() - w
    per_update = {"eager": [], "compiled": []}
    for _ in range(max(1, updates // 20)):
        for name, s in stacks.items():
            c = time.process_time()
            for _ in range(20):
                s.update(batches)
            per_update[name].append((time.process_time() - c) / 20 * 1000)
    for name, values in per_update.items():
        out[f"{name}_ms_per_update"] = statistics.median(values)
    saved = out["eager_ms_per_update"] - out["compiled_ms_per_update"]
    cost = out["compiled_first_3_updates_cpu_s"] - out["eager_first_3_updates_cpu_s"]
    out["break_even_updates"] = cost / (saved / 1000) if saved > 0 else None
    out["k"] = k
    return out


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
        from fplc.sweep.sb3 import silence_logger

        silence_logger(self.model)  # no tempdir/SB3-<date> folder per learn()

    def warm_up(self) -> None:
        self.model.learn(WARMUP + 50)

    def run(self, steps: int) -> None:
        self.model.learn(steps, reset_num_timesteps=False)

    def close(self) -> None:
        self.model.env.close()


def make(name: str, env_id: str, seed: int, out: Path):
    if name.startswith("bpg_k"):
        return BatchedBPGLearner(env_id, int(name.removeprefix("bpg_k")), out / name)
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
BATCH_SIZES = [1, 2, 4, 8, 16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", nargs="+", default=list(SPECS))
    parser.add_argument("--learners", nargs="+", default=LEARNERS, choices=LEARNERS + OPTIONAL_LEARNERS,
                        help="bpg first (the ratios are BPG over each other learner)")
    parser.add_argument("--quick", action="store_true", help="300 steps, 2 repeats")
    parser.add_argument("--batched", action="store_true", help="also K = 1, 2, 4, 8, 16 seeds batched (bpg_kK), "
                        "the matmul limit and the layer layouts; writes train_speed_batched.json by default")
    parser.add_argument("--compile", action="store_true", help="only measure torch.compile of the batched "
                        "update against eager (K = 1 and 8): compile time and CPU ms per update; writes "
                        "train_speed_compile.json by default")
    parser.add_argument("--compile-one", type=int, default=None, help=argparse.SUPPRESS)  # one K, JSON to stdout
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.quick:
        args.steps, args.repeats = 300, 2
    if args.out is None:
        args.out = ROOT / "benchmarks" / "results" / ("train_speed_compile.json" if args.compile else
                                                      "train_speed_batched.json" if args.batched else
                                                      "train_speed.json")
    if args.compile_one is not None:
        import torch

        torch.set_num_threads(1)
        print(json.dumps(compile_cost(args.compile_one, args.steps)))
        return
    if args.compile:
        import subprocess
        import tempfile

        import torch

        rows = []
        for k in (1, 8):
            # a process and an inductor cache of its own for each K, so that no compiled kernel is reused
            with tempfile.TemporaryDirectory() as cache:
                done = subprocess.run([sys.executable, __file__, "--compile-one", str(k), "--steps", str(args.steps)],
                                      env={**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache, "OMP_NUM_THREADS": "1"},
                                      capture_output=True, text=True, check=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        report = {"command": "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/train_speed.py" +
                  " ".join([""] + sys.argv[1:]), "torch": torch.__version__,
                  "load_average_at_end": os.getloadavg(), "results": rows}
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        for row in rows:
            print(f"K = {row['k']}: compile {row['compiled_first_3_updates_cpu_s']:.1f} CPU-s "
                  f"({row['compiled_first_3_updates_wall_s']:.1f} wall) for the first 3 updates (eager "
                  f"{row['eager_first_3_updates_cpu_s']:.2f}); then {row['compiled_ms_per_update']:.2f} ms per "
                  f"update compiled, {row['eager_ms_per_update']:.2f} eager; break-even after "
                  f"{row['break_even_updates'] if row['break_even_updates'] is None else round(row['break_even_updates'])} updates")
        print(f"wrote {args.out}")
        return
    learner_names = ["bpg"] + [name for name in args.learners if name != "bpg"]
    if args.batched:
        learner_names += [f"bpg_k{k}" for k in BATCH_SIZES]

    import tempfile

    import torch

    torch.set_num_threads(1)
    limit = {}
    if args.batched:
        limit["layer_layouts_ms_k8"] = layer_layouts()
        limit["matmul_macs_per_cpu_s_before"] = matmul_rate()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.envs:
            learners = {name: make(name, env_id, 0, Path(tmp)) for name in learner_names}
            for learner in learners.values():
                learner.warm_up()
            cpu_rates = {name: [] for name in learner_names}
            wall_rates = {name: [] for name in learner_names}
            update_ms = {name: [] for name in learner_names if hasattr(learners[name], "update_cpu")}
            for repeat in range(args.repeats):
                for name, learner in learners.items():
                    if name in update_ms:
                        learner.update_cpu[0] = 0.0
                    wall, cpu = time.perf_counter(), time.process_time()
                    learner.run(args.steps)
                    seed_steps = args.steps * getattr(learner, "seeds", 1)  # aggregate over a batch's seeds
                    cpu_rates[name].append(seed_steps / (time.process_time() - cpu))
                    if name in update_ms:
                        update_ms[name].append(learner.update_cpu[0] / seed_steps * 1000)
                    wall_rates[name].append(seed_steps / (time.perf_counter() - wall))
                    print(f"{env_id:12s} {name:20s} repeat {repeat}: {cpu_rates[name][-1]:7.1f} steps per CPU-s, "
                          f"{wall_rates[name][-1]:7.1f} per wall-s", file=sys.stderr)
            macs = None
            if args.batched:
                env = learners["bpg_k1"].batch.trainers[0]
                macs = update_macs(env.env.obs_dim, env.env.act_dim, env.n_objectives, env.config)
            for learner in learners.values():
                learner.close()
            median = {name: statistics.median(values) for name, values in cpu_rates.items()}
            results[env_id] = {
                "steps_per_cpu_s": median,
                "steps_per_wall_s": {name: statistics.median(values) for name, values in wall_rates.items()},
                "all_repeats_cpu": cpu_rates,
                "all_repeats_wall": wall_rates,
                # CPU ms per seed-step inside the update (BPG: `learner.update`; a batch: the stacked update) and in
                # the rest of the loop (env, acting, spec, replay), medians over the repeats
                "update_cpu_ms_per_seed_step": {name: statistics.median(v) for name, v in update_ms.items()},
                "loop_cpu_ms_per_seed_step": {name: 1000 / median[name] - statistics.median(v)
                                              for name, v in update_ms.items()},
                "ratio_bpg_over": {name: median["bpg"] / median[name] for name in learner_names if name != "bpg"},
            }
            if macs is not None:
                results[env_id]["macs_per_update"] = macs
    if args.batched:
        limit["update_only_cpu_ms"] = update_times(BATCH_SIZES, args.steps)
        limit["matmul_macs_per_cpu_s_after"] = matmul_rate()
        rate = (limit["matmul_macs_per_cpu_s_before"] + limit["matmul_macs_per_cpu_s_after"]) / 2
        limit["matmul_macs_per_cpu_s"] = rate
        for result in results.values():
            result["limit_seed_steps_per_cpu_s"] = rate / result["macs_per_update"]
            result["fraction_of_limit"] = {name: value / result["limit_seed_steps_per_cpu_s"]
                                           for name, value in result["steps_per_cpu_s"].items()}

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
    if args.batched:
        report["limit"] = limit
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
        print(f"  CPU ms per seed-step, update + rest of the loop: " + ", ".join(
            f"{name} {ms:.2f} + {result['loop_cpu_ms_per_seed_step'][name]:.2f}"
            for name, ms in result["update_cpu_ms_per_seed_step"].items()))
    if args.batched:
        print(f"\nmatmul {limit['matmul_macs_per_cpu_s'] / 1e9:.1f} GMAC per CPU-s (before {limit['matmul_macs_per_cpu_s_before'] / 1e9:.1f}, "
              f"after {limit['matmul_macs_per_cpu_s_after'] / 1e9:.1f}); one 400→300 layer fwd+bwd, K = 8: "
              + ", ".join(f"{name} {ms:.2f} ms" for name, ms in limit["layer_layouts_ms_k8"].items()))
        print("update alone (no env), CPU ms: " + ", ".join(
            f"{name} {ms:.2f} ({ms / seeds_of(name):.2f} per seed)"
            for name, ms in limit["update_only_cpu_ms"].items()))
        for env_id, result in results.items():
            print(f"{env_id}: {result['macs_per_update'] / 1e6:.1f} M MAC per update, limit "
                  f"{result['limit_seed_steps_per_cpu_s']:.0f} seed-steps per CPU-s")
            for name in ["bpg", "sb3_ddpg", *(f"bpg_k{k}" for k in BATCH_SIZES)]:
                if name in result["steps_per_cpu_s"]:
                    print(f"  {name:10s} {result['steps_per_cpu_s'][name]:7.1f} seed-steps/CPU-s  "
                          f"{result['steps_per_cpu_s'][name] / result['steps_per_cpu_s']['bpg']:5.2f}× bpg  "
                          f"{100 * result['fraction_of_limit'][name]:5.1f} % of the limit")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
