"""Writes tests/data/bpg_reference.npz: BPG's weights and metrics rows after a short Pendulum run.

Generated once at the commit before the learner interface (fa08eaa's trainer), on the project's CPU machine:

    OMP_NUM_THREADS=1 .venv/bin/python tests/data/make_bpg_reference.py

`tests/test_learner_interface.py` checks that today's `--algo bpg` reproduces those weights bit for bit (the
issue's "BPG's numbers unchanged"). Bit-identity holds for the same torch build and CPU kind (float32 kernels
may differ across instruction sets); regenerate only when a change of BPG's numbers is intended.
"""

import csv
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
STEPS, EVAL_EVERY = 600, 200

if __name__ == "__main__":
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        options = training.RunOptions(spec_path=str(ROOT / "specs/pendulum.fpl"), env_id="Pendulum-v1",
                                      steps=STEPS, seed=3, out=tmp, eval_every=EVAL_EVERY)
        trainer = training.start(options, fplc.load(ROOT / "specs/pendulum.fpl"), BPGConfig(**SMALL))
        trainer.run()
        weights = {f"w{i}": p.detach().numpy().copy() for i, p in enumerate(trainer.agent.parameters())}
        with open(trainer.run_dir / "metrics.csv", newline="") as f:
            table = [row for row in csv.DictReader(f)]
    keep = ["phase", "step", "episode/return", "loss/critic", "utility", "eval/return", "eval/utility"]
    rows = np.array([[row[k] for k in keep] for row in table])
    np.savez(Path(__file__).with_name("bpg_reference.npz"), columns=np.array(keep), rows=rows, **weights)
    print(f"{len(weights)} tensors, {len(rows)} rows")
