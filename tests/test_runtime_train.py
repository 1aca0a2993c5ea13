"""The training loop end to end on Pendulum (small networks, a few hundred steps): smoke, determinism,
checkpoint/resume equality, the CSV, overrides, rollout and the CLI."""

from __future__ import annotations

import csv
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.runtime import train as training  # noqa: E402
from fplc.runtime.bpg import BPGConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"
SMALL = BPGConfig(learning_starts=100, batch_size=32, actor_hidden=(16,), critic_hidden=(32, 32), eval_episodes=2,
                  polyak=0.9)
WALL_CLOCK = {"time_s", "steps_per_s"}


def new_trainer(tmp_path, steps=400, seed=0, eval_every=200, env="Pendulum-v1", spec=SPEC, config=SMALL, **kw):
    options = training.RunOptions(spec_path=str(spec), env_id=env, steps=steps, seed=seed, out=str(tmp_path),
                                  eval_every=eval_every, **kw)
    return training.start(options, fplc.load(spec), config)


def rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in WALL_CLOCK} for row in csv.DictReader(f)]


def weights(trainer):
    return [p.detach().clone() for p in trainer.agent.parameters()]


def test_smoke_training_writes_metrics_evaluations_and_a_checkpoint(tmp_path):
    trainer = new_trainer(tmp_path)
    assert trainer.run() == "done"
    table = rows(trainer.run_dir)
    train_rows = [r for r in table if r["phase"] == "train"]
    eval_rows = [r for r in table if r["phase"] == "eval"]
    assert [r["step"] for r in train_rows] == ["200", "400"]
    assert [r["step"] for r in eval_rows] == ["200", "400"]
    last = eval_rows[-1]
    assert -2000 < float(last["eval/return"]) <= 0
    assert 0 <= float(last["eval/utility"]) <= 1
    assert set(trainer.spec.leaves) == {k.split("/")[-1] for k in last if k.startswith("eval/fulfillment/")}
    assert 0 < float(train_rows[-1]["utility"]) <= 1 and float(train_rows[-1]["loss/critic"]) > 0
    assert (trainer.run_dir / "checkpoint.pt").exists() and not list(trainer.run_dir.glob("*.tmp"))
    assert (trainer.run_dir / "spec.fpl").read_text() == SPEC.read_text()
    assert trainer.run_dir.name.startswith("pendulum-Pendulum-v1-0-")


def test_same_seed_same_run(tmp_path):
    first, second = new_trainer(tmp_path / "a", steps=300), new_trainer(tmp_path / "b", steps=300)
    first.run()
    second.run()
    assert rows(first.run_dir) == rows(second.run_dir)
    assert all(torch.equal(a, b) for a, b in zip(weights(first), weights(second)))
    third = new_trainer(tmp_path / "c", steps=300, seed=1)
    third.run()
    assert not all(torch.equal(a, b) for a, b in zip(weights(first), weights(third)))


def _stop_at(trainer, step):
    def progress(p):
        if p.step >= step:
            trainer.request_stop()

    return progress


@pytest.mark.parametrize("stop", [200, 290])  # at an episode boundary, and in the middle of an episode
def test_resume_continues_bit_for_bit(tmp_path, stop):
    straight = new_trainer(tmp_path / "straight", steps=500)
    straight.run()

    interrupted = new_trainer(tmp_path / "interrupted", steps=500)
    assert interrupted.run(_stop_at(interrupted, stop), progress_every=0.0) == "interrupted"
    assert interrupted.step == stop
    resumed = training.resume(interrupted.run_dir)
    assert resumed.step == stop
    assert resumed.run() == "done"

    assert rows(resumed.run_dir) == rows(straight.run_dir)
    assert all(torch.equal(a, b) for a, b in zip(weights(straight), weights(resumed)))
    for a, b in zip(straight.agent.critic_opt.state_dict()["state"].values(),
                    resumed.agent.critic_opt.state_dict()["state"].values()):
        assert torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    np.testing.assert_array_equal(straight.buffer.fv, resumed.buffer.fv)


def test_a_finished_run_can_be_extended(tmp_path):
    trainer = new_trainer(tmp_path, steps=300)
    trainer.run()
    resumed = training.resume(trainer.run_dir, steps=450)
    assert resumed.run() == "done" and resumed.step == 450


def test_no_fpl_optimises_the_env_reward(tmp_path):
    trainer = new_trainer(tmp_path, steps=400, no_fpl=True)
    trainer.run()
    assert trainer.agent.critic.head == "linear" and trainer.n_objectives == 1
    train_rows = [r for r in rows(trainer.run_dir) if r["phase"] == "train"]
    assert "fq_pi/reward" in train_rows[-1] and train_rows[-1]["fq_pi/reward"] != ""
    # the buffer holds the env's reward, not fulfillments
    assert trainer.buffer.reward[: trainer.buffer.size].min() < 0


