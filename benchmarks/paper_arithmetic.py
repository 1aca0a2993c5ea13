"""Recompute the paper's derived numbers from the numbers it reports (docs/paper-claims.md cites this output).

    .venv/bin/python benchmarks/paper_arithmetic.py

Checks that need no training: the percentage reductions of the sample-efficiency paragraph and the
overestimation paragraph, and the minimum-fulfillment example of the guarantees section (by the theorem's closed
form and by `fplc`'s bound analysis of the same spec).
"""

from __future__ import annotations


def reduction(ours: float, theirs: float) -> float:
    """Fraction of steps saved: 1 - ours/theirs (what the paper calls "x% faster" / "x% reduction")."""
    return 1.0 - ours / theirs


def min_fulfillment(n: int, p: float, y: float) -> float:
    """The paper's Theorem (minimum fulfillment bound): (n (y^p - 1) + 1)^(1/p), for p < 0."""
    return (n * (y**p - 1.0) + 1.0) ** (1.0 / p)


CLAIMS = [
    # (what, ours, theirs, the percentage the paper prints)
    ("LunarLander BPG 20k vs DDPG 128k", 20_000, 128_000, 84),
    ("LunarLander BPG 20k vs CrossQ 36k", 20_000, 36_000, 44),
    ("Hopper BPG 27.4k vs CrossQ 66.6k", 27_400, 66_600, 59),
    ("Hopper BPG 27.4k vs DDPG 154.4k", 27_400, 154_400, 82),
    ("Overestimation: mean abs(FQ - FV_obs) 0.627 -> 0.146 (alpha_FV 0.75)", 0.146, 0.627, 77),
]


def main() -> None:
    print("| claim | paper | recomputed reduction | speed-up factor |")
    print("|---|---|---|---|")
    for what, ours, theirs, printed in CLAIMS:
        r = reduction(ours, theirs)
        verdict = "consistent" if round(100 * r) == printed else "INCONSISTENT"
        print(f"| {what} | {printed}% | {100 * r:.1f}% ({verdict}) | {theirs / ours:.2f}x |")
    print(f"| Overestimation: 0.627 -> 0.138 (alpha_FV 2.0) | 'similar' | {100 * reduction(0.138, 0.627):.1f}% | "
          f"{0.627 / 0.138:.2f}x |")
    print()
    import fplc

    spec = fplc.loads("fulfillment a\nfulfillment b\nutility = a ∧^-2 b\n", name="guarantee-example")
    for y in (0.9, 0.5):
        closed = min_fulfillment(2, -2.0, y)
        analysed = spec.bound(y).leaves["a"].min
        print(f"n=2, p=-2, y={y}: closed form {closed:.4f}, fplc bound {analysed:.4f} (paper prints 0.38 for y=0.9)")


if __name__ == "__main__":
    main()
