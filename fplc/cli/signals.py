"""`fplc signals ENV` (what an env offers a spec) and `fplc init --env ENV` (a starter spec from it).

Both read the env's adapter (`fplc.runtime.adapters`): the generic `obs[N]` and `action[M]` of every env, and the
named signals of the adapted ones, each element with its bounds. Where the space says ±inf the bounds are the
range seen in a few hundred random steps (marked as observed): a sample, not a guarantee.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Optional

import typer

from . import EXIT_ERRORS, EXIT_OK, app, err, print_error, usage_error


def _adapters():
    try:
        from ..runtime import adapters
    except ImportError as error:
        raise usage_error(f"env signals need the RL extra (pip install 'fplc[rl]'): {error}") from None
    return adapters


def _observe(env_id: str, steps: int, seed: int):
    adapters = _adapters()
    if steps < 0:
        raise usage_error("--steps must be 0 or more")
    env_id, notice = adapters.resolve_id(env_id)
    if notice:
        err.print(f"note: {notice}")
    try:
        return env_id, adapters.observe_signals(env_id, steps=steps, seed=seed)
    except adapters.AdapterError as error:
        print_error(f"{error}")
        raise typer.Exit(EXIT_ERRORS) from None


def _fmt(value: float) -> str:
    if math.isinf(value):
        return "-inf" if value < 0 else "inf"
    return f"{value:.4g}"


def _json_bound(value: float) -> float | None:
    return None if math.isinf(value) else value  # JSON has no infinity: null is an unbounded side


@app.command()
def signals(
    env: str = typer.Argument(..., metavar="ENV", help="Gymnasium env id, e.g. MountainCarContinuous-v0."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object for tools (null: unbounded)."),
    steps: int = typer.Option(300, "--steps", help="Random steps that observe bounds the space leaves at ±inf."),
    seed: int = typer.Option(0, "--seed", help="Seed of the env and of the random actions."),
) -> None:
    """List every signal ENV offers a spec, with the bounds of each element."""
    env_id, provided = _observe(env, steps, seed)
    if as_json:
        out = {"env": env_id, "observe_steps": steps, "seed": seed, "signals": {
            name: {"size": s.size, "range": [_json_bound(s.lo), _json_bound(s.hi)],
                   "elements": [[_json_bound(lo), _json_bound(hi)] for lo, hi in s.element_bounds()],
                   "observed": list(s.observed) if s.observed else [False] * len(s.element_bounds()),
                   "doc": s.doc} for name, s in provided.items()}}
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
        raise typer.Exit(EXIT_OK)
    lines = [f"{env_id}: {len(provided)} signal{'s' if len(provided) != 1 else ''}"]
    any_observed = False
    rows = []
    for name, s in provided.items():
        bounds = s.element_bounds()
        observed = s.observed or (False,) * len(bounds)
        any_observed = any_observed or any(observed)
        head = name if s.size is None else f"{name}[{s.size}]"
        if len(set(bounds)) <= 1 and not any(observed):
            rows.append((head, f"[{_fmt(s.lo)}, {_fmt(s.hi)}]", s.doc))
            continue
        rows.append((head, "", s.doc))
        for i, ((lo, hi), seen) in enumerate(zip(bounds, observed)):
            rows.append((f"  {name}[{i}]", f"[{_fmt(lo)}, {_fmt(hi)}]{' observed' if seen else ''}", ""))
    width = max(len(r[0]) for r in rows)
    span = max(len(r[1]) for r in rows)
    lines += [f"{a:<{width}}  {b:<{span}}  {c}".rstrip() for a, b, c in rows]
    if any_observed:
        lines.append(f"observed: the space says ±inf; the range seen in {steps} random steps (seed {seed}) — a policy "
                     "may go beyond it")
    sys.stdout.write("\n".join(lines) + "\n")


def _nice_up(x: float) -> float:
    """The smallest of 1, 2, 5 × 10^k that is ≥ x (x > 0)."""
    k = math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * 10.0**k >= x * (1 - 1e-12):
            return float(m * 10.0**k)
    return float(10.0 ** (k + 1))


def _declared(lo: float, hi: float, observed: bool) -> tuple[float, float]:
    """The range a starter spec declares for an element: the env's, and for an observed one, twice the sample's
    reach rounded out to 1, 2 or 5 × 10^k (a random policy explores less than a trained one)."""
    if not observed:
        return lo, hi
    new_lo = -_nice_up(2 * -lo) if lo < 0 else 0.0
    new_hi = _nice_up(2 * hi) if hi > 0 else 0.0
    return new_lo, new_hi


def _num(value: float) -> str:
    text = f"{value:.6g}"
    return text if "e" not in text else repr(value)


def _example(name: str, index: int | None, lo: float, hi: float) -> tuple[str, str, str]:
    """(leaf name, definition, comment) of an example fulfillment on one element."""
    ref = name if index is None else f"{name}[{index}]"
    leaf = name if index is None else f"{name}_{index}"
    if lo >= 0:
        return f"{leaf}_high", f"ramp({ref}, {_num(lo)}, {_num(hi)})", f"0 at {_num(lo)}, 1 at {_num(hi)}"
    reach = max(abs(lo), abs(hi))
    return f"{leaf}_small", f"1 - ramp(abs({ref}), 0, {_num(reach)})", f"1 at 0, 0 at ±{_num(reach)}"


def starter_spec(env_id: str, provided, steps: int, seed: int, version: str) -> str:
    """The text of `fplc init`'s spec: declarations from the env, one example fulfillment per signal, a utility."""
    lines = [f"# A starter spec for {env_id}, written by `fplc init --env {env_id}` (fplc {version}).",
             "#",
             "# The signal declarations are the env's: names, shapes and ranges. Where the env gives no bound, the",
             f"# range is twice what {steps} random steps (seed {seed}) reached, rounded out; values outside a declared",
             "# range are clipped before the fulfillments are computed. The fulfillments are examples, one per",
             "# signal: say which direction is good for each quantity, keep the objectives you mean, delete the",
             "# rest (and their signals), and compose them in the utility. Then: fplc check FILE --env " + env_id,
             ""]
    examples = []
    for name, s in provided.items():
        bounds = s.element_bounds()
        observed = s.observed or (False,) * len(bounds)
        declared = [_declared(lo, hi, seen) for (lo, hi), seen in zip(bounds, observed)]
        lo = min(d[0] for d in declared)
        hi = max(d[1] for d in declared)
        shape = "" if s.size is None else f"[{s.size}]"
        lines.append(f"signal {name}{shape} in [{_num(lo)}, {_num(hi)}]  # {s.doc}".rstrip())
        if len(set(bounds)) > 1 or any(observed):
            for i, ((elo, ehi), seen) in enumerate(zip(bounds, observed)):
                note = f"seen in [{_fmt(elo)}, {_fmt(ehi)}]" if seen else f"in [{_fmt(elo)}, {_fmt(ehi)}]"
                lines.append(f"#   {name}[{i}] {note}")
                examples.append(_example(name, i, *declared[i]))
        elif s.size is None:
            examples.append(_example(name, None, lo, hi))
        else:
            leaf, definition, comment = _example(name, None, lo, hi)
            examples.append((f"{leaf}[{s.size}]", definition, comment + ", per element"))
    lines.append("")
    for leaf, definition, comment in examples:
        lines.append(f"fulfillment {leaf} = {definition}  # example: {comment}")
    terms = [f"∧({leaf.split('[')[0]})" if "[" in leaf else leaf for leaf, _, _ in examples]
    lines += ["", "# All of them at once, each as essential as the others (∧ is the geometric mean); see docs/language.md",
              "# for priorities ([φ]_δ), emphasis (φ^k) and the other operators.",
              "utility = " + " ∧ ".join(terms), ""]
    return "\n".join(lines)


