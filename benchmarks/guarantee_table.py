"""What the table buys `guarantees(u)` where the plan is not exact, and what it costs (docs/bounds.md).

A non-exact plan (a leaf used both under ¬ and not, or reached twice) runs `fplc.bounds.plan.ROUNDS` rounds of
the propagation rules in the generated code and, since issue #15 item 5, also carries a table: `spec.bound(y)`'s
own numbers at the levels `fplc.bounds.plan.table_levels` picks (multiples of 1/32 below MAX_UTILITY and
MAX_UTILITY, coarser for larger specs, none past `TABLE_WORK`), of which `guarantees(u)` takes the row at the
largest tabulated level ≤ u. For random specs (`bound_soundness.random_spec`, the generator of the soundness
benchmark) whose plan is not exact, this measures:

* the gain: of the gap between the rounds' bound (no table) and `spec.bound(u)`'s, the fraction the table closes
  (mean and median over the leaf bounds, lower and upper, with a gap > 1e-6), at --levels random levels u uniform
  in (0, MAX_UTILITY) per spec, and at the tabulated levels themselves (where it should close all of it);
* soundness: the largest amount by which a compiled bound claims more than `spec.bound(u)` (must be ≤ 1e-10);
* the cost: CPU time to generate the numpy module with and without the table (the table's analyses are nearly
  all of the difference), per spec, and per call of `guarantees` on a batch of 256 levels;
* `docs/examples/both_ways.fpl` at u = 0.5 (b) and the compile times of a small non-exact spec and of
  tests/test_limits.py's large one.

    .venv/bin/python benchmarks/guarantee_table.py [--specs 80] [--seed 0] [--levels 8]

writes benchmarks/results/guarantee_table.json.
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
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import fplc  # noqa: E402
import fplc.bounds.plan as plan_module  # noqa: E402
from bound_soundness import random_spec  # noqa: E402
from fplc.backends import compile_spec, generate_source  # noqa: E402
from fplc.bounds import guarantee_plan  # noqa: E402
from fplc.bounds.graph import FormulaGraph  # noqa: E402

RESULT = Path(__file__).resolve().parent / "results" / "guarantee_table.json"
ROOT = Path(__file__).resolve().parent.parent


def _cpu(fn, repeat: int = 1) -> float:
    start = time.process_time()
    for _ in range(repeat):
        fn()
    return (time.process_time() - start) / repeat


def _without_table(make):
    shipped = plan_module.TABLE_RESOLUTION
    plan_module.TABLE_RESOLUTION = 0
    try:
        return make()
    finally:
        plan_module.TABLE_RESOLUTION = shipped


def _generate_ms(text: str) -> tuple[float, float]:
    """CPU ms to generate the numpy module of `text` (parsed afresh), with the table
    and without it."""
    with_table = _cpu(lambda: generate_source(fplc.loads(text), "numpy"))
    without = _without_table(lambda: _cpu(lambda: generate_source(fplc.loads(text), "numpy")))
    return with_table * 1e3, without * 1e3


def _gaps(spec, levels, with_table, rounds_only, closed, reached, overclaim):
    """Adds, per leaf bound with a rounds-only gap > 1e-6, the fraction of it the table closes; returns the
    largest over-claim against spec.bound."""
    g, r = with_table.guarantees(np.array(levels)), rounds_only.guarantees(np.array(levels))
    for k, u in enumerate(levels):
        truth = spec.bound(float(u))
        if not truth.feasible:
            continue
        for i, leaf in enumerate(spec.leaves):
            b = truth.leaves[leaf]
            for side, want, sign in (("min", b.min, 1.0), ("max", b.max, -1.0)):
                got, old = g[side][k, i], r[side][k, i]
                overclaim = max(overclaim, float(sign * (got - want)))
                gap = sign * (want - old)
                if gap > 1e-6:
                    closed.append(float(sign * (got - old) / gap))
                    reached.append(bool(sign * (want - got) <= 1e-6))
    return overclaim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--specs", type=int, default=80, help="random specs drawn (only the non-exact are used)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--levels", type=int, default=8, help="random levels per spec")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    used = tabled = 0
    per_spec = []  # (nodes × leaves, tabulated levels, extra generation ms): what the cap rule weighs
    levels_per_table, gen_with, gen_without, eval_with, eval_without = [], [], [], [], []
    closed_random, reached_random, closed_grid, reached_grid = [], [], [], []
    overclaim = 0.0
    batch = np.linspace(0.0, 1.0, 256)
    for _ in range(args.specs):
        text = random_spec(rng)
        spec = fplc.loads(text)
        bare = _without_table(lambda: guarantee_plan(spec))  # cheap: no analysis yet
        if bare.exact or bare.max_utility <= 0.0:
            continue
        used += 1
        a, b = _generate_ms(text)
        plan = guarantee_plan(spec)  # analyses the table again
        gen_with.append(a)
        gen_without.append(b)
        with_table = compile_spec(spec, "numpy")
        rounds_only = _without_table(lambda: compile_spec(fplc.loads(text), "numpy"))
        eval_with.append(_cpu(lambda: with_table.guarantees(batch), 20) * 1e3)
        eval_without.append(_cpu(lambda: rounds_only.guarantees(batch), 20) * 1e3)
        levels_per_table.append(len(plan.table_levels))
        graph = FormulaGraph([spec.utility], len(spec.leaves))
        per_spec.append(dict(size=len(graph.nodes) * len(graph.leaf_node), levels=len(plan.table_levels),
                             generate_ms_extra=a - b))
        if not plan.table_levels:
            continue
        tabled += 1
        random_levels = sorted(rng.uniform(0.0, plan.max_utility, args.levels))
        overclaim = _gaps(spec, random_levels, with_table, rounds_only, closed_random, reached_random, overclaim)
        grid = [plan.table_levels[k] for k in sorted({0, len(plan.table_levels) // 2, len(plan.table_levels) - 2})
                if k >= 0]
        overclaim = _gaps(spec, grid, with_table, rounds_only, closed_grid, reached_grid, overclaim)
    if not used:
        sys.exit("no spec with a non-exact plan was drawn")

    both = fplc.load(ROOT / "docs/examples/both_ways.fpl")
    both_with, both_without = _generate_ms(both.source)  # first: later compiles reuse the plan's cached table
    b_table = float(compile_spec(both, "numpy").guarantees(np.array([0.5]))["min"][0, 1])
    b_rounds = float(_without_table(lambda: compile_spec(fplc.load(ROOT / "docs/examples/both_ways.fpl"),
                                                         "numpy")).guarantees(np.array([0.5]))["min"][0, 1])
    from test_limits import doubling_lets  # noqa: E402  (tests/test_limits.py's large non-exact spec)

    large = doubling_lets(60)
    large_with, large_without = _generate_ms(large)

    def summary(values):
        values = sorted(values)
        return dict(mean=statistics.mean(values), median=statistics.median(values),
                    p90=values[int(0.9 * (len(values) - 1))], max=values[-1]) if values else None

    extra = [a - b for a, b in zip(gen_with, gen_without)]
    out = dict(
        command=f".venv/bin/python benchmarks/guarantee_table.py --specs {args.specs} --seed {args.seed} "
                f"--levels {args.levels}",
        specs_drawn=args.specs, non_exact_specs=used, specs_with_table=tabled,
        table_resolution=plan_module.TABLE_RESOLUTION, table_work=plan_module.TABLE_WORK,
        table_min_resolution=plan_module.TABLE_MIN_RESOLUTION, rounds=plan_module.ROUNDS,
        tabulated_levels=summary(levels_per_table),
        random_levels=dict(levels_per_spec=args.levels, leaf_bounds_with_gap=len(closed_random),
                           gap_closed=summary(closed_random), reached_spec_bound=sum(reached_random)),
        grid_levels=dict(leaf_bounds_with_gap=len(closed_grid), gap_closed=summary(closed_grid),
                         reached_spec_bound=sum(reached_grid)),
        max_overclaim=overclaim,
        generate_ms_with_table=summary(gen_with), generate_ms_without_table=summary(gen_without),
        generate_ms_extra=summary(extra),
        generate_ratio_totals=sum(gen_with) / sum(gen_without),
        eval_ms_per_call_with_table=summary(eval_with), eval_ms_per_call_without_table=summary(eval_without),
        eval_batch=len(batch),
        both_ways=dict(u=0.5, leaf="b", with_table=b_table, rounds_only=b_rounds, spec_bound=both.bound(0.5)["b"].min,
                       generate_ms_with_table=both_with, generate_ms_without_table=both_without,
                       tabulated_levels=len(guarantee_plan(both).table_levels)),
        large_spec=dict(spec="tests/test_limits.py doubling_lets(60)", generate_ms_with_table=large_with,
                        generate_ms_without_table=large_without,
                        tabulated_levels=len(guarantee_plan(fplc.loads(large)).table_levels)),
        times="CPU milliseconds (time.process_time) on the shared, loaded machine",
        per_spec=per_spec,
    )
    print(json.dumps({k: v for k, v in out.items() if k != "per_spec"}, indent=2))
    RESULT.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULT.relative_to(Path.cwd()) if RESULT.is_relative_to(Path.cwd()) else RESULT}")


if __name__ == "__main__":
    main()
