"""`fplc compile`: the module it writes runs on its own, without fplc, and bad specs get diagnostics."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEC = """\
# a small spec with every kind of node and a signal of each shape
signal x in [-1, 1]
signal v[3] in [0, 2]
fulfillment near = 1 - abs(x)
fulfillment low[3] = ramp(v, 2, 0)
fulfillment given
let calm = ∧^-1(low) ∨^-2 ¬near
utility = [near]_0.1 ∧^0 calm^2 ∧^0 [given]_-0.5
"""

# Runs in a fresh interpreter with `fplc` made unimportable, so the module must stand alone.
STANDALONE = """
import importlib.util, json, sys
sys.modules["fplc"] = None  # any `import fplc` now raises ImportError
spec = importlib.util.spec_from_file_location("compiled_spec", sys.argv[1])
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
target = sys.argv[2]
if target == "numpy":
    import numpy as lib
    array = lib.asarray
elif target == "torch":
    import torch as lib
    array = lambda v: lib.tensor(v, dtype=lib.float64)
else:
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as lib
    array = lib.asarray
F = module.fulfillments({"x": array([0.2, -0.9]), "v": array([[0.0, 1.0, 2.0], [0.5, 0.5, 0.5]]),
                         "given": array([0.9, 0.1])})
print(json.dumps({
    "leaves": list(module.LEAVES),
    "fulfillments": [[float(x) for x in row] for row in F],
    "utility": [float(u) for u in module.utility(F)],
    "calm": [float(u) for u in module.nodes(F)["calm"]],
    "others": sorted(m for m in ("fplc", "torch", "jax") if sys.modules.get(m) is not None and m != target),
}))
"""


def fplc_cli(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fplc", *args], capture_output=True, text=True, input=stdin,
                          cwd=ROOT)


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "demo.fpl"
    path.write_text(SPEC, encoding="utf-8")
    return path


@pytest.mark.parametrize("target", ["numpy", "torch", "jax"])
def test_compiled_module_runs_without_fplc(spec_file, tmp_path, target):
    pytest.importorskip(target)
    import numpy as np

    import fplc

    module = tmp_path / f"demo_{target}.py"
    result = fplc_cli("compile", str(spec_file), "--target", target, "-o", str(module))
    assert result.returncode == 0, result.stderr
    run = subprocess.run([sys.executable, "-c", STANDALONE, str(module), target], capture_output=True, text=True,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["others"] == []  # neither fplc nor another framework was imported
    spec = fplc.load(spec_file)
    reference = spec.evaluate(signals={"x": np.array([0.2, -0.9]), "v": np.array([[0.0, 1.0, 2.0], [0.5] * 3])},
                              fulfillments={"given": np.array([0.9, 0.1])})
    assert out["leaves"] == list(spec.leaves)
    np.testing.assert_allclose(out["fulfillments"], np.stack([reference["fulfillments"][k] for k in spec.leaves], -1),
                               rtol=1e-12)
    np.testing.assert_allclose(out["utility"], reference["utility"], rtol=1e-12)
    np.testing.assert_allclose(out["calm"], reference["calm"], rtol=1e-12)


def test_compile_writes_to_stdout_and_matches_generate_source(spec_file):
    import fplc
    from fplc.backends import generate_source

    result = fplc_cli("compile", str(spec_file), "--target", "numpy")
    assert result.returncode == 0, result.stderr
    assert result.stdout == generate_source(fplc.load(spec_file), "numpy")
    assert result.stdout == fplc.load(spec_file).compile("numpy").source
    compile(result.stdout, "demo.py", "exec")


def test_a_bad_spec_prints_diagnostics_and_exits_1(tmp_path):
    bad = tmp_path / "bad.fpl"
    bad.write_text("fulfillment a\nutility = a ∧^2 b\n", encoding="utf-8")
    result = fplc_cli("compile", str(bad), "--target", "torch")
    assert result.returncode == 1
    assert result.stdout == ""
    assert "bad.fpl:2:13: error" in result.stderr and "conjunction needs p ≤ 0" in result.stderr
    assert "unknown name `b`" in result.stderr


def test_usage_errors_exit_2(spec_file, tmp_path):
    assert fplc_cli("compile", str(spec_file), "--target", "tensorflow").returncode == 2
    assert fplc_cli("compile", str(tmp_path / "missing.fpl"), "--target", "numpy").returncode == 2
    assert fplc_cli("compile", str(spec_file), "--target", "numpy", "-o", str(tmp_path)).returncode == 2


def test_spec_text_cannot_break_out_of_the_module(tmp_path):
    # Quotes and backslashes in comments and file names end up in comments of the generated module.
    odd = tmp_path / 'odd """ \\N.fpl'
    odd.write_text('# """ \\N{oops} \'\'\'\nfulfillment a\nutility = a\n', encoding="utf-8")
    result = fplc_cli("compile", str(odd), "--target", "numpy")
    assert result.returncode == 0, result.stderr
    namespace: dict = {}
    exec(compile(result.stdout, "odd.py", "exec"), namespace)
    assert float(namespace["utility"]([0.25])) == 0.25


def test_compile_help_names_every_function_of_the_module():
    result = fplc_cli("compile", "--help")
    assert result.returncode == 0
    text = " ".join(result.stdout.split())  # rich wraps the help to the terminal's width
    for name in ("utility(F)", "nodes(F)", "fulfillments(signals)", "guarantees(u)"):
        assert name in text
