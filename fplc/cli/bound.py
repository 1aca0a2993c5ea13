"""`fplc bound SPEC --y 0.9 [--json] [--explain] [--need NAME=0.5]`: what a utility level guarantees.

Text rounds every bound outwards to 2 decimals (a lower bound down, an upper bound up), so a printed guarantee is
always true; `--json` gives full precision.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

import typer

from . import EXIT_OK, app, usage_error
from . import params as _params

if TYPE_CHECKING:
    from ..bounds import Relation

_NEED = re.compile(r"^\s*(?P<name>[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)\s*(?P<op>>=|<=|≥|≤|=)\s*(?P<value>\S+)\s*$")
_WIDTH = 100


@app.command("bound")
def bound(
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .fpl file."),
    levels: Optional[List[float]] = typer.Option(None, "--y", metavar="LEVEL", help="Utility level in (0, 1]."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON at full precision."),
    explain: bool = typer.Option(False, "--explain", help="Show the input that attains each bound."),
    needs: List[str] = typer.Option(
        None, "--need", metavar="NAME=VALUE",
        help="The smallest utility level that guarantees NAME ≥ VALUE (also NAME<=VALUE); repeatable.",
    ),
    no_domain: bool = typer.Option(
        False, "--no-domain",
        help="Let every fulfillment range over [0, 1], ignoring the ranges the checker proved for defined ones.",
    ),
    param_items: List[str] = _params.option(),
) -> None:
    """Guarantees of `utility ≥ y`: the least and greatest value every fulfillment can have."""
    from ..bounds import analyse, need, proven_domain

    if levels and len(levels) > 1:  # the last would silently win
        raise usage_error(f"--y is given {len(levels)} times ({', '.join(repr(v) for v in levels)}); give one level")
    y = levels[0] if levels else None
    if y is None and not needs:
        raise usage_error("give a utility level with --y LEVEL (e.g. --y 0.9), or ask --need NAME=VALUE")
    if y is not None and not (0.0 < y <= 1.0):  # also rejects NaN
        # repr: every digit that matters (1.0000001 with :g would read "found 1", which is allowed)
        raise usage_error(f"--y must lie in (0, 1], found {y!r}")
    spec = _params.load_spec(spec_path, _params.parse(param_items), show_warnings=False)
    questions = [q for text in needs or [] for q in _parse_need(spec, text)]
    # What the range proof showed about defined fulfillments is known before any utility level: start from it.
    domain = {} if no_domain else proven_domain(spec)

    payload: dict = {}
    lines: list[str] = []
    if y is not None:
        result = analyse(spec, y, domain=domain)
        payload = result.to_json(witnesses=explain)
        lines += _describe(spec, result, explain, domain)
    if questions:
        answers = [need(spec, leaf, value, relation, domain=domain) for leaf, relation, value in questions]
        payload["need"] = [a.to_json() for a in answers]
        if lines:
            lines.append("")
        lines += [_describe_need(a) for a in answers]
    if as_json:
        sys.stdout.write(json.dumps(payload, indent=2, ensure_ascii=False) + "\n")
    else:
        sys.stdout.write("\n".join(lines) + "\n")
    raise typer.Exit(EXIT_OK)


def _parse_need(spec, text: str) -> list[tuple[str, Relation, float]]:
    match = _NEED.match(text)
    if not match:
        raise usage_error(f"--need expects NAME=VALUE, NAME>=VALUE or NAME<=VALUE (e.g. speed[0]=0.5), found {text!r}")
    name, op, raw = match["name"], match["op"], match["value"]
    try:
        value = float(raw)
    except ValueError:
        raise usage_error(f"--need {name}: {raw!r} is not a number") from None
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise usage_error(f"--need {name}: a fulfillment lies in [0, 1], found {raw}")
    from ..bounds import Relation  # imported where used: `fplc --help` and the other commands start without it

    relation = Relation.AT_MOST if op in ("<=", "≤") else Relation.AT_LEAST
    if name in spec.leaves:
        leaves = [name]
    elif name in spec.fulfillments:  # a whole vector: ask for every element
        leaves = list(spec.fulfillments[name].leaf_names)
    elif name.split("[")[0] in spec.fulfillments:
        info = spec.fulfillments[name.split("[")[0]]
        raise usage_error(f"--need {name}: `{info.name}` has {info.count} element(s), indices 0 to {info.count - 1}")
    else:
        known = ", ".join(spec.fulfillments) or "none"
        raise usage_error(f"--need {name}: {spec.filename} has no fulfillment `{name}` (it has: {known})")
    return [(leaf, relation, value) for leaf in leaves]


# ---------------------------------------------------------------------------------------------- text
def _exact(value: float) -> str:
    """Short when that is exact (0.9), every digit otherwise (0.9999999 must not print as 1)."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def _fmt(value: float, side: Relation) -> str:
    from ..bounds import round_out

    return f"{round_out(value, side, 2):.2f}"