def test_overrides_come_from_the_side_file(tmp_path):
    spec = tmp_path / "p.fpl"
    spec.write_text(SPEC.read_text())
    (tmp_path / "p.train.toml").write_text(
        '[train]\npolyak = 0.8\nbatch_size = 64\n\n[train."Hopper-v5"]\nactor_lr = 1e-3\n')
    config, source = training.load_config(spec, "Pendulum-v1")
    assert (config.polyak, config.batch_size, config.actor_lr) == (0.8, 64, 3e-3) and source.endswith("p.train.toml")
    assert training.load_config(spec, "Hopper-v5")[0].actor_lr == 1e-3
    (tmp_path / "p.train.toml").write_text("[train]\npolyack = 0.8\n")
    with pytest.raises(training.TrainError, match="unknown hyperparameter"):
        training.load_config(spec, "Pendulum-v1")


@pytest.mark.parametrize("name", ["pendulum", "reacher", "hopper", "lunar_lander"])
def test_shipped_overrides_are_valid(name):
    spec = ROOT / "specs" / f"{name}.fpl"
    assert spec.exists()
    training.load_config(spec, "any")


def test_rollout_reports_each_objective(tmp_path):
    trainer = new_trainer(tmp_path, steps=200)
    trainer.run()
    reports = training.rollout(trainer.run_dir, episodes=2)
    assert len(reports) == 2 and all(r.steps == 200 for r in reports)
    assert set(reports[0].fulfillment) == {"angle", "actuation"}
    # the rollout's policy is the checkpoint's: its first episode repeats exactly
    again = training.rollout(trainer.run_dir, episodes=1)
    assert again[0].env_return == reports[0].env_return


def _in_process(*args):
    """The CLI in this process (no interpreter start-up per case); exit code and stderr."""
    from typer.testing import CliRunner

    from fplc.cli import app

    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.stderr if hasattr(result, "stderr") else result.output


def test_cli_errors_are_messages_not_tracebacks(tmp_path):
    code, stderr = _in_process("train", str(SPEC), "--env", "NoSuchEnv-v0", "--out", str(tmp_path))
    assert code == 2 and "NoSuchEnv-v0" in stderr and "Traceback" not in stderr
    code, stderr = _in_process("train", str(ROOT / "specs" / "hopper.fpl"), "--env", "Pendulum-v1",
                               "--out", str(tmp_path))
    assert code == 1 and "not provided by Pendulum-v1" in stderr
    code, stderr = _in_process("train", "--resume", str(tmp_path / "nothing"))
    assert code == 2 and "no such run directory" in stderr
    code, stderr = _in_process("train", str(SPEC))
    assert code == 2 and "--env" in stderr
    code, stderr = _in_process("rollout", str(tmp_path))
    assert code == 1 and "checkpoint" in stderr


