"""`fplc lsp` driven by a real LSP client (pytest-lsp) over stdio, plus the checker-equivalence of its line cache.

One server process serves the whole module (each test opens its own document URIs); one more starts for the
test without Gymnasium.
"""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path

import pytest

pytest.importorskip("pygls")
pytest_lsp = pytest.importorskip("pytest_lsp")

from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from lsprotocol import types as lsp  # noqa: E402
from pygls.protocol import default_converter  # noqa: E402
from pytest_lsp import ClientServerConfig, LanguageClient, client_capabilities  # noqa: E402
from pytest_lsp.client import DEFAULT_CLIENT_FEATURES, register_lsp_features  # noqa: E402

import fplc  # noqa: E402
from fplc.fmt import format_source  # noqa: E402
from fplc.lsp import LineCache, analyse, diagnostic_text, round_out  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PENDULUM = (ROOT / "specs" / "pendulum.fpl").read_text(encoding="utf-8")
BAD = sorted((ROOT / "tests" / "bad").glob("*.fpl"))
SERVER = [sys.executable, "-m", "fplc", "lsp"]

pytestmark = pytest.mark.asyncio(loop_scope="module")


# ---------------------------------------------------------------------------------------------- the client
def _record(client: LanguageClient, params: lsp.PublishDiagnosticsParams) -> None:
    client.diagnostics[params.uri] = params.diagnostics
    client.published.setdefault(params.uri, []).append(params)


def make_client() -> LanguageClient:
    """pytest-lsp's client, recording every publish with its version (to tell an edit's diagnostics apart)."""
    client = LanguageClient(converter_factory=default_converter)
    register_lsp_features(client, {**DEFAULT_CLIENT_FEATURES, lsp.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS: _record})
    client.published = {}
    return client


async def _start(lsp_client: LanguageClient):
    await lsp_client.initialize_session(lsp.InitializeParams(
        capabilities=client_capabilities("visual-studio-code"),
        initialization_options={"fplc": {"guaranteeLevel": 0.9}}))


@pytest_lsp.fixture(config=ClientServerConfig(server_command=SERVER, client_factory=make_client), scope="module")
async def client(lsp_client: LanguageClient):
    await _start(lsp_client)
    yield
    await lsp_client.shutdown_session()


_counter = iter(range(10**9))


def new_uri(stem: str = "doc") -> str:
    return f"file:///tmp/fplc-lsp-test/{stem}-{next(_counter)}.fpl"


async def published(client: LanguageClient, uri: str, version: int, timeout: float = 30.0):
    """The diagnostics the server published for `version` of `uri`."""
    deadline = asyncio.get_running_loop().time() + timeout
    while True:
        for params in client.published.get(uri, []):
            if params.version == version:
                return list(params.diagnostics)
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"no diagnostics for {uri} version {version}; got "
                                 f"{[p.version for p in client.published.get(uri, [])]}")
        await asyncio.sleep(0.01)


async def open_doc(client: LanguageClient, text: str, stem: str = "doc") -> tuple[str, list[lsp.Diagnostic]]:
    uri = new_uri(stem)
    client.text_document_did_open(lsp.DidOpenTextDocumentParams(
        text_document=lsp.TextDocumentItem(uri=uri, language_id="fpl", version=1, text=text)))
    return uri, await published(client, uri, 1)


async def change(client: LanguageClient, uri: str, version: int, text: str) -> list[lsp.Diagnostic]:
    client.text_document_did_change(lsp.DidChangeTextDocumentParams(
        text_document=lsp.VersionedTextDocumentIdentifier(uri=uri, version=version),
        content_changes=[lsp.TextDocumentContentChangeWholeDocument(text=text)]))
    return await published(client, uri, version)


def at(text: str, needle: str, occurrence: int = 0, offset: int = 0) -> lsp.Position:
    """The position of the `occurrence`-th `needle` in `text` (+ offset characters; all ASCII/BMP here)."""
    index = -1
    for _ in range(occurrence + 1):
        index = text.index(needle, index + 1)
    index += offset
    line = text.count("\n", 0, index)
    return lsp.Position(line, index - (text.rfind("\n", 0, index) + 1))