def _shown(value: float, side: Relation, domain=(0.0, 1.0), digits: int = 2) -> bool:
    """Whether a bound says something: beyond [0, 1]; one that only repeats the definition's range (`domain`) only
    when it does at `digits` decimals (the range proof's `near ≥ 6.3e-10` is no guarantee worth a line)."""
    from ..bounds import Relation, round_out

    if side is Relation.AT_LEAST:
        return value > 0.0 and (value > domain[0] or round_out(value, side, digits) > 0.0)
    return value < 1.0 and (value < domain[1] or round_out(value, side, digits) < 1.0)


def _leaf_text(b, domain=(0.0, 1.0)) -> str:
    from ..bounds import Relation

    low, high = _shown(b.min, Relation.AT_LEAST, domain), _shown(b.max, Relation.AT_MOST, domain)
    lo = _fmt(b.min, Relation.AT_LEAST) + ("" if b.tight_min else "*")
    hi = _fmt(b.max, Relation.AT_MOST) + ("" if b.tight_max else "*")
    if low and high:
        return f"{lo} ≤ {b.name} ≤ {hi}"
    if low:
        return f"{b.name} ≥ {lo}"
    if high:
        return f"{b.name} ≤ {hi}"
    return f"{b.name}: no bound"


def _wrap(items: list[str], indent: str = "  ") -> list[str]:
    lines, current = [], indent
    for item in items:
        if current.strip() and len(current) + 3 + len(item) > _WIDTH:
            lines.append(current)
            current = indent
        current += ("   " if current.strip() else "") + item
    if current.strip():
        lines.append(current)
    return lines


def _describe(spec, result, explain: bool, domain=None) -> list[str]:
    from ..bounds import Relation

    domain = domain or {}
    level = _exact(result.y)
    if not result.feasible:
        return [
            f"no input reaches utility ≥ {level}: the utility is at most {result.max_utility:.4g} "
            "(nothing to guarantee)"
        ]
    lines = [f"if utility ≥ {level} then:"]
    for info in spec.fulfillments.values():
        lines += _wrap([_leaf_text(result.leaves[leaf], domain.get(leaf, (0.0, 1.0))) for leaf in info.leaf_names])
    for name, (lo, hi) in result.nodes.items():
        if name == "utility":
            continue
        parts = []
        if lo > 0.0:
            parts.append(f"{name} ≥ {_fmt(lo, Relation.AT_LEAST)}")
        if hi < 1.0:
            parts.append(f"{name} ≤ {_fmt(hi, Relation.AT_MOST)}")
        if parts:
            lines.append(f"  let {'   '.join(parts)}")
    for g in result.guarantees:
        lines.append(f"  {g.describe()}" + (f"   (from {g.node})" if g.node != "utility" else ""))
    if not result.tight:
        lines.append("  * conservative: sound, but no input was found that attains it")
    if explain:
        lines += _explain(spec, result, domain)
    return lines


def _explain(spec, result, domain) -> list[str]:
    from ..bounds import Relation, round_out

    lines = ["", "witnesses (this leaf at its bound, every other leaf where it helps the utility most):"]
    for leaf in spec.leaves:
        b = result.leaves[leaf]
        dom = domain.get(leaf, (0.0, 1.0))
        for side, value, w, tight in (
            (Relation.AT_LEAST, b.min, b.witness_min, b.tight_min),
            (Relation.AT_MOST, b.max, b.witness_max, b.tight_max),
        ):
            if not _shown(value, side, dom, 6):
                continue
            inputs = ", ".join(f"{k} = {v:.4f}" for k, v in w.leaves.items() if k == leaf or v != 1.0)
            rest = " (others 1)" if any(v == 1.0 for k, v in w.leaves.items() if k != leaf) else ""
            verdict = "tight: attained" if tight else "conservative: not attained"
            if value == (dom[0] if side is Relation.AT_LEAST else dom[1]):  # the utility adds nothing to what the range proof gave
                name = leaf.split("[")[0]
                verdict += f"; from the definition: {name} ∈ [{_exact(dom[0])}, {_exact(dom[1])}]"
            shown = round_out(value, side, 6)
            lines.append(f"  {leaf} {side} {shown:.6f}: {inputs}{rest} → utility {w.utility:.6f}  ({verdict})")
    for g in result.guarantees:
        if not g.branches:
            continue
        lines.append(f"  {g.describe()}: the alternatives imply")
        for operand, branch in zip(g.operands, g.branches):
            implied = ", ".join(f"{k} ∈ [{lo:.4f}, {hi:.4f}]" for k, (lo, hi) in branch.items()) or "nothing more"
            lines.append(f"    if {operand}: {implied}")
    if len(lines) == 2:
        lines.append("  (no leaf has a bound other than [0, 1])")
    return lines


def _describe_need(answer) -> str:
    goal = f"{answer.leaf} {answer.relation} {_exact(answer.value)}"
    if answer.y is None:
        if answer.bound_at_y is None:
            return f"{goal}: no utility level guarantees it"
        return f"{goal}: no utility level guarantees it (even at the highest, {answer.leaf} can be {answer.bound_at_y:.4g})"
    if answer.method == "trivial":
        return f"{goal}: holds at every utility level"
    level = math.ceil(answer.y * 10**4 - 1e-9) / 10**4  # rounded up: the printed level still guarantees it
    op = ">" if answer.strict and level == answer.y else "≥"
    return f"{goal} needs utility {op} {level:.4f}   ({answer.method}; y = {answer.y!r})"
