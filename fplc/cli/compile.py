"""`fplc compile SPEC --target numpy|torch|jax [-o module.py]`: write a spec as a standalone Python module."""

from __future__ import annotations

import sys
from enum import Enum
from pathlib import Path
from typing import List, Optional

import typer

from . import EXIT_OK, app, usage_error
from . import params as _params


class CompileTarget(str, Enum):
    numpy = "numpy"
    torch = "torch"
    jax = "jax"


@app.command("compile")
def compile_command(
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .fpl file ('-' reads standard input)."),
    target: CompileTarget = typer.Option(..., "--target", "-t", help="The array library the module uses."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the module here instead of stdout."),
    force: bool = typer.Option(False, "--force", help="Replace --output even if it is not a module fplc wrote."),
    param_items: List[str] = _params.option(),
) -> None:
    """Compile a spec to a module defining utility(F), nodes(F), fulfillments(signals) and guarantees(u).

    guarantees(u): for a batch of utility levels u, each fulfillment's least and greatest value
    over the inputs whose utility is ≥ u (what `fplc bound --y u` reports; docs/bounds.md).

    The module imports only its target library (not fplc), so it can be copied into any project. An existing
    --output is replaced only if it is fplc's own output (its first line is the generated-module header) or
    empty; anything else (the spec itself, hand-written code) needs --force. The write is atomic.
    """
    from ..backends import generate_source
    from ..files import atomic_write

    spec = _params.load_spec(spec_path, _params.parse(param_items))
    source = generate_source(spec, target.value)
    if output is None:
        sys.stdout.write(source)
        raise typer.Exit(EXIT_OK)
    if output.is_dir():
        raise usage_error(f"{output} is a directory; give a file name such as {output / (spec.name + '.py')}")
    if not force:
        _refuse_to_clobber(output, spec_path)
    try:
        atomic_write(output, source)
    except OSError as error:
        raise usage_error(f"cannot write {output}: {error.strerror or error}") from None
    sys.stderr.write(f"wrote {output} ({target.value}, {len(spec.leaves)} fulfillments)\n")
    raise typer.Exit(EXIT_OK)


def _refuse_to_clobber(output: Path, spec_path: Path) -> None:
    """A usage error unless `output` is missing, empty, or a module fplc generated (a header check, not a guess)."""
    from ..backends import is_generated_source

    if str(spec_path) != "-" and output.exists() and spec_path.exists() and output.samefile(spec_path):
        raise usage_error(f"{output} is the spec being compiled; write the module elsewhere (or pass --force)")
    try:
        with open(output, "rb") as handle:
            head = handle.read(400)
    except FileNotFoundError:
        return
    except OSError as error:
        raise usage_error(f"cannot write {output}: {error.strerror or error}") from None
    if head and not is_generated_source(head.decode("utf-8", "replace")):
        raise usage_error(f"{output} exists and was not written by fplc compile (its first line is not fplc's "
                          "generated-module header); choose another --output, or pass --force to replace it")
