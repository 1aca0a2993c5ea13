"""How fast compiled specs are, against hand-written vectorised code of the same formula in the same library.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/compile_speed.py            # writes results/compile_speed.json
    .venv/bin/python benchmarks/compile_speed.py --batch 100000 --repeats 3   # a quick look

Two utilities, each on a (batch × n) float32 array of fulfillments in [0, 1] (with exact 0s and 1s mixed in, as
critics clamp): the utility of specs/lunar_lander.fpl (n = 5; its hand-written form is below, written the way
one would without fplc) and a 32-leaf random spec (a seeded random formula; its "hand-written" form is printed
from the same tree as the plain formula with the library's operators: powers, products, minimum, 1 − x, with
none of fplc's clamping, scaling or gradient rules). For each backend the script times the compiled
`utility(F)` and the hand-written expression, forward and (torch, jax) forward+backward of the summed
utility, and prints the ratio compiled / hand-written. numpy and torch run eagerly; JAX runs both under
`jax.jit`. It also times numpy calls on a batch of one (per-call overhead).

Every library is pinned to one thread (OMP_NUM_THREADS, torch.set_num_threads, XLA's flags) so that the
numbers compare code, not thread scheduling; each timing is the best of `--repeats` runs, with compiled and
hand-written runs interleaved so that load on a shared machine affects both alike.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import fplc  # noqa: E402


# ---------------------------------------------------------------------------------------------- the hand-written forms
def lunar_lander_numpy(F):
    near, very_near, legs, touched, fuel = F[:, 0], F[:, 1], F[:, 2], F[:, 3], F[:, 4]
    terms = [near, (very_near + 0.1) / 1.1, (legs + 0.1) / 1.1, (touched + 0.1) / 1.1, (fuel + 0.5) / 1.5]
    return 1.0 / (sum(1.0 / t for t in terms) / 5.0)


def lunar_lander_torch(F):
    near, very_near, legs, touched, fuel = F.unbind(-1)
    terms = [near, (very_near + 0.1) / 1.1, (legs + 0.1) / 1.1, (touched + 0.1) / 1.1, (fuel + 0.5) / 1.5]
    return 1.0 / (sum(1.0 / t for t in terms) / 5.0)


lunar_lander_jax = lunar_lander_numpy  # the same expression, on jax.numpy arrays


# ---------------------------------------------------------------------------------------------- the random spec
class Tree:
    """A random formula, printable as FPL and as the plain expression in a library (`{lib}` is np/torch/jnp)."""

    def __init__(self, rng: random.Random, leaves: list[int], depth: int = 0):
        self.rng = rng
        self.kind, self.children, self.leaf = "leaf", [], None
        if len(leaves) == 1:
            self.leaf = leaves[0]
            self.kind = rng.choice(["leaf", "leaf", "offset", "emphasis", "not"])
            self.param = {"offset": rng.choice([0.1, 0.5, -0.3]), "emphasis": rng.choice([2.0, 0.5])}.get(self.kind)
            return
        self.kind = rng.choice(["and", "and", "or"])
        self.param = rng.choice([0.0, -1.0, -2.0, -0.5, -math.inf])
        parts = rng.randint(2, min(4, len(leaves)))
        cuts = sorted(rng.sample(range(1, len(leaves)), parts - 1))
        self.children = [Tree(rng, leaves[a:b], depth + 1) for a, b in zip([0] + cuts, cuts + [len(leaves)])]

    def fpl(self) -> str:
        if self.kind == "leaf":
            return f"f{self.leaf}"
        if self.kind == "offset":
            return f"[f{self.leaf}]_{self.param}"
        if self.kind == "emphasis":
            return f"f{self.leaf}^{self.param}"
        if self.kind == "not":
            return f"¬f{self.leaf}"
        p = "-inf" if self.param == -math.inf else f"{self.param}"
        symbol = "∧" if self.kind == "and" else "∨"
        return f"{symbol}^{p}(" + ", ".join(c.fpl() for c in self.children) + ")"

    def plain(self, lib: str) -> str:
        if self.kind == "leaf":
            return f"x[{self.leaf}]"
        if self.kind == "offset":
            d = self.param
            return (f"(x[{self.leaf}] + {d}) / {1 + d}" if d > 0
                    else f"{lib}.minimum(x[{self.leaf}] / {1 + d}, 1.0)")
        if self.kind == "emphasis":
            return f"x[{self.leaf}] ** {self.param}"
        if self.kind == "not":
            return f"(1.0 - x[{self.leaf}])"
        parts = [c.plain(lib) for c in self.children]
        if self.kind == "or":
            parts = [f"(1.0 - {part})" for part in parts]
        n, p = len(parts), self.param
        if p == -math.inf:
            mean = parts[0]
            for part in parts[1:]:
                mean = f"{lib}.minimum({mean}, {part})"
        elif p == 0:
            mean = "(" + " * ".join(f"({part})" for part in parts) + f") ** {1 / n}"
        else:
            mean = "((" + " + ".join(f"({part}) ** {p}" for part in parts) + f") / {n}) ** {1 / p}"
        return f"(1.0 - {mean})" if self.kind == "or" else f"({mean})"


def random_spec(leaves: int = 32, seed: int = 7):
    tree = Tree(random.Random(seed), list(range(leaves)))
    text = f"fulfillment {', '.join(f'f{i}' for i in range(leaves))}\nutility = {tree.fpl()}\n"
    functions = {}
    for lib, split in [("np", "np.moveaxis(F, -1, 0)"), ("torch", "F.unbind(-1)"), ("jnp", "jnp.moveaxis(F, -1, 0)")]:
        functions[lib] = f"def hand_written(F):\n    x = {split}\n    return {tree.plain(lib)}\n"
    return text, functions


def build(source: str, **names):
    namespace = dict(names)
    exec(source, namespace)
    return namespace["hand_written"]


# ---------------------------------------------------------------------------------------------- timing
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = CLOCKS["cpu"]


# Each timed sample spans at least this much time. The CPU clock counts other threads' time (XLA runs a JAX call on
# its own thread pool) only as the kernel's scheduler ticks account it, so a sample of one 1 ms JAX call can read
# 0.1 ms; over many ticks the undercount is a few per cent at most.
MIN_SAMPLE_S = 0.1


def best(functions: dict, repeats: int, number: int | None = None) -> dict:
    """Best-of-`repeats` seconds per call of each function, runs interleaved across the functions.

    The clock is the process's CPU time by default: every library runs on one thread here, so CPU time is the
    work done, and it does not count the time the scheduler gives to other jobs on a shared machine (wall time
    on a loaded 2-core VM moved single numbers by ±20 %). `--clock wall` measures elapsed time instead.
    `number` calls make one sample; by default as many as fill MIN_SAMPLE_S of the slowest function."""
    times = {name: math.inf for name in functions}
    slowest = 0.0
    for f in functions.values():  # warm up (and compile, for jit), then time one call, on the samples' clock
        f()
        start = clock()
        f()
        slowest = max(slowest, clock() - start)
    if number is None:
        number = max(1, math.ceil(MIN_SAMPLE_S / max(slowest, 1e-9)))
    for _ in range(repeats):
        for name, f in functions.items():
            start = clock()
            for _ in range(number):
                f()
            times[name] = min(times[name], (clock() - start) / number)
    return times


def data(batch: int, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    F = rng.uniform(0.0, 1.0, size=(batch, n)).astype(np.float32)
    F[rng.random(F.shape) < 0.01] = 0.0
    F[rng.random(F.shape) < 0.01] = 1.0
    return F


def check(compiled, plain, F, to_numpy) -> float:
    """The largest relative difference between compiled and hand-written on rows without zeros (a sanity check
    that both compute the same formula; at zeros the hand-written forms may produce inf or NaN)."""
    ok = ~(F == 0).any(axis=1)
    a, b = to_numpy(compiled)[ok], to_numpy(plain)[ok]
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-30)))


def run_numpy(cases, batch, repeats):
    rows = []
    for name, spec, plain in cases:
        compiled = spec.compile("numpy").utility
        F = data(batch, len(spec.leaves))
        with np.errstate(all="ignore"):
            difference = check(compiled(F), plain["np"](F), F, np.asarray)
            times = best({"compiled": lambda: compiled(F), "hand-written": lambda: plain["np"](F)}, repeats)
            one = F[0].copy()
            small = best({"compiled": lambda: compiled(one), "hand-written": lambda: plain["np"](one[None, :])},
                         repeats)
        rows.append(_row(name, "numpy", "forward", times, batch, difference))
        rows.append(_row(name, "numpy", "forward (batch 1)", small, 1, difference))
    return rows


def run_torch(cases, batch, repeats):
    import torch

    torch.set_num_threads(1)
    rows = []
    for name, spec, plain in cases:
        compiled = spec.compile("torch").utility
        F = torch.from_numpy(data(batch, len(spec.leaves)))
        hand = plain["torch"]
        difference = check(compiled(F), hand(F), F.numpy(), lambda t: t.detach().numpy())
        times = best({"compiled": lambda: compiled(F), "hand-written": lambda: hand(F)}, repeats)
        rows.append(_row(name, "torch", "forward", times, batch, difference))

        def backward(function):
            G = F.clone().requires_grad_(True)
            function(G).sum().backward()

        times = best({"compiled": lambda: backward(compiled), "hand-written": lambda: backward(hand)}, repeats)
        rows.append(_row(name, "torch", "forward+backward", times, batch, difference))

        # The trainer's case: the actor's utility of a batch of 100 critic outputs, forward and backward.
        small = torch.from_numpy(data(100, len(spec.leaves), seed=1))

        def small_backward(function):
            G = small.clone().requires_grad_(True)
            function(G).sum().backward()

        times = best({"compiled": lambda: small_backward(compiled), "hand-written": lambda: small_backward(hand)},
                     repeats)
        rows.append(_row(name, "torch", "forward+backward (batch 100)", times, 100, difference))
    return rows


def run_jax(cases, batch, repeats):
    import jax
    import jax.numpy as jnp

    rows = []
    for name, spec, plain in cases:
        compiled = spec.compile("jax").utility
        hand = plain["jnp"]
        F = jnp.asarray(data(batch, len(spec.leaves)))
        forward = {"compiled": jax.jit(compiled), "hand-written": jax.jit(hand)}
        difference = check(forward["compiled"](F), forward["hand-written"](F), np.asarray(F), np.asarray)
        times = best({k: (lambda f=f: f(F).block_until_ready()) for k, f in forward.items()}, repeats)
        rows.append(_row(name, "jax", "forward", times, batch, difference))
        gradient = {k: jax.jit(jax.grad(lambda g, f=f: f(g).sum())) for k, f in
                    {"compiled": compiled, "hand-written": hand}.items()}
        times = best({k: (lambda f=f: f(F).block_until_ready()) for k, f in gradient.items()}, repeats)
        rows.append(_row(name, "jax", "forward+backward", times, batch, difference))
    return rows


def _row(spec, backend, what, times, batch, difference):
    return {"spec": spec, "backend": backend, "measure": what, "batch": batch,
            "compiled_ms": times["compiled"] * 1e3, "hand_written_ms": times["hand-written"] * 1e3,
            "ratio": times["compiled"] / times["hand-written"], "max_relative_difference": difference}


def markdown(result: dict) -> str:
    """The results as the table in docs/performance.md."""
    lines = ["| spec | backend | measured | batch | compiled (ms) | hand-written (ms) | ratio |",
             "|---|---|---|---:|---:|---:|---:|"]
    def ms(value: float) -> str:
        return f"{value:,.0f}" if value >= 100 else f"{value:.3g}"

    for row in result["rows"]:
        lines.append(f"| {row['spec']} | {row['backend']} | {row['measure']} | {row['batch']:,} | "
                     f"{ms(row['compiled_ms'])} | {ms(row['hand_written_ms'])} | {row['ratio']:.2f} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- main
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default=str(ROOT / "specs" / "lunar_lander.fpl"))
    parser.add_argument("--batch", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--backends", nargs="+", default=["numpy", "torch", "jax"])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "compile_speed.json"))
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                        help="cpu: process CPU time (default; robust to other jobs on the machine); wall: elapsed")
    parser.add_argument("--table", metavar="JSON", help="Only print the markdown table of a results file.")
    args = parser.parse_args(argv)
    if args.table:
        print(markdown(json.loads(Path(args.table).read_text(encoding="utf-8"))))
        return

    global clock
    clock = CLOCKS[args.clock]
    lunar = fplc.load(args.spec)
    text, sources = random_spec()
    namespaces = {"np": {"np": np}}
    if "torch" in args.backends:
        import torch

        namespaces["torch"] = {"torch": torch}
    if "jax" in args.backends:
        import jax.numpy as jnp

        namespaces["jnp"] = {"jnp": jnp, "np": np}
    random32 = fplc.loads(text, name="random32")
    cases = [
        ("lunar_lander", lunar, {"np": lunar_lander_numpy, "torch": lunar_lander_torch, "jnp": lunar_lander_jax}),
        ("random32", random32, {lib: build(sources[lib], **names) for lib, names in namespaces.items()}),
    ]
    runners = {"numpy": run_numpy, "torch": run_torch, "jax": run_jax}
    rows = []
    for backend in args.backends:
        for row in runners[backend](cases, args.batch, args.repeats):
            rows.append(row)
            print(f"{row['spec']:>13}  {row['backend']:>5}  {row['measure']:<18} batch {row['batch']:>9,}  "
                  f"compiled {row['compiled_ms']:9.3f} ms  hand-written {row['hand_written_ms']:9.3f} ms  "
                  f"ratio {row['ratio']:5.2f}", flush=True)
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    for library in ("torch", "jax"):
        if library in sys.modules:
            versions[library] = sys.modules[library].__version__
    result = {
        "command": "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/compile_speed.py " + " ".join(argv or sys.argv[1:]),
        "clock": args.clock,
        "threads": {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"), "XLA_FLAGS": os.environ.get("XLA_FLAGS")},
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "load_average": os.getloadavg()},
        "versions": versions,
        "random32_spec": text,
        "rows": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
