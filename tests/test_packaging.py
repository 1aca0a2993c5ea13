"""The wheel carries the grammar and the trainer under the fplc package, squatting no generic top-level name."""

import subprocess
import sys
import zipfile


def test_wheel_ships_grammar_and_runtime_inside_fplc(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path)],
        capture_output=True, text=True,
    )
    assert run.returncode == 0, run.stderr
    (wheel,) = tmp_path.glob("fplc-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "fplc/grammar/fpl.lark" in names
    assert "fplc/runtime/__init__.py" in names
    top_level = {name.split("/")[0] for name in names if not name.startswith("fplc-")}
    assert top_level == {"fplc"}


def test_grammar_loads_from_the_installed_package():
    from fplc.parser import grammar

    assert grammar().options.parser == "lalr"
