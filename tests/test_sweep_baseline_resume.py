"""A baseline (SB3 / sb3-contrib) trial resumes from its last checkpoint, not from step 0, and continues exactly as
the uninterrupted run: each baseline on Pendulum (small networks, to keep it fast), 400 steps, an evaluation every
100, killed at its evaluation at step 300 (after the checkpoint at the episode end of step 200), resumed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fplc.sweep import read, trial as trial_mod
from fplc.sweep.evaluation import RESULT_FILE

pytest.importorskip("stable_baselines3")
ROOT = Path(__file__).resolve().parent.parent

SWEEP = """name = "resume"
spec = "{spec}"
env = "Pendulum-v1"
learner = "sb3:{algo}"
seeds = [0]
steps = 400
eval_every = 100
checkpoint_every = 100
evaluator = "{evaluator}"

[hyperparameters]
learning_starts = 100
buffer_size = 1000
batch_size = 32
eval_episodes = 2
policy_kwargs = {{ net_arch = [32, 32] }}
{extra}"""


def _trial(tmp_path: Path, evaluator: str = "gymnasium", algo: str = "sac"):
    path = tmp_path / "resume.toml"
    extra = "noise_std = 0.1\n" if algo in ("td3", "ddpg") else ""  # the deterministic ones explore by noise
    path.write_text(SWEEP.format(spec=ROOT / "specs" / "pendulum.fpl", evaluator=evaluator, algo=algo, extra=extra),
                    encoding="utf-8")
    return read(path).trials[0]


def _evals(folder: Path) -> list[tuple[int, float]]:
    return [(e["step"], e["mean"]) for e in json.loads((folder / RESULT_FILE).read_text())["evals"]]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg", "tqc", "crossq"])
def test_an_interrupted_baseline_resumes_from_its_checkpoint_exactly(tmp_path, algo):
    trial = _trial(tmp_path, algo=algo)
    whole = trial_mod.run(trial, tmp_path / "whole")
    assert whole["status"] == "done", Path(whole["log"]).read_text()

    def kill_at_300(event):  # as ray.cancel would: KeyboardInterrupt in the middle of step 300
        if event["step"] == 300:
            raise KeyboardInterrupt

    cut = trial_mod.run(trial, tmp_path / "cut", report=kill_at_300)
    assert cut["status"] == "interrupted" and cut["step"] == 200  # where --resume continues
    run_dir = Path(cut["run_dir"])
    checkpoint = json.loads((run_dir / "checkpoint.json").read_text())
    assert checkpoint["step"] == 200  # the first episode end after the evaluations at 100 and 200
    assert sorted(p.name for p in run_dir.glob("checkpoint-*")) == ["checkpoint-200.npz", "checkpoint-200.pt"]

    resumed = trial_mod.run(trial, tmp_path / "cut", resume=True)
    assert resumed["status"] == "done" and resumed["attempts"] == 2
    assert f"resuming {run_dir} at step 200 of 400" in Path(resumed["log"]).read_text()
    result = json.loads((tmp_path / "cut" / RESULT_FILE).read_text())
    assert result["resumed_at"] == [200] and result["status"] == "done"
    # Not from step 0 and not approximately: every evaluation, before the cut and after it, is the uninterrupted
    # run's to the last bit (weights, optimisers, replay buffer, counters and every random generator restored).
    assert _evals(tmp_path / "cut") == _evals(tmp_path / "whole")
    assert [s for s, _ in _evals(tmp_path / "whole")] == [100, 200, 300, 400]
    rows = [r for r in (run_dir / "metrics.csv").read_text().splitlines() if r.startswith("eval,")]
    assert [int(r.split(",")[1]) for r in rows] == [100, 200, 300, 400]  # the rows after 200 made once, again


def test_checkpoint_files_load_without_pickle_and_a_damaged_one_is_an_error(tmp_path):
    """The checkpoint's files read back with the loaders that execute no code; checkpoint.json of another
    format or cut short is refused by name, and the trial records the error (it does not start over)."""
    import numpy as np
    import torch

    from fplc.sweep import sb3

    trial = _trial(tmp_path, evaluator="trainer")
    short = type(trial)(**{**trial.to_dict(), "steps": 200, "eval_every": 0})
    state = trial_mod.run(short, tmp_path / "t")
    assert state["status"] == "done", Path(state["log"]).read_text()
    run_dir = Path(state["run_dir"])
    checkpoint = sb3.read_checkpoint(run_dir)  # the budget's end is an episode end: checkpointed
    assert checkpoint["step"] == 200 and checkpoint["buffer"]["rows"] == 200
    tensors = torch.load(run_dir / checkpoint["model"], weights_only=True)
    assert {"policy", "actor.optimizer", "critic.optimizer", "ent_coef_optimizer"} <= set(tensors["parameters"])
    with np.load(run_dir / checkpoint["arrays"], allow_pickle=False) as arrays:
        assert arrays["observations"].shape == (200, 1, 3) and arrays["actions"].shape == (200, 1, 1)
    (run_dir / "checkpoint.json").write_text('{"fplc_sb3_checkpoint": 99}')
    with pytest.raises(ValueError, match="not a baseline checkpoint"):
        sb3.read_checkpoint(run_dir)
    (run_dir / "checkpoint.json").write_text('{"fplc_sb3_chec')
    longer = type(trial)(**{**short.to_dict(), "steps": 300})
    state = trial_mod.run(longer, tmp_path / "t", resume=True)
    assert state["status"] == "failed" and "damaged checkpoint" in state["error"]
