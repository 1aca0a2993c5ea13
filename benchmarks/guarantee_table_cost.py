"""What a tabulated inverse would cost and gain for `guarantees(u)` where the plan is not exact (docs/bounds.md).

The idea (issue #15, item 5): where the compiled plan is only the propagation rules' first round (a leaf used
both under ¬ and not, or reached twice), run the full analysis `spec.bound(y_k)` at K levels when the module is
generated, and let `guarantees(u)` take, per leaf, the stronger of the plan's bound at u and the table's at the
largest level y_k ≤ u (sound: utility ≥ u implies utility ≥ y_k).

For random specs (`bound_soundness.random_spec`, the same generator as the soundness benchmark) whose plan is not
exact, this measures side by side, in CPU seconds: generating the numpy module today (the baseline), and the K
analyses the table needs. The gain: at levels between the grid points, how much of the gap between the plan's
lower bound and `spec.bound(u)`'s the table closes (the fraction, averaged over leaves with a gap).

    .venv/bin/python benchmarks/guarantee_table_cost.py [--specs 200] [--levels 16] [--seed 0]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fplc  # noqa: E402
from bound_soundness import random_spec  # noqa: E402
from fplc.backends import generate_source  # noqa: E402
from fplc.bounds import guarantee_plan  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--specs", type=int, default=200, help="random specs drawn (only the non-exact are timed)")
    parser.add_argument("--levels", type=int, default=16, help="levels K of the table")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    generate, table, closed = [], [], []
    for _ in range(args.specs):
        spec = fplc.loads(random_spec(rng))
        plan = guarantee_plan(spec)
        if plan.exact or plan.max_utility <= 0.0:
            continue
        start = time.process_time()
        generate_source(spec, "numpy")
        generate.append(time.process_time() - start)
        grid = [plan.max_utility * k / args.levels for k in range(1, args.levels + 1)]
        start = time.process_time()
        rows = [spec.bound(y) for y in grid]
        table.append(time.process_time() - start)
        compiled = spec.compile("numpy")
        for k in range(1, args.levels, max(1, args.levels // 4)):  # midway between grid levels k-1 and k
            u = (grid[k - 1] + grid[k]) / 2
            exact = spec.bound(u)
            if not exact.feasible:
                continue
            at_plan = compiled.guarantees(np.float64(u))["min"]
            for i, leaf in enumerate(spec.leaves):
                gap = exact.leaves[leaf].min - at_plan[i]
                if gap > 1e-6:
                    tabled = rows[k - 1].leaves[leaf].min if rows[k - 1].feasible else at_plan[i]
                    closed.append((max(at_plan[i], tabled) - at_plan[i]) / gap)
    if not generate:
        sys.exit("no spec with a non-exact plan was drawn")
    n = len(generate)
    print(f"{n} of {args.specs} random specs have a non-exact plan; table of K = {args.levels} levels")
    print(f"generate the numpy module (baseline): median {statistics.median(generate) * 1e3:.1f} ms, "
          f"total {sum(generate):.2f} CPU-s")
    print(f"the table's K analyses:               median {statistics.median(table) * 1e3:.1f} ms, "
          f"p90 {sorted(table)[int(0.9 * n)] * 1e3:.1f} ms, max {max(table) * 1e3:.1f} ms, total {sum(table):.2f} CPU-s")
    print(f"ratio table / baseline (totals): {sum(table) / sum(generate):.1f}x")
    if closed:
        print(f"gap closed midway between grid levels: mean {statistics.mean(closed):.2f}, median "
              f"{statistics.median(closed):.2f} over {len(closed)} leaf bounds with a gap > 1e-6")


if __name__ == "__main__":
    main()
