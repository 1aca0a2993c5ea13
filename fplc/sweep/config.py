"""Sweep files: a TOML document naming specs, envs, learners, seeds, budgets and grids, expanded into trials.

    name = "pendulum-p"               # results go to sweeps/pendulum-p/<trial>/
    spec = "specs/pendulum.fpl"       # relative to this file; a list is a grid
    env = "Pendulum-v1"
    learner = "bpg"                   # an --algo value, or "sb3:sac" / "sb3:td3" / ... (a baseline)
    seeds = [0, 1, 2]                 # or "0-2"
    steps = 10000
    threshold = -200                  # the report's steps-to-threshold (a number, or a table per env)

    [params]                          # the spec's `param` declarations: each list is a grid
    p = [-1, 0]

    [hyperparameters]                 # the learner's (as `fplc train --set`): each list is a grid;
    batch_size = [100, 256]           # a value that is itself a list is written [[256, 256]]

    [[group]]                         # optional: more trials; each group overrides any key above
    learner = "fpl-sac"

The trials are the cross product of every list, per group (no group: the top level is the one group). Nothing
in a sweep file runs code: it is read with tomllib, and every key is checked against `TRIAL_KEYS` and `TOP_KEYS`
below; an unknown key is an error that names its line and the closest known key. This module needs only the
standard library (and the language, for nothing): the checks that need the trainer, the spec or the env live in
`fplc.sweep.validate`.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

SB3_PREFIX = "sb3:"
# The baselines a trial can run: SB3 and sb3-contrib off-policy algorithms (fplc.sweep.sb3 builds them).
SB3_ALGOS = ("sac", "td3", "ddpg", "tqc", "crossq")
# The learner whose seeds can train as one batch (fplc.runtime.batched, `fplc train --seeds`).
BATCHED_LEARNER = "bpg"

# Keys a trial takes, at the top level (defaults) or in a [[group]] (overrides), with their one-line help.
TRIAL_KEYS: dict[str, str] = {
    "spec": "an .fpl spec path, relative to the sweep file (a list: a grid)",
    "specs": "same as spec",
    "env": "a Gymnasium env id (a list: a grid)",
    "envs": "same as env",
    "learner": "an `fplc train --algo` value or sb3:<sac|td3|ddpg|tqc|crossq> (a list: a grid)",
    "learners": "same as learner",
    "seed": "a seed (a list or \"0-4\": a grid)",
    "seeds": "same as seed",
    "steps": "env steps per trial",
    "eval_every": "evaluate every N env steps (0: only at the end)",
    "checkpoint_every": "checkpoint every N env steps, besides every evaluation (0: off)",
    "no_fpl": "true: train on the env's scalar reward (the --no-fpl ablation; a list: a grid)",
    "label": "the arm's name in the trial names and the report (default: the learner and its grid values)",
    "threshold": "the return the report's steps-to-threshold counts to: a number, or a table env id -> number",
    "stop_at_threshold": "true: end a trial at its first evaluation reaching the threshold (its curve stops there)",
    "evaluator": "\"trainer\" (the learner's own evaluation, the default) or \"gymnasium\" (the benchmark's batched "
                 "evaluator of gymnasium.make(env); fplc.sweep.evaluation)",
    "batch_seeds": "true: the arm's seeds train together in one process, one stacked update for all of them "
                   "(`fplc train --seeds`; bpg only): one Ray task, one CPU, per arm",
    "params": "a table: spec parameter -> value or list of values (`fplc train -P`)",
    "hyperparameters": "a table: hyperparameter -> value or list of values (`fplc train --set`)",
}
TOP_KEYS: dict[str, str] = {
    "name": "the sweep's name: its results go to <out>/<name>/",
    "description": "free text, shown by --dry-run",
    "group": "an array of tables ([[group]]), each a set of trials overriding the top-level keys",
}
_ALIASES = {"specs": "spec", "envs": "env", "learners": "learner", "seeds": "seed"}
_DEFAULTS = {"steps": 10_000, "eval_every": 1000, "checkpoint_every": 5000, "no_fpl": False}
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class SweepError(Exception):
    """A problem with a sweep file or a sweep's results folder; the message says where and how to fix it."""


