"""`fplc sweep`: grids of `fplc train` runs (spec parameters, hyperparameters, seeds, envs, learners and
baselines) on Ray — one machine or a cluster — resumable, with a report of steps to threshold and learning curves.

    config    the sweep file (TOML) and its expansion into trials; standard library only
    validate  the checks before any trial starts (specs with their parameter values, envs, learners)
    trial     one trial in a worker: the trainer's public API, trial.json, log.txt
    sb3       baselines (Stable-Baselines3 / sb3-contrib) as trials, with checkpoints that execute no code on load
    evaluation  the benchmark's evaluator and the per-trial result record (result.json)
    driver    planning against the results folder, Ray, streaming events
    report    markdown and PNG from a sweep's folder or the benchmark's run JSONs

Nothing here imports Ray, torch or gymnasium at import time.
"""

from .config import Sweep, SweepError, Trial, read

__all__ = ["Sweep", "SweepError", "Trial", "read"]
