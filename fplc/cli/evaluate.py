"""`fplc eval SPEC NAME=VALUE...`: evaluate a spec on given fulfillments or signals."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import List

import typer

from . import EXIT_OK, app, usage_error
from . import params as _params


def parse_assignments(spec, assignments: list[str]) -> tuple[dict, dict]:
    """NAME=VALUE pairs -> (fulfillments, signals). Vectors are comma-separated. Raises a usage error."""
    fulfillments, signals = {}, {}
    given: dict[str, str] = {}
    for item in assignments:
        name, eq, text = item.partition("=")
        name = name.strip()
        if not eq or not name:
            raise usage_error(f"expected NAME=VALUE, found {item!r} (e.g. angle=0.9 or speed=0.1,0.2,0.3)")
        if name in given:  # the last one would silently win
            raise usage_error(f"{name} is given twice ({name}={given[name]} and {item}); give each name once")
        given[name] = text
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            raise usage_error(f"{name}: {text!r} is not a number or a comma-separated list of numbers") from None
        if any(math.isnan(v) for v in values):
            raise usage_error(f"{name}: NaN is not a value")
        if name in spec.fulfillments:
            info, target, kind = spec.fulfillments[name], fulfillments, "fulfillment"
            size = info.size
            if any(not 0.0 <= v <= 1.0 for v in values):
                raise usage_error(f"{name}: a fulfillment lies in [0, 1], found {text}")
        elif name in spec.signals:
            info, target, kind = spec.signals[name], signals, "signal"
            size = info.size
        else:
            known = ", ".join(list(spec.fulfillments) + list(spec.signals))
            raise usage_error(f"{spec.filename} has no fulfillment or signal `{name}` (it has: {known})")
        if size is None and len(values) != 1:
            raise usage_error(f"{name} is a scalar {kind}; give one value")
        if size is not None and len(values) != size:
            raise usage_error(f"{name} is a {kind} of {size} values; give {size} comma-separated values")
        if kind == "signal" and any(not info.lo <= v <= info.hi for v in values):
            sys.stderr.write(f"warning: {name}={text} is outside its declared range [{info.lo:g}, {info.hi:g}]\n")
        target[name] = values[0] if size is None else values
    from .. import ir

    missing, read = [], set()
    for name, info in spec.fulfillments.items():
        if name in fulfillments:
            continue
        if info.definition is None:
            missing.append(name)
            continue
        needed = ir.signal_names(info.definition)
        read |= needed
        missing.extend(sorted(s for s in needed if s not in signals and s not in missing))
    ignored = [s for s in signals if s not in read]
    if ignored:  # every fulfillment computed from it was given directly: the signal would change nothing
        overridden = [f for f, info in spec.fulfillments.items() if f in fulfillments and info.definition is not None
                      and not ir.signal_names(info.definition).isdisjoint(ignored)]
        raise usage_error(f"{', '.join(ignored)} would be ignored: "
                          + (f"{', '.join(overridden)} {'is' if len(overridden) == 1 else 'are'} given directly. "
                             if overridden else "no fulfillment is computed from it. ")
                          + "Give a computed fulfillment or the signals it is computed from, not both")
    if missing:
        raise usage_error("missing values for " + ", ".join(missing) + " (give NAME=VALUE for each)")
    return fulfillments, signals


@app.command("eval")
def evaluate(
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .fpl file."),
    assignments: List[str] = typer.Argument(None, metavar="NAME=VALUE...",
                                            help="Fulfillments or signals; vectors as a,b,c."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON: utility, lets and every fulfillment."),
    param_items: List[str] = _params.option(),
) -> None:
    """Evaluate the utility and every named node for given fulfillments or signals."""
    spec = _params.load_spec(spec_path, _params.parse(param_items), show_warnings=False)
    fulfillments, signals = parse_assignments(spec, assignments or [])
    result = spec.evaluate(fulfillments=fulfillments, signals=signals)
    lets = {name: float(result[name]) for name in spec.lets}
    leaves = {name: float(v) for name, v in result["fulfillments"].items()}
    if as_json:
        payload = {"utility": float(result["utility"]), "lets": lets, "fulfillments": leaves}
        sys.stdout.write(json.dumps(payload, indent=2) + "\n")
        raise typer.Exit(EXIT_OK)
    width = max([len("utility")] + [len(n) for n in list(lets) + list(leaves)])
    sys.stdout.write(f"{'utility'.ljust(width)}  {float(result['utility']):.6g}\n")
    for name, value in lets.items():
        sys.stdout.write(f"{name.ljust(width)}  {value:.6g}   (let)\n")
    for name, value in leaves.items():
        sys.stdout.write(f"{name.ljust(width)}  {value:.6g}\n")
    raise typer.Exit(EXIT_OK)
