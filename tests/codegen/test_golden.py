"""generated/ is exactly what cbfgen generates from objectives/ now, in any process.

To update after an intended change: `cbfgen compile objectives/*.py -o generated` (see README).
"""
from __future__ import annotations

import os
import subprocess
import sys

from cbfgen.cli import main

from support.paths import GENERATED, OBJECTIVES, REPO


def test_generated_matches_objectives(capsys):
    rc = main(["compile", *map(str, OBJECTIVES), "-o", str(GENERATED), "--check"])
    assert rc == 0, capsys.readouterr().err


def test_generation_does_not_depend_on_the_hash_seed():
    """SymPy's CSE and printing must not depend on set iteration order."""
    env = dict(os.environ, PYTHONHASHSEED="4242")
    files = [str(p.relative_to(REPO)) for p in OBJECTIVES]
    result = subprocess.run(
        [sys.executable, "-m", "cbfgen.cli", "compile", *files, "-o", "generated", "--check"],
        cwd=REPO, env=env, capture_output=True, text=True,
    )
    assert result.returncode == 0, result.stderr


def test_check_reports_a_difference(tmp_path, capsys):
    out = tmp_path / "gen"
    assert main(["compile", str(REPO / "objectives" / "s2.py"), "-o", str(out)]) == 0
    c_file = out / "s2" / "s2.c"
    c_file.write_text(c_file.read_text().replace("return S2_OK;", "return 0;"))
    assert main(["compile", str(REPO / "objectives" / "s2.py"), "-o", str(out), "--check"]) == 1
    assert "s2.c: differs" in capsys.readouterr().err
