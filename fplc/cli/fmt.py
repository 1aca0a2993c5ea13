"""`fplc fmt SPEC...`: rewrite specs in canonical form (or check, or print)."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import List

import typer

from . import EXIT_ERRORS, EXIT_OK, app, read_spec_text, render_diagnostics, usage_error


@app.command()
def fmt(
    specs: List[Path] = typer.Argument(..., help="The .fpl files to format ('-' formats standard input to stdout)."),
    check: bool = typer.Option(False, "--check", help="Change nothing; exit 1 if a file is not formatted."),
    ascii: bool = typer.Option(False, "--ascii", help="Spell operators in ASCII (& | !) instead of ∧ ∨ ¬."),
    stdout: bool = typer.Option(False, "--stdout", help="Print the formatted text instead of rewriting files."),
    force: bool = typer.Option(False, "--force", help="Also rewrite files whose name does not end in .fpl."),
) -> None:
    """Format specs canonically: idempotent, comments kept, and the result parses to the same tree.

    A file is rewritten only if it parses as FPL (a file with errors is left alone), is named `*.fpl` (others
    need --force: a text file of `#` lines parses as an empty spec) and is writable; the write is atomic, so a
    full disk or a kill leaves the old text or the new one, never a truncated spec.
    """
    import fplc
    from ..files import atomic_write
    from ..fmt import format_source

    if not (check or stdout or force):
        for path in specs:
            if str(path) != "-" and path.suffix != ".fpl" and path.is_file():
                raise usage_error(f"{path} is not named *.fpl; fmt rewrites only specs in place. "
                                  "Pass --stdout to print it, or --force to rewrite it")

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
            if not os.access(path, os.W_OK) or not path.stat().st_mode & 0o222:  # root may write anything
                sys.stderr.write(f"{name}: error: cannot reformat a read-only file (make it writable, or use "
                                 "--stdout)\n")
                failed = True
                continue
            try:
                atomic_write(path, formatted)
            except OSError as error:
                sys.stderr.write(f"{name}: error: cannot rewrite it: {error.strerror or error}; the file is "
                                 "unchanged\n")
                failed = True
                continue
            sys.stderr.write(f"reformatted {name}\n")
    raise typer.Exit(EXIT_ERRORS if failed or unformatted else EXIT_OK)
