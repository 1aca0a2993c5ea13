"""Golden tests for bad input: each file in tests/bad/ states its expected diagnostics in its first line,
`# expect: CODE LINE:COL, ...`, and must produce exactly those errors (code and location) — never a traceback."""

from pathlib import Path

import pytest

import fplc
from fplc.diagnostics import CODES, render_all

BAD = sorted(Path(__file__).parent.joinpath("bad").glob("*.fpl"))


def expectations(path: Path) -> list[tuple[str, int, int]]:
    header = path.read_text(encoding="utf-8").splitlines()[0]
    assert header.startswith("# expect:"), f"{path.name} lacks an `# expect:` header"
    found = []
    for item in header.removeprefix("# expect:").split(","):
        code, where = item.split()
        line, column = where.split(":")
        found.append((code, int(line), int(column)))
    return found


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_input_reports_expected_errors(path):
    with pytest.raises(fplc.SpecError) as caught:
        fplc.load(path)
    errors = [(d.code, d.span.line, d.span.column) for d in caught.value.errors]
    assert errors == expectations(path)
    for diagnostic in caught.value.errors:
        assert diagnostic.code in CODES
        assert diagnostic.message
    rendered = str(caught.value)
    # every error shows file:line:col, the source line and a caret under the location
    for code, line, column in errors:
        assert f"{path}:{line}:{column}: error: " in rendered
    assert "^" in rendered


def test_every_error_code_has_a_hint_or_label():
    for path in BAD:
        with pytest.raises(fplc.SpecError) as caught:
            fplc.load(path)
        for diagnostic in caught.value.errors:
            assert diagnostic.hint or diagnostic.label, (path.name, diagnostic.code)


def test_caret_underlines_the_operator_and_its_parameter():
    text = "fulfillment a, b\nutility = a ∧^-inf b ∧^2 (a)\n"
    spec, diagnostics = fplc.check_text(text, "x.fpl")
    rendered = render_all(diagnostics, text, "x.fpl")
    assert "x.fpl:2:13: error: this chain mixes ∧^-inf and ∧^2" in rendered


def test_unused_names_are_warnings():
    spec = fplc.loads("signal s in [0, 1]\nfulfillment a, b\nlet l = a\nutility = a")
    assert sorted(d.code for d in spec.warnings) == ["FPL200", "FPL201", "FPL202"]
    assert all(d.severity == "warning" for d in spec.warnings)


def test_binary_empty_and_deep_files(tmp_path):
    cases = {
        "binary.fpl": b"\x00\x01\xff\xfe\x80junk",
        "nul.fpl": b"utility = a\x00\n",
        "empty.fpl": b"",
        "deep_parens.fpl": b"fulfillment a\nutility = " + b"(" * 10000 + b"a" + b")" * 10000 + b"\n",
        "deep_not.fpl": b"fulfillment a\nutility = " + b"not " * 10000 + b"a\n",
        "deep_real.fpl": b"signal x in [0,1]\nfulfillment f = " + b"-" * 10000 + b"x\nutility = f\n",
        "deep_emphasis.fpl": b"fulfillment a\nutility = a" + b"^2" * 10000 + b"\n",
        "long_chain.fpl": b"fulfillment a\nutility = " + b" & ".join([b"a"] * 10000) + b"\n",
    }
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        try:
            fplc.load(path)
        except fplc.SpecError as error:
            assert error.errors, name
            str(error)  # rendering never fails either


def test_an_infinite_signal_range_says_how_to_declare_an_unbounded_signal():
    for text in ("signal x in [-inf, inf]\n", "signal x in [0, 1e999]\n"):
        with pytest.raises(fplc.SpecError) as caught:
            fplc.loads(text + "fulfillment f = ramp(x, 0, 1)\nutility = f\n")
        hints = [d.hint for d in caught.value.errors if d.code == "FPL031"]
        assert hints and all("clips each signal to its declared range" in h for h in hints)
