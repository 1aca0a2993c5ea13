"""Many seeds at once (fplc.runtime.batched): the stacked update agrees with K single-seed BPG updates; a batched
run writes ordinary run directories that resume on their own or as a batch; `--seeds` input errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.runtime import batched, bpg  # noqa: E402
from fplc.runtime.learner import Problem  # noqa: E402
from cpu_kind import on_the_recording_kind  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"
# Float32 agreement, not bit equality: the batched products (baddbmm) sum in a different order from F.linear's
# GEMM, so each forward/backward value differs by a few ulps (relative ≈ 1e-7); Adam's step m/√v passes a
# gradient's relative error on to a step of size ≈ lr = 3e-3, so the weights drift apart by ≈ lr · 1e-7 per update.
# Measured here: 1.9e-7 on the weights after 6 updates of 3 seeds, losses within 1.5e-7 relative (with K = 1 the
# kernels sum alike and the result is bit-identical, which the test checks on the CPU kind where that was measured,
# tests/cpu_kind.py; the full 400-300 critic after 20 updates: 8.3e-6).
# The bounds leave a 10x margin.
WEIGHT_ATOL, METRIC_RTOL = 2e-6, 1e-5


def learner(seed: int, utility, config: bpg.BPGConfig) -> bpg.Learner:
    torch.manual_seed(seed)  # as Trainer does: network initialisation from the global generator
    problem = Problem(3, 1, 2, np.array([-2.0]), np.array([2.0]), utility, False, seed)
    return bpg.Learner(problem, config)


def random_batch(gen: torch.Generator, size: int) -> dict[str, torch.Tensor]:
    return {"obs": torch.randn(size, 3, generator=gen), "action": torch.rand(size, 1, generator=gen) * 2 - 1,
            "reward": torch.rand(size, 2, generator=gen), "next_obs": torch.randn(size, 3, generator=gen),
            "terminated": (torch.rand(size, 1, generator=gen) < 0.1).float(), "fv": torch.rand(size, 2, generator=gen)}


@pytest.mark.parametrize("k", [1, 3])
def test_batched_updates_agree_with_single_seed_updates(k):
    utility = fplc.load(SPEC).compile("torch").utility
    config = bpg.BPGConfig(batch_size=64, critic_hidden=(64, 48))
    singles = [learner(seed, utility, config) for seed in range(k)]
    stack = batched.StackedBPG([learner(seed, utility, config) for seed in range(k)])
    assert all(torch.equal(a, b) for s, l in zip(singles, stack.learners)
               for a, b in zip(s.parameters(), l.parameters())), "the same initial weights"
    gen = torch.Generator().manual_seed(7)
    worst = 0.0
    for _ in range(6):
        batches = {i: random_batch(gen, config.batch_size) for i in range(k)}
        got = stack.update(batches)
        for i, single in enumerate(singles):
            want = single.update(batches[i])
            assert set(got[i]) == set(want)
            for name, value in want.items():
                np.testing.assert_allclose(got[i][name], value, rtol=METRIC_RTOL, atol=1e-7, err_msg=name)
            assert stack.learners[i].u_last == got[i]["utility"]
    for single, stacked in zip(singles, stack.learners):
        for a, b in zip(single.parameters(), stacked.parameters()):
            worst = max(worst, float((a - b).detach().abs().max()))
    assert worst <= WEIGHT_ATOL
    if k == 1 and on_the_recording_kind():  # one seed: there, the batched kernels sum as the single-seed ones do
        assert worst == 0.0
    # Each seed's state is the single-seed format: a fresh bpg.Learner loads it and continues like the single run.
    for i, single in enumerate(singles):
        state = stack.state_dict(i)
        reference = single.state_dict()
        assert set(state) == set(reference)
        assert state["actor_opt"]["param_groups"] == reference["actor_opt"]["param_groups"]
        for opt in ("actor_opt", "critic_opt"):
            for j, entry in reference[opt]["state"].items():
                assert torch.equal(state[opt]["state"][j]["step"], entry["step"])
                assert torch.allclose(state[opt]["state"][j]["exp_avg"], entry["exp_avg"], atol=1e-6)
        fresh = learner(100 + i, utility, config)
        fresh.load_state_dict(state)
        assert all(torch.equal(a, b) for a, b in zip(fresh.parameters(), stack.learners[i].parameters()))


def test_a_seed_without_a_batch_is_left_exactly_as_it_was():
    utility = fplc.load(SPEC).compile("torch").utility
    config = bpg.BPGConfig(batch_size=32, critic_hidden=(32, 32))
    stack = batched.StackedBPG([learner(seed, utility, config) for seed in range(3)])
    gen = torch.Generator().manual_seed(1)
    before = [p.clone() for p in stack.learners[1].parameters()]
    stack.update({0: random_batch(gen, 32), 2: random_batch(gen, 32)})
    assert all(torch.equal(a, b) for a, b in zip(before, stack.learners[1].parameters()))
    assert stack.state_dict(1)["critic_opt"]["state"] == {}
    assert not torch.equal(stack.learners[0].parameters()[0], learner(0, utility, config).parameters()[0])
    # a seed that joins later runs Adam with its own step count, as its own single run would
    single = learner(1, utility, config)
    batch = random_batch(gen, 32)
    want = single.update(batch)
    got = stack.update({0: random_batch(gen, 32), 1: batch, 2: random_batch(gen, 32)})[1]
    np.testing.assert_allclose(got["loss/critic"], want["loss/critic"], rtol=METRIC_RTOL)
    assert float(stack.state_dict(1)["critic_opt"]["state"][0]["step"]) == 1.0
    pairs = zip(single.parameters(), stack.learners[1].parameters())
    assert max(float((a - b).detach().abs().max()) for a, b in pairs) <= WEIGHT_ATOL


def test_written_out_passes_agree_with_the_stack_through_autograd():
    """The stacked update's written-out backward passes against the same update through autograd (the path
    `compile=True` traces), linear head and three hidden layers included."""
    utility = fplc.load(SPEC).compile("torch").utility
    for config in (bpg.BPGConfig(batch_size=32, critic_hidden=(32, 24, 16), actor_hidden=(8, 8)),
                   bpg.BPGConfig(batch_size=32, critic_hidden=(32,), critic_head="linear")):
        use = utility if config.critic_head == "sigmoid" else bpg.identity_utility
        written = batched.StackedBPG([learner(seed, use, config) for seed in range(3)])
        through_autograd = batched.StackedBPG([learner(seed, use, config) for seed in range(3)])
        through_autograd.autograd = True
        gen = torch.Generator().manual_seed(5)
        for _ in range(5):
            batches = {i: random_batch(gen, config.batch_size) for i in range(3)}
            got, want = written.update(batches), through_autograd.update(batches)
            for i in range(3):
                for name, value in want[i].items():
                    np.testing.assert_allclose(got[i][name], value, rtol=METRIC_RTOL, atol=1e-7, err_msg=name)
        for a, b in zip(written.learners, through_autograd.learners):
            pairs = zip(a.parameters(), b.parameters())
            assert max(float((x - y).detach().abs().max()) for x, y in pairs) <= WEIGHT_ATOL


@pytest.mark.parametrize("text, seeds", [("0-3", [0, 1, 2, 3]), ("0,3,5", [0, 3, 5]), ("7", [7]),
                                         ("0-1, 4", [0, 1, 4])])
def test_parse_seeds(text, seeds):
    assert batched.parse_seeds(text) == seeds


@pytest.mark.parametrize("text, reason", [("", "no empty"), ("0,,1", "no empty"), ("0,1,1", "given twice"),
                                          ("0-3,2", "given twice"), ("-1", "negative"), ("a", "neither"),
                                          ("3-1", "empty")])
def test_parse_seeds_refuses(text, reason):
    with pytest.raises(ValueError, match=reason):
        batched.parse_seeds(text)


# ---------------------------------------------------------------------------------------------- the loop
from fplc.runtime import train as training  # noqa: E402

SMALL = bpg.BPGConfig(learning_starts=100, batch_size=32, actor_hidden=(16,), critic_hidden=(32, 32),
                      eval_episodes=2, polyak=0.9)
WALL_CLOCK = {"time_s", "steps_per_s"}
LOSSES = {"loss/critic", "loss/td", "loss/fv", "loss/actor", "utility", "fq/mean", "fq_pi/angle", "fq_pi/actuation"}


def options(out, steps=400, seed=0):
    return training.RunOptions(spec_path=str(SPEC), env_id="Pendulum-v1", steps=steps, seed=seed, out=str(out),
                               eval_every=200)


def csv_rows(run_dir, drop=WALL_CLOCK):
    import csv

    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(f)]


def fplc_cli(*args):
    return subprocess.run([sys.executable, "-m", "fplc", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})


def test_a_batched_seed_follows_its_single_seed_run(tmp_path):
    """The loop's wiring (random streams, queued updates, u_last, checkpoints) against `fplc train --seed N`:
    identical until the first update, then equal to float32 rounding. Not bit for bit, and not for long: the
    rounding differences of the batched products feed back through the actions into the env, and a run is a
    chaotic system — over 100 updates they grow from 1e-6 to ≈ 2e-4 here, by 200 more they reach 1e-2."""
    batch = batched.start_batch(options(tmp_path / "batch", steps=300), [0, 1], fplc.load(SPEC), SMALL)
    assert batch.run() == "done"
    for seed in batch.trainers:
        single = training.start(options(tmp_path / "single", steps=300, seed=seed.options.seed), fplc.load(SPEC),
                                SMALL)
        assert single.run() == "done"
        worst = max(float((a - b).detach().abs().max()) for a, b in zip(seed.agent.parameters(),
                                                                          single.agent.parameters()))
        assert 0 < worst <= 1e-3
        first, other = csv_rows(seed.run_dir), csv_rows(single.run_dir)
        assert first[0] == other[0] and first[0]["step"] == "200"  # the episode before any update
        assert first[1]["phase"] == other[1]["phase"] == "eval" and first[1]["step"] == other[1]["step"] == "200"
        assert first[1] == other[1]
        assert float(first[-1]["eval/return"]) == pytest.approx(float(other[-1]["eval/return"]), rel=1e-3)
        a, b = (torch.load(t.run_dir / "checkpoint.pt", weights_only=True) for t in (seed, single))
        assert set(a) == set(b) and set(a["learner"]) == set(b["learner"])
        for opt in ("actor_opt", "critic_opt"):
            assert a["learner"][opt]["state"].keys() == b["learner"][opt]["state"].keys()
            assert all(torch.equal(a["learner"][opt]["state"][j]["step"], entry["step"])
                       for j, entry in b["learner"][opt]["state"].items())
        assert torch.equal(a["torch_rng"], b["torch_rng"]) and a["rng"] == b["rng"]


def test_batched_run_writes_ordinary_run_directories_that_resume_alone_or_together(tmp_path):
    result = fplc_cli("train", str(SPEC), "--env", "Pendulum-v1", "--seeds", "0,3", "--steps", "300",
                      "--eval-every", "200", "--set", "learning_starts=100", "--set", "batch_size=32", "--set",
                      "critic_hidden=32,32", "--set", "eval_episodes=1", "--out", str(tmp_path), "--quiet")
    assert result.returncode == 0, result.stderr
    (folder,) = tmp_path.iterdir()
    assert "seeds0-3" in folder.name
    info = json.loads((folder / batched.BATCH_FILE).read_text())
    assert info["seeds"] == [0, 3]
    runs = batched.batch_runs(folder)
    for run, seed in zip(runs, (0, 3)):
        assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "config.json", "lock", "metrics.csv",
                                                         "spec.fpl"]
        saved = training.load_run(run)  # the single-seed format, read by the single-seed code
        assert saved.options.seed == seed and saved.state["step"] == 300
        config = json.loads((run / "config.json").read_text())
        assert config["options"]["seed"] == seed and config["config"]["critic_hidden"] == [32, 32]
        header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
        assert "loss/critic" in header and "eval/fulfillment/angle" in header
        assert [r["step"] for r in csv_rows(run) if r["phase"] == "eval"] == ["200", "300"]
    # rolled out like any run
    (report,) = training.rollout(runs[0], episodes=1)
    assert report.steps == 200 and 0 <= report.utility <= 1
    # one seed alone, with the single-seed command
    result = fplc_cli("train", "--resume", str(runs[1]), "--steps", "400", "--quiet")
    assert result.returncode == 0, result.stderr
    assert training.load_run(runs[1]).state["step"] == 400
    # the batch: seed 3 is done, so only seed 0 continues (and says so)
    result = fplc_cli("train", "--resume", str(folder), "--steps", "400", "--quiet")
    assert result.returncode == 0, result.stderr
    assert "already reached its 400 steps" in result.stderr
    assert training.load_run(runs[0]).state["step"] == 400
    # a deleted seed is named; the rest resume only with --partial
    import shutil

    shutil.rmtree(runs[1])
    result = fplc_cli("train", "--resume", str(folder), "--steps", "500", "--quiet")
    assert result.returncode == 1 and runs[1].name in result.stderr and "--partial" in result.stderr
    assert "Traceback" not in result.stderr and training.load_run(runs[0]).state["step"] == 400
    result = fplc_cli("train", "--resume", str(folder), "--steps", "500", "--partial", "--quiet")
    assert result.returncode == 0, result.stderr
    assert training.load_run(runs[0]).state["step"] == 500 and "missing" in result.stderr


@pytest.mark.parametrize("args, message", [
    (["--seeds", ""], "no empty items"), (["--seeds", "-2"], "negative"),
    (["--seeds", "0-3", "--seed", "1"], "not both"), (["--seeds", "0-1", "--algo", "fpl-sac"], "bpg only"),
    (["--partial"], "goes with --resume")])
def test_bad_seeds_are_usage_errors(args, message):
    from typer.testing import CliRunner

    from fplc.cli import app

    result = CliRunner().invoke(app, ["train", str(SPEC), "--env", "Pendulum-v1", *args, "--out", "/nonexistent/x"])
    assert result.exit_code == 2 and message in result.stderr, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)  # a message, not a traceback


def test_a_batched_episode_row_shows_the_losses_of_its_own_last_update(tmp_path):
    """An episode's train row is written after the stacked update of the step that ended it, as a single run
    writes it (the row used to show the previous step's update)."""
    batch = batched.start_batch(options(tmp_path / "batch", steps=400), [0, 1], fplc.load(SPEC), SMALL)
    assert batch.run() == "done"
    for trainer in batch.trainers:  # step 400 ends an episode (Pendulum: 200 steps) and is the last update
        row = [r for r in csv_rows(trainer.run_dir) if r["phase"] == "train"][-1]
        assert row["step"] == "400"
        for name in ("loss/critic", "loss/actor", "utility"):
            assert float(row[name]) == pytest.approx(trainer.last_metrics[name], rel=1e-5)  # the CSV keeps 6 digits


def test_a_batch_of_one_seed_is_the_single_seed_run_bit_for_bit(tmp_path):
    """K = 1: acting is the seed's own, and on the CPU kind that recorded the references (tests/cpu_kind.py) the
    stacked update's kernels sum as the single-seed ones do, so there the batched run is `fplc train --seed 3`
    exactly: weights, and every metrics row but the wall-clock columns. Elsewhere the batched product of a batch
    of one may sum in another order (an AVX2-only AMD EPYC: weights 2.6e-6 apart after 200 updates, evaluation
    returns 3e-5 relative, their std 4e-3), and the run agrees to float32 rounding."""
    batch = batched.start_batch(options(tmp_path / "batch", steps=300, seed=3), [3], fplc.load(SPEC), SMALL)
    assert batch.run() == "done"
    single = training.start(options(tmp_path / "single", steps=300, seed=3), fplc.load(SPEC), SMALL)
    assert single.run() == "done"
    (seed,) = batch.trainers
    if not on_the_recording_kind():
        pairs = list(zip(seed.agent.parameters(), single.agent.parameters()))
        assert max(float((a - b).detach().abs().max()) for a, b in pairs) <= 1e-4
        first, other = csv_rows(seed.run_dir), csv_rows(single.run_dir)
        assert [(r["phase"], r["step"]) for r in first] == [(r["phase"], r["step"]) for r in other]
        assert seed.last_eval == pytest.approx(single.last_eval, rel=1e-2)  # std 0.4% apart on the EPYC
        return
    assert all(torch.equal(a, b) for a, b in zip(seed.agent.parameters(), single.agent.parameters()))
    assert csv_rows(seed.run_dir) == csv_rows(single.run_dir)
    assert seed.last_eval == single.last_eval  # the deterministic actions too, to the last bit (not just 6 digits)
