"""The package's layout: its layers and the absence of cycles (import-linter's contracts in
pyproject.toml), and the old module names that still import (cbfgen.moved)."""
from __future__ import annotations

import ast
import importlib
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from cbfgen.moved import MOVED

from support.paths import REPO


def test_the_layers_and_acyclic_contracts_hold():
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if lint is None:
        pytest.skip("import-linter is not installed (bash scripts/setup.sh installs it)")
    proc = subprocess.run([lint, "--no-cache"], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "0 broken" in proc.stdout


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_module_name_imports_the_module_at_its_new_home(old):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sys.modules.pop(old, None)
        module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED[old])
    assert any(issubclass(w.category, DeprecationWarning) and MOVED[old] in str(w.message) for w in caught)


def test_no_module_of_cbfgen_imports_an_old_name():
    for path in sorted((REPO / "cbfgen").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            for name in names:
                assert name not in MOVED, f"{path.relative_to(REPO)}:{node.lineno}: imports {name}, now {MOVED[name]}"


def test_test_modules_share_helpers_only_through_support():
    """A test module imports neither conftest nor another test module: what tests share lives
    in tests/support (a name imported from conftest broke collection twice after merges)."""
    tests = REPO / "tests"
    modules = {p.stem for p in tests.rglob("test_*.py")}
    found = []
    for path in sorted(tests.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            found += [f"{path.relative_to(REPO)}:{node.lineno}: {n}" for n in names
                      if n.split(".")[0] == "conftest" or n.split(".")[0] in modules]
    assert not found, found


def test_every_module_of_cbfgen_imports():
    """Each module imports on its own (a name renamed elsewhere left cbfgen.studies.waves_report,
    which no other test imported, failing at import)."""
    import pkgutil

    import cbfgen

    failed = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for module in pkgutil.walk_packages(cbfgen.__path__, "cbfgen."):
            if module.name.endswith("__main__"):
                continue
            try:
                importlib.import_module(module.name)
            except Exception as exc:  # noqa: BLE001 - every failure is reported, with its module
                failed.append(f"{module.name}: {exc!r}")
    assert not failed, failed