def test_cli_ctrl_c_saves_and_resumes(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-m", "fplc", "train", str(SPEC), "--env", "Pendulum-v1",
                                "--steps", "100000", "--out", str(tmp_path), "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob("*/metrics.csv")):
        time.sleep(0.2)
    time.sleep(1.0)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "checkpoint saved" in stderr and "Traceback" not in stderr
    (run_dir,) = tmp_path.iterdir()
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert 0 < state["step"] < 100000
    resumed = training.resume(run_dir, steps=state["step"] + 50)
    assert resumed.run() == "done" and resumed.step == state["step"] + 50


def test_check_with_env_uses_the_adapters():
    code, stderr = _in_process("check", str(ROOT / "specs" / "hopper.fpl"), "--env", "Pendulum-v1")
    assert code == 1 and "'body_velocity' is not provided by Pendulum-v1" in stderr
    code, _ = _in_process("check", str(ROOT / "specs" / "hopper.fpl"), "--env", "Hopper-v4")
    assert code == 0


def test_a_trainer_driven_step_by_step_closes_cleanly(tmp_path):
    # The benchmark harness drives `collect` itself and then calls the public `close`, which releases the
    # metrics log and both envs and may be called again; `run` calls it when it ends.
    trainer = new_trainer(tmp_path, steps=150)
    while trainer.step < 150:
        trainer.collect()
    trainer.close()
    trainer.close()
    ran = new_trainer(tmp_path / "ran", steps=150, eval_every=0)
    assert ran.run() == "done"
    ran.close()
    assert (Path(ran.run_dir) / "metrics.csv").read_text().count("\n") > 1


NEGATED = """signal theta in [-pi, pi]
signal torque in [-2, 2]
fulfillment angle = 1 - abs(theta) / pi
fulfillment effort = abs(torque) / 2
utility = angle ∧^-1 ¬effort
"""


def test_each_evaluation_logs_the_guarantees_of_its_utility(tmp_path):
    # Every eval row carries, per leaf, the bound the compiled spec's guarantees(u) gives at that row's utility:
    # `guarantee/<leaf>` (least value) for every leaf, `guarantee_max/<leaf>` (greatest) only for a leaf that
    # some level bounds from above (here `effort`, used under ¬); rounded outward to 6 decimals.
    from fplc.bounds import round_out

    spec_path = tmp_path / "negated.fpl"
    spec_path.write_text(NEGATED)
    trainer = new_trainer(tmp_path, steps=200, eval_every=100, spec=spec_path)
    assert trainer.run() == "done"
    with open(trainer.run_dir / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames
        table = list(reader)
    new = ["guarantee/angle", "guarantee/effort", "guarantee_max/effort"]
    assert header[-3:] == new and header[:-3] == [c for c in header if not c.startswith("guarantee")]
    eval_rows = [r for r in table if r["phase"] == "eval"]
    assert [r["step"] for r in eval_rows] == ["100", "200"]
    assert all(r[c] == "" for r in table if r["phase"] == "train" for c in new)
    u = trainer.last_eval["eval/utility"]
    exact = trainer.spec.bound(u)  # this spec's plan is exact: guarantees(u) is spec.bound(u) to rounding
    angle, effort = exact.leaves["angle"], exact.leaves["effort"]
    logged = {c: float(eval_rows[-1][c]) for c in new}
    assert logged["guarantee/angle"] == round_out(trainer.fns.numpy.guarantees(np.float64(u))["min"][0], "down", 6)
    assert angle.min - 2e-6 <= logged["guarantee/angle"] <= angle.min + 1e-9 and logged["guarantee/effort"] == 0.0
    assert effort.max - 1e-9 <= logged["guarantee_max/effort"] <= effort.max + 2e-6


def test_a_run_begun_without_guarantee_columns_resumes_and_plots(tmp_path):
    # A checkpoint written before the guarantee columns existed: its metrics.csv (and the checkpoint's copy of
    # it) lacks them. The resumed run keeps that header, so the file stays one table that `fplc plot` reads.
    from fplc.plotting import read_run

    trainer = new_trainer(tmp_path, steps=300, eval_every=100)
    assert trainer.run(_stop_at(trainer, 150), progress_every=0.0) == "interrupted"
    path = trainer.run_dir / "checkpoint.pt"
    state = torch.load(path, weights_only=True)
    old = list(csv.reader(io.StringIO(state["metrics_text"], newline="")))
    keep = [i for i, name in enumerate(old[0]) if not name.startswith("guarantee")]
    assert len(keep) < len(old[0])
    buffer = io.StringIO(newline="")
    csv.writer(buffer, lineterminator="\r\n").writerows([[row[i] for i in keep] for row in old])
    state["metrics_text"] = buffer.getvalue()
    torch.save(state, path)
    (trainer.run_dir / "metrics.csv").write_text(state["metrics_text"], newline="")

    resumed = training.resume(trainer.run_dir)
    assert resumed.run() == "done" and resumed.step == 300 and not resumed.notices
    with open(trainer.run_dir / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == [old[0][i] for i in keep]
        assert all(None not in row for row in reader)  # no row has more fields than the header
    run = read_run(trainer.run_dir)
    assert list(run.eval["step"]) == [100.0, 200.0, 300.0] and not any(c.startswith("guarantee") for c in run.eval)


def test_evaluate_policy_scores_any_policy_on_the_runs_evaluation_episodes(tmp_path):
    # evaluate() is evaluate_policy() of the learner; another policy (here a constant torque) gets the same fixed
    # episodes, and on_step sees every step of them.
    trainer = new_trainer(tmp_path, steps=200, eval_every=200)
    assert trainer.run() == "done"
    logged = dict(trainer.last_eval)
    returns, means = trainer.evaluate_policy(lambda obs: trainer.env_action(trainer.learner.act(obs)))
    assert float(np.mean(returns)) == logged["eval/return"]
    assert float(np.mean([trainer.fns.utility(m) for m in means])) == logged["eval/utility"]
    seen = []
    still, _ = trainer.evaluate_policy(lambda obs: np.zeros(1, dtype=np.float32), episodes=3, on_step=seen.append)
    assert len(still) == 3 and len(seen) == 3 * 200  # Pendulum's time limit; no termination
    assert sum(r.reward for r in seen) == pytest.approx(sum(still))
    assert trainer.evaluate_policy(lambda obs: np.zeros(1, dtype=np.float32), episodes=3)[0] == still  # fixed seeds
