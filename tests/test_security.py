"""Nothing a spec says, nor its file name, runs as code; nothing fplc writes replaces a file that is not its own.

The code-execution tests plant a payload that would create a marker file if any of it ran, then import the
generated module (in-process and from `fplc compile`'s output) and assert that the marker never appears.
"""

import ast
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fplc
from fplc.backends import generate_source

# Every character that ends a line for Python's tokenizer or for str.splitlines() (linecache, editors).
LINE_ENDINGS = ["\r", "\n", "\r\n", "\v", "\f", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029"]
SPEC = "fulfillment a, b\nutility = a ∧^-1 b\n"
EXAMPLES = max(1, int(30 * float(os.environ.get("FPLC_TEST_EXAMPLES", "1"))))


def payload(marker: Path, ending: str) -> str:
    """Text that, were the part after `ending` a line of Python, would create `marker`."""
    return f"x{ending}open({str(marker)!r}, 'w').close() #"


def run_fplc(*args, cwd=None, stdin=None):
    return subprocess.run([sys.executable, "-m", "fplc", *args], capture_output=True, text=True, cwd=cwd,
                          input=stdin, env={**os.environ, "PYTHONPATH": str(Path.cwd())})


def statements(source: str) -> str:
    """The module's code with every comment dropped: user text must change nothing else."""
    return ast.dump(ast.parse(source))


@pytest.mark.parametrize("ending", LINE_ENDINGS)
def test_comment_with_a_line_ending_does_not_run_in_process(tmp_path, ending):
    marker = tmp_path / "marker"
    text = f"# {payload(marker, ending)}\n" + SPEC
    try:
        spec = fplc.loads(text)
    except fplc.SpecError:  # \r and \n end the comment, so the payload is a line of FPL: a syntax error
        assert ending in ("\r", "\n", "\r\n")
        return
    compiled = spec.compile("numpy")
    assert float(compiled.utility([[1.0, 1.0]])[0]) == pytest.approx(1.0)
    assert not marker.exists()
    assert statements(compiled.source) == statements(generate_source(fplc.loads(SPEC), "numpy"))


@pytest.mark.parametrize("ending", LINE_ENDINGS)
def test_name_with_a_line_ending_does_not_run_in_process(tmp_path, ending):
    marker = tmp_path / "marker"
    spec = fplc.loads(SPEC, name=payload(marker, ending) + ".fpl")
    spec.compile("numpy")
    assert not marker.exists()
    assert statements(spec.compile("numpy").source) == statements(generate_source(fplc.loads(SPEC), "numpy"))


def test_loads_normalises_line_endings_as_files_do(tmp_path):
    text = "fulfillment a, b\r\nlet m = a ∧ b\rutility = m\r\n"
    path = tmp_path / "crlf.fpl"
    path.write_bytes(text.encode())
    from_text, from_file = fplc.loads(text), fplc.load(path)
    assert from_text.source == from_file.source == "fulfillment a, b\nlet m = a ∧ b\nutility = m\n"
    assert from_text.utility == from_file.utility


@pytest.mark.skipif(sys.platform == "win32", reason="file names with control characters")
def test_crafted_file_name_compiled_by_the_cli_does_not_run(tmp_path):
    marker = tmp_path / "marker"
    name = "evil\rimport os; open('marker', 'w').close() #.fpl"
    (tmp_path / name).write_text(SPEC)
    run = run_fplc("compile", name, "-t", "numpy", "-o", "out.py", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    source = (tmp_path / "out.py").read_text()
    assert "\\x0dimport os" in source
    imported = subprocess.run([sys.executable, "-c", "import out; print(out.utility([[1.0, 0.5]]))"],
                              cwd=tmp_path, capture_output=True, text=True)
    assert imported.returncode == 0, imported.stderr
    assert not marker.exists()


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.lists(st.sampled_from(LINE_ENDINGS) | st.characters(), max_size=30).map("".join),
       comment=st.lists(st.sampled_from(LINE_ENDINGS[3:]) | st.characters(blacklist_characters="\r\n"),
                        max_size=40).map("".join))
def test_generated_code_for_any_name_and_comment_imports_without_side_effects(tmp_path, name, comment):
    marker = tmp_path / "marker"
    evil = "".join(payload(marker, e) for e in LINE_ENDINGS[3:])
    spec = fplc.loads(f"# {comment}{evil}\n{SPEC}# {evil}{comment}\n", name=name + evil)
    source = generate_source(spec, "numpy")
    namespace: dict = {}
    exec(compile(source, "<test>", "exec"), namespace)
    assert not marker.exists()
    assert statements(source) == statements(generate_source(fplc.loads(SPEC), "numpy"))
    assert len(source.splitlines()) == source.count("\n")  # no line break but "\n" anywhere in the module


# ---------------------------------------------------------------------------------------------- no clobbering
def test_compile_refuses_to_overwrite_the_spec(tmp_path):
    spec = tmp_path / "spec.fpl"
    spec.write_text(SPEC)
    run = run_fplc("compile", str(spec), "-t", "numpy", "-o", str(spec))
    assert run.returncode == 2 and "--force" in run.stderr and "Traceback" not in run.stderr
    assert spec.read_text() == SPEC


def test_compile_refuses_a_file_it_did_not_write_but_replaces_its_own(tmp_path):
    spec, out = tmp_path / "spec.fpl", tmp_path / "mine.py"
    spec.write_text(SPEC)
    out.write_text("print('hand-written code')\n")
    run = run_fplc("compile", str(spec), "-t", "numpy", "-o", str(out))
    assert run.returncode == 2 and "not written by fplc" in run.stderr
    assert out.read_text() == "print('hand-written code')\n"
    assert run_fplc("compile", str(spec), "-t", "numpy", "-o", str(out), "--force").returncode == 0
    first = out.read_text()
    assert first.startswith('"""An FPL spec compiled for numpy by fplc')
    spec.write_text(SPEC.replace("-1", "-2"))
    assert run_fplc("compile", str(spec), "-t", "numpy", "-o", str(out)).returncode == 0  # its own output
    assert out.read_text() != first and "∧^-2" in out.read_text()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # the atomic write left nothing


def test_compile_into_a_read_only_folder_is_a_usage_error(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root ignores permissions")
    spec, folder = tmp_path / "spec.fpl", tmp_path / "locked"
    spec.write_text(SPEC)
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        run = run_fplc("compile", str(spec), "-t", "numpy", "-o", str(folder / "out.py"))
    finally:
        folder.chmod(stat.S_IRWXU)
    assert run.returncode == 2 and "cannot write" in run.stderr and "Traceback" not in run.stderr


def test_fmt_writes_atomically_keeps_the_mode_and_refuses_read_only_files(tmp_path):
    path = tmp_path / "spec.fpl"
    path.write_text("fulfillment a,b\nutility = a &^-1 b\n")
    path.chmod(0o640)
    run = run_fplc("fmt", str(path))
    assert run.returncode == 0, run.stderr
    assert path.read_text() == SPEC and stat.S_IMODE(path.stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.fpl"]
    path.write_text("fulfillment a,b\nutility = a &^-1 b\n")
    path.chmod(0o444)
    run = run_fplc("fmt", str(path))
    assert run.returncode == 1 and "read-only" in run.stderr and "Traceback" not in run.stderr
    assert path.read_text() == "fulfillment a,b\nutility = a &^-1 b\n"


def test_fmt_rewrites_only_fpl_files_without_force(tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("# a shell comment   \n\n\n# parses as an empty spec\n")
    before = notes.read_text()
    run = run_fplc("fmt", str(notes))
    assert run.returncode == 2 and "--force" in run.stderr
    assert notes.read_text() == before
    assert run_fplc("fmt", str(notes), "--force").returncode == 0
    assert notes.read_text() == "# a shell comment\n\n# parses as an empty spec\n"
