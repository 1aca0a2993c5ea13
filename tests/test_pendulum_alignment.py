"""benchmarks/pendulum_alignment.py's pairing rule, on hand-made episodes (nothing here trains or steps an env)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("fplc_bench_alignment", ROOT / "benchmarks" / "pendulum_alignment.py")
alignment = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = alignment
_spec.loader.exec_module(alignment)


def episode(ret: float, u: float) -> dict:
    return {"return": ret, "s": {"utility": u, "discounted_utility": u}}


def test_pairs_are_counted_per_start_beyond_the_margin_and_ties_in_utility_are_left_out():
    rows = {
        "fast": [episode(-120.0, 0.70), episode(-130.0, 0.80), episode(-100.0, 0.50), episode(-1.0, 0.9)],
        "slow": [episode(-240.0, 0.75), episode(-135.0, 0.10), episode(-300.0, 0.40), episode(-50.0, 0.9)],
    }
    # start 0: higher return, lower utility (disagrees); start 1: returns 5 apart (a tie); start 2: agrees;
    # start 3: the utilities are equal (no order to agree with)
    assert alignment.concordance(rows, "s", "utility", margin=20.0) == (2, 1)
    # with no margin, start 1 counts (and agrees); pairs are per start, never across starts
    assert alignment.concordance(rows, "s", "utility", margin=0.0) == (3, 2)


def test_three_policies_give_three_pairs_per_start():
    rows = {name: [episode(ret, u)] for name, ret, u in (("a", -100.0, 0.9), ("b", -200.0, 0.8), ("c", -300.0, 0.95))}
    # (a, b) agrees; (a, c) and (b, c) disagree: c has the lowest return and the highest utility
    assert alignment.concordance(rows, "s", "utility", margin=20.0) == (3, 1)
