"""The compile-speed benchmark's timer: per-call times from samples long enough for the CPU clock to be right."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _compile_speed():
    spec = importlib.util.spec_from_file_location("fplc_bench_compile_speed", ROOT / "benchmarks" / "compile_speed.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_best_reports_seconds_per_call_with_samples_of_many_calls(monkeypatch):
    # A virtual clock that only the timed functions advance: the counts and the times are exact, whatever else
    # the machine runs (busy loops on wall time failed here under load).
    bench = _compile_speed()
    now = [0.0]
    monkeypatch.setattr(bench, "MIN_SAMPLE_S", 0.02)
    monkeypatch.setattr(bench, "clock", lambda: now[0])
    calls = {"short": 0, "long": 0}

    def short():
        calls["short"] += 1
        now[0] += 0.001

    def long():
        calls["long"] += 1
        now[0] += 0.004

    times = bench.best({"short": short, "long": long}, repeats=2)
    # Both get the number of calls that fills a sample of the slowest, 0.02 s / 4 ms = 5 per sample; each counts
    # a warm-up and a probe call, then two samples.
    assert calls == {"short": 2 + 2 * 5, "long": 2 + 2 * 5}
    assert times["short"] == pytest.approx(0.001) and times["long"] == pytest.approx(0.004)  # per call, not per sample


def test_an_explicit_number_of_calls_is_kept():
    bench = _compile_speed()
    calls = []
    bench.best({"f": lambda: calls.append(1)}, repeats=3, number=7)
    assert len(calls) == 2 + 3 * 7
