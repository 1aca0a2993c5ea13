"""What making the guarantee table's constant tensors once per device (not on every call) saves the torch
`guarantees(u)` of a non-exact plan: the shipped `_g_table` against the one before commit 7b21601, which built
`torch.tensor(_G_LEVELS)`, `_G_MIN` and `_G_MAX` on each call, side by side in one process on the same module
(`docs/examples/both_ways.fpl`, whose plan carries a table), CPU time per call at batch sizes 1 and 256, one
torch thread: the median over --rounds rounds, each timing --calls calls of one then the other (alternating which
goes first), so that the machine's load falls on both alike. Both must return identical tensors.

    .venv/bin/python benchmarks/torch_table_constants.py [--calls 500] [--rounds 9]

writes benchmarks/results/torch_table_constants.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import types
from pathlib import Path

import torch

import fplc
from fplc.backends import generate_source

ROOT = Path(__file__).resolve().parent.parent
RESULT = ROOT / "benchmarks" / "results" / "torch_table_constants.json"
SPEC = ROOT / "docs" / "examples" / "both_ways.fpl"

# The torch `_g_table` before 7b21601: three tensors made from the module's tuples on every call.
PER_CALL = '''\
def _g_table(u, y):
    """The tabulated bounds (min, max) at the largest tabulated level ≤ u: (..., n) each."""
    c = torch.clamp(torch.as_tensor(u).detach().to(y.device, torch.float64), 0.0, MAX_UTILITY)
    levels = torch.tensor(_G_LEVELS, dtype=torch.float64, device=y.device)
    k = torch.searchsorted(levels, c.reshape(-1).contiguous(), right=True).reshape(c.shape)
    low = torch.tensor(_G_MIN, dtype=torch.float64, device=y.device)
    return low[k], torch.tensor(_G_MAX, dtype=torch.float64, device=y.device)[k]
'''


def _function(source: str, name: str) -> str:
    """The text of the top-level function `name` in a generated module: its `def` line and its indented body."""
    lines = source.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if line.startswith(f"def {name}(")), None)
    if start is None:
        return ""
    end = start + 1
    while end < len(lines) and (lines[end].startswith("    ") or not lines[end].strip()):
        end += 1
    while not lines[end - 1].strip():  # the blank lines after the body belong to the module
        end -= 1
    return "".join(lines[start:end])


def _module(source: str) -> types.ModuleType:
    module = types.ModuleType("fplc_bench_table")
    exec(compile(source, module.__name__, "exec"), module.__dict__)
    return module


def _cpu_per_call(fn, u, calls: int) -> float:
    fn(u)
    start = time.process_time()
    for _ in range(calls):
        fn(u)
    return (time.process_time() - start) / calls


def main(calls: int, rounds: int) -> dict:
    torch.set_num_threads(1)
    shipped = generate_source(fplc.load(SPEC), "torch")
    table = _function(shipped, "_g_table")
    if not table:
        raise SystemExit(f"{SPEC}: its torch module has no guarantee table; pick a spec whose plan is not exact")
    modules = {"per_call": _module(shipped.replace(table, PER_CALL.rstrip("\n") + "\n")), "cached": _module(shipped)}
    rows = []
    for batch in (1, 256):
        u = torch.rand(batch, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.9
        outputs = {name: m.guarantees(u) for name, m in modules.items()}
        identical = all(torch.equal(outputs["per_call"][k], outputs["cached"][k]) for k in outputs["cached"])
        times: dict[str, list[float]] = {name: [] for name in modules}
        for r in range(rounds):
            for name in (list(modules) if r % 2 == 0 else list(modules)[::-1]):
                times[name].append(_cpu_per_call(modules[name].guarantees, u, calls))
        seconds = {name: statistics.median(t) for name, t in times.items()}
        rows.append({"batch": batch, "us_per_call_per_call": seconds["per_call"] * 1e6,
                     "us_per_call_cached": seconds["cached"] * 1e6,
                     "ratio_cached_to_per_call": seconds["cached"] / seconds["per_call"], "identical": identical})
        print(f"batch {batch:3d}: per call {seconds['per_call'] * 1e6:.0f} µs, "
              f"cached {seconds['cached'] * 1e6:.0f} µs, ratio {seconds['cached'] / seconds['per_call']:.2f}, "
              f"identical {identical}")
    result = {"spec": str(SPEC.relative_to(ROOT)), "calls": calls, "rounds": rounds, "torch": torch.__version__,
              "rows": rows}
    RESULT.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=9)
    args = parser.parse_args()
    main(args.calls, args.rounds)
