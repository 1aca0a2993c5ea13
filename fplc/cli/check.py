"""`fplc check SPEC...`: check specs and print one summary line each (or JSON with --json)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import List, Optional

import typer

from . import EXIT_ERRORS, EXIT_OK, app, read_spec_text, render_diagnostics, usage_error
from . import params as _params


def describe_operator(kind: str, p: float) -> str:
    symbol = "∧" if kind == "and" else "∨"
    if p == -math.inf:
        return f"{symbol}^-inf"
    return f"{symbol}^{p:g}"


def describe_utility(node) -> str:
    from .. import ir

    match node:
        case ir.Let(name=name, body=body):
            return f"`{name}` = {describe_utility(body)}"
        case ir.Mean(kind=kind, p=p, operands=operands):
            return f"{describe_operator(kind, p)} of {len(operands)} terms"
        case ir.Leaf(name=name):
            return f"the single fulfillment {name}"
        case ir.Const(value=value):
            return f"the constant {value:g}"
        case ir.Not():
            return "a negation"
        case ir.Offset():
            return "a priority offset"
        case ir.Emphasis():
            return "an emphasis"
    raise TypeError(f"not a formula node: {node!r}")


def summary(spec) -> dict:
    parts = [f"{f.name}[{f.size}]" if f.size is not None else f.name for f in spec.fulfillments.values()]
    params = _params.describe(spec)
    entry = {
        "file": spec.filename,
        "ok": True,
        "leaves": list(spec.leaves),
        "fulfillments": {f.name: {"size": f.size, "computed": f.definition is not None,
                                  "interval": list(f.interval)} for f in spec.fulfillments.values()},
        "signals": {s.name: {"size": s.size, "range": [s.lo, s.hi]} for s in spec.signals.values()},
        "lets": list(spec.lets),
        "utility": describe_utility(spec.utility),
        "text": (f"{spec.filename}: ok — {len(spec.leaves)} fulfillment{'s' if len(spec.leaves) != 1 else ''} "
                 f"({', '.join(parts)}), {len(spec.signals)} signal{'s' if len(spec.signals) != 1 else ''}, "
                 f"utility {describe_utility(spec.utility)}" + (f"; parameters {params}" if params else "")),
    }
    if spec.params:  # only for specs that declare parameters: the JSON of every other spec is unchanged
        entry["params"] = {name: _json_number(value) for name, value in spec.params.items()}
        entry["overrides"] = {name: _json_number(value) for name, value in spec.overrides.items()}
    return entry


def _json_number(value: float):
    """A parameter's value in JSON: a number, or the string "-inf" / "inf" (JSON has no infinity)."""
    return value if math.isfinite(value) else ("-inf" if value < 0 else "inf")


@app.command()
def check(
    specs: List[Path] = typer.Argument(..., help="One or more .fpl files ('-' reads standard input)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per run for tools."),
    env: Optional[str] = typer.Option(None, "--env", help="Also check the spec's signals against a Gymnasium env."),
    werror: bool = typer.Option(False, "--warnings-as-errors", help="Exit 1 when there are warnings."),
    param_items: List[str] = _params.option(),
) -> None:
    """Check specs: syntax, names, types, shapes, parameters, and that every fulfillment provably lies in [0, 1]."""
    import fplc
    from ..diagnostics import SpecError

    params = _params.parse(param_items)
    results, failed = [], False
    for path in specs:
        try:
            text, name = read_spec_text(path)
            spec, diagnostics = fplc.check_text(text, name, params)
        except SpecError as error:  # unreadable file
            spec, diagnostics, text, name = None, error.diagnostics, error.source, error.filename
        problems, env_warnings = [], []
        if spec is not None and env is not None:
            problems = _env_problems(spec, env)
            if not problems:
                env_warnings = _env_warnings(spec, env)
        # A declared range narrower than the env's is a warning like the spec's own: --warnings-as-errors counts it.
        has_errors = spec is None or bool(problems) or (werror and bool(diagnostics or env_warnings))
        failed = failed or has_errors
        if as_json:
            entry = summary(spec) if spec is not None else {"file": name, "ok": False}
            entry["ok"] = not has_errors
            entry["diagnostics"] = [d.to_json(name) for d in diagnostics]
            if env is not None:
                entry["env"] = {"id": env, "problems": problems, "warnings": env_warnings}
            results.append(entry)
            continue
        render_diagnostics(diagnostics, text, name)
        for problem in problems:
            sys.stderr.write(f"{name}: error: {problem}\n")
        for warning in env_warnings:
            sys.stderr.write(f"{name}: warning: {warning}\n")
        if spec is not None and not problems:
            line = summary(spec)["text"]
            if env is not None:
                line += f"; signals match {env}"
            sys.stdout.write(line + "\n")
        elif spec is None:
            count = sum(1 for d in diagnostics if d.severity == "error")
            sys.stderr.write(f"{name}: {count} error{'s' if count != 1 else ''}\n")
    if as_json:
        sys.stdout.write(json.dumps(results[0] if len(results) == 1 else results, indent=2, ensure_ascii=False) + "\n")
    raise typer.Exit(EXIT_ERRORS if failed else EXIT_OK)


def _env_problems(spec, env_id: str) -> list[str]:
    try:
        from ..runtime.adapters import check_signals
    except ImportError as error:
        raise usage_error(f"--env needs the RL extra (pip install 'fplc[rl]'): {error}") from None
    return list(check_signals(spec, env_id))


def _env_warnings(spec, env_id: str) -> list[str]:
    from ..runtime.adapters import signal_range_warnings

    return list(signal_range_warnings(spec, env_id))
