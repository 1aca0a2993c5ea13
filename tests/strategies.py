"""Hypothesis strategies for random FPL specs (as source text) and their inputs, shared by the test files."""

from __future__ import annotations

from hypothesis import strategies as st

AND_SPELLINGS = ["∧", "&", "and"]
OR_SPELLINGS = ["∨", "|", "or"]
NOT_SPELLINGS = ["¬", "!", "not "]
P_VALUES = ["", "^0", "^-1", "^-0.5", "^-2", "^-inf", "^-10"]


@st.composite
def formulas(draw, names: list[str], depth: int = 3) -> str:
    """A random formula over `names`, always parenthesised where the grammar needs it."""
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        choice = draw(st.integers(0, 5))
        if choice == 0:
            return draw(st.sampled_from(["0", "1", "0.5", "0.25", "0.9"]))
        return draw(st.sampled_from(names))
    kind = draw(st.sampled_from(["and", "or", "not", "offset", "emph", "call"]))
    if kind in ("and", "or"):
        n = draw(st.integers(2, 4))
        spelling = draw(st.sampled_from(AND_SPELLINGS if kind == "and" else OR_SPELLINGS))
        p = draw(st.sampled_from(P_VALUES))
        parts = [f"({draw(formulas(names, depth - 1))})" for _ in range(n)]
        return f" {spelling}{p} ".join(parts)
    if kind == "call":
        n = draw(st.integers(1, 4))
        spelling = draw(st.sampled_from(AND_SPELLINGS + OR_SPELLINGS))
        p = draw(st.sampled_from(P_VALUES))
        parts = [draw(formulas(names, depth - 1)) for _ in range(n)]
        return f"{spelling}{p}({', '.join(parts)})"
    if kind == "not":
        return f"{draw(st.sampled_from(NOT_SPELLINGS))}({draw(formulas(names, depth - 1))})"
    if kind == "offset":
        delta = draw(st.sampled_from(["0.1", "0.5", "1", "-0.5", "-0.9", "0"]))
        return f"[{draw(formulas(names, depth - 1))}]_{delta}"
    k = draw(st.sampled_from(["2", "0.5", "3", "1"]))
    return f"({draw(formulas(names, depth - 1))})^{k}"


@st.composite
def specs(draw, max_leaves: int = 5, depth: int = 3) -> str:
    """Source text of a random valid spec over caller-supplied scalar fulfillments f0..f{n-1}."""
    n = draw(st.integers(1, max_leaves))
    names = [f"f{i}" for i in range(n)]
    lines = [f"fulfillment {', '.join(names)}"]
    if draw(st.booleans()):
        lines.append(f"let part = {draw(formulas(names, depth - 1))}")
        names = names + ["part"]
    lines.append(f"utility = {draw(formulas(names, depth))}")
    return "\n".join(lines) + "\n"


def leaf_values(n: int):
    """n fulfillment values in [0, 1] with the edges 0 and 1 drawn often."""
    value = st.one_of(st.sampled_from([0.0, 1.0, 0.5, 1e-12, 1 - 1e-12]), st.floats(0.0, 1.0))
    return st.lists(value, min_size=n, max_size=n)
