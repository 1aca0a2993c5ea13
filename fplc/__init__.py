"""fplc: Fulfillment Priority Logic — a checked language for what a policy should do.

    >>> import fplc
    >>> spec = fplc.loads("fulfillment a, b\\nutility = a ∧^-2 b")
    >>> spec.leaves
    ('a', 'b')
    >>> round(float(spec.evaluate({"a": 0.9, "b": 0.9})["utility"]), 6)
    0.9

Importing fplc loads no array framework beyond numpy: back ends import torch or jax only when asked for.
"""

from __future__ import annotations

from pathlib import Path

from .diagnostics import Diagnostic, SpecError
from .spec import FulfillmentInfo, SignalInfo, Spec

__all__ = ["load", "loads", "check_text", "Spec", "SpecError", "Diagnostic", "SignalInfo", "FulfillmentInfo"]
__version__ = "0.1.0"


def check_text(text: str, name: str = "<string>") -> tuple[Spec | None, list[Diagnostic]]:
    """Parse and check source text. Returns (spec or None, every diagnostic); never raises for bad input."""
    from .check import check
    from .diagnostics import Diagnostics
    from .parser import parse

    diagnostics = Diagnostics()
    module = parse(text, diagnostics)
    spec = check(module, text, name, diagnostics) if not diagnostics.errors else None
    if spec is None and not diagnostics.errors:  # pragma: no cover - check() reports why it returned None
        diagnostics.error("FPL001", module.statements[0].span if module.statements else None, "invalid spec")
    return spec, diagnostics.sorted()


def loads(text: str, name: str = "<string>") -> Spec:
    """Check FPL source text; raises `SpecError` with every diagnostic if it has errors."""
    spec, diagnostics = check_text(text, name)
    if spec is None:
        raise SpecError(diagnostics, text, name)
    return spec


def read_source(path: str | Path) -> str:
    """A spec file's text. Raises SpecError (FPL002) for files that are not UTF-8 text or are unreadable."""
    from .ast import Span
    from .diagnostics import Diagnostic as _D

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise SpecError([_D("FPL002", "error", Span(0, 0, 0, 0), f"cannot read the file: {error.strerror}")],
                        "", str(path)) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[: error.start].count(b"\n") + 1
        column = error.start - (data.rfind(b"\n", 0, error.start) + 1) + 1
        raise SpecError([_D("FPL002", "error", Span(line, column, line, column + 1),
                            f"the file is not UTF-8 text (byte 0x{data[error.start]:02x} at offset {error.start})",
                            hint="save the spec as UTF-8; .fpl files are plain text")], "", str(path)) from None
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise SpecError([_D("FPL002", "error", Span(line, 1, line, 2), "the file contains NUL bytes; it looks binary",
                            hint="pass an .fpl text file")], text, str(path))
    return text.replace("\r\n", "\n").replace("\r", "\n")


def load(path: str | Path) -> Spec:
    """Read and check a `.fpl` file; raises `SpecError` with every diagnostic if it has errors."""
    return loads(read_source(path), name=str(path))
