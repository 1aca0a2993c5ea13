"""Sample-efficiency benchmark: the fplc learners against SB3 SAC, TD3-family DDPG and sb3-contrib TQC and CrossQ on
the paper's envs, run as a sweep (`fplc sweep`, docs/sweeps.md).

    .venv/bin/python benchmarks/sample_efficiency.py --envs Pendulum-v1 --algos bpg,sac,tqc,crossq,ddpg \
        --seeds 0-4 --steps 20000 --jobs 2

This script is the benchmark's tables — the algorithms and their variants (`BPG_VARIANTS`, `BASELINE_VARIANTS`),
the RL Zoo hyperparameters (`HYPERPARAMS`), budgets (`DEFAULT_STEPS`) and thresholds (`STOP_AT`) — and a command
line that writes the requested part of them as a sweep file (benchmarks/sweeps/build_sample_efficiency.py) into
`<out>/<name>/sweep.toml` and runs `fplc sweep` on it, on a local Ray (`--address` joins a cluster), at most
`--jobs` trials at once, always with `--resume`: running the same command again skips finished trials and
continues interrupted ones from their checkpoints (baselines included). Each trial is one (env, algorithm, seed),
named `<env>__<algo>__s<seed>` as the legacy run JSONs, and writes `<out>/<name>/<trial>/result.json` in their
format (fplc.sweep.evaluation).

Every trial evaluates every `--eval-every` env steps (default 1,000) and at the end: `--eval-episodes` (10)
deterministic episodes on a plain `gymnasium.make(env)` with fixed seeds, stepped side by side, scored by the env's
ORIGINAL scalar return (the sweep's `evaluator = "gymnasium"`). The fplc learners train on their spec's
fulfillments but are judged on that same return, exactly like the baselines.

`benchmarks/report.py` turns the trials' result.json files and the legacy run JSONs of benchmarks/results/runs/
into the tables and plots of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RUNS_DIR = ROOT / "benchmarks" / "results" / "runs"  # the legacy harness's results (read by benchmarks/report.py)
SWEEPS_DIR = ROOT / "sweeps"
SWEEP_NAME = "sample-efficiency"

ENVS = ("Pendulum-v1", "LunarLanderContinuous-v3", "Hopper-v5", "Reacher-v5")
ALGOS = ("bpg", "sac", "tqc", "crossq", "ddpg")
# The zoo DDPG's actor size and learning rates in place of the authors' 32x32 actor and 3e-3 (BPGConfig).
_DDPG_NETS: dict[str, Any] = {"actor_hidden": (400, 300), "actor_lr": 1e-3, "critic_lr": 1e-3}
# The paper's ablations, as BPG variants: without FPL (the actor maximises the env's reward through the same
# learner) and with the observed-value loss weight alpha_FV changed from the spec's setting.
BPG_VARIANTS: dict[str, dict[str, Any]] = {
    "bpg": {},
    "bpg-nofpl": {"no_fpl": True},
    "bpg-afv0": {"alpha_fv": 0.0},
    "bpg-afv075": {"alpha_fv": 0.75},
    "bpg-afv2": {"alpha_fv": 2.0},
    # Experiments on the spec, not the learner: Reacher with a stricter torque term (see the spec's comments),
    # with the distance term unemphasised and exponential, and that spec with a wider actor.
    "bpg-calm": {"spec": "benchmarks/specs/reacher_calm.fpl"},
    "bpg-even": {"spec": "benchmarks/specs/reacher_even.fpl"},
    "bpg-even-wide": {"spec": "benchmarks/specs/reacher_even.fpl", "actor_hidden": (256, 256)},
    # Learner settings: 200 random steps before the first update instead of 1,000 (Pendulum's episodes are 200
    # steps, so the default spends five of them on uniform noise; SB3's SAC starts after 100).
    "bpg-start200": {"learning_starts": 200},
    # More gradient steps per env step (update-to-data ratio, as in REDQ/DroQ): BPG's networks are small and its
    # updates cheap, so 2 or 4 updates per step cost little CPU against the baselines' wide nets at 1.
    "bpg-utd2": {"learning_starts": 200, "updates_per_step": 2},
    "bpg-utd4": {"learning_starts": 200, "updates_per_step": 4},
    # Half of bpg-utd4's Pendulum seeds reach -170 at the first possible evaluation (2k); the others sit at
    # about -200 for thousands of steps. At 4 updates per env step the authors' Pendulum targets (polyak 0.9)
    # and learning rates (3e-3) move 4x as fast per env step: slower targets, or smaller steps.
    "bpg-utd4-tau97": {"learning_starts": 200, "updates_per_step": 4, "polyak": 0.97},
    "bpg-utd4-lr1e3": {"learning_starts": 200, "updates_per_step": 4, "actor_lr": 1e-3, "critic_lr": 1e-3},
    # ... or more of the same: 8 updates per env step with the authors' targets and learning rates. Pendulum's goal
    # needs a median of 2k (0.67 of CrossQ's 3.0k), which bpg-utd4 gets on 5 of 10 seeds.
    "bpg-utd8": {"learning_starts": 200, "updates_per_step": 8},
    # ... or exploration: the slow seeds' evaluation episodes split into two returns, about -120 and about -235 (a
    # swing-up that takes one more swing on some starts), within 7.5 for 11k steps (seed 8), while BPG's
    # parameter noise σ(1 - u) shrinks as the utility rises. Four times the authors' σ = 0.05.
    "bpg-utd4-noise4": {"learning_starts": 200, "updates_per_step": 4, "param_noise": 0.2},
    # ... which shortens the plateaus on seeds 0-9 but not on fresh seeds 10-14 (docs/training.md). Instead of more
    # noise early, noise that does not vanish late: a floor of σ/2 under σ(1 - u) (`param_noise_min`, not the
    # paper's), on Pendulum's fast setting and on BPG's lander setting (the authors' 1 update per step).
    "bpg-utd4-floor": {"learning_starts": 200, "updates_per_step": 4, "param_noise_min": 0.025},
    "bpg-floor": {"param_noise_min": 0.025},
    # Reacher: is the gap to DDPG the authors' small actor and fast learning rates? The zoo DDPG's network sizes
    # and learning rate, with the env's reward (no FPL), with the shipped spec and with the experimental ones.
    "bpg-nofpl-ddpgnets": {"no_fpl": True, **_DDPG_NETS},
    "bpg-ddpgnets": dict(_DDPG_NETS),
    "bpg-calm-ddpgnets": {"spec": "benchmarks/specs/reacher_calm.fpl", **_DDPG_NETS},
    "bpg-even-ddpgnets": {"spec": "benchmarks/specs/reacher_even.fpl", **_DDPG_NETS},
    # Reacher with a spec whose torque/distance trade-off is the env reward's (see the spec's comments).
    "bpg-matched-ddpgnets": {"spec": "benchmarks/specs/reacher_matched.fpl", **_DDPG_NETS},
    "bpg-matched": {"spec": "benchmarks/specs/reacher_matched.fpl"},
    # The FPL critic on modern off-policy cores (fplc.runtime.fpl_td3 / fpl_sac / fpl_crossq), each with its own
    # --no-fpl arm (the env's scalar reward through the same core): what FPL adds on that core.
    "fpl-td3": {"algo": "fpl-td3"},
    "fpl-td3-nofpl": {"algo": "fpl-td3", "no_fpl": True},
    "fpl-sac": {"algo": "fpl-sac"},
    "fpl-sac-nofpl": {"algo": "fpl-sac", "no_fpl": True},
    "fpl-crossq": {"algo": "fpl-crossq"},
    "fpl-crossq-nofpl": {"algo": "fpl-crossq", "no_fpl": True},
    # the RL Zoo's CrossQ Pendulum entry gives CrossQ policy_delay 2 and a 100-step warm-up: the same for fpl-crossq
    # (200: its first update needs a finished episode's FV_obs)
    "fpl-crossq-zoo": {"algo": "fpl-crossq", "learning_starts": 200, "policy_delay": 2},
    # the critic's last layer on Q's scale (critic_scale "q", fpl-crossq's default) on the target-network cores
    "fpl-td3-qscale": {"algo": "fpl-td3", "critic_scale": "q"},
    "fpl-sac-qscale": {"algo": "fpl-sac", "critic_scale": "q"},
    # Warm-up: the fplc learners' 1,000 uniform steps against SB3's 100 on Pendulum (the zoo keeps SB3's default).
    # Updates start after the first finished episode either way (FV_obs is known only then): step 200 on Pendulum.
    "fpl-td3-start200": {"algo": "fpl-td3", "learning_starts": 200},
    "fpl-sac-start200": {"algo": "fpl-sac", "learning_starts": 200},
    # Is it the sigmoid head? The FPL objective with the --no-fpl arm's linear head (the compiled utility clips FQ
    # into [0, 1] itself, with a straight-through gradient).
    "fpl-td3-linear": {"algo": "fpl-td3", "critic_head": "linear"},
    # FPL-TD3 without the observed-value loss L_FV (alpha_FV = 0): is it what slows the FPL arm against --no-fpl?
    "fpl-td3-afv0": {"algo": "fpl-td3", "alpha_fv": 0.0},
    # Pendulum with torque priced quadratically, as the env's reward does (benchmarks/specs/pendulum_quadratic.fpl)
    "fpl-td3-quad": {"algo": "fpl-td3", "spec": "benchmarks/specs/pendulum_quadratic.fpl"},
    "bpg-utd4-quad": {"spec": "benchmarks/specs/pendulum_quadratic.fpl", "learning_starts": 200,
                      "updates_per_step": 4},
    # Pendulum with torque lowered in priority, [actuation]_1: full torque keeps half its fulfillment
    # (benchmarks/specs/pendulum_offset.fpl; benchmarks/pendulum_alignment.py measures why)
    "bpg-utd4-offset": {"spec": "benchmarks/specs/pendulum_offset.fpl", "learning_starts": 200,
                        "updates_per_step": 4},
    # Hopper: the shipped spec plus an emphasised `alive` objective (benchmarks/specs/hopper_alive.fpl says why)
    "fpl-crossq-alive": {"algo": "fpl-crossq", "spec": "benchmarks/specs/hopper_alive.fpl"},
    # Reacher: the shipped spec ranks a torque-heavy policy above SAC's (benchmarks/reacher_tradeoff.py); does the
    # learner reach the env's threshold when the spec prices torque as the env's reward does?
    "fpl-sac-matched": {"algo": "fpl-sac", "spec": "benchmarks/specs/reacher_matched.fpl"},
    "fpl-crossq-matched": {"algo": "fpl-crossq", "spec": "benchmarks/specs/reacher_matched.fpl"},
    # Hopper: fpl-sac settles on falling after ~150 of 1,000 steps with near-zero torque. With γ = 0.99 a fall at
    # step 150 costs the discounted fulfillment only γ^150 = 0.22 of its future, while the episode's mean (and the
    # env's return) charge all 850 lost steps: does a longer horizon (γ = 0.995: 0.47) make falling cost more?
    "fpl-sac-g995": {"algo": "fpl-sac", "gamma": 0.995},
    # Hopper: fpl-crossq --no-fpl (the env's reward, alive bonus included) sits on the same ~400 plateau on seed 0,
    # where sb3-contrib's CrossQ with the same widths and warm-up (crossq-q256) left it by 15k. The core's one FPL part
    # left with --no-fpl is L_FV (the regression towards the observed discounted value of the acting policy,
    # α_FV = 0.75): without it, with the spec and with the env's reward.
    "fpl-crossq-afv0": {"algo": "fpl-crossq", "alpha_fv": 0.0},
    "fpl-crossq-nofpl-afv0": {"algo": "fpl-crossq", "no_fpl": True, "alpha_fv": 0.0},
    # ... and with sb3-contrib's initial temperature as well (α₀ = 1 in reward units; fpl-crossq's 0.1 is meant for
    # a [0, 1] utility): the fplc core with crossq-q256's settings, the last rung between --no-fpl and crossq-q256
    "fpl-crossq-nofpl-sb3": {"algo": "fpl-crossq", "no_fpl": True, "alpha_fv": 0.0, "alpha_init": 1.0},
    # fpl-crossq --no-fpl-sb3 leaves the plateau on Hopper's seed 0 where --no-fpl does not: the spec's run with
    # α₀ = 1 (entropy worth a full fulfillment per nat at the start, tuned down from there)
    "fpl-crossq-a1": {"algo": "fpl-crossq", "alpha_init": 1.0},
    "fpl-sac-a1": {"algo": "fpl-sac", "alpha_init": 1.0},  # the same on the SAC core (fpl-sac seed 0: 346 at 60k)
}
# A spec's side file may set α₀ per learner (specs/hopper.train.toml gives fpl-crossq α₀ = 1, from fpl-crossq-a1's
# runs). Every harness arm on the CrossQ core that does not choose α₀ itself states the learner's default, 0.1, so
# that "fpl-crossq" keeps meaning the published default-settings arm and "fpl-crossq-a1" the α₀ = 1 one on every
# env, whatever a side file says (tests/test_benchmark_report.py checks that 0.1 is FPLCrossQConfig's default).
CROSSQ_DEFAULT_ALPHA_INIT = 0.1
for _variant in BPG_VARIANTS.values():
    if _variant.get("algo") == "fpl-crossq":
        _variant.setdefault("alpha_init", CROSSQ_DEFAULT_ALPHA_INIT)
FPL_LEARNERS = ("fpl-td3", "fpl-sac", "fpl-crossq")
# The baselines at their best for a 20k-60k-step race: the zoo's settings are tuned for million-step runs (10k
# random warm-up steps on the MuJoCo envs and the lander). Each "-ls1k" variant is the zoo's entry with the fplc
# learners' warm-up (1,000 random steps) instead, where the zoo's is longer; both are run and the better one per
# env is the bar (benchmarks/report.py).
SMALL_BUDGET_WARMUP = 1000
SB3_DEFAULT_WARMUP = 100  # learning_starts of SB3's SAC, DDPG and sb3-contrib's TQC, CrossQ where the zoo sets none
BASELINE_VARIANTS: dict[str, str] = {f"{algo}-ls1k": algo for algo in ("sac", "tqc", "crossq", "ddpg")}
# CrossQ that can run here on MuJoCo: the zoo's Hopper anchor (2048-wide critics) trains at 2.5 env steps per
# CPU-second on this machine, so "crossq-q256" is sb3-contrib's CrossQ with the anchor's settings but 256-wide
# critics (Pendulum's zoo width) and the small-budget warm-up. A narrower CrossQ than the paper's: labelled so.
NARROW_CROSSQ = {"crossq-q256": dict(net_arch=dict(pi=[256, 256], qf=[256, 256]))}
BASELINE_VARIANTS.update({name: "crossq" for name in NARROW_CROSSQ})
ALL_ALGOS = ALGOS + tuple(v for v in BPG_VARIANTS if v not in ALGOS) + tuple(BASELINE_VARIANTS)
# Where the committed benchmark (benchmarks/sweeps/sample_efficiency.toml) runs BPG on 10 seeds, as one batched
# job per arm (the sweep's batch_seeds): the paper's seed count, affordable because one stacked update serves all.
TEN_SEED_ENVS = ("Pendulum-v1", "LunarLanderContinuous-v3")
TEN_SEEDS = "0-9"
# The budgets (env steps per run) when --steps is not given.
DEFAULT_STEPS = {"Pendulum-v1": 20_000, "LunarLanderContinuous-v3": 60_000, "Hopper-v5": 60_000, "Reacher-v5": 30_000}

# With --stop-at-threshold a run ends at its first evaluation at or above this return: the strictest of the
# report's thresholds (benchmarks/report.py THRESHOLDS), so every steps-to-threshold number is still measured.
STOP_AT = {"Pendulum-v1": -170.0, "LunarLanderContinuous-v3": 200.0, "Hopper-v5": 2000.0, "Reacher-v5": -3.75}

# BPG's spec per env: the first path that exists (the runtime's specs land in specs/ as they are written).
BPG_SPECS = {
    "Pendulum-v1": ("specs/pendulum.fpl",),
    "LunarLanderContinuous-v3": ("specs/lunar_lander.fpl", "specs/lunarlander.fpl", "specs/lander.fpl"),
    "Hopper-v5": ("specs/hopper.fpl",),
    "Reacher-v5": ("specs/reacher.fpl",),
}

# ------------------------------------------------------------------------------------------ baseline hyperparameters
# Source: rl-baselines3-zoo, hyperparams/{sac,tqc,ddpg,crossq}.yml (DLR-RM/rl-baselines3-zoo, master, 2024-2025).
# Copied per env; anything not listed is the SB3 / sb3-contrib 2.9 default. Notes:
# * the zoo has entries for Pendulum-v1 and LunarLanderContinuous (v2/v3) and the "mujoco-defaults" anchor of
#   HalfCheetah/Hopper/Walker (v3/v4); Hopper-v5 uses that anchor unchanged. The zoo has no Reacher entry for these
#   algorithms: Reacher-v5 gets the same MuJoCo defaults (CrossQ with sb3-contrib's narrower default critics,
#   below), which is our choice, not the zoo's.
# * ("lin", lr0, zoo_n_timesteps) is the zoo's `lin_<lr0>`: a linear decay to 0 over the zoo's own training length
#   (5e5 steps for the lander). We reproduce that schedule over our shorter budget rather than decaying to 0 at
#   our last step, so the first N steps see the learning rates a zoo run would.
# * DDPG's older zoo entries use train_freq=[1, "episode"], gradient_steps=-1 (as many updates as env steps, in a
#   burst per episode); the current ones use train_freq=1, gradient_steps=1: the same update count, used here.
# * ddpg `noise_std` is the std of NormalActionNoise in SB3's [-1, 1] action scale.
_MUJOCO = {
    "sac": dict(learning_starts=10_000),
    "tqc": dict(learning_starts=10_000),
    "ddpg": dict(learning_starts=10_000, noise_std=0.1, train_freq=1, gradient_steps=1, learning_rate=1e-3,
                 batch_size=256, policy_kwargs=dict(net_arch=[400, 300])),
    "crossq": dict(buffer_size=1_000_000, learning_rate=1e-3, learning_starts=5_000, policy_delay=3,
                   policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[2048, 2048]))),
}
_LANDER_SAC = dict(batch_size=256, learning_rate=("lin", 7.3e-4, 500_000), buffer_size=1_000_000, ent_coef="auto",
                   gamma=0.99, tau=0.01, train_freq=1, gradient_steps=1, learning_starts=10_000,
                   policy_kwargs=dict(net_arch=[400, 300]))
_DDPG_CLASSIC = dict(gamma=0.98, buffer_size=200_000, learning_starts=10_000, noise_std=0.1, train_freq=1,
                     gradient_steps=1, learning_rate=1e-3, policy_kwargs=dict(net_arch=[400, 300]))
HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "sac": {
        "Pendulum-v1": dict(learning_rate=1e-3),
        "LunarLanderContinuous-v3": _LANDER_SAC,
        "Hopper-v5": _MUJOCO["sac"],
        "Reacher-v5": _MUJOCO["sac"],
    },
    "tqc": {
        "Pendulum-v1": dict(learning_rate=1e-3),
        "LunarLanderContinuous-v3": _LANDER_SAC,
        "Hopper-v5": _MUJOCO["tqc"],
        "Reacher-v5": _MUJOCO["tqc"],
    },
    "ddpg": {
        "Pendulum-v1": _DDPG_CLASSIC,
        "LunarLanderContinuous-v3": _DDPG_CLASSIC,
        "Hopper-v5": _MUJOCO["ddpg"],
        "Reacher-v5": _MUJOCO["ddpg"],
    },
    "crossq": {
        "Pendulum-v1": dict(policy_delay=2, policy_kwargs=dict(net_arch=[256, 256])),
        "LunarLanderContinuous-v3": dict(buffer_size=1_000_000, learning_starts=10_000),
        "Hopper-v5": _MUJOCO["crossq"],
        # The zoo has no Reacher entry; its MuJoCo anchor's 2048-wide critics train at 2.5 env steps per CPU-second
        # here (benchmarks/results/train_speed_crossq.json), so Reacher takes sb3-contrib's own default critics
        # (1024 wide, "a slightly smaller net for faster computation" in its source) with the anchor's other settings.
        "Reacher-v5": {**_MUJOCO["crossq"], "policy_kwargs": dict(net_arch=dict(pi=[256, 256], qf=[1024, 1024]))},
    },
}


@dataclass(frozen=True)
class RunKey:
    env: str
    algo: str
    seed: int

    @property
    def name(self) -> str:
        """The run's (and its sweep trial's) name."""
        return f"{self.env}__{self.algo}__s{self.seed}"


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0..4]; '0,3,7' and '0-1,5' work too."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            lo, hi = part.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        else:
            seeds.append(int(part))
    return sorted(dict.fromkeys(seeds))



def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def baseline_params(algo: str, env_id: str) -> dict:
    """The table's hyperparameters of a baseline or of its small-budget variant (warm-up capped at 1,000 steps;
    SB3's own default is 100, which the zoo's Pendulum entries keep)."""
    if algo in BASELINE_VARIANTS:
        params = dict(HYPERPARAMS[BASELINE_VARIANTS[algo]][env_id])
        params["learning_starts"] = min(int(params.get("learning_starts", SB3_DEFAULT_WARMUP)), SMALL_BUDGET_WARMUP)
        if algo in NARROW_CROSSQ:
            params["policy_kwargs"] = {**params.get("policy_kwargs", {}), **NARROW_CROSSQ[algo]}
        return params
    return dict(HYPERPARAMS[algo][env_id])


def bpg_spec(env_id: str) -> Path | None:
    for candidate in BPG_SPECS.get(env_id, ()):
        if (ROOT / candidate).exists():
            return ROOT / candidate
    return None



# The old harness's flags that no longer apply, and what replaces them.
RETIRED = {
    "--runs-dir": "results are sweep trial folders now: give --out DIR (default sweeps/; the trials go to "
                  "DIR/<name>/<trial>/result.json); benchmarks/report.py still reads the legacy "
                  "benchmarks/results/runs/ JSONs",
}


def builder():
    """benchmarks/sweeps/build_sample_efficiency.py as a module (benchmarks/ is a folder of scripts)."""
    path = ROOT / "benchmarks" / "sweeps" / "build_sample_efficiency.py"
    spec = importlib.util.spec_from_file_location("build_sample_efficiency", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fplc_command() -> list[str]:
    script = Path(sys.executable).with_name("fplc")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "fplc"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="Pendulum-v1", help=f"comma-separated, from {', '.join(ENVS)}")
    parser.add_argument("--algos", default=",".join(ALGOS), help=f"comma-separated, from {', '.join(ALL_ALGOS)}")
    parser.add_argument("--seeds", default="0-4", help="e.g. 0-4, or 0,2,5")
    parser.add_argument("--steps", type=int, default=None,
                        help="env steps per run (default per env: " +
                             ", ".join(f"{k} {v}" for k, v in DEFAULT_STEPS.items()) + ")")
    parser.add_argument("--jobs", type=int, default=2, help="trials at once, one core each (fplc sweep "
                        "--max-concurrent)")
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--stop-at-threshold", action="store_true",
                        help="end each run at its first evaluation reaching the env's strictest threshold "
                             "(steps to threshold are still measured; learning curves stop there)")
    parser.add_argument("--batch-seeds", action="store_true",
                        help="train each BPG arm's seeds as one batched job (one process, one stacked update; the "
                             "sweep's batch_seeds; K = 8 seeds train at 1.4-1.6x one seed's aggregate rate, docs/performance.md)")
    parser.add_argument("--dry-run", action="store_true", help="write the sweep file, print the plan and exit")
    parser.add_argument("--out", default=str(SWEEPS_DIR), help="where the sweep's folder <name>/ goes "
                        "(default: sweeps/)")
    parser.add_argument("--name", default=SWEEP_NAME, help=f"the sweep's name (default {SWEEP_NAME})")
    parser.add_argument("--address", default=None, help="join a Ray cluster (fplc sweep --address); default: a "
                        "local Ray")
    for flag in RETIRED:
        parser.add_argument(flag, dest="retired_" + flag.strip("-").replace("-", "_"), default=None,
                            help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    retired = [flag for flag in RETIRED if getattr(args, "retired_" + flag.strip("-").replace("-", "_")) is not None]
    problems = [f"{flag} is retired: {RETIRED[flag]}" for flag in retired]

    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    algos = [a.strip().lower() for a in args.algos.split(",") if a.strip()]
    problems += [f"unknown env {e!r} (known: {', '.join(ENVS)})" for e in envs if e not in ENVS]
    problems += [f"unknown algorithm {a!r} (known: {', '.join(ALL_ALGOS)})" for a in algos if a not in ALL_ALGOS]
    if algos:  # every trial names its env's spec (a baseline's only for its run's name)
        problems += [f"no BPG spec for {e}: looked for {', '.join(BPG_SPECS[e])}" for e in envs
                     if e in ENVS and bpg_spec(e) is None]
    try:
        seeds = parse_seeds(args.seeds)
        if not seeds:
            raise ValueError
    except ValueError:
        problems.append(f"cannot read --seeds {args.seeds!r}: use e.g. 0-4 or 0,2,5")
    for flag, value, least in (("--jobs", args.jobs, 1), ("--eval-every", args.eval_every, 0),
                               ("--eval-episodes", args.eval_episodes, 1), ("--steps", args.steps, 1)):
        if value is not None and value < least:
            problems.append(f"{flag} must be ≥ {least}, got {value}")
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        return 2

    folder = Path(args.out) / args.name
    folder.mkdir(parents=True, exist_ok=True)
    sweep_file = folder / "sweep.toml"
    text = builder().build(envs, algos, ",".join(map(str, seeds)), args.name, folder, steps=args.steps,
                           eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                           stop_at_threshold=args.stop_at_threshold, batch_seeds=args.batch_seeds)
    from fplc.files import atomic_write

    atomic_write(sweep_file, text)
    command = fplc_command() + ["sweep", str(sweep_file), "--out", str(args.out), "--resume",
                                "--max-concurrent", str(args.jobs)]
    command += ["--dry-run"] if args.dry_run else []
    command += ["--address", args.address] if args.address else []
    print(f"{sweep_file}: " + " ".join(command[len(fplc_command()):]), file=sys.stderr)
    # One torch thread per trial, fixed before any worker imports torch: two default-threaded runs on 2 cores are
    # about 12x slower.
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    process = subprocess.Popen(command, env=env)
    # A SIGTERM (kill, a batch system's end of job) is passed on: fplc sweep stops its trials as for Ctrl-C.
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: process.terminate())
    try:
        while True:
            try:
                return process.wait()
            except KeyboardInterrupt:  # fplc sweep got the same Ctrl-C (one process group): wait while it stops
                continue
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