@dataclass(frozen=True)
class Trial:
    """One `fplc train` run of a sweep (or one baseline run). Plain data: it is what trial.json records."""

    name: str
    spec: str  # absolute path of the .fpl file
    env: str
    learner: str  # --algo value, or sb3:<algo>
    seed: int
    steps: int
    eval_every: int
    checkpoint_every: int
    no_fpl: bool
    arm: str  # the report's group name (without the spec parameters, which are columns of their own)
    params: dict = field(default_factory=dict)
    hyperparameters: dict = field(default_factory=dict)
    threshold: float | None = None
    stop_at_threshold: bool = False
    evaluator: str = "trainer"  # fplc.sweep.evaluation.EVALUATORS
    batch_seeds: bool = False  # run with the arm's other seeds as one batched job (fplc.sweep.trial.run_batch)

    @property
    def is_baseline(self) -> bool:
        return self.learner.startswith(SB3_PREFIX)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Trial":
        return cls(**data)

    def definition(self) -> dict:
        """What makes a trial the same trial on resume: its budget may grow, its threshold and whether it stops
        there may change (a trial that stopped at its threshold continues from its checkpoint when the sweep no
        longer stops there), and so may whether it trains batched with its arm's other seeds."""
        data = self.to_dict()
        for key in ("steps", "threshold", "stop_at_threshold", "batch_seeds"):  # a seed batched or not: one run
            data.pop(key)
        return data


@dataclass
class Sweep:
    name: str
    path: Path
    description: str
    trials: list[Trial]


# ---------------------------------------------------------------------------------------------- reading
def where(source: str, path: Path, key: str) -> str:
    """`file:line:col` of the first line that sets or opens `key` (or its plural alias, `seeds` for `seed`);
    tomllib gives no positions for values."""
    keys = [key] + [alias for alias, canonical in _ALIASES.items() if canonical == key]
    match = None
    for name in keys:
        pattern = re.compile(rf"""^\s*(?:\[+\s*)?(?:[\w"'.-]*\.)?["']?{re.escape(name)}["']?\s*(?:=|\]|\.)""", re.M)
        found = pattern.search(source)
        if found is not None and (match is None or found.start() < match.start()):
            match = found
    if match is None:
        return str(path)
    line = source.count("\n", 0, match.start()) + 1
    column = match.start() - (source.rfind("\n", 0, match.start()) + 1) + len(match.group(0)) - \
        len(match.group(0).lstrip()) + 1
    return f"{path}:{line}:{column}"


