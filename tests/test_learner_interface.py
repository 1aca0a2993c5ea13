"""The learner interface and the loop that drives it: BPG's numbers are unchanged by the refactor, and the loop,
driven with a stub learner, asks for exactly what the interface promises."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import fplc  # noqa: E402
from fplc.runtime import learner as learner_api  # noqa: E402
from fplc.runtime import train as training  # noqa: E402
from fplc.runtime.bpg import BPGConfig  # noqa: E402
from cpu_kind import REFERENCES, reproduces  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "pendulum.fpl"


def test_bpg_gives_the_weights_and_rows_of_the_trainer_before_the_learner_interface():
    # tests/data/make_bpg_reference.py wrote these with the pre-interface trainer (commit fa08eaa), one per CPU kind:
    # float32 kernels differ across instruction sets, so the same code and seed give other weights on another kind
    # (tests/cpu_kind.py). bpg_reference.npz: the CPU kind of the sessions that wrote the interface (its model was
    # not recorded); bpg_reference_avx2_epyc.npz: an AVX2-only AMD EPYC.
    assert len(REFERENCES) >= 2
    matches = [path.name for path in REFERENCES if reproduces(path)]
    assert matches, (
        f"BPG's weights after 600 steps equal none of {[p.name for p in REFERENCES]}. Either BPG's numbers changed, "
        f"or this CPU kind (torch capability {torch.backends.cpu.get_cpu_capability()}) has no reference yet: "
        "tests/data/make_bpg_reference.py, run at commit fa08eaa, writes one (its docstring says how).")


class StubLearner(learner_api.Learner):
    """Records what the loop asks; acts with a constant action; its state is its counters."""

    algo = "bpg"

    def __init__(self, problem, config):
        self.problem, self.config = problem, config
        self.calls = {"explore": 0, "act": 0, "update": 0}
        self.batch_shapes = set()
        self.weight = torch.zeros(1)

    def explore(self, obs):
        self.calls["explore"] += 1
        assert obs.shape == (self.problem.obs_dim,)
        return np.full(self.problem.act_dim, 0.5)

    def act(self, obs):
        self.calls["act"] += 1
        return np.zeros(self.problem.act_dim)

    def update(self, batch):
        self.calls["update"] += 1
        self.batch_shapes.add(tuple((k, tuple(v.shape)) for k, v in sorted(batch.items())))
        assert all(v.dtype == torch.float32 for v in batch.values())
        assert float(batch["fv"].min()) >= 0.0 and float(batch["fv"].max()) <= 1.0
        self.weight += 1
        return {"utility": 0.25, "loss/critic": 1.0 / self.calls["update"]}

    def policy(self):
        return torch.nn.Identity()

    def parameters(self):
        return [self.weight]

    def state_dict(self):
        return {"calls": dict(self.calls), "weight": self.weight.clone()}

    def load_state_dict(self, state):
        self.calls = dict(state["calls"])
        self.weight = state["weight"].clone()


@pytest.fixture
def stub(monkeypatch):
    made = []

    def make(algo, problem, config):
        made.append(StubLearner(problem, config))
        return made[-1]

    monkeypatch.setattr(training, "make_learner", make)
    return made


def test_the_loop_drives_a_learner_only_through_the_interface(tmp_path, stub):
    config = BPGConfig(learning_starts=100, batch_size=16, updates_per_step=2, eval_episodes=2)
    options = training.RunOptions(spec_path=str(SPEC), env_id="Pendulum-v1", steps=450, seed=0, out=str(tmp_path),
                                  eval_every=200)
    trainer = training.start(options, fplc.load(SPEC), config)
    assert trainer.run() == "done"
    (learner,) = stub
    # warm-up steps are the loop's uniform actions; after that every training action is the learner's
    assert learner.calls["explore"] == 450 - 100
    # updates begin once a finished episode is in the buffer (Pendulum: step 200), two per env step after it
    assert learner.calls["update"] == 2 * (450 - 200)
    # evaluations at 200, 400 and the end, two 200-step episodes each, through the deterministic policy
    assert learner.calls["act"] == 3 * 2 * 200
    assert learner.batch_shapes == {(("action", (16, 1)), ("fv", (16, 2)), ("next_obs", (16, 3)), ("obs", (16, 3)),
                                     ("reward", (16, 2)), ("terminated", (16, 1)))}
    assert learner.problem.n_objectives == 2 and learner.problem.seed == 0
    assert trainer.u_last == 0.25
    # the checkpoint holds the learner's own state, and resume hands it back
    resumed = training.resume(trainer.run_dir, steps=500)
    assert stub[-1].calls == learner.calls and torch.equal(stub[-1].weight, learner.weight)
    resumed.close()


def test_the_registry_knows_every_documented_algo():
    assert list(learner_api.ALGOS) == ["bpg", "fpl-td3", "fpl-sac", "fpl-crossq"]
    for algo in learner_api.ALGOS:
        module = learner_api.learner_module(algo)
        assert issubclass(module.Config, learner_api.LoopConfig)
        assert module.Learner.algo == algo
    with pytest.raises(ValueError, match="known: bpg"):
        learner_api.learner_module("ppo")


@pytest.mark.parametrize("values, message", [
    ({"batch_size": -1}, "batch_size must be ≥ 1"),
    ({"buffer_size": 0}, "buffer_size must be ≥ 1"),
    ({"batch_size": "fast"}, "batch_size must be an integer, got 'fast'"),
    ({"actor_lr": "fast"}, "actor_lr must be a number"),
    ({"actor_hidden": [32, 0]}, "actor_hidden must be a list of positive integers"),
    ({"polyack": 0.9}, "unknown hyperparameter"),
])
def test_bad_hyperparameters_name_their_key(values, message):
    with pytest.raises(ValueError, match=message):
        BPGConfig.from_dict(values)


def test_config_tables_per_algo_and_env(tmp_path):
    spec = tmp_path / "p.fpl"
    spec.write_text(SPEC.read_text())
    (tmp_path / "p.train.toml").write_text(
        '[train]\npolyak = 0.8\n[train."Hopper-v5"]\nactor_lr = 1e-3\n'
        '[train.fpl-td3]\nbatch_size = 77\n[train.fpl-td3."Hopper-v5"]\nbatch_size = 78\n')
    assert training.resolve_config(spec, "Pendulum-v1", "bpg")[0].polyak == 0.8
    assert training.resolve_config(spec, "Hopper-v5", "bpg")[0].actor_lr == 1e-3
    td3, _ = training.resolve_config(spec, "Pendulum-v1", "fpl-td3")
    assert td3.batch_size == 77  # and BPG's [train] keys are not applied to another learner
    assert training.resolve_config(spec, "Hopper-v5", "fpl-td3")[0].batch_size == 78
    extra = tmp_path / "more.toml"
    extra.write_text("[train]\nbatch_size = 12\n")
    config, sources = training.resolve_config(spec, "Pendulum-v1", "bpg", extra, {"polyak": "0.5"})
    assert (config.batch_size, config.polyak) == (12, 0.5) and sources[-1] == "--set"
    with pytest.raises(training.TrainError, match=r"more.toml \[train\]: batch_size must be an integer, got 'x'"):
        extra.write_text('[train]\nbatch_size = "x"\n')
        training.resolve_config(spec, "Pendulum-v1", "bpg", extra)
    with pytest.raises(training.TrainError, match="--set polyak: polyak must be a number"):
        training.resolve_config(spec, "Pendulum-v1", "bpg", None, {"polyak": "fast"})


NEW_LEARNERS = ("fpl-td3", "fpl-sac", "fpl-crossq")
TINY = ["--set", "actor_hidden=16", "--set", "critic_hidden=32,32", "--set", "batch_size=32",
        "--set", "learning_starts=200", "--set", "eval_episodes=1"]


def _cli(*args):
    from typer.testing import CliRunner

    from fplc.cli import app

    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


@pytest.mark.parametrize("algo", NEW_LEARNERS)
def test_every_learner_trains_from_the_cli_and_resumes_exactly(tmp_path, algo):
    code, output = _cli("train", SPEC, "--env", "Pendulum-v1", "--algo", algo, "--steps", 1000, "--out",
                        tmp_path / "straight", "--eval-every", 500, "--quiet", *TINY)
    assert code == 0, output
    (straight,) = (tmp_path / "straight").iterdir()
    table = list(csv.DictReader(open(straight / "metrics.csv", newline="")))
    assert [r["step"] for r in table if r["phase"] == "eval"] == ["500", "1000"]
    last = [r for r in table if r["phase"] == "train"][-1]
    assert float(last["loss/critic"]) > 0 and 0 <= float(last["utility"]) <= 1
    module = learner_api.learner_module(algo)
    assert all(name in last and last[name] != "" for name in module.Learner.extra_metrics)
    state = torch.load(straight / "checkpoint.pt", weights_only=True)
    assert state["algo"] == algo and state["step"] == 1000

    options = training.RunOptions(spec_path=str(SPEC), env_id="Pendulum-v1", steps=1000, seed=0,
                                  out=str(tmp_path / "stopped"), eval_every=500, algo=algo)
    config = training.resolve_config(SPEC, "Pendulum-v1", algo, None, training.parse_sets(TINY[1::2]))[0]
    trainer = training.start(options, fplc.load(SPEC), config)

    def stop(p):
        if p.step >= 730:  # mid-episode, after updates began
            trainer.request_stop()

    assert trainer.run(stop, progress_every=0.0) == "interrupted"
    resumed = training.resume(trainer.run_dir)
    assert resumed.run() == "done"
    reference = training.load_run(straight)
    again = training.resume(straight, steps=1000)  # the straight run's learner, loaded back
    for a, b in zip(again.learner.parameters(), resumed.learner.parameters()):
        assert torch.equal(a, b)
    again.close()
    assert reference.options.algo == algo
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("time_s", "steps_per_s")} for r in rows]  # noqa: E731
    assert strip(table) == strip(csv.DictReader(open(trainer.run_dir / "metrics.csv", newline="")))
    code, output = _cli("rollout", straight, "--episodes", 1)
    assert code == 0 and "utility" in output
