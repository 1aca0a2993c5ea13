"""`fplc export RUN`: a trained policy as a TorchScript or ONNX file, with its spec and a model card beside it."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import EXIT_ERRORS, EXIT_OK, app, err, print_error, out, usage_error


@app.command()
def export(
    run: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `fplc train`."),
    fmt: str = typer.Option("torchscript", "--format", help="torchscript (.pt) or onnx (.onnx)."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="The file to write "
                                          "[default: RUN/policy.pt or RUN/policy.onnx]."),
    force: bool = typer.Option(False, "--force", help="Replace existing files."),
) -> None:
    """Export RUN's deterministic policy (obs -> action in the env's units) with its spec and a model card."""
    try:
        from ..runtime import adapters, policy, train as training
    except ImportError as error:
        raise usage_error(f"export needs the RL extra (pip install 'fplc[rl]'): {error}") from None
    if fmt not in policy.FORMATS:
        raise usage_error(f"--format must be one of {', '.join(policy.FORMATS)}, got {fmt!r}")
    if not run.is_dir():
        raise usage_error(f"no such run directory: {run}")
    if fmt == "onnx":
        try:
            import onnx  # noqa: F401
        except ImportError:
            raise usage_error("--format onnx needs onnx: pip install 'fplc[export]'") from None
    try:
        path = policy.export(run, fmt, output, force=force)
    except (training.TrainError, adapters.AdapterError) as error:
        print_error(f"{error}")
        raise typer.Exit(EXIT_ERRORS) from None
    stem = path.with_suffix("")
    out.print(f"wrote {path} ({fmt}), {stem}.fpl and {stem}.card.json")
    raise typer.Exit(EXIT_OK)
