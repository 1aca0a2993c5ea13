"""Writes tests/data/bpg_reference.npz: BPG's weights and metrics rows after a short Pendulum run.

Generated with the trainer of the commit before the learner interface (fa08eaa), once per CPU kind. The script
is newer than that commit, so copy it into a worktree of it (fplc/runtime and fplc/grammar are links there):

    git worktree add --detach /tmp/ref fa08eaa && cd /tmp/ref && mkdir -p tests/data
    ln -s ../runtime fplc/runtime && ln -s ../grammar fplc/grammar
    cp <repo>/tests/data/make_bpg_reference.py tests/data/
    OMP_NUM_THREADS=1 PYTHONPATH=/tmp/ref <repo>/.venv/bin/python tests/data/make_bpg_reference.py bpg_reference_K.npz

and copy the file into <repo>/tests/data/. `tests/test_learner_interface.py` checks that today's `--algo bpg`
reproduces one of the stored references bit for bit (the issue's "BPG's numbers unchanged"). Bit-identity holds
for the same torch build and CPU kind only: float32 kernels differ across instruction sets (torch's ATen dispatch
by capability, MKL), so one seed gives other weights on another kind. bpg_reference.npz is from the machine kind
of the sessions that wrote the interface; bpg_reference_avx2_epyc.npz from an AVX2-only AMD EPYC (torch
capability AVX2), made this way on 2026-12-17. Add a reference for a new CPU kind only from fa08eaa's trainer.
"""

import csv
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

import fplc
from fplc.runtime import train as training
from fplc.runtime.bpg import BPGConfig

ROOT = Path(__file__).resolve().parents[2]
SMALL = dict(learning_starts=100, batch_size=32, actor_hidden=(16,), critic_hidden=(32, 32), eval_episodes=2,
             polyak=0.9)
STEPS, EVAL_EVERY, SEED = 600, 200, 3  # tests/cpu_kind.py reruns these settings

if __name__ == "__main__":
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        options = training.RunOptions(spec_path=str(ROOT / "specs/pendulum.fpl"), env_id="Pendulum-v1",
                                      steps=STEPS, seed=SEED, out=tmp, eval_every=EVAL_EVERY)
        trainer = training.start(options, fplc.load(ROOT / "specs/pendulum.fpl"), BPGConfig(**SMALL))
        trainer.run()
        weights = {f"w{i}": p.detach().numpy().copy() for i, p in enumerate(trainer.agent.parameters())}
        with open(trainer.run_dir / "metrics.csv", newline="") as f:
            table = [row for row in csv.DictReader(f)]
    keep = ["phase", "step", "episode/return", "loss/critic", "utility", "eval/return", "eval/utility"]
    rows = np.array([[row[k] for k in keep] for row in table])
    name = sys.argv[1] if len(sys.argv) > 1 else "bpg_reference.npz"
    np.savez(Path(__file__).with_name(name), columns=np.array(keep), rows=rows, **weights)
    print(f"{len(weights)} tensors, {len(rows)} rows")
