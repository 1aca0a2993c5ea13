"""Every `fpl` block in docs/*.md checks (or fails with the code its `<!-- error: CODE -->` marker names), and the
console examples of docs/language.md print what the page says."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fplc

DOCS = sorted(Path("docs").glob("*.md"))
BLOCK = re.compile(r"(?:<!-- error: (FPL\d+) -->\n)?```fpl\n(.*?)```", re.S)


def blocks():
    for doc in DOCS:
        for number, match in enumerate(BLOCK.finditer(doc.read_text(encoding="utf-8"))):
            yield pytest.param(match.group(1), match.group(2), id=f"{doc.stem}-{number}")


@pytest.mark.parametrize("code,text", list(blocks()))
def test_fpl_blocks_behave_as_marked(code, text):
    spec, diagnostics = fplc.check_text(text, "doc.fpl")
    errors = [d.code for d in diagnostics if d.severity == "error"]
    if code is None:
        assert spec is not None, errors
    else:
        assert code in errors


def test_eval_console_example():
    page = Path("docs/language.md").read_text(encoding="utf-8")
    shown = re.search(r"\$ fplc eval specs/pendulum.fpl angle=0.9 actuation=0.5 --json\n(.*?)```", page, re.S).group(1)
    run = subprocess.run([sys.executable, "-m", "fplc", "eval", "specs/pendulum.fpl", "angle=0.9", "actuation=0.5",
                          "--json"], capture_output=True, text=True)
    # to the last bit only on the CPU kind that printed the page: numpy's SIMD log/exp differ by an ulp across
    # instruction sets (0.6363961030678928 on the docs' machine, ...927 on an AVX2-only AMD EPYC)
    assert flat(json.loads(run.stdout)) == pytest.approx(flat(json.loads(shown)), rel=1e-14)


def flat(tree: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} -> {"a.b": 1}: pytest.approx compares flat mappings only."""
    out = {}
    for key, value in tree.items():
        out.update(flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key: value})
    return out


def test_check_console_example(tmp_path, monkeypatch):
    page = Path("docs/language.md").read_text(encoding="utf-8")
    shown = re.search(r"\$ fplc check broken.fpl\n(.*?)```", page, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    Path("broken.fpl").write_text("fulfillment a, b\nutility = a ∧^2 b\n")
    run = subprocess.run([sys.executable, "-m", "fplc", "check", "broken.fpl"], capture_output=True, text=True)
    assert run.returncode == 1
    assert run.stderr == shown
