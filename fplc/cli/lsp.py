"""`fplc lsp [--tcp PORT]`: the language server (fplc.lsp) on stdio, or on a TCP port for debugging.

pygls and fplc.lsp are imported only when the command runs, so `fplc check` does not pay for them.
"""

from __future__ import annotations

from typing import Optional

import typer

from . import app, usage_error


@app.command()
def lsp(
    tcp: Optional[int] = typer.Option(None, "--tcp", metavar="PORT", help="Listen on 127.0.0.1:PORT instead of stdio."),
    host: str = typer.Option("127.0.0.1", "--host", help="The address --tcp listens on."),
) -> None:
    """Run the FPL language server: live diagnostics, hover guarantees, completion, rename and formatting."""
    if tcp is not None and not 0 < tcp < 65536:
        raise usage_error(f"--tcp needs a port in 1..65535, found {tcp}")
    try:
        import lsprotocol  # noqa: F401
        import pygls  # noqa: F401
    except ImportError as error:
        raise usage_error(f"fplc lsp needs pygls and lsprotocol: pip install 'fplc[lsp]' ({error})") from None
    from ..lsp import serve

    serve(tcp=tcp, host=host)
