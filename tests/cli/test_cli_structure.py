"""The command line's modules depend one way: app -> reproduce -> common, app -> common.

Each check runs in a fresh interpreter, so that modules other tests imported do not hide a cycle.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from support.paths import REPO


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO,
                          capture_output=True, text=True)


def test_cli_reproduce_imports_without_cli():
    proc = run_python("""
        import sys
        sys.modules["cbfgen.cli.app"] = None  # any `import cbfgen.cli.app` now fails
        import cbfgen.cli.reproduce
        assert callable(cbfgen.cli.reproduce.reproduce_command)
        print("ok")
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


@pytest.mark.parametrize("blocked", ["cbfgen.cli.app", "cbfgen.cli.reproduce"])
def test_cli_common_imports_without_the_commands(blocked):
    proc = run_python(f"""
        import sys
        sys.modules[{blocked!r}] = None
        import cbfgen.cli.common
        for name in cbfgen.cli.common.__all__:
            assert hasattr(cbfgen.cli.common, name), name
        print("ok")
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_cli_imports_cli_reproduce_only_when_reproduce_runs():
    proc = run_python("""
        import sys
        from cbfgen.cli import main
        assert "cbfgen.cli.reproduce" not in sys.modules
        assert "cbfgen.cli.common" in sys.modules
        print("ok")
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_the_commands_share_one_set_of_helpers():
    import cbfgen.cli.app as cli
    import cbfgen.cli.common as common
    import cbfgen.cli.reproduce as reproduce

    assert set(common.__all__) == {"OneLineParser", "OPTION_DEFAULTS", "check_horizon", "objectives_folder",
                                   "progress_bar", "run_options", "remove_created_empty_folders", "writable_folder"}
    assert reproduce.objectives_folder is common.objectives_folder
    assert cli.writable_folder is common.writable_folder
    assert cli.run_options is common.run_options
    assert reproduce.writable_folder is common.writable_folder
    assert reproduce.run_options is common.run_options
    assert reproduce.progress_bar is common.progress_bar
    for old in ("_writable_folder", "_run_options", "_progress_bar"):
        assert not hasattr(cli, old) and not hasattr(reproduce, old), old
