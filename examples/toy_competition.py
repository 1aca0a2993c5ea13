"""The paper's "Toy Example": two fulfillments that compete for one resource, and how each operator resolves it.

    .venv/bin/python examples/toy_competition.py                       # writes examples/output/toy_competition.png
    .venv/bin/python examples/toy_competition.py -o /tmp/toy.png --alpha 0.5 --delta 0.25 --steps 800

Two base values b0, b1 in [0, 1] each hurt the other's fulfillment (α is the strength of the competition):

    f0 = b0 (1 − α b1)        f1 = b1 (1 − α b0)

and b is found by plain gradient ascent on u(f0, f1), the gradient flowing through the spec's *compiled* torch
utility (`spec.compile("torch").utility`). b is parametrised as b = sigmoid(θ) and the ascent is on θ, so b stays
inside (0, 1) without clipping (a clipped b would stop dead on the boundary). f0 starts slightly ahead of f1.

    conjunction   f0 ∧^p f1         both are needed: the ascent converges to a compromise, f0 ≈ f1
    disjunction   f0 ∨^p f1         either suffices: the initially larger f0 wins, f1 is given up
    offset        [f0]_δ ∧^p f1     f0 already counts δ/(1+δ) at zero, so f1 is served first; once f1 has caught
                                    up with the offset f0, both grow
    linear        M_1(f0, f1)       the arithmetic mean, the usual weighted sum. It is NOT an FPL formula: a power
                                    mean with p > 0 is rejected by the checker (FPL100), so it is computed here
                                    explicitly in torch. Under competition it behaves like the disjunction.

The figure has one column per utility: the fulfillments over the ascent (top) and the path in the (f0, f1) plane
over the utility's contours (bottom). Needs torch and matplotlib (`pip install -e '.[rl]'`).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import fplc

DEFAULT_OUTPUT = Path(__file__).resolve().parent / "output" / "toy_competition.png"


@dataclass(frozen=True)
class Settings:
    alpha: float = 0.5  # competition strength α; at 0.5 the conjunction's compromise f0 = f1 = 0.5 is interior
    b0: float = 0.10  # initial base values: f0 starts slightly ahead of f1
    b1: float = 0.05
    p: float = 0.0  # the power-mean parameter of ∧ and ∨ (p ≤ 0)
    delta: float = 0.25  # the priority offset δ of [f0]_δ
    lr: float = 0.5  # gradient-ascent step on θ = logit(b)
    steps: int = 800


def specs(settings: Settings) -> dict[str, str]:
    """The FPL source of each utility (the linear one has none: it is not FPL)."""
    p = "-inf" if math.isinf(settings.p) else f"{settings.p:g}"
    head = "fulfillment f0, f1\n"
    return {
        "conjunction": head + f"utility = f0 ∧^{p} f1\n",
        "disjunction": head + f"utility = f0 ∨^{p} f1\n",
        "offset": head + f"utility = [f0]_{settings.delta:g} ∧^{p} f1\n",
    }


def utilities(settings: Settings) -> dict[str, tuple[str, Callable]]:
    """Label and torch utility (F of shape (..., 2) -> (...)) of each of the four compositions."""
    out = {}
    for name, source in specs(settings).items():
        spec = fplc.loads(source, name=f"{name}.fpl")
        label = source.splitlines()[-1].removeprefix("utility = ")
        out[name] = (label, spec.compile("torch").utility)
    # M_1, the arithmetic mean: fplc rejects ∧^1 (a positive p is an optimistic OR, FPL100), so it is written here.
    out["linear"] = ("M_1(f0, f1)  (not FPL)", lambda F: F.mean(dim=-1))
    return out


def fulfillments(b, alpha: float):
    """The competing fulfillments (..., 2) of base values b (..., 2); works for torch tensors and numpy arrays."""
    b0, b1 = b[..., 0], b[..., 1]
    f0 = b0 * (1 - alpha * b1)
    f1 = b1 * (1 - alpha * b0)
    stack = np.stack if isinstance(b, np.ndarray) else _torch().stack
    return stack([f0, f1], -1)


def _torch():
    import torch

    return torch


def ascend(utility: Callable, settings: Settings) -> np.ndarray:
    """Gradient ascent on θ (b = sigmoid θ); returns the fulfillments at every step, shape (steps + 1, 2)."""
    torch = _torch()
    theta = torch.logit(torch.tensor([settings.b0, settings.b1], dtype=torch.float64)).requires_grad_()
    path = []
    for _ in range(settings.steps):
        F = fulfillments(torch.sigmoid(theta), settings.alpha)
        path.append(F.detach().numpy().copy())
        (gradient,) = torch.autograd.grad(utility(F), theta)
        with torch.no_grad():
            theta += settings.lr * gradient
    path.append(fulfillments(torch.sigmoid(theta), settings.alpha).detach().numpy())
    return np.array(path)


def run(settings: Settings = Settings()) -> dict[str, np.ndarray]:
    """The trajectory of each composition, by name (conjunction, disjunction, offset, linear)."""
    torch = _torch()
    torch.set_num_threads(1)
    return {name: ascend(utility, settings) for name, (_, utility) in utilities(settings).items()}


def _shown(path: Path) -> str:
    """`path` relative to the working directory when it lies below it (no machine's absolute path in the output)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def plot(paths: dict[str, np.ndarray], settings: Settings, output: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    torch = _torch()
    labels = {name: label for name, (label, _) in utilities(settings).items()}
    fig, axes = plt.subplots(2, len(paths), figsize=(4 * len(paths), 7.2), constrained_layout=True)
    grid = np.linspace(0.0, 1.0, 101)
    G0, G1 = np.meshgrid(grid, grid)
    # The fulfillments the competition can reach at all: the image of [0, 1]² under b -> f.
    b = np.stack(np.meshgrid(grid, grid), -1).reshape(-1, 2)
    reachable = fulfillments(b, settings.alpha)
    _, util_fns = zip(*utilities(settings).values())
    for column, ((name, path), utility) in enumerate(zip(paths.items(), util_fns)):
        top, bottom = axes[0, column], axes[1, column]
        top.plot(path[:, 0], label="f0", color="tab:blue")
        top.plot(path[:, 1], label="f1", color="tab:orange")
        top.set(title=labels[name], xlabel="ascent step", ylim=(-0.02, 1.02))
        top.legend(loc="best")
        with torch.no_grad():
            U = utility(torch.tensor(np.stack([G0, G1], -1))).numpy()
        bottom.scatter(reachable[:, 0], reachable[:, 1], s=0.2, color="tab:green", alpha=0.12, rasterized=True)
        lines = bottom.contour(G0, G1, U, levels=np.linspace(0.1, 0.9, 9), cmap="Blues", linewidths=0.8)
        bottom.clabel(lines, fontsize=7, fmt="%.1f")
        bottom.plot(path[:, 0], path[:, 1], color="tab:red")
        bottom.plot(*path[0], "o", color="tab:red", label="start")
        bottom.plot(*path[-1], "*", color="black", markersize=12, label="end")
        bottom.set(xlabel="f0", ylabel="f1", xlim=(0, 1), ylim=(0, 1), aspect="equal")
        bottom.legend(loc="upper right")
    axes[0, 0].set_ylabel("fulfillment")
    fig.suptitle(f"Competing fulfillments f0 = b0(1 − αb1), f1 = b1(1 − αb0), α = {settings.alpha:g}; "
                 f"gradient ascent on b = sigmoid(θ); "
                 f"bottom: utility contours, reachable (f0, f1) in green")
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=DEFAULT_OUTPUT, help="PNG to write")
    defaults = Settings()
    for field in ("alpha", "b0", "b1", "p", "delta", "lr"):
        parser.add_argument(f"--{field}", type=float, default=getattr(defaults, field))
    parser.add_argument("--steps", type=int, default=defaults.steps)
    args = parser.parse_args(argv)
    settings = Settings(**{k: v for k, v in vars(args).items() if k != "output"})
    try:
        paths = run(settings)
    except fplc.SpecError as error:  # e.g. --p 1 or --delta 2: the checker explains why
        parser.error(str(error))
    for name, path in paths.items():
        print(f"{name:12s} f0 {path[0, 0]:.3f} -> {path[-1, 0]:.3f}   f1 {path[0, 1]:.3f} -> {path[-1, 1]:.3f}")
    plot(paths, settings, args.output)
    print(f"wrote {_shown(args.output)}")


if __name__ == "__main__":
    main()
