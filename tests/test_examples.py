"""The examples the README points users to work as written."""
from __future__ import annotations

import subprocess
import sys

import numpy as np

from cbfgen.build import C_FLAGS, CompiledObjective
from cbfgen.cli import main
from conftest import GENERATED, REPO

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
