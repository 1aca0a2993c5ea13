"""The examples: each runs by the command in its docstring, and the toy study shows what the paper describes."""

from __future__ import annotations

import importlib.util
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def load_example(name: str):
    path = EXAMPLES / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class body runs
    spec.loader.exec_module(module)
    return module


def docstring_commands(name: str) -> list[str]:
    doc = load_example(name).__doc__
    lines = [line.split(" #")[0].strip() for line in doc.splitlines()]  # drop the trailing comments
    return [line for line in lines if line.startswith(".venv/bin/python examples/")]


# ---------------------------------------------------------------------------------------------- toy competition
@pytest.fixture(scope="module")
def toy():
    pytest.importorskip("torch")
    module = load_example("toy_competition")
    return module, module.run(module.Settings())


def test_conjunction_converges_to_a_compromise(toy):
    _, paths = toy
    start, end = paths["conjunction"][0], paths["conjunction"][-1]
    assert abs(end[0] - end[1]) < 0.02
    assert end.min() > start.max() + 0.3  # both grew: a compromise, not one given up


def test_disjunction_lets_the_initially_larger_win(toy):
    _, paths = toy
    start, end = paths["disjunction"][0], paths["disjunction"][-1]
    assert start[0] > start[1]
    assert end[0] > 0.95 and end[1] < 0.05


def test_offset_serves_f1_first_until_the_threshold_then_both(toy):
    _, paths = toy
    f0, f1 = paths["offset"][:, 0], paths["offset"][:, 1]
    # When f1 has made half of its gain, f0 has made less than a quarter of its own ...
    halfway = int(np.argmax(f1 >= f1[0] + 0.5 * (f1[-1] - f1[0])))
    assert f0[halfway] - f0[0] < 0.25 * (f0[-1] - f0[0])
    # ... and then f0 grows as well: both end well above where they started, f1 ahead.
    assert f0[-1] - f0[0] > 0.2 and f1[-1] > f0[-1] > 0.3


def test_linear_utility_behaves_like_the_disjunction(toy):
    module, paths = toy
    end = paths["linear"][-1]
    assert end[0] > 0.85 and end[1] < 0.15
    assert end[0] - end[1] > 0.7  # winner takes most, the opposite of the conjunction's compromise
    # M_1 is not an FPL operator: the checker rejects the positive p it would need.
    import fplc

    with pytest.raises(fplc.SpecError) as error:
        fplc.loads("fulfillment f0, f1\nutility = f0 ∧^1 f1\n")
    assert [d.code for d in error.value.errors] == ["FPL100"]


def test_toy_gradients_flow_through_the_compiled_torch_utility(toy):
    import torch

    module, _ = toy
    utility = module.utilities(module.Settings())["conjunction"][1]
    F = torch.tensor([0.2, 0.8], dtype=torch.float64, requires_grad=True)
    utility(F).backward()
    # d/df0 sqrt(f0 f1) = sqrt(f1 / f0) / 2
    assert F.grad.numpy() == pytest.approx([0.5 * (0.8 / 0.2) ** 0.5, 0.5 * (0.2 / 0.8) ** 0.5])


