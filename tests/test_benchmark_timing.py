"""The compile-speed benchmark's timer: per-call times from samples long enough for the CPU clock to be right."""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _compile_speed():
    spec = importlib.util.spec_from_file_location("fplc_bench_compile_speed", ROOT / "benchmarks" / "compile_speed.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def test_best_reports_seconds_per_call_with_samples_of_many_calls(monkeypatch):
    bench = _compile_speed()
    monkeypatch.setattr(bench, "MIN_SAMPLE_S", 0.02)
    monkeypatch.setattr(bench, "clock", time.perf_counter)  # the busy loops wait on wall time
    calls = {"short": 0, "long": 0}

    def short():
        calls["short"] += 1
        _busy(0.001)

    def long():
        calls["long"] += 1
        _busy(0.004)

    times = bench.best({"short": short, "long": long}, repeats=2)
    # Both get the number of calls that fills a sample of the slowest: 0.02 s / 4 ms = 5 per sample, fewer if
    # the probe call ran long on a loaded machine. Each counts a warm-up and a probe call, then two samples.
    assert calls["short"] == calls["long"]
    per_sample = (calls["short"] - 2) / 2
    assert per_sample == int(per_sample) and 1 <= per_sample <= 5
    assert 0.001 <= times["short"] < 0.003  # seconds per call, not per sample
    assert 0.004 <= times["long"] < 0.008


def test_an_explicit_number_of_calls_is_kept():
    bench = _compile_speed()
    calls = []
    bench.best({"f": lambda: calls.append(1)}, repeats=3, number=7)
    assert len(calls) == 2 + 3 * 7
