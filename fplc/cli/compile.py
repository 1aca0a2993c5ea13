"""`fplc compile SPEC --target numpy|torch|jax [-o module.py]`: write a spec as a standalone Python module."""

from __future__ import annotations

import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from . import EXIT_OK, app, load_spec, usage_error


class CompileTarget(str, Enum):
    numpy = "numpy"
    torch = "torch"
    jax = "jax"


@app.command("compile")
def compile_command(
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .fpl file ('-' reads standard input)."),
    target: CompileTarget = typer.Option(..., "--target", "-t", help="The array library the module uses."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the module here instead of stdout."),
) -> None:
    """Compile a spec to a module defining utility(F), nodes(F) and fulfillments(signals).

    The module imports only its target library (not fplc), so it can be copied into any project.
    """
    from ..backends import generate_source

    spec = load_spec(spec_path)
    source = generate_source(spec, target.value)
    if output is None:
        sys.stdout.write(source)
        raise typer.Exit(EXIT_OK)
    if output.is_dir():
        raise usage_error(f"{output} is a directory; give a file name such as {output / (spec.name + '.py')}")
    try:
        output.write_text(source, encoding="utf-8")
    except OSError as error:
        raise usage_error(f"cannot write {output}: {error.strerror}") from None
    sys.stderr.write(f"wrote {output} ({target.value}, {len(spec.leaves)} fulfillments)\n")
    raise typer.Exit(EXIT_OK)
