"""`fplc fmt SPEC...`: rewrite specs in canonical form (or check, or print)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List

import typer

from . import EXIT_ERRORS, EXIT_OK, app, read_spec_text, render_diagnostics


@app.command()
def fmt(
    specs: List[Path] = typer.Argument(..., help="The .fpl files to format ('-' formats standard input to stdout)."),
    check: bool = typer.Option(False, "--check", help="Change nothing; exit 1 if a file is not formatted."),
    ascii: bool = typer.Option(False, "--ascii", help="Spell operators in ASCII (& | !) instead of ∧ ∨ ¬."),
    stdout: bool = typer.Option(False, "--stdout", help="Print the formatted text instead of rewriting files."),
) -> None:
    """Format specs canonically: idempotent, comments kept, and the result parses to the same tree."""
    import fplc
    from ..fmt import format_source

    unformatted = failed = False
    for path in specs:
        from_stdin = str(path) == "-"
        try:
            text, name = read_spec_text(path)
        except fplc.SpecError as error:
            render_diagnostics(error)
            failed = True
            continue
        formatted, diagnostics = format_source(text, ascii=ascii)
        if formatted is None:
            render_diagnostics(diagnostics.sorted(), text, name)
            failed = True
            continue
        if check:
            if formatted != text:
                unformatted = True
                sys.stderr.write(f"would reformat {name}\n")
        elif stdout or from_stdin:
            sys.stdout.write(formatted)
        elif formatted != text:
            path.write_text(formatted, encoding="utf-8")
            sys.stderr.write(f"reformatted {name}\n")
    raise typer.Exit(EXIT_ERRORS if failed or unformatted else EXIT_OK)
