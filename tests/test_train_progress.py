"""Progress that tells the truth (issue 16, point 1) and logging users already read (point 2)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

from rich.console import Console  # noqa: E402

import fplc  # noqa: E402
from fplc.cli import train as train_cli  # noqa: E402
from fplc.runtime import train as training  # noqa: E402
from fplc.runtime.bpg import BPGConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"
SMALL = BPGConfig(learning_starts=100, batch_size=32, actor_hidden=(16,), critic_hidden=(32, 32), eval_episodes=1)


def progress(step, total=10_000, last_eval=None, eval_step=None, rate=183.0):
    return training.Progress(step=step, total=total, steps_per_s=rate, episodes=step // 200, utility=0.612,
                             fulfillment={"angle": 0.11, "actuation": 0.99}, last_return=-1000.0,
                             last_eval=last_eval, last_eval_step=eval_step)


EVAL = {"eval/return": -143.5, "eval/return_std": 1.0, "eval/utility": 0.891, "eval/fulfillment/angle": 0.89,
        "eval/fulfillment/actuation": 0.73}


def test_the_bar_fits_80_columns_and_keeps_every_evaluation():
    buffer = io.StringIO()
    console = Console(file=buffer, width=80, force_terminal=True, color_system=None, legacy_windows=False)
    with train_cli._Bar(100_000, 0, console=console) as bar:
        later = {**EVAL, "eval/return": -120.0}  # the trainer keeps one dict per evaluation
        bar(progress(49_000, total=100_000, last_eval=EVAL, eval_step=49_000))
        bar(progress(50_000, total=100_000, last_eval=later, eval_step=50_000))
        bar(progress(99_999, total=100_000, last_eval=later, eval_step=50_000))
    text = buffer.getvalue()
    lines = [line for line in text.replace("\r", "\n").split("\n") if line.strip()]
    assert all(len(line.rstrip()) <= 80 for line in lines if "\x1b" not in line), lines
    assert "99999/100000" in text  # the step counter is never cut to "49…"
    assert "ETA" in text and "steps/s" in text and "batch u 0.612" in text
    # each evaluation is a line of its own, kept above the bar, with the evaluation's own fulfillments
    assert text.count("eval  49000/100000") == 1 and text.count("eval  50000/100000") == 1
    assert "angle 0.89 actuation 0.73" in text and "angle 0.11" not in text


def test_log_lines_label_the_evaluation_and_give_an_eta():
    buffer = io.StringIO()
    lines = train_cli._Lines(Console(file=buffer, width=200))
    lines(progress(2000, last_eval=EVAL, eval_step=2000, rate=100.0))
    lines(progress(2100, last_eval=EVAL, eval_step=2000, rate=100.0))  # the same evaluation is not repeated
    text = buffer.getvalue()
    assert text.count("\n") == 1
    assert "eval  2000/10000  return -143.5  utility 0.891  angle 0.89 actuation 0.73" in text
    assert "ETA 1:20" in text


def test_tensorboard_events_can_be_read_back(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    options = training.RunOptions(spec_path=str(SPEC), env_id="Pendulum-v1", steps=400, seed=0, out=str(tmp_path),
                                  eval_every=200, tensorboard=True)
    trainer = training.start(options, fplc.load(SPEC), SMALL)
    trainer.run()
    events = EventAccumulator(str(trainer.run_dir / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"eval/return", "eval/utility", "eval/fulfillment/angle", "episode/fulfillment/actuation",
            "loss/critic", "utility"} <= tags
    assert [e.step for e in events.Scalars("eval/return")] == [200, 400]
    assert events.Scalars("eval/utility")[-1].value == pytest.approx(trainer.last_eval["eval/utility"], abs=1e-6)


def test_wandb_without_the_package_is_a_usage_error(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_wandb(name, *args, **kwargs):
        if name == "wandb":
            raise ImportError("No module named 'wandb'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_wandb)
    from typer.testing import CliRunner

    from fplc.cli import app

    result = CliRunner().invoke(app, ["train", str(SPEC), "--env", "Pendulum-v1", "--wandb", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "pip install wandb" in result.output


def test_error_messages_keep_their_brackets(tmp_path):
    # rich reads `[train]` as a style tag unless the message is escaped
    from typer.testing import CliRunner

    from fplc.cli import app

    spec = tmp_path / "p.fpl"
    spec.write_text(SPEC.read_text())
    (tmp_path / "p.train.toml").write_text('[train]\nbatch_size = "fast"\n')
    result = CliRunner().invoke(app, ["train", str(spec), "--env", "Pendulum-v1", "--out", str(tmp_path / "o")])
    assert result.exit_code == 1
    assert "p.train.toml [train]: batch_size must be an integer, got 'fast'" in result.output