def read(path: str | Path) -> Sweep:
    """Read and expand a sweep file; `SweepError` (with file and line) for anything wrong in it. Checks that need
    the spec, the env or the trainer are `fplc.sweep.validate.check`'s."""
    import tomllib

    path = Path(path)
    try:
        source = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SweepError(f"no such sweep file: {path}") from None
    except IsADirectoryError:
        raise SweepError(f"{path} is a directory; give a sweep .toml file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SweepError(f"{path}: cannot read it: {getattr(error, 'strerror', None) or error}") from None
    try:
        data = tomllib.loads(source)
    except tomllib.TOMLDecodeError as error:
        raise SweepError(f"{path}: not valid TOML: {error}") from None
    return expand(data, path, source)


def _unknown(key: str, known, source: str, path: Path, context: str) -> SweepError:
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f" (did you mean `{close[0]}`?)" if close else ""
    return SweepError(f"{where(source, path, key)}: unknown key `{key}` {context}{hint}; known: "
                      f"{', '.join(sorted(known))}")


def expand(data: dict, path: Path, source: str = "") -> Sweep:
    """The trials of a parsed sweep file, in file order (groups in order, seeds innermost but one)."""
    for key in data:
        if key not in TRIAL_KEYS and key not in TOP_KEYS:
            raise _unknown(key, {**TRIAL_KEYS, **TOP_KEYS}, source, path, "at the top level")
    name = data.get("name")
    if not isinstance(name, str) or not NAME.match(name):
        raise SweepError(f"{where(source, path, 'name')}: `name` must be a string of letters, digits, `.`, `_` "
                         f"and `-` (the results folder's name), got {name!r}" if name is not None else
                         f"{path}: the sweep needs a `name = \"...\"` (its results go to sweeps/<name>/)")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SweepError(f"{where(source, path, 'description')}: `description` must be a string")
    defaults = {k: v for k, v in data.items() if k in TRIAL_KEYS}
    groups = data.get("group", [{}])
    if not isinstance(groups, list) or not all(isinstance(g, dict) for g in groups) or not groups:
        raise SweepError(f"{where(source, path, 'group')}: `group` must be an array of tables: [[group]]")
    raw: list[tuple[int, dict]] = []
    for number, group in enumerate(groups, 1):
        for key in group:
            if key not in TRIAL_KEYS:
                raise _unknown(key, TRIAL_KEYS, source, path, f"in [[group]] number {number}")
        merged = _normalise(defaults, source, path)
        merged.update(_normalise(group, source, path))
        for table in ("params", "hyperparameters"):  # a group's table adds to (and overrides) the top one's
            if table in defaults and table in group:
                merged[table] = {**defaults[table], **group[table]}
        raw.append((number, merged))
    base = path.resolve().parent
    trials: list[Trial] = []
    seen: dict[str, int] = {}
    varying = _varying([m for _, m in raw], source, path)
    for number, merged in raw:
        for trial in _trials(merged, base, source, path, varying):
            if trial.name in seen:
                raise SweepError(f"{path}: trial {trial.name} is defined twice (group {seen[trial.name]} and group "
                                 f"{number}); give one of the groups a `label`")
            seen[trial.name] = number
            trials.append(trial)
    if not trials:
        raise SweepError(f"{path}: the sweep has no trials (an empty list somewhere?)")
    return Sweep(name, path, description, trials)


def _normalise(table: dict, source: str, path: Path) -> dict:
    out = {}
    for key, value in table.items():
        canonical = _ALIASES.get(key, key)
        if canonical in out:
            raise SweepError(f"{where(source, path, key)}: give `{canonical}` or `{canonical}s`, not both")
        out[canonical] = value
    return out


def _as_list(value) -> list:
    return list(value) if isinstance(value, list) else [value]


def _grid_table(merged: dict, table: str, source: str, path: Path) -> dict[str, list]:
    value = merged.get(table, {})
    if not isinstance(value, dict):
        raise SweepError(f"{where(source, path, table)}: `{table}` must be a table ([{table}])")
    out = {}
    for key, values in value.items():
        values = _as_list(values)
        if not values:
            raise SweepError(f"{where(source, path, key)}: `{table}.{key}` is an empty list")
        if table == "params":
            for v in values:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise SweepError(f"{where(source, path, key)}: spec parameter `{key}` takes numbers, got {v!r}")
        out[key] = values
    return out


def _varying(groups: list[dict], source: str, path: Path) -> set[str]:
    """The settings that take more than one value across the sweep: they go into the trial names."""
    values: dict[str, set] = {}
    for merged in groups:
        for key in ("spec", "learner", "no_fpl"):
            for v in _as_list(merged.get(key, _DEFAULTS.get(key))):
                values.setdefault(key, set()).add(json.dumps(v))
        for key, vs in _grid_table(merged, "hyperparameters", source, path).items():
            for v in vs:
                values.setdefault("hyperparameters." + key, set()).add(json.dumps(v, sort_keys=True))
    return {k for k, v in values.items() if len(v) > 1}


def parse_seeds(value, source: str = "", path: Path = Path("<sweep>")) -> list[int]:
    """`[0, 1, 2]`, `3` or `"0-4"` / `"0,3,5"` -> a list of seeds in [0, 2^32)."""
    def bad(detail: str) -> SweepError:
        return SweepError(f"{where(source, path, 'seed')}: seeds must be integers in [0, 2^32), a list of them or "
                          f"a range like \"0-4\"; {detail}")

    if isinstance(value, str):
        seeds: list[int] = []
        for part in value.split(","):
            lo, dash, hi = part.strip().partition("-")
            try:
                seeds.extend(range(int(lo), int(hi) + 1) if dash else [int(lo)])
            except ValueError:
                raise bad(f"cannot read {value!r}") from None
    else:
        seeds = _as_list(value)
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
            raise bad(f"got {seed!r}")
    if not seeds:
        raise bad("the list is empty")
    return list(dict.fromkeys(seeds))


def _int(merged: dict, key: str, minimum: int, source: str, path: Path) -> int:
    value = merged.get(key, _DEFAULTS[key])
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SweepError(f"{where(source, path, key)}: `{key}` must be an integer ≥ {minimum}, got {value!r}")
    return value


def _strings(merged: dict, key: str, source: str, path: Path) -> list[str]:
    if key not in merged:
        raise SweepError(f"{path}: the sweep needs `{key}` (at the top level or in every [[group]]): "
                         f"{TRIAL_KEYS[key]}")
    values = _as_list(merged[key])
    if not values or not all(isinstance(v, str) and v for v in values):
        raise SweepError(f"{where(source, path, key)}: `{key}` must be a string or a list of strings, got "
                         f"{merged[key]!r}")
    return values


def _threshold(value, env: str, source: str, path: Path) -> float | None:
    if isinstance(value, dict):
        value = value.get(env)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SweepError(f"{where(source, path, 'threshold')}: `threshold` must be a number or a table of env id "
                         f"-> number, got {value!r}")
    return float(value)


def _value_text(value) -> str:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return json.dumps(value, separators=(",", ":"), sort_keys=True).replace('"', "")


def safe(text: str) -> str:
    """One path component (as the trainer's run names): letters, digits, `.`, `_`, `-`, `=`, `,`; no leading dot."""
    name = re.sub(r"[^A-Za-z0-9._=,-]", "_", text).lstrip(".")
    return name or "_"


def _trials(merged: dict, base: Path, source: str, path: Path, varying: set[str]) -> list[Trial]:
    specs = _strings(merged, "spec", source, path)
    envs = _strings(merged, "env", source, path)
    learners = _strings(merged, "learner", source, path)
    if "seed" not in merged:
        raise SweepError(f"{path}: the sweep needs `seeds` (at the top level or in every [[group]])")
    seeds = parse_seeds(merged["seed"], source, path)
    steps = _int(merged, "steps", 1, source, path)
    eval_every = _int(merged, "eval_every", 0, source, path)
    checkpoint_every = _int(merged, "checkpoint_every", 0, source, path)
    no_fpls = _as_list(merged.get("no_fpl", False))
    if not no_fpls or not all(isinstance(v, bool) for v in no_fpls):
        raise SweepError(f"{where(source, path, 'no_fpl')}: `no_fpl` must be true, false or a list of them")
    label = merged.get("label")
    if label is not None and (not isinstance(label, str) or not NAME.match(label)):
        raise SweepError(f"{where(source, path, 'label')}: `label` must be letters, digits, `.`, `_` and `-`, "
                         f"got {label!r}")
    params = _grid_table(merged, "params", source, path)
    hyper = _grid_table(merged, "hyperparameters", source, path)
    stop = merged.get("stop_at_threshold", False)
    if not isinstance(stop, bool):
        raise SweepError(f"{where(source, path, 'stop_at_threshold')}: `stop_at_threshold` must be true or false")
    evaluator = merged.get("evaluator", "trainer")
    if evaluator not in ("trainer", "gymnasium"):  # fplc.sweep.evaluation.EVALUATORS (this module needs no numpy)
        raise SweepError(f"{where(source, path, 'evaluator')}: `evaluator` must be \"trainer\" or \"gymnasium\", "
                         f"got {evaluator!r}")
    batch = merged.get("batch_seeds", False)
    if not isinstance(batch, bool):
        raise SweepError(f"{where(source, path, 'batch_seeds')}: `batch_seeds` must be true or false")
    if batch and any(learner != BATCHED_LEARNER for learner in learners):
        others = ", ".join(sorted({learner for learner in learners if learner != BATCHED_LEARNER}))
        raise SweepError(f"{where(source, path, 'batch_seeds')}: `batch_seeds` trains the {BATCHED_LEARNER} "
                         f"learner only for now (this group's learner: {others}); set it in a [[group]] whose "
                         f"learner is \"{BATCHED_LEARNER}\"")
    for learner in learners:
        if learner.startswith(SB3_PREFIX) and learner[len(SB3_PREFIX):] not in SB3_ALGOS:
            raise SweepError(f"{where(source, path, 'learner')}: unknown baseline {learner!r}; known: "
                             f"{', '.join(SB3_PREFIX + a for a in SB3_ALGOS)}")
    out = []
    param_names, hyper_names = list(params), list(hyper)
    for spec, env, learner, no_fpl, hyper_values, param_values, seed in itertools.product(
            specs, envs, learners, no_fpls, itertools.product(*hyper.values()), itertools.product(*params.values()),
            seeds):
        spec_path = Path(spec) if Path(spec).is_absolute() else base / spec
        hp = dict(zip(hyper_names, hyper_values))
        pv = dict(zip(param_names, param_values))
        if label is not None:
            arm = label
        else:
            arm = learner.replace(SB3_PREFIX, "sb3-")
            if "spec" in varying:
                arm = f"{Path(spec).stem}-{arm}"
            if no_fpl:
                arm += "-nofpl"
            arm += "".join(f"-{k}={_value_text(v)}" for k, v in hp.items() if "hyperparameters." + k in varying)
        parts = [env, arm] + ([",".join(f"{k}={_value_text(v)}" for k, v in pv.items())] if pv else []) + [f"s{seed}"]
        name = "__".join(safe(p) for p in parts)
        if len(name) > 120:  # keep paths short; the hash keeps names apart
            name = name[:100] + "-" + hashlib.sha1(name.encode()).hexdigest()[:10]
        threshold = _threshold(merged.get("threshold"), env, source, path)
        if stop and threshold is None:
            raise SweepError(f"{where(source, path, 'stop_at_threshold')}: `stop_at_threshold` needs a `threshold` "
                             f"for {env}")
        out.append(Trial(name=name, spec=str(spec_path), env=env, learner=learner, seed=seed, steps=steps,
                         eval_every=eval_every, checkpoint_every=checkpoint_every, no_fpl=no_fpl, arm=arm,
                         params=pv, hyperparameters=hp, threshold=threshold, stop_at_threshold=stop,
                         evaluator=evaluator, batch_seeds=batch))
    return out


def as_json(sweep: Sweep) -> str:
    return json.dumps({"name": sweep.name, "file": str(sweep.path), "description": sweep.description,
                       "trials": [t.to_dict() for t in sweep.trials]}, indent=1)


def grid_summary(values: dict[str, Any]) -> str:
    return ", ".join(f"{k}={_value_text(v)}" for k, v in values.items())
