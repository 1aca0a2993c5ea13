"""Issue 18, the trainer's side: nothing in a run folder executes, nothing is lost, bad input is a message.

Each regression of the issue's list has a test here; the security ones assert that no marker file appears. Two
properties: random damage to a run folder never produces an internal error, and a crash at a random step followed
by `--resume` gives the uninterrupted run's rows."""

from __future__ import annotations

import csv
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.runtime import train as training  # noqa: E402
from fplc.runtime.bpg import BPGConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"
SMALL = BPGConfig(learning_starts=100, batch_size=32, actor_hidden=(16,), critic_hidden=(32, 32), eval_episodes=1,
                  polyak=0.9)
WALL_CLOCK = {"time_s", "steps_per_s"}


def cli(*args):
    from typer.testing import CliRunner

    from fplc.cli import app

    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


def new_run(folder, steps=300, eval_every=100, **kw):
    options = training.RunOptions(spec_path=str(SPEC), env_id="Pendulum-v1", steps=steps, seed=0, out=str(folder),
                                  eval_every=eval_every, **kw)
    return training.start(options, fplc.load(SPEC), SMALL)


def rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in WALL_CLOCK} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    trainer = new_run(tmp_path_factory.mktemp("finished"))
    trainer.run()
    return trainer.run_dir


def copy_of(run_dir, tmp_path) -> Path:
    target = tmp_path / "run"
    shutil.copytree(run_dir, target)
    (target / "lock").unlink(missing_ok=True)
    return target