def run_docstring_command(name: str, tmp_path: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run the example's documented command that names an output (`-o PATH`), writing under tmp_path instead."""
    commands = [c for c in docstring_commands(name) if " -o " in c]
    assert commands, f"examples/{name}.py's docstring shows how to run it with -o"
    args = commands[0].split()
    args[args.index("-o") + 1] = str(tmp_path / Path(args[args.index("-o") + 1]).name)
    assert args[0] == ".venv/bin/python"
    # SB3's learn() without a logger makes a folder tempdir/SB3-<date>: here, under tmp_path, not in /tmp.
    env = {**os.environ, "SB3_LOGDIR": str(tmp_path / "sb3-log")}
    return subprocess.run([sys.executable, *args[1:]], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=env)


def test_toy_example_runs_by_its_docstring_command(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("matplotlib")
    result = run_docstring_command("toy_competition", tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "toy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "conjunction" in result.stdout and "wrote" in result.stdout


def test_toy_example_explains_a_bad_parameter(tmp_path):
    pytest.importorskip("torch")
    result = subprocess.run([sys.executable, "examples/toy_competition.py", "-o", str(tmp_path / "x.png"),
                             "--p", "1"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert "p ≤ 0" in result.stderr and "Traceback" not in result.stderr


# ---------------------------------------------------------------------------------------------- SB3 + FPL
def test_sb3_example_runs_by_its_docstring_command(tmp_path):
    pytest.importorskip("stable_baselines3")
    result = run_docstring_command("sb3_sac_with_fpl", tmp_path)
    assert result.returncode == 0, result.stderr
    lines = {line.split()[0]: line.split()[1:] for line in result.stdout.splitlines() if line.strip()}
    for key in ("env_return", "utility_of_mean", "fulfillment/angle", "fulfillment/actuation"):
        before, after = map(float, lines[key])
        assert math.isfinite(before) and math.isfinite(after)
    assert 0.0 <= float(lines["utility_of_mean"][1]) <= 1.0
    assert (tmp_path / "sac_pendulum.zip").exists()


# ---------------------------------------------------------------------------------------------- the tutorial
TUTORIAL = ROOT / "docs" / "tutorial.md"
CONSOLE = re.compile(r"```console\n\$ (.*?)\n(.*?)```", re.S)
FILES = re.compile(r"saved as `(\w+\.fpl)`:\n\n(?:<!-- error: FPL\d+ -->\n)?```fpl\n(.*?)```|"
                   r"With this\n`(\w+\.fpl)`:\n\n```fpl\n(.*?)```", re.S)
FAST = ("fplc check", "fplc eval", "fplc bound", "fplc fmt")


def tutorial_commands() -> list[tuple[str, str]]:
    return [(c, shown) for c, shown in CONSOLE.findall(TUTORIAL.read_text(encoding="utf-8")) if c.startswith(FAST)]


def test_tutorial_shows_the_fast_commands():
    commands = [c for c, _ in tutorial_commands()]
    assert any(c.startswith("fplc bound") for c in commands) and any(c.startswith("fplc check") for c in commands)


@pytest.mark.parametrize("command,shown", tutorial_commands(), ids=[c for c, _ in tutorial_commands()])
def test_tutorial_outputs_are_what_the_committed_code_prints(command, shown, tmp_path):
    # Spec files the tutorial has the reader create are written from its own fpl blocks.
    text = TUTORIAL.read_text(encoding="utf-8")
    files = {}
    for match in FILES.finditer(text):
        name, body = (match.group(1), match.group(2)) if match.group(1) else (match.group(3), match.group(4))
        files[name] = body
    args = command.split()[1:]
    cwd = ROOT
    if any(arg in files for arg in args):
        cwd = tmp_path
        for name, body in files.items():
            (tmp_path / name).write_text(body, encoding="utf-8")
    if "--env" in args:
        pytest.importorskip("gymnasium")
    result = subprocess.run([sys.executable, "-m", "fplc", *args], cwd=cwd, capture_output=True, text=True,
                            timeout=300)
    printed = [line for line in (result.stdout + result.stderr).splitlines() if "XDG_RUNTIME_DIR" not in line]
    assert printed == shown.rstrip("\n").splitlines()


# ---------------------------------------------------------------------------------------------- Walker2d, generic signals
def test_walker2d_spec_uses_only_generic_signals_and_matches_the_env():
    pytest.importorskip("mujoco")
    result = subprocess.run([sys.executable, "-m", "fplc", "check", "examples/walker2d.fpl", "--env", "Walker2d-v5"],
                            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    import fplc

    spec = fplc.load(EXAMPLES / "walker2d.fpl")
    assert set(spec.signals) == {"obs", "action"}
    import gymnasium as gym

    from fplc.gym import FulfillmentWrapper

    env = FulfillmentWrapper(gym.make("Walker2d-v5"), spec)
    env.reset(seed=0)
    obs, r, *_ = env.step(np.zeros(6, dtype=np.float32))
    assert r[spec.leaf_index("forward")] == pytest.approx(np.clip(obs[8] / 2, 0, 1), abs=1e-6)
    assert r[spec.leaf_index("effort[0]")] == pytest.approx(1.0)


def test_walker2d_results_are_what_the_readme_says():
    import json

    episodes = json.loads((EXAMPLES / "results" / "walker2d_rollout.json").read_text())
    readme = (EXAMPLES / "README.md").read_text(encoding="utf-8")
    mean = lambda values: sum(values) / len(values)  # noqa: E731
    assert f"mean return is {mean([e['env_return'] for e in episodes]):.0f}" in readme
    assert f"`forward` {mean([e['fulfillment']['forward'] for e in episodes]):.2f}" in readme
    assert f"`upright` {mean([e['fulfillment']['upright'] for e in episodes]):.2f}" in readme
    assert sorted(e["steps"] for e in episodes) == [413, 778, 1000, 1000, 1000]
