"""The examples the README points users to work as written."""
from __future__ import annotations

import ast
import importlib.util
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cbfgen.build import C_FLAGS, CompiledObjective
from cbfgen.cli import main

from support.paths import GENERATED, REPO

EXAMPLES = REPO / "examples"


def test_call_python_example_prints_the_m1_rows():
    out = subprocess.run([sys.executable, str(EXAMPLES / "call_python.py"), str(GENERATED / "m1")],
                         capture_output=True, text=True, check=True).stdout
    assert "constraints: ('front', 'back')" in out and "A = [[106.0," in out


def test_call_c_example_builds_strictly_and_agrees_with_python(tmp_path):
    exe = tmp_path / "m1_demo"
    subprocess.run(["cc", *C_FLAGS, "-I", str(GENERATED / "m1"), str(EXAMPLES / "call_c" / "main.c"),
                    str(GENERATED / "m1" / "m1.c"), "-lm", "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    rows = [line for line in out.splitlines() if line.startswith("row")]
    py = CompiledObjective(GENERATED / "m1", "python")
    x = np.zeros(py.nx)
    for name, value in dict(p_R1=0, v_R1=30, p_H1=-30, v_H1=30, p_R2=-5, v_R2=30, p_H2=-35, v_H2=30).items():
        x[py.manifest["state"].index(name)] = value
    _, b = py.qp_setup(x)
    for row, expected in zip(rows, b):
        assert float(row.split(">=")[1].split()[0]) == np.round(expected, 6)


def test_casadi_example_generates_the_committed_m1_code(tmp_path):
    assert main(["compile", str(EXAMPLES / "m1_casadi.py"), "-o", str(tmp_path)]) == 0
    for name in ("m1.c", "m1.h", "m1.py"):
        assert (tmp_path / "m1" / name).read_text() == (GENERATED / "m1" / name).read_text()


def test_custom_model_example_compiles(tmp_path, capsys):
    assert main(["compile", str(EXAMPLES / "custom_model.py"), "-o", str(tmp_path)]) == 0
    assert "wary: 2 robots, 1 human" in capsys.readouterr().out
    text = (tmp_path / "wary" / "derivation.md").read_text()
    assert "Direct-influence rule for H1 (its model depends on R1, R2)" in text


def test_sumo_drop_in_example_drives_the_robot_in_a_users_sumo_loop(tmp_path):
    """The README's drop-in loop: SUMO's own configuration written by `cbfgen simulate --engine
    sumo`, then only TraCI and the generated C controller. It meets S1 when cbfgen's own SUMO run
    does (Clarabel there, the C controller's QP here: the same QP solved two ways)."""
    assert main(["simulate", str(REPO / "objectives" / "s1.py"), "--engine", "sumo", "--no-plots",
                 "--out", str(tmp_path / "s1")]) == 0
    summary = __import__("json").loads((tmp_path / "s1" / "summary.json").read_text())
    out = subprocess.run([sys.executable, str(EXAMPLES / "sumo_drop_in.py"), str(REPO / "objectives" / "s1.py"),
                          str(tmp_path / "s1" / "sumo" / "run.sumocfg")], capture_output=True, text=True,
                         check=True, cwd=tmp_path).stdout
    met = float(out.split("objective met at ")[1].split(" s")[0])
    assert abs(met - summary["met_at_s"]) <= 0.02


# -- every example runs with the command its docstring gives ----------------------------------
COMMAND = re.compile(r"^\s*((?:cbfgen|python) .+?)\s*(?:#.*)?$")  # an indented command line
INLINE_COMMAND = re.compile(r"(?<!`)`((?:cbfgen|python) [^`]+)`(?!`)")  # not ``literal`` prose
SHORT_HORIZON_S = "2"


def docstring_commands(path) -> list[list[str]]:
    """The shell commands of an example's module docstring, each split at ``&&``, as argument
    lists: indented lines and inline code that start with ``cbfgen`` or ``python``."""
    doc = ast.get_docstring(ast.parse(path.read_text()), clean=False) or ""
    lines = []
    for line in doc.splitlines():
        inline = INLINE_COMMAND.findall(line)
        match = COMMAND.match(line) if line.startswith("    ") else None
        lines += inline if inline else [match.group(1)] if match else []
    return [shlex.split(part) for line in lines for part in line.split("&&")]


def place(arg: str, tmp: Path) -> str:
    """An output path of a docstring (``/tmp/out...``, ``out/...``) moved under ``tmp``."""
    for root, folder in (("/tmp/out", tmp / "tmp_out"), ("out", tmp / "out")):
        if arg == root or arg.startswith(root + "/"):
            return str(folder) + arg[len(root):]
    return arg


def runnable(argv: list[str], tmp: Path) -> list[str]:
    """The command as this test runs it: ``cbfgen`` and ``python`` are this interpreter, the
    outputs go under ``tmp``, and a simulation is cut to a short horizon without figures."""
    head = {"cbfgen": [sys.executable, "-m", "cbfgen.cli"], "python": [sys.executable]}[argv[0]]
    rest = [place(a, tmp) for a in argv[1:]]
    if rest[0] == "simulate" and "--horizon" not in rest:
        rest += ["--horizon", SHORT_HORIZON_S, "--no-plots"]
    return head + rest


#: Examples of an optional extra, by the module it needs: skipped only where it is absent.
NEEDS = {"gym_filter": "gymnasium"}
PY_EXAMPLES = [pytest.param(p, marks=pytest.mark.skipif(importlib.util.find_spec(NEEDS[p.stem]) is None,
                                                       reason=f"needs {NEEDS[p.stem]} (an optional extra)"))
               if p.stem in NEEDS else p for p in sorted(EXAMPLES.glob("*.py"))]


@pytest.mark.parametrize("path", PY_EXAMPLES, ids=lambda p: p.stem)
def test_example_runs_with_the_command_its_docstring_gives(path, tmp_path):
    commands = docstring_commands(path)
    assert any(path.name in " ".join(c) for c in commands), f"{path.name}: no command in its docstring runs it"
    for argv in commands:
        if argv[0] == "less":  # the page a reader is sent to must be there
            (page,) = argv[1:]
            assert Path(place(page, tmp_path)).stat().st_size > 0
            continue
        cmd = runnable(argv, tmp_path)
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, f"{' '.join(argv)}\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr
        if argv[:2] == ["cbfgen", "simulate"]:
            out = Path(cmd[cmd.index("--out") + 1])
            summary = json.loads((out / "summary.json").read_text())
            assert summary["horizon_s"] == float(SHORT_HORIZON_S) and summary["collisions"] == 0


def test_docstring_commands_are_read_as_written():
    assert docstring_commands(EXAMPLES / "custom_model.py") == [
        ["cbfgen", "compile", "examples/custom_model.py", "-o", "/tmp/out"],
        ["less", "/tmp/out/wary/derivation.md"],
        ["cbfgen", "simulate", "examples/custom_model.py", "--out", "out/wary"]]
    tmp = Path("/x")
    assert [place(a, tmp) for a in ("/tmp/out", "/tmp/out/wary/derivation.md", "out/s1/sumo/run.sumocfg",
                                    "objectives/s1.py", "/tmp/output")] == [
        "/x/tmp_out", "/x/tmp_out/wary/derivation.md", "/x/out/s1/sumo/run.sumocfg", "objectives/s1.py",
        "/tmp/output"]
    assert docstring_commands(EXAMPLES / "m1_casadi.py") == [
        ["cbfgen", "compile", "examples/m1_casadi.py", "-o", "/tmp/out"]]
    assert docstring_commands(EXAMPLES / "sumo_drop_in.py")[1] == [
        "python", "examples/sumo_drop_in.py", "objectives/s1.py", "out/s1/sumo/run.sumocfg"]
