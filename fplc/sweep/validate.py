"""The checks a sweep passes before any trial starts: every spec loads and checks with every parameter value of
its grid, every env exists and offers the signals its specs read, every learner and hyperparameter is known and
in range. Each distinct combination is checked once; all problems are collected and reported together."""

from __future__ import annotations

from dataclasses import dataclass

from .config import Sweep, Trial


@dataclass
class Problem:
    message: str
    spec_error: object = None  # a fplc.SpecError, to render with its diagnostics

    def __str__(self) -> str:
        return self.message


def _param_text(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items())


def check(sweep: Sweep) -> list[Problem]:
    import fplc

    problems: list[Problem] = []
    try:
        from ..runtime import adapters, train as training
    except ImportError as error:
        return [Problem(f"sweeps need the RL extra (pip install 'fplc[rl,sweep]'): {error}")]
    from . import trial as trial_mod

    specs: dict[tuple, object] = {}
    for t in sweep.trials:
        key = (t.spec, tuple(sorted(t.params.items())))
        if key in specs:
            continue
        try:
            specs[key] = trial_mod.load_spec(t.spec, t.params)
        except fplc.SpecError as error:
            where = f" with {_param_text(t.params)}" if t.params else ""
            problems.append(Problem(f"{sweep.path}: the spec {t.spec}{where} does not check (trial {t.name}):",
                                    error))
            specs[key] = None
        except (OSError, RuntimeError) as error:
            problems.append(Problem(f"{sweep.path}: spec {t.spec}: {error}"))
            specs[key] = None
    envs: dict[str, object] = {}
    for t in sweep.trials:
        if t.env in envs:
            continue
        try:
            env_id, _ = adapters.resolve_id(t.env)
            training.check_env_id(env_id)
            env = adapters.make(env_id)
            envs[t.env] = (env_id, env.signals)
            env.close()
        except (adapters.AdapterError, training.TrainError) as error:
            problems.append(Problem(f"{sweep.path}: env {t.env!r}: {error}"))
            envs[t.env] = None
        except Exception as error:  # gymnasium's own errors (unknown id, missing dependency)
            problems.append(Problem(f"{sweep.path}: env {t.env!r} cannot be made: {type(error).__name__}: {error}"))
            envs[t.env] = None
    gym_ids: set[str] = set()
    for t in sweep.trials:  # the gymnasium evaluator makes `gymnasium.make(env)` itself, without fplc's adapters
        if t.evaluator == "gymnasium" and envs.get(t.env) is not None and t.env not in gym_ids:
            gym_ids.add(t.env)
            import gymnasium as gym

            try:
                gym.spec(envs[t.env][0])
            except gym.error.Error as error:
                problems.append(Problem(f"{sweep.path}: env {t.env!r}: evaluator = \"gymnasium\" needs a "
                                        f"Gymnasium id ({error}); use evaluator = \"trainer\""))
    checked: set = set()
    for t in sweep.trials:
        spec = specs.get((t.spec, tuple(sorted(t.params.items()))))
        env = envs.get(t.env)
        if spec is not None and env is not None and (t.spec, t.env) not in checked and not t.is_baseline:
            checked.add((t.spec, t.env))
            for message in adapters.check_signals_against(spec, env[1], env[0]):
                problems.append(Problem(f"{sweep.path}: spec {t.spec} on {t.env}: {message}"))
        key = (t.learner, t.spec, t.env, repr(sorted(t.hyperparameters.items())))
        if key in checked or env is None:
            continue
        checked.add(key)
        problems.extend(Problem(f"{sweep.path}: trial {t.name}: {m}") for m in _learner_problems(t, env[0],
                                                                                              training))
    return problems


def _learner_problems(t: Trial, env_id: str, training) -> list[str]:
    if t.is_baseline:
        from . import sb3

        return sb3.check_hyperparameters(t.learner, t.hyperparameters)
    if t.learner not in training.ALGOS:
        return [f"unknown learner {t.learner!r}; known: {', '.join(training.ALGOS)} and sb3:<algo>"]
    try:
        training.resolve_config(t.spec, env_id, t.learner, None, t.hyperparameters)
    except training.TrainError as error:
        return [f"[hyperparameters]: {str(error).replace('--set ', '')}"]
    return []
