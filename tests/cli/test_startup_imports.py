"""What a command imports before it does its work: matplotlib only for figures and animations,
scipy.stats only for the studies' tests (BENCHMARKS.md §14, the start-up regression).

Each check runs in a fresh interpreter, so that what other tests imported does not count.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from support.paths import REPO

#: Imported only by the work that needs them (figures, animations, a paired test).
HEAVY = ("matplotlib", "scipy.stats")


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, capture_output=True, text=True)


def test_importing_cbfgen_and_its_command_line_imports_neither_matplotlib_nor_scipy_stats():
    proc = run_python(f"""
        import sys
        import cbfgen, cbfgen.cli, cbfgen.cli.app
        from cbfgen.cli import main
        print(sorted(m for m in {HEAVY!r} if m in sys.modules))
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize("command", [
    ["simulate", "objectives/m1.py", "--qp", "c", "--horizon", "0.1", "--no-plots"],
    ["traffic", "objectives/harmonize.py", "--cars", "20", "--horizon", "0.5", "--no-plots"],
], ids=["simulate", "traffic"])
def test_a_run_without_plots_imports_no_matplotlib(command, tmp_path):
    proc = run_python(f"""
        import sys
        from cbfgen.cli.app import main
        status = main({command + ["--out", str(tmp_path / "out")]!r})
        print(status, sorted(m for m in {HEAVY!r} if m in sys.modules))
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "0 []", proc.stdout


def test_a_run_with_plots_still_makes_its_figures(tmp_path):
    proc = run_python(f"""
        import sys
        from cbfgen.cli.app import main
        status = main(["simulate", "objectives/m1.py", "--qp", "c", "--horizon", "0.1",
                       "--out", {str(tmp_path / "out")!r}])
        print(status, "matplotlib" in sys.modules)
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "0 True", proc.stdout
    assert sorted(p.name for p in (tmp_path / "out").glob("*.png"))
