"""Fuzzed objective files through the real command line (issue 11).

Random truncations and mutations of the shipped objectives (objectives/*.py), drawn from a
seeded numpy Generator, go through ``python -m cbfgen.cli compile FILE -o OUT``. Each must end
with exit 0 and every ``OUT/<name>/`` complete, or with exit 2, exactly one line on stderr that
names the file, and nothing in OUT; never a traceback, and never a partly written folder.

CI runs ``CI_RUNS`` mutants; ``CBFGEN_HYPOTHESIS_EXAMPLES=N`` (the flag of the property tests)
runs N/10 of them, with other seeds.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from support.cli_process import run_cbfgen

REPO = Path(__file__).resolve().parents[2]
OBJECTIVES = sorted((REPO / "objectives").glob("*.py"))
CI_RUNS = 30
_FLAG = os.environ.get("CBFGEN_HYPOTHESIS_EXAMPLES")
RUNS = max(CI_RUNS, int(_FLAG) // 10) if _FLAG else CI_RUNS
SEED = 20261111 if not _FLAG else 20261111 + int(_FLAG)
EXPECTED_FILES = ("{}.h", "{}.c", "{}.py", "CMakeLists.txt", "manifest.json", "derivation.md")

NUMBERS = ["0", "-1", "0.0", "-0.0", "1e308", "1e-300", "float('nan')", "float('inf')", "3", "'a'",
           "None", "[]", "True", "10**400"]
NAMES = ["sqrt", "theta_default", "count", "x", "f", "R1", "H1", "H9", "sc", "IDM", "Scenario",
         "__import__", "print", "exp", "None"]
STRINGS = ["''", "'x y'", "'1bad'", "'sqrt'", "'m1'", "'p_R1 - p_H1'", "'__import__(\"os\")'",
           "'p_R1 ** 0.5'", "'R1'"]
INSERTS = list("()[]{},.:'\"#\\ \t\n=+-*/") + ["\n    ", "**", "lambda: 0"]


def _replace_match(text: str, pattern: str, choices: list[str], rng: np.random.Generator) -> str:
    found = list(re.finditer(pattern, text))
    if not found:
        return text
    m = found[rng.integers(len(found))]
    return text[:m.start()] + choices[rng.integers(len(choices))] + text[m.end():]


def mutate(text: str, rng: np.random.Generator) -> tuple[str, str]:
    """One random change to an objective file; (how, new text)."""
    lines = text.splitlines(keepends=True)
    how = ["truncate", "truncate_line", "delete_line", "duplicate_line", "number", "name", "string",
           "operator", "insert"][rng.integers(9)]
    if how == "truncate":
        return how, text[:rng.integers(len(text))]
    if how == "truncate_line":
        return how, "".join(lines[:rng.integers(len(lines))])
    if how in ("delete_line", "duplicate_line"):
        i = rng.integers(len(lines))
        return how, "".join(lines[:i] + ([] if how == "delete_line" else [lines[i]] * 2) + lines[i + 1:])
    if how == "number":
        return how, _replace_match(text, r"(?<![\w.])\d+(?:\.\d+)?(?:e-?\d+)?", NUMBERS, rng)
    if how == "name":
        names = sorted(set(re.findall(r"\b[A-Za-z_]\w*\b", text))) + NAMES
        return how, _replace_match(text, r"\b[A-Za-z_]\w*\b", names, rng)
    if how == "string":
        return how, _replace_match(text, r"\"[^\"\n]*\"|'[^'\n]*'", STRINGS, rng)
    if how == "operator":
        return how, _replace_match(text, r">=|<=|\*\*|[-+*/]", [">=", "<=", "**", "+", "-", "*", "/", "//"], rng)
    i = rng.integers(len(text) + 1)
    return how, text[:i] + INSERTS[rng.integers(len(INSERTS))] + text[i:]


def _cases() -> list[tuple[str, str, str]]:
    rng = np.random.default_rng(SEED)
    cases = []
    for k in range(RUNS):
        path = OBJECTIVES[rng.integers(len(OBJECTIVES))]
        how, text = mutate(path.read_text(), rng)
        if rng.random() < 0.3:  # sometimes two changes
            how2, text = mutate(text, rng)
            how = f"{how}+{how2}"
        cases.append((f"{k}-{path.stem}-{how}", path.name, text))
    return cases


CASES = _cases()


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_mutated_objective_compiles_or_gives_one_line(case, tmp_path):
    _, filename, text = case
    (tmp_path / filename).write_text(text)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO))  # $CBFGEN_CACHE: the session's shared cache
    result = run_cbfgen(["compile", filename, "-o", "out"], cwd=tmp_path, env=env, timeout=300)
    shown = f"--- {filename} ---\n{text}\n--- exit {result.returncode}; stderr ---\n{result.stderr}"
    assert "Traceback" not in result.stderr + result.stdout, shown
    assert result.returncode in (0, 2), shown
    if result.returncode == 2:
        assert result.stderr.endswith("\n") and result.stderr.count("\n") == 1, shown
        assert result.stderr.startswith(filename), shown
        assert not out.exists() or not any(out.iterdir()), f"{shown}\nOUT: {sorted(out.iterdir())}"
        return
    assert result.stderr == "", shown
    folders = sorted(out.iterdir())
    assert folders, shown
    for folder in folders:  # complete, and no temporary left beside them
        assert folder.is_dir() and not folder.name.startswith("."), f"{shown}\n{folders}"
        name = folder.name
        assert sorted(p.name for p in folder.iterdir()) == sorted(f.format(name) for f in EXPECTED_FILES), shown
        assert json.loads((folder / "manifest.json").read_text())["name"] == name
