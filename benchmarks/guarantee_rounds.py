"""What the further rounds of the fixpoint buy `guarantees(u)` where the plan is not exact (docs/bounds.md).

A non-exact plan (a leaf used both under ¬ and not, or reached twice) runs `fplc.bounds.plan.ROUNDS` rounds of
the propagation rules in the generated code, the siblings' ranges in round r the interval evaluation of their
subtrees over round r − 1's leaf bounds. For random specs (`bound_soundness.random_spec`, the generator of the
soundness benchmark) whose plan is not exact, this measures for R = 1 (the single round, as before) to
--max-rounds rounds, the rounds alone (the plan's table, `fplc.bounds.plan.TABLE_RESOLUTION`, turned off here;
benchmarks/guarantee_table.py measures it):

* the gain: of the gap between the one-round bound and `spec.bound(u)`'s, the fraction R rounds close (mean over
  the leaf bounds, lower and upper, with a one-round gap > 1e-6), at levels u = k/4 of each spec's MAX_UTILITY;
* soundness: the largest amount by which an R-round bound claims more than `spec.bound(u)` (must be ≤ 1e-10);
* the cost: CPU time to generate the numpy module, and per call of the compiled numpy `guarantees` on a
  batch of 256 levels, as a ratio to R = 1's.

    .venv/bin/python benchmarks/guarantee_rounds.py [--specs 300] [--seed 0] [--max-rounds 8]

writes benchmarks/results/guarantee_rounds.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fplc  # noqa: E402
import fplc.bounds.plan as plan_module  # noqa: E402
from bound_soundness import random_spec  # noqa: E402
from fplc.backends import compile_spec, generate_source  # noqa: E402
from fplc.bounds import guarantee_plan  # noqa: E402

RESULT = Path(__file__).resolve().parent / "results" / "guarantee_rounds.json"


def _cpu(fn, repeat: int) -> float:
    start = time.process_time()
    for _ in range(repeat):
        fn()
    return (time.process_time() - start) / repeat


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--specs", type=int, default=300, help="random specs drawn (only the non-exact are used)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-rounds", type=int, default=8)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rounds = list(range(1, args.max_rounds + 1))
    shipped, shipped_table = plan_module.ROUNDS, plan_module.TABLE_RESOLUTION
    plan_module.TABLE_RESOLUTION = 0
    closed = {r: [] for r in rounds}
    reached = {r: 0 for r in rounds}
    overclaim = {r: 0.0 for r in rounds}
    generate = {r: 0.0 for r in rounds}
    evaluate = {r: 0.0 for r in rounds}
    steps = {r: 0 for r in rounds}
    used, gaps = 0, 0
    batch = np.linspace(0.0, 1.0, 256)
    for _ in range(args.specs):
        text = random_spec(rng)
        spec = fplc.loads(text)
        plan_module.ROUNDS = 1
        first = guarantee_plan(spec)
        if first.exact or first.max_utility <= 0.0:
            continue
        levels = [first.max_utility * k / 4 for k in (1, 2, 3)]
        truth = [spec.bound(u) for u in levels]
        if not any(t.feasible for t in truth):
            continue
        used += 1
        results = {}
        for r in rounds:
            plan_module.ROUNDS = r
            fresh = fplc.loads(text)
            steps[r] += len(guarantee_plan(fresh).steps)
            generate[r] += _cpu(lambda: generate_source(fresh, "numpy"), 1)
            compiled = compile_spec(fresh, "numpy")
            evaluate[r] += _cpu(lambda: compiled.guarantees(batch), 20)
            results[r] = compiled.guarantees(np.array(levels))
        for k, t in enumerate(truth):
            if not t.feasible:
                continue
            for i, leaf in enumerate(spec.leaves):
                b = t.leaves[leaf]
                for side, want in (("min", b.min), ("max", b.max)):
                    sign = 1.0 if side == "min" else -1.0
                    one = results[1][side][k, i]
                    gap = sign * (want - one)
                    for r in rounds:
                        got = results[r][side][k, i]
                        overclaim[r] = max(overclaim[r], float(sign * (got - want)))
                    if gap <= 1e-6:
                        continue
                    gaps += 1
                    for r in rounds:
                        got = results[r][side][k, i]
                        closed[r].append(float(sign * (got - one) / gap))
                        reached[r] += int(sign * (want - got) <= 1e-6)
    plan_module.ROUNDS, plan_module.TABLE_RESOLUTION = shipped, shipped_table
    if not used:
        sys.exit("no spec with a non-exact plan was drawn")
    table = []
    print(f"{used} of {args.specs} random specs have a non-exact plan (and a feasible level); "
          f"{gaps} leaf bounds with a one-round gap > 1e-6 at u = MAX_UTILITY·k/4, k = 1, 2, 3")
    print(" R  gap closed (mean)  bounds at spec.bound  over-claim   steps  generate (ms, x R=1)  eval/call (ms, x R=1)")
    for r in rounds:
        row = dict(
            rounds=r,
            gap_closed_mean=statistics.mean(closed[r]) if closed[r] else None,
            gap_closed_median=statistics.median(closed[r]) if closed[r] else None,
            reached_spec_bound=reached[r],
            max_overclaim=overclaim[r],
            mean_steps=steps[r] / used,
            generate_ms_mean=generate[r] / used * 1e3,
            generate_ratio=generate[r] / generate[1],
            eval_ms_per_call_mean=evaluate[r] / used * 1e3,
            eval_ratio=evaluate[r] / evaluate[1],
        )
        table.append(row)
        print(f"{r:2d}  {row['gap_closed_mean'] or 0:17.3f}  {reached[r]:5d} of {gaps:<5d}      {overclaim[r]:9.1e}  "
              f"{row['mean_steps']:6.1f}  {row['generate_ms_mean']:8.2f} ({row['generate_ratio']:.2f}x)        "
              f"{row['eval_ms_per_call_mean']:7.3f} ({row['eval_ratio']:.2f}x)")
    RESULT.write_text(json.dumps(dict(
        command=f".venv/bin/python benchmarks/guarantee_rounds.py --specs {args.specs} --seed {args.seed} "
                f"--max-rounds {args.max_rounds}",
        specs_drawn=args.specs, non_exact_specs=used, leaf_bounds_with_gap=gaps, shipped_rounds=shipped,
        levels="MAX_UTILITY * k / 4, k = 1, 2, 3", eval_batch=len(batch), times="CPU seconds (time.process_time)",
        rounds=table), indent=2) + "\n")
    print(f"wrote {RESULT.relative_to(Path.cwd()) if RESULT.is_relative_to(Path.cwd()) else RESULT}")


if __name__ == "__main__":
    main()
