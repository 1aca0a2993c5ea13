"""Which kind of CPU the suite runs on, as far as float32 rounding goes.

The same code and seed give other float32 results on another kind of CPU: torch dispatches its kernels by
instruction set (`torch.backends.cpu.get_cpu_capability()`) and MKL picks its GEMM code per processor, so sums run
in another order. Some tests compare with runs stored on disk, made on the CPU kind of the sessions that recorded
them (its model was not written down), and some check that two code paths round alike, which is so on that kind
and not on every other (on an AVX2-only AMD EPYC, ATen's batched product of a batch of one sums small matrices in
another order than its GEMM: 6e-8 on the weights after 6 BPG updates).

`on_the_recording_kind()` tells the two apart by the one observable that settles it: whether this machine
reproduces `tests/data/bpg_reference.npz`, BPG's weights after a 600-step run recorded on that kind with the
trainer before the learner interface (tests/data/make_bpg_reference.py). A test whose expectation holds only
there states so and checks the weaker, machine-independent property elsewhere.
"""

from __future__ import annotations

import csv
import functools
import importlib.util
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).with_name("data")
SPEC = ROOT / "specs" / "pendulum.fpl"
FIRST_REFERENCE = DATA / "bpg_reference.npz"  # recorded on the recording kind
REFERENCES = sorted(DATA.glob("bpg_reference*.npz"))  # one per CPU kind


def generator():
    """tests/data/make_bpg_reference.py as a module: the settings the references were made with, written once."""
    spec = importlib.util.spec_from_file_location("make_bpg_reference", DATA / "make_bpg_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@functools.cache
def bpg_reference_run() -> tuple[tuple[np.ndarray, ...], tuple[dict[str, str], ...]]:
    """Today's `--algo bpg` on the references' settings: its 20 weight tensors and its metrics.csv rows."""
    import fplc
    from fplc.runtime import train as training
    from fplc.runtime.bpg import BPGConfig

    made = generator()
    with tempfile.TemporaryDirectory() as tmp:
        options = training.RunOptions(spec_path=str(SPEC), env_id="Pendulum-v1", steps=made.STEPS, seed=made.SEED,
                                      out=tmp, eval_every=made.EVAL_EVERY)
        trainer = training.start(options, fplc.load(SPEC), BPGConfig(**made.SMALL))
        assert trainer.run() == "done"
        params = tuple(p.detach().numpy().copy() for p in trainer.learner.parameters())
        with open(trainer.run_dir / "metrics.csv", newline="") as f:
            rows = tuple(csv.DictReader(f))
    return params, rows


def reproduces(path: Path) -> bool:
    """Whether today's run equals the reference at `path` bit for bit: weights and metrics rows."""
    reference = np.load(path)
    params, rows = bpg_reference_run()
    table = np.array([[row[c] for c in reference["columns"]] for row in rows])
    return (len(params) == 20 and all(np.array_equal(p, reference[f"w{i}"]) for i, p in enumerate(params))
            and np.array_equal(table, reference["rows"]))


@functools.cache
def on_the_recording_kind() -> bool:
    """Whether this machine rounds as the one that recorded the stored runs (see the module docstring)."""
    return reproduces(FIRST_REFERENCE)
