"""`fplc plot`: learning curves from the run folders `fplc train` writes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("torch")
pytest.importorskip("gymnasium")

from fplc.plotting import PlotError, read_run, smooth  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PNG = b"\x89PNG\r\n\x1a\n"


def fplc(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fplc", *args], cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    result = fplc("train", "specs/pendulum.fpl", "--env", "Pendulum-v1", "--steps", "600", "--eval-every", "300",
                  "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    (run,) = out.iterdir()
    return run


def test_read_run_splits_train_and_eval_rows(run_dir):
    run = read_run(run_dir)
    assert run.leaves == ("angle", "actuation")
    assert list(run.train["step"]) == [200.0, 400.0, 600.0]  # Pendulum episodes are 200 steps
    assert list(run.eval["step"]) == [300.0, 600.0]
    assert np.all((run.eval["eval/utility"] >= 0) & (run.eval["eval/utility"] <= 1))
    assert np.all(np.isfinite(run.train["episode/return"]))
    assert run.label == "pendulum Pendulum-v1 seed 0"


def test_plot_command_writes_a_png(run_dir, tmp_path):
    out = tmp_path / "curves.png"
    result = fplc("plot", str(run_dir), str(run_dir / "metrics.csv"), "-o", str(out), "--dpi", "50")
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == PNG
    assert f"wrote {out}" in result.stdout
    assert "3 episodes, 2 evaluations" in result.stdout


def test_plot_explains_what_it_cannot_plot(tmp_path):
    result = fplc("plot", str(tmp_path), "-o", str(tmp_path / "x.png"))
    assert result.returncode == 2 and "no metrics.csv" in result.stderr and "Traceback" not in result.stderr
    result = fplc("plot", str(tmp_path / "missing"), "-o", str(tmp_path / "x.png"))
    assert result.returncode == 2 and "no such run" in result.stderr
    (tmp_path / "metrics.csv").write_text("a,b\n1,2\n")
    with pytest.raises(PlotError, match="not a metrics file"):
        read_run(tmp_path)


def test_smooth_is_a_trailing_mean_that_skips_missing_values():
    values = np.array([1.0, 3.0, np.nan, 5.0])
    np.testing.assert_allclose(smooth(values, 2), [1.0, 2.0, 3.0, 5.0])
    np.testing.assert_array_equal(smooth(values, 1), values)