# ---------------------------------------------------------------------------------------------- code execution
class _Payload:
    """Unpickling this creates the marker file: what a crafted checkpoint would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_crafted_checkpoint_never_runs_code(finished, tmp_path):
    run = copy_of(finished, tmp_path)
    marker = tmp_path / "pwned"
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    state["payload"] = _Payload(marker)
    torch.save(state, run / "checkpoint.pt")
    for args in (("rollout", run, "--episodes", "1"), ("train", "--resume", run)):
        code, output = cli(*args)
        assert code == 1 and "refused" in output and "internal error" not in output, output
        assert not marker.exists()
    # a plain pickle file in place of the checkpoint, too
    with open(run / "checkpoint.pt", "wb") as f:
        pickle.dump(_Payload(marker), f)
    code, output = cli("rollout", run)
    assert code == 1 and not marker.exists() and "internal error" not in output


def test_env_ids_never_leave_the_output_folder(tmp_path):
    out = tmp_path / "out"
    code, output = cli("train", SPEC, "--env", "../../../../elsewhere/evil", "--out", out, "--steps", "10")
    assert code in (1, 2) and "internal error" not in output
    assert not (tmp_path / "elsewhere").exists() and not Path("/elsewhere").exists()
    assert not out.exists() or not any(out.iterdir())
    assert training.safe_name("../../x/evil") == "_.._x_evil" and "/" not in training.safe_name("a/b")


# ---------------------------------------------------------------------------------------------- nothing lost
def test_checkpoints_do_not_wait_for_evaluations(tmp_path):
    trainer = new_run(tmp_path, steps=1000, eval_every=0, checkpoint_every=250)
    saved = []
    original = trainer.save

    def save():
        saved.append(trainer.step)
        return original()

    trainer.save = save
    trainer.run()
    assert saved[:3] == [250, 500, 750] and saved[-1] == 1000  # Pendulum snapshots mid-episode: on the step


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    trainer = new_run(tmp_path_factory.mktemp("straight"), steps=450, checkpoint_every=100)
    trainer.run()
    return trainer


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(crash_at=st.integers(101, 449))
def test_a_crash_loses_at_most_the_last_checkpoint_interval(straight, tmp_path_factory, crash_at):
    tmp_path = tmp_path_factory.mktemp("crash")

    class Crash(Exception):
        pass

    crashed = new_run(tmp_path / "crashed", steps=450, checkpoint_every=100)

    def die(p):
        if p.step >= crash_at:
            raise Crash  # the process dies here: no final save, nothing flushed on purpose

    with pytest.raises(Crash):
        crashed.run(die, progress_every=0.0)
    at = torch.load(crashed.run_dir / "checkpoint.pt", weights_only=True)["step"]
    assert crash_at - 100 <= at <= crash_at
    resumed = training.resume(crashed.run_dir)
    assert resumed.step == at and resumed.run() == "done"
    assert rows(resumed.run_dir) == rows(straight.run_dir)
    assert all(torch.equal(a, b) for a, b in zip(straight.learner.parameters(), resumed.learner.parameters()))


def _kill_when_checkpointed(tmp_path, sig):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-m", "fplc", "train", str(SPEC), "--env", "Pendulum-v1",
                                "--steps", "100000", "--out", str(tmp_path), "--quiet", "--eval-every", "0",
                                "--checkpoint-every", "300"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    deadline = time.time() + 90
    while time.time() < deadline:
        found = list(tmp_path.glob("*/checkpoint.pt"))
        if found and torch.load(found[0], weights_only=True)["step"] >= 300:
            break
        time.sleep(0.3)
    process.send_signal(sig)
    _, stderr = process.communicate(timeout=60)
    (run_dir,) = tmp_path.iterdir()
    return process.returncode, stderr, run_dir


def test_sigterm_saves_like_ctrl_c(tmp_path):
    code, stderr, run_dir = _kill_when_checkpointed(tmp_path, signal.SIGTERM)
    assert code == 130 and "checkpoint saved" in stderr and "Traceback" not in stderr
    step = torch.load(run_dir / "checkpoint.pt", weights_only=True)["step"]
    assert len(rows(run_dir)) == step // 200  # every finished episode's row, none lost, none doubled


def test_kill_9_then_resume(tmp_path):
    code, _, run_dir = _kill_when_checkpointed(tmp_path, signal.SIGKILL)
    assert code == -signal.SIGKILL
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    code, output = cli("train", "--resume", run_dir, "--steps", state["step"] + 20, "--quiet")
    assert code == 0, output
    steps = [int(r["step"]) for r in rows(run_dir) if r["phase"] == "train"]
    assert steps == sorted(set(steps))  # rows written after the checkpoint were dropped, not duplicated


def test_resume_puts_a_damaged_metrics_file_back_from_the_checkpoint(finished, tmp_path):
    expected = rows(finished)
    for i, (damage, noticed) in enumerate((
            (lambda p: p.write_bytes(p.read_bytes()[:50]), True),  # shorter than the checkpoint says (power loss)
            (lambda p: p.write_bytes(p.read_bytes()[:-7] + b"\x00\x00garbage\r\n"), True),
            (lambda p: p.write_bytes(p.read_bytes() + b"\x00\x00garbage\r\n"), False),  # past the checkpoint
            (lambda p: p.unlink(), True))):
        run = copy_of(finished, tmp_path / str(i))
        damage(run / "metrics.csv")
        trainer = training.resume(run, steps=301)
        assert rows(run) == expected
        assert any("rewritten from the checkpoint" in n for n in trainer.notices) == noticed
        assert trainer.run() == "done"
        assert rows(run)[: len(expected)] == expected and len(rows(run)) == len(expected) + 1


def test_two_processes_never_train_one_run(finished, tmp_path):
    run = copy_of(finished, tmp_path)
    first = training.resume(run, steps=400)
    with pytest.raises(training.TrainError, match="being trained by process"):
        training.resume(run, steps=400)
    code, output = cli("train", "--resume", run, "--steps", "400")
    assert code == 1 and "being trained" in output
    first.close()
    training.resume(run, steps=400).close()  # the lock went with the first trainer; a kill releases it too


def test_resuming_a_finished_run_is_a_no_op_that_says_so(finished, tmp_path):
    run = copy_of(finished, tmp_path)
    before = (run / "metrics.csv").read_bytes()
    for _ in range(2):
        code, output = cli("train", "--resume", run)
        assert code == 0 and "already finished" in output
    assert (run / "metrics.csv").read_bytes() == before


@pytest.mark.parametrize("flags", [("--seed", "5"), ("--env", "Hopper-v5"), ("--no-fpl",), ("--algo", "fpl-td3"),
                                   ("--set", "batch_size=3")])
def test_conflicting_flags_on_resume_are_usage_errors(finished, tmp_path, flags):
    run = copy_of(finished, tmp_path)
    code, output = cli("train", "--resume", run, *flags)
    assert code == 2 and "disagree" in output


# ---------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("damage, message", [
    (lambda r: (r / "checkpoint.pt").write_bytes(b""), "not a readable checkpoint"),
    (lambda r: (r / "checkpoint.pt").write_bytes((r / "checkpoint.pt").read_bytes()[:4000]), "checkpoint"),
    (lambda r: (r / "checkpoint.pt").write_bytes(os.urandom(5000)), "checkpoint"),
    (lambda r: torch.save([1, 2, 3], r / "checkpoint.pt"), "not an fplc checkpoint"),
    (lambda r: ((r / "checkpoint.pt").unlink(), (r / "checkpoint.pt").mkdir()), "is not a file"),
    (lambda r: ((r / "metrics.csv").unlink(), (r / "metrics.csv").mkdir()), "is not a file"),
    (lambda r: (r / "spec.fpl").write_text("fulfillment a\nutility = a\n"), "differs from the spec"),
    (lambda r: (r / "spec.fpl").write_text("utility = = ="), "differs from the spec"),
])
def test_damaged_run_folders_are_clear_errors(finished, tmp_path, damage, message):
    run = copy_of(finished, tmp_path)
    damage(run)
    code, output = cli("train", "--resume", run, "--steps", "400")
    assert code == 1 and message in output and "internal error" not in output, output
    if not (run / "metrics.csv").is_dir():
        code, output = cli("rollout", run, "--episodes", "1")
        assert code in (0, 1) and "internal error" not in output, output


def test_a_missing_spec_file_is_restored_from_the_checkpoint(finished, tmp_path):
    run = copy_of(finished, tmp_path)
    (run / "spec.fpl").unlink()
    code, output = cli("rollout", run, "--episodes", "1")
    assert code == 0 and "utility" in output
    assert (run / "spec.fpl").read_text() == SPEC.read_text()


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(file=st.sampled_from(["checkpoint.pt", "metrics.csv", "spec.fpl", "config.json"]),
       action=st.sampled_from(["truncate", "flip", "delete", "empty"]), where=st.floats(0, 1))
def test_random_damage_never_gives_an_internal_error(finished, tmp_path, file, action, where):
    run = tmp_path / f"damaged-{file}-{action}-{where}"
    shutil.copytree(finished, run)
    (run / "lock").unlink(missing_ok=True)
    path = run / file
    data = path.read_bytes()
    at = int(where * max(len(data) - 1, 0))
    if action == "truncate":
        path.write_bytes(data[:at])
    elif action == "flip":
        path.write_bytes(data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1:] if data else b"\xff")
    elif action == "delete":
        path.unlink()
    else:
        path.write_bytes(b"")
    for args in (("rollout", run, "--episodes", "1"), ("train", "--resume", run, "--steps", "320", "--quiet"),
                 ("plot", run, "-o", tmp_path / "p.png")):
        code, output = cli(*args)
        assert code in (0, 1, 2) and "internal error" not in output and "Traceback" not in output, (args, output)
    shutil.rmtree(run)


@pytest.mark.parametrize("args, code, message", [
    (("--seed", "-1"), 2, "--seed must lie in"),
    (("--algo", "ppo"), 2, "unknown --algo"),
    (("--set", "batch_size"), 2, "key=value"),
    (("--set", "batch_size=-1"), 1, "batch_size must be ≥ 1"),
    (("--set", "buffer_size=0"), 1, "buffer_size must be ≥ 1"),
    (("--set", "actor_lr=fast"), 1, "--set actor_lr: actor_lr must be a number"),
])
def test_bad_train_flags(tmp_path, args, code, message):
    got, output = cli("train", SPEC, "--env", "Pendulum-v1", "--steps", "10", "--out", tmp_path / "o", *args)
    assert got == code and message in output and "internal error" not in output, output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())  # no empty run folder left


def test_out_pointing_at_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    code, output = cli("train", SPEC, "--env", "Pendulum-v1", "--steps", "10", "--out", tmp_path / "f")
    assert code == 2 and "is a file" in output


def test_a_caller_supplied_fulfillment_cannot_be_trained(tmp_path):
    spec = tmp_path / "s.fpl"
    spec.write_text("signal obs[3] in [-8, 8]\nfulfillment up = ramp(obs[0], -1, 1)\nfulfillment free\n"
                    "utility = up ∧ free\n")
    code, output = cli("train", spec, "--env", "Pendulum-v1", "--steps", "10", "--out", tmp_path / "o")
    assert code == 1 and "free has no definition" in output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_video_into_a_missing_folder_fails_before_the_episodes(finished, tmp_path):
    run = copy_of(finished, tmp_path)
    start = time.perf_counter()
    code, output = cli("rollout", run, "--video", tmp_path / "nope" / "v.gif")
    assert code == 1 and "no such folder" in output and time.perf_counter() - start < 20