@app.command()
def init(
    env: str = typer.Option(..., "--env", help="Gymnasium env id whose signals the spec declares."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Write the spec here (default: print it)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --output file."),
    steps: int = typer.Option(300, "--steps", help="Random steps that observe bounds the space leaves at ±inf."),
    seed: int = typer.Option(0, "--seed", help="Seed of the env and of the random actions."),
) -> None:
    """Write a starter spec for ENV: its signal declarations, an example fulfillment per signal and a utility."""
    import fplc

    if output is not None and output.exists() and not force:
        print_error(f"{output} exists; pass --force to overwrite it")
        raise typer.Exit(EXIT_ERRORS)
    if output is not None and output.is_dir():
        raise usage_error(f"{output} is a directory; pass a file name")
    env_id, provided = _observe(env, steps, seed)
    text = starter_spec(env_id, provided, steps, seed, fplc.__version__)
    if output is None:
        sys.stdout.write(text)
        raise typer.Exit(EXIT_OK)
    from ..files import atomic_write

    try:
        atomic_write(output, text)
    except OSError as error:
        print_error(f"cannot write {output}: {error.strerror or error}")
        raise typer.Exit(EXIT_ERRORS) from None
    err.print(f"wrote {output}; check it with: fplc check {output} --env {env_id}")