def apply(text: str, edits: list[lsp.TextEdit]) -> str:
    lines = text.split("\n")
    offsets = [0]
    for line in lines:
        offsets.append(offsets[-1] + len(line) + 1)

    def offset(position: lsp.Position) -> int:
        return offsets[position.line] + position.character

    for edit in sorted(edits, key=lambda e: offset(e.range.start), reverse=True):
        text = text[: offset(edit.range.start)] + edit.new_text + text[offset(edit.range.end):]
    return text


def expected(text: str, name: str = "x.fpl") -> list[tuple]:
    _, diagnostics = fplc.check_text(text, name)
    return [(d.code, d.span.line - 1, d.span.column - 1, diagnostic_text(d), d.hint) for d in diagnostics]


def got(diagnostics: list[lsp.Diagnostic]) -> list[tuple]:
    return [(d.code, d.range.start.line, d.range.start.character, d.message, d.data["hint"]) for d in diagnostics]


# ---------------------------------------------------------------------------------------------- diagnostics
async def test_diagnostics_are_fplc_checks(client: LanguageClient):
    """Every file of the bad corpus: the same codes, start positions, messages and hints as `fplc check`."""
    assert BAD
    for path in BAD:
        text = path.read_text(encoding="utf-8")
        _, diagnostics = await open_doc(client, text, path.stem)
        assert got(diagnostics) == expected(text), path.name
        assert diagnostics and all(d.source == "fplc" for d in diagnostics)
        error = next(d for d in diagnostics if d.severity == lsp.DiagnosticSeverity.Error)
        assert error.range.end.line >= error.range.start.line


async def test_edit_then_diagnostics_again(client: LanguageClient):
    uri, diagnostics = await open_doc(client, "fulfillment angle, b\nutility = angel ∧ b\n")
    assert [(d.code, d.range.start.line, d.range.start.character, d.range.end.character) for d in diagnostics] == [
        ("FPL011", 1, 10, 15)]
    assert "hint: did you mean `angle`?" in diagnostics[0].message
    assert await change(client, uri, 2, "fulfillment angle, b\nutility = angle ∧ b\n") == []
    diagnostics = await change(client, uri, 3, "fulfillment angle, b\nutility = angle ∧^2 b\n")
    assert [d.code for d in diagnostics] == ["FPL100"]
    warnings = await change(client, uri, 4, "signal x in [0, 1]\nfulfillment angle, b\nutility = angle ∧ b\n")
    assert [(d.code, d.severity, list(d.tags)) for d in warnings] == [
        ("FPL200", lsp.DiagnosticSeverity.Warning, [lsp.DiagnosticTag.Unnecessary])]


def test_the_line_cache_gives_check_texts_diagnostics():
    """The server's per-line parse cache is `fplc.check_text` exactly, over every shipped spec and bad file."""
    cache = LineCache()
    sources = [p.read_text(encoding="utf-8") for p in BAD + sorted((ROOT / "specs").glob("*.fpl"))]
    for text in sources + [s[: len(s) // 2] for s in sources]:  # also half-typed files, through the same cache
        analysis = analyse(text, "x.fpl", cache)
        spec, diagnostics = fplc.check_text(text, "x.fpl")
        assert analysis.diagnostics == diagnostics
        assert (analysis.spec is None) == (spec is None)
        if spec is not None:
            assert analysis.spec.leaves == spec.leaves and analysis.module == spec.module


_FRAGMENTS = ["signal x in [-2, 2]", "signal v[3] in [0, 1]", "fulfillment f = ramp(x, -2, 2)", "fulfillment a, b",
              "fulfillment g[3] = v", "let m = a ∧^-1 b", "utility = m ∧ f", "utility = a ∧^0 b ∧^-1 f",
              "fulfillment h = 1 - x", "utility = ~a", "# env: Pendulum-v1", "", "let q = [a]_0.2 ∨ b^2",
              "signal y in [2, -2]", "fulfillment k = rmp(x, 0, 1)", "utility = ∧^-1(g, a)"]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.sampled_from(_FRAGMENTS) | st.text(max_size=12), max_size=8), min_size=1, max_size=6))
def test_line_cache_across_edits_is_check_text(versions):
    """Successive edits through one cache (lines moved, changed, inserted) still check as `fplc.check_text`."""
    cache = LineCache()
    for lines in versions:
        text = "\n".join(lines)
        if "\x00" in text:
            continue
        assert analyse(text, "x.fpl", cache).diagnostics == fplc.check_text(text, "x.fpl")[1]
