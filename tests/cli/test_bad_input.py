"""Bad input to ``cbfgen compile`` through the real command line: files and folders.

The contract (cbfgen/cli/app.py, tests/support/cli.py): ``cbfgen compile`` on a bad file prints
exactly one line ``FILE:LINE: what is wrong and what to do`` on stderr, exits with status 2,
prints no Python traceback and writes nothing to OUT -- not even an empty ``OUT/<name>`` folder,
and an earlier ``OUT/<name>`` is left untouched. With several files of which one is bad, nothing
is written. A file that does not exist and an output folder that cannot be created get one line
too.

Files are passed to the CLI as paths relative to the working directory (``tmp_path``) unless a
test says otherwise, so "the path as given" differs from the absolute path Python would
otherwise print. The bad files themselves are in tests/authoring/test_bad_objective_files.py
(what a file says) and tests/derive/test_underivable_files.py (what does not derive).
"""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from support.cli import assert_one_line_error, cli_env, marked_line, run_compile, snapshot, with_header

GOOD = with_header("""
    sc = Scenario("good", lanes=1, dt=0.01)
    R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
    H1 = sc.human("H1", lane=1, p=-25.0, v=15.0, model=IDM.normal())
    d_min = sc.param("d_min", 30.0)
    sc.require("follow_gap", R1.p - H1.p - sc.ell - d_min, poles=[1.0, 2.0, 3.0])
    """)


def test_bad_file_leaves_earlier_output_untouched(tmp_path):
    """OUT/<name>/ from an earlier run stays exactly as it was; absolute paths are kept as given."""
    out = tmp_path / "out"
    (out / "bad").mkdir(parents=True)
    (out / "bad" / "marker.txt").write_text("earlier output\n")
    before = snapshot(out)
    source = with_header("""
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, -2.0, 3.0])  # <-- error
        """)
    bad = tmp_path / "bad.py"
    bad.write_text(source)
    proc = run_compile([str(bad)], str(out), tmp_path)
    assert_one_line_error(proc, f"{bad}:{marked_line(source)}:", "pole")
    assert snapshot(out) == before
    assert (out / "bad" / "marker.txt").read_text() == "earlier output\n"


def test_missing_file(tmp_path):
    """(13) A file that does not exist: one line naming it (there is no statement to point at)."""
    proc = run_compile(["nowhere/missing.py"], "out", tmp_path)
    line = assert_one_line_error(proc, "nowhere/missing.py:", "no such")
    assert re.match(r"^nowhere/missing\.py: \S", line), line  # no line: it names the file only
    assert not (tmp_path / "out").exists()


def test_unwritable_output_folder(tmp_path):
    """(14) -o under a regular file cannot be created: exit 2, one line, the file untouched."""
    (tmp_path / "good.py").write_text(GOOD)
    (tmp_path / "blocker").write_text("a regular file\n")
    proc = run_compile(["good.py"], "blocker/out", tmp_path)
    line = assert_one_line_error(proc, None, "output")
    assert "blocker/out" in line, line
    assert (tmp_path / "blocker").read_text() == "a regular file\n"


@pytest.mark.parametrize("order", ["good_first", "bad_first"])
def test_good_and_bad_file_write_nothing(tmp_path, order):
    """(15) One good and one bad file: exit 2 and nothing written for the good one either."""
    (tmp_path / "good.py").write_text(GOOD)
    bad_source = with_header("""
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=5, p=-25.0, v=15.0)  # <-- error
        """)
    (tmp_path / "bad.py").write_text(bad_source)
    files = ["good.py", "bad.py"] if order == "good_first" else ["bad.py", "good.py"]
    proc = run_compile(files, "out", tmp_path)
    assert_one_line_error(proc, f"bad.py:{marked_line(bad_source)}:", "lane")
    assert not (tmp_path / "out").exists(), snapshot(tmp_path / "out")
    assert proc.stdout == "", "no summary may be printed for the good file"


def test_good_file_compiles(tmp_path):
    """The good file of (15) on its own really compiles (so (15) tests what it claims)."""
    (tmp_path / "good.py").write_text(GOOD)
    proc = run_compile(["good.py"], "out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "good" / "good.c").is_file()


def test_compile_help():
    proc = subprocess.run(
        [sys.executable, "-m", "cbfgen.cli", "compile", "--help"],
        capture_output=True, text=True, timeout=60, env=cli_env(),
    )
    assert proc.returncode == 0, proc.stderr
    assert "-o" in proc.stdout
    assert "Traceback" not in proc.stdout + proc.stderr
