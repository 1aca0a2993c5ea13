"""Write the sample-efficiency benchmark as a sweep file, from the harness's own tables.

    .venv/bin/python benchmarks/sweeps/build_sample_efficiency.py            # -> benchmarks/sweeps/sample_efficiency.toml
    .venv/bin/python benchmarks/sweeps/build_sample_efficiency.py --envs Pendulum-v1 --algos bpg,sac --seeds 0-2 \
        --out /tmp/pendulum.toml
    fplc sweep benchmarks/sweeps/sample_efficiency.toml --max-concurrent 2
    fplc sweep report sweeps/sample-efficiency

Every arm, its spec, budget, threshold and hyperparameters come from `benchmarks/sample_efficiency.py` (imported,
never copied): the fplc learners and their variants (`BPG_VARIANTS`: `algo`, `no_fpl`, `spec` and the
hyperparameters they change) and the SB3 / sb3-contrib baselines with the RL Zoo settings (`baseline_params`, the
`-ls1k` small-budget variants included), one `[[group]]` per (env, arm), labelled with the harness's algorithm name
so that `fplc sweep report` groups a sweep's trials as it groups the harness's run JSONs. The steps to threshold
use the harness's headline threshold per env (`STOP_AT`, the first of benchmarks/report.py's).

Every trial evaluates as the legacy harness did (`evaluator = "gymnasium"`: the batched evaluator of
`gymnasium.make(env)`, fplc.sweep.evaluation, with the same episode seeds 1_000_000 + 1000 * seed + i; an fplc
learner's row also gets the spec's utility from the trainer's evaluator) and writes a result.json in the legacy
run JSONs' format; unlike the legacy harness, its trials checkpoint and resume (baselines included) where the
harness restarted runs from step 0. `benchmarks/sample_efficiency.py` calls `build` with its command line's
envs, algorithms, seeds, budget and evaluation settings.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
OUT = Path(__file__).resolve().parent / "sample_efficiency.toml"
DEFAULT_ALGOS = ("bpg", "fpl-td3", "fpl-sac", "fpl-crossq", "bpg-nofpl", "fpl-td3-nofpl", "fpl-sac-nofpl",
                 "fpl-crossq-nofpl", "sac", "tqc", "crossq", "ddpg", "sac-ls1k", "tqc-ls1k", "crossq-ls1k",
                 "ddpg-ls1k")


def harness():
    """benchmarks/sample_efficiency.py as a module (benchmarks/ is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("sample_efficiency", ROOT / "benchmarks" / "sample_efficiency.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("sample_efficiency", module)
    spec.loader.exec_module(module)
    return module


def toml_value(value) -> str:
    """A TOML value of plain data (strings, numbers, booleans, lists, tables as inline tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"TOML has no {value}")
        return repr(value) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML for {type(value).__name__}")


def grid_value(value):
    """A fixed hyperparameter in a sweep's [hyperparameters]: a list is a grid there, so a list value is wrapped."""
    return [value] if isinstance(value, (list, tuple)) else value


def groups(h, envs, algos, steps: int | None = None) -> list[dict]:
    out = []
    for env in envs:
        for algo in algos:
            group: dict = {"label": algo, "env": env, "steps": steps or h.DEFAULT_STEPS[env],
                           "threshold": h.STOP_AT[env]}
            if algo in h.BPG_VARIANTS:
                variant = dict(h.BPG_VARIANTS[algo])
                spec = variant.pop("spec", None)
                spec_path = (ROOT / spec) if spec else h.bpg_spec(env)
                if spec_path is None:
                    continue
                group["spec"] = str(Path(spec_path).resolve().relative_to(ROOT.resolve()))
                group["learner"] = variant.pop("algo", "bpg")
                if variant.pop("no_fpl", False):
                    group["no_fpl"] = True
                hyper = variant
            else:
                group["learner"] = "sb3:" + h.BASELINE_VARIANTS.get(algo, algo)
                spec_path = h.bpg_spec(env)  # a baseline trains on the env's reward; the spec names the env's run
                group["spec"] = str(Path(spec_path).resolve().relative_to(ROOT.resolve()))
                hyper = h._jsonable(h.baseline_params(algo, env))
            if hyper:
                group["hyperparameters"] = {k: grid_value(list(v) if isinstance(v, tuple) else v)
                                            for k, v in hyper.items()}
            out.append(group)
    return out


def build(envs=None, algos=None, seeds: str | None = None, name: str = "sample-efficiency", folder: Path = OUT.parent,
          steps: int | None = None, eval_every: int = 1000, eval_episodes: int = 10,
          stop_at_threshold: bool = True, batch_seeds: bool = False) -> str:
    """The sweep file's text, its spec paths relative to `folder` (where it will be written); `steps` replaces
    the per-env budgets (`DEFAULT_STEPS`); `batch_seeds` trains each BPG arm's seeds as one batched job (the
    sweep's `batch_seeds`; the other learners' trials stay one per seed). `seeds` None is the committed
    benchmark: seeds 0-4, and BPG on `TEN_SEED_ENVS` on seeds 0-9 as one batched job."""
    h = harness()
    committed = seeds is None
    seeds = "0-4" if committed else seeds
    envs = list(envs or h.ENVS)
    algos = list(algos or DEFAULT_ALGOS)
    unknown = [a for a in algos if a not in h.ALL_ALGOS] + [e for e in envs if e not in h.ENVS]
    if unknown:
        raise SystemExit(f"error: unknown {', '.join(unknown)}; algorithms: {', '.join(h.ALL_ALGOS)}; "
                         f"envs: {', '.join(h.ENVS)}")
    lines = ["# The sample-efficiency benchmark as a sweep. Written by benchmarks/sweeps/build_sample_efficiency.py "
             "from", "# benchmarks/sample_efficiency.py's tables: edit those (or the builder's arguments), not "
             "this file.", f"name = {toml_value(name)}",
             f"description = {toml_value('fplc learners against SB3 / sb3-contrib baselines (RL Zoo settings)')}",
             f"seeds = {toml_value(seeds)}", f"eval_every = {toml_value(eval_every)}",
             f"stop_at_threshold = {toml_value(stop_at_threshold)}", 'evaluator = "gymnasium"', "",
             "[hyperparameters]", f"eval_episodes = {toml_value(eval_episodes)}", ""]
    for group in groups(h, envs, algos, steps):  # paths in a sweep file are relative to the file
        group["spec"] = os.path.relpath(ROOT / group["spec"], Path(folder).resolve())
        if committed and group["label"] == "bpg" and group["env"] in h.TEN_SEED_ENVS:
            group["seeds"] = h.TEN_SEEDS
            group["batch_seeds"] = True
        elif batch_seeds and group["learner"] == "bpg":
            group["batch_seeds"] = True
        lines.append("[[group]]")
        hyper = group.pop("hyperparameters", None)
        lines += [f"{k} = {toml_value(v)}" for k, v in group.items()]
        if hyper:
            lines.append(f"hyperparameters = {toml_value(hyper)}")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", help="comma-separated env ids (default: all of the harness's)")
    parser.add_argument("--algos", help=f"comma-separated (default: {','.join(DEFAULT_ALGOS)})")
    parser.add_argument("--seeds", default=None, help="default: the committed benchmark's (0-4; BPG on Pendulum "
                        "and the lander 0-9, batched)")
    parser.add_argument("--name", default="sample-efficiency")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    split = (lambda text: [v.strip() for v in text.split(",") if v.strip()] if text else None)
    text = build(split(args.envs), split(args.algos), args.seeds, args.name, args.out.resolve().parent)
    args.out.write_text(text, encoding="utf-8")
    print(f"{args.out}: {text.count('[[group]]')} groups")
    return 0


if __name__ == "__main__":
    sys.exit(main())
