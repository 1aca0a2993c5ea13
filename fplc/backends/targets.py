"""The per-backend tables the shared code generator reads: one `Target` per array library.

A target is data: the library to import, the extra that installs it, the runtime file copied into generated
modules (`runtime_<name>.py`, which holds the numerically careful operations), and templates for the plain
element-wise and reduction operations. Everything else (which operation a node needs, constant folding,
naming, common subexpressions) lives once in `codegen.py`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

_HERE = Path(__file__).parent


@dataclass(frozen=True)
class Target:
    name: str
    library: str  # the module to import (`import <library>`)
    extra: str  # `pip install 'fplc[<extra>]'` installs it
    split: str  # the leaves of the clamped (..., n) array `{0}` as n arrays; "" to index each, by `leaf`
    functions: dict[str, str]  # real-expression function -> template over its arguments {0}, {1}, ...
    cap: str  # min({0}, 1), inline (a call per offset costs more than the operation at small batches)
    leaf: str = "F[..., {0}]"  # leaf {0} of F, when `split` is ""
    context: str = ""  # a `with` statement around every function body (numpy: silence IEEE warnings)
    # Evaluate formulas over a large batch in blocks of rows (`_by_blocks` in the runtime): each operation of an
    # eager library reads and writes whole arrays, and on blocks those stay in the cache (numpy: 2-2.5x faster
    # on a million rows; torch's runtime does it only without autograd). Not JAX: XLA fuses the loop itself.
    blocked: bool = False

    @property
    def runtime_path(self) -> Path:
        return _HERE / f"runtime_{self.name}.py"

    def runtime_source(self) -> str:
        return self.runtime_path.read_text(encoding="utf-8")


def _elementwise(prefix: str, **renames: str) -> dict[str, str]:
    names = {f: f for f in ("abs", "exp", "log", "sqrt", "tanh", "sin", "cos")}
    names.update(renames)
    table = {f: f"{prefix}.{name}({{0}})" for f, name in names.items()}
    table.update(min="_minimum({0}, {1})", max="_maximum({0}, {1})", clip="_minimum(_maximum({0}, {1}), {2})",
                 ramp="_ramp({0}, {1}, {2})", bump="_bump({0}, {1}, {2})")
    return table


NUMPY = Target(
    name="numpy",
    library="numpy",
    extra="",
    split="",  # np.moveaxis costs more than n views at small batches
    functions={
        **_elementwise("np"),
        "atan2": "np.arctan2({0}, {1})",
        "min/1": "np.min({0}, axis=-1)",
        "max/1": "np.max({0}, axis=-1)",
        "sum": "np.sum({0}, axis=-1)",
        "mean": "np.mean({0}, axis=-1)",
        "norm": "np.sqrt(np.sum({0} ** 2, axis=-1))",
    },
    cap="np.minimum({0}, 1.0)",
    context='np.errstate(all="ignore")',
    blocked=True,
)

TORCH = Target(
    name="torch",
    library="torch",
    extra="torch",
    split="{0}.unbind(-1)",  # one backward node for all leaves, where F[..., i] would make n
    cap="({0}).clamp(max=1.0)",
    blocked=True,
    functions={
        **_elementwise("torch"),
        "atan2": "_atan2({0}, {1})",
        "min/1": "torch.amin({0}, dim=-1)",
        "max/1": "torch.amax({0}, dim=-1)",
        "sum": "torch.sum({0}, dim=-1)",
        "mean": "torch.mean({0}, dim=-1)",
        "norm": "torch.sqrt(torch.sum({0} ** 2, dim=-1))",
    },
)

JAX = Target(
    name="jax",
    library="jax",
    extra="jax",
    split="",  # slices: with a transpose XLA would recompute whole means inside the gradient's copy
    # Each leaf is clamped where it is read (runtime_jax._unit): a clamp of all of F is materialised before the
    # gradient's loop, which cost more than the formula itself on the lunar lander.
    leaf="_unit(F[..., {0}])",
    cap="_cap1({0})",
    functions={
        **_elementwise("jnp"),
        "atan2": "jnp.arctan2({0}, {1})",
        "min/1": "jnp.min({0}, axis=-1)",
        "max/1": "jnp.max({0}, axis=-1)",
        "sum": "jnp.sum({0}, axis=-1)",
        "mean": "jnp.mean({0}, axis=-1)",
        "norm": "jnp.sqrt(jnp.sum({0} ** 2, axis=-1))",
    },
)

TARGETS: dict[str, Target] = {t.name: t for t in (NUMPY, TORCH, JAX)}
