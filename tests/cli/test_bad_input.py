"""Bad objective files through the real command line.

The contract (cbfgen/cli/app.py): ``cbfgen compile`` on a bad file prints exactly one line
``FILE:LINE: what is wrong and what to do`` on stderr, exits with status 2, prints no Python
traceback and writes nothing to OUT -- not even an empty ``OUT/<name>`` folder, and an earlier
``OUT/<name>`` is left untouched. With several files of which one is bad, nothing is written.

Every case is a small objective file written into ``tmp_path``; the offending statement carries
the comment ``# <-- error`` so the expected line number is read from the source itself. Files are
passed to the CLI as paths relative to the working directory (``tmp_path``) unless a test says
otherwise, so "the path as given" differs from the absolute path Python would otherwise print.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

MARK = "# <-- error"
EXIT_USAGE = 2

HEADER = "import sympy\nfrom cbfgen import IDM, Scenario\n"


def _source(body: str) -> str:
    return HEADER + textwrap.dedent(body).lstrip("\n")


def _marked_line(source: str) -> int:
    lines = [i for i, text in enumerate(source.splitlines(), start=1) if MARK in text]
    assert len(lines) == 1, "a case must mark exactly one line"
    return lines[0]


@dataclass(frozen=True)
class Case:
    id: str
    body: str  # the objective file, after HEADER
    keyword: str  # a word of the problem that the message must contain (case-insensitive)
    line: int | None = None  # expected line when no line is marked (e.g. "defines no objective")
    raw: bool = False  # body is the whole file (no HEADER)

    @property
    def source(self) -> str:
        return textwrap.dedent(self.body).lstrip("\n") if self.raw else _source(self.body)

    @property
    def expected_line(self) -> int:
        return self.line if self.line is not None else _marked_line(self.source)


# A valid two-car setting most cases start from: R1 leads H1 in lane 1 of 2.
CASES = [
    # (1) a Python syntax error
    Case("syntax_error", """
        sc = Scenario("bad", lanes=1 dt=0.01)  # <-- error
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        """, "syntax"),
    # (2) a file that defines no Scenario: no statement is responsible, so line 1
    Case("no_scenario", """
        import math

        gap = math.sqrt(2.0)
        """, "no objective", line=1),
    # (3a) an unknown car in a string psi
    Case("unknown_car_in_string_psi", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", "p_R9 - p_H1", poles=[1.0, 2.0, 3.0])  # <-- error
        """, "unknown"),
    # (3b) an undeclared sympy.Symbol inside psi
    Case("unknown_symbol_in_psi", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        foo = sympy.Symbol("foo")
        sc.require("gap",  # <-- error
                   R1.p - H1.p - foo,
                   poles=[1.0, 2.0, 3.0])
        """, "unknown"),
    # (4) not affine in u: psi = v_R1^2 - 100 has level 1, so b = 2 and
    #     D^2 psi = 2 u_R1^2 + 2 v_R1 u̇_R1, quadratic in u_R1.
    #     (With order=1, D psi = 2 v_R1 u_R1 is affine -- that one compiles.)
    Case("not_affine_in_u", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("speed", R1.v**2 - 100, poles=[1.0, 2.0])  # <-- error
        """, "affine"),
    # (5) only background cars in psi: no robot control reaches the CBF row
    Case("no_influence", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("bg_gap", B1.p - B2.p - 10, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "influence"),
    # (6a) a jerk constraint differentiated once more
    Case("past_jerk_human_jerk", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("calm", 5 - H1.jerk, order=1, poles=[1.0])  # <-- error
        """, "jerk"),
    # (6b) a position constraint differentiated four times (D of u̇)
    Case("past_jerk_order_4", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, order=4,  # <-- error
                   poles=[1.0, 2.0, 3.0, 4.0])
        """, "jerk"),
    # (7a) a car name that is not a C identifier
    Case("car_name_not_identifier", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R-1", lane=1, p=0.0, v=15.0)  # <-- error
        """, "C identifier"),
    # (7b) a parameter name that is not a C identifier
    Case("param_name_not_identifier", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        x2 = sc.param("2x", 10.0)  # <-- error
        """, "C identifier"),
    # (7c) a scenario name that is not a C identifier
    Case("scenario_name_not_identifier", """
        sc = Scenario(  # <-- error
            "my objective", lanes=1)
        """, "C identifier"),
    # (8) two cars in the same place: same lane, 3 m apart (< ℓ = 5 m); the second is at fault
    Case("cars_overlap", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-3.0, v=15.0)  # <-- error
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        """, "overlap"),
    # (9) a non-positive pole
    Case("non_positive_pole", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 0.0, 3.0])  # <-- error
        """, "pole"),
    # (10) a runtime error in user code, at its own line
    Case("name_error", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "NameError"),
    # (10b) a runtime error raised inside a function of the file: the deepest line of the file
    Case("zero_division_in_helper", """
        def gap_for(speed):
            return 30.0 / speed  # <-- error

        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        d = sc.param("d", gap_for(0.0))
        """, "ZeroDivisionError"),
    # (11) a lane that does not exist
    Case("lane_does_not_exist", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=3, p=-25.0, v=15.0)  # <-- error
        """, "lane"),
    # (12) the wrong number of poles: a position psi has b = 3
    Case("wrong_number_of_poles", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0])  # <-- error
        """, "poles"),
    # -- more bad psi and user errors. The wording of these messages is not fixed, so only
    #    the contract is checked (keyword "" matches any message).
    # an undefined SymPy function of the state
    Case("psi_undefined_function", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        g = sympy.Function("g")
        sc.require("gap", g(R1.p - H1.p) - 10, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "undefined function"),
    # the same function as the whole psi: its class has __module__ None
    Case("psi_is_undefined_function", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        g = sympy.Function("g")
        sc.require("gap", g(R1.p - H1.p), poles=[1.0, 2.0, 3.0])  # <-- error
        """, "undefined function"),
    # |gap|: its derivatives bring sign() and DiracDelta, which have no code
    Case("psi_abs", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", sympy.Abs(R1.p - H1.p) - 10, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "differentiable"),
    # a division by zero in SymPy gives zoo (complex infinity), not an exception
    Case("psi_divided_by_zero", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", (R1.p - H1.p) / 0, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "infinite"),
    # a complex constant
    Case("psi_complex", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - sympy.I, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "complex"),
    # a user parameter with the name of a model parameter (both would be T_H1 in θ)
    Case("param_clashes_with_model_param", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        T = sc.param("T_H1", 2.0)  # <-- error
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10 * T, poles=[1.0, 2.0, 3.0])
        """, "declared twice"),
    # a parameter with the name of a state of a car declared later
    Case("param_clashes_with_state", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        v = sc.param("v_H1", 2.0)  # <-- error
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        """, "state"),
    # names the upper-case C macros could not tell apart
    Case("names_differ_in_case", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        r1 = sc.robot("r1", lane=2, p=0.0, v=15.0)  # <-- error
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        """, "case"),
    # sys.exit in the file is an error at its line, not a silent exit code
    Case("sys_exit", """
        import sys
        sc = Scenario("bad", lanes=1)
        sys.exit(3)  # <-- error
        """, "exit"),
    # an exception whose message spans lines must still give one line
    Case("multiline_exception_message", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        raise ValueError("first line\\nsecond line")  # <-- error
        """, "ValueError"),
    # role objectives (cbfgen.authoring.roles): a human role ahead of the robot, a position that
    # contradicts its relation, a fixed car declared in a role scenario
    Case("role_human_ahead_of_the_robot", """
        from cbfgen import RoleScenario
        sc = RoleScenario("bad")
        R = sc.role("R", robot=True, v=30.0)
        H = sc.role("H", ahead_of=R, kind="human", v=30.0)  # <-- error
        """, "behind="),
    Case("role_position_contradicts_its_relation", """
        from cbfgen import RoleScenario
        sc = RoleScenario("bad")
        R = sc.role("R", robot=True, v=30.0)
        H = sc.role("H", behind=R, kind="human", p=25.0, v=30.0)  # <-- error
        sc.require("gap", R.p - H.p - 30.0, poles=[1.0, 2.0, 3.0])
        """, "does not put it behind R"),
    Case("role_scenario_with_a_fixed_car", """
        from cbfgen import RoleScenario
        sc = RoleScenario("bad")
        R = sc.role("R", robot=True, v=30.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=30.0)  # <-- error
        """, "sc.role"),
    # sc.minimize (a cost term w e^2, e derived like a constraint's g): bad weights and expressions
    Case("minimize_weight_zero", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.jerk, weight=0.0)  # <-- error
        """, "> 0"),
    Case("minimize_weight_negative", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.jerk, weight=-2.0)  # <-- error
        """, "> 0"),
    Case("minimize_weight_nan", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.jerk, weight=float("nan"))  # <-- error
        """, "weight"),
    Case("minimize_weight_inf", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.jerk, weight=float("inf"))  # <-- error
        """, "weight"),
    Case("minimize_weight_not_a_number", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.jerk, weight="1")  # <-- error
        """, "weight"),
    Case("minimize_comparison", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.jerk >= 1.0)  # <-- error
        """, "comparison"),
    Case("minimize_not_scalar", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(sympy.Matrix([H1.jerk, H1.f]))  # <-- error
        """, "expression"),
    Case("minimize_not_affine", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(R1.v**2 - 100, poles=[1.0, 2.0])  # <-- error
        """, "affine"),
    Case("minimize_no_influence", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(B1.p - B2.p, poles=[1.0, 2.0, 3.0])  # <-- error
        """, "influence"),
    Case("minimize_needs_poles", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.v - 25.0)  # <-- error
        """, "poles"),
    Case("minimize_twice", """
        sc = Scenario("bad", lanes=2)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        B1 = sc.background("B1", lane=2, p=20.0, v=15.0)
        B2 = sc.background("B2", lane=2, p=0.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
        sc.minimize(H1.f, name="calm", poles=[1.0])
        sc.minimize(H1.jerk, name="calm")  # <-- error
        """, "twice"),
]

GOOD = _source("""
    sc = Scenario("good", lanes=1, dt=0.01)
    R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
    H1 = sc.human("H1", lane=1, p=-25.0, v=15.0, model=IDM.normal())
    d_min = sc.param("d_min", 30.0)
    sc.require("follow_gap", R1.p - H1.p - sc.ell - d_min, poles=[1.0, 2.0, 3.0])
    """)


# -- running the CLI -------------------------------------------------------------------------
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONWARNINGS", None)
    return env


def run_compile(files: list[str], out: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cbfgen.cli", "compile", *files, "-o", out],
        cwd=cwd, capture_output=True, text=True, timeout=120, env=_env(),
    )


def snapshot(folder: Path) -> dict[str, bytes] | None:
    """Every entry under ``folder`` (directories as None contents), or None if it is absent."""
    if not folder.exists():
        return None
    return {
        str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
        for p in sorted(folder.rglob("*"))
    }


def assert_one_line_error(proc: subprocess.CompletedProcess, prefix: str | None, keyword: str) -> str:
    """Exit 2, stderr exactly one non-empty line (starting with ``prefix``), no traceback."""
    tail = "\n".join(proc.stderr.splitlines()[-6:])  # a traceback's last lines say enough
    report = f"\n--- exit {proc.returncode}\n--- stdout:\n{proc.stdout}\n--- stderr (end):\n{tail}"
    traceback_printed = "Traceback" in proc.stdout or "Traceback" in proc.stderr
    assert not traceback_printed, f"a Python traceback was printed{report}"
    assert proc.returncode == EXIT_USAGE, report
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].strip(), f"stderr must be exactly one line{report}"
    line = lines[0]
    if prefix is not None:
        assert line.startswith(prefix), f"expected stderr to start with {prefix!r}{report}"
        assert line[len(prefix):].strip(), f"the message after {prefix!r} is empty{report}"
    assert keyword.lower() in line.lower(), f"expected {keyword!r} in the message{report}"
    return line


# -- the cases -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def case_results(tmp_path_factory):
    """Every case of CASES compiled once, in parallel (each in its own folder)."""
    root = tmp_path_factory.mktemp("bad_input")

    def one(case: Case):
        folder = root / case.id
        folder.mkdir()
        (folder / "bad.py").write_text(case.source)
        before = snapshot(folder / "out")
        proc = run_compile(["bad.py"], "out", folder)
        return case.id, (folder, before, proc)

    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        return dict(pool.map(one, CASES))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_file(case: Case, case_results):
    folder, before, proc = case_results[case.id]
    assert_one_line_error(proc, f"bad.py:{case.expected_line}:", case.keyword)
    assert snapshot(folder / "out") == before, "OUT must be left as it was"
    assert not (folder / "out").exists(), "OUT must not even be created"


def test_not_affine_order_1_really_is_affine(tmp_path):
    """Sanity check of case (4): with order=1 the same psi gives 2 v u, which is affine and
    compiles; the quadratic case needs the default b = 2."""
    (tmp_path / "ok.py").write_text(_source("""
        sc = Scenario("speedy", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("speed", R1.v**2 - 100, order=1, poles=[1.0])
        """))
    proc = run_compile(["ok.py"], "out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "speedy" / "speedy.h").is_file()


def test_bad_file_leaves_earlier_output_untouched(tmp_path):
    """OUT/<name>/ from an earlier run stays exactly as it was; absolute paths are kept as given."""
    out = tmp_path / "out"
    (out / "bad").mkdir(parents=True)
    (out / "bad" / "marker.txt").write_text("earlier output\n")
    before = snapshot(out)
    source = _source("""
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, -2.0, 3.0])  # <-- error
        """)
    bad = tmp_path / "bad.py"
    bad.write_text(source)
    proc = run_compile([str(bad)], str(out), tmp_path)
    assert_one_line_error(proc, f"{bad}:{_marked_line(source)}:", "pole")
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
    bad_source = _source("""
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=5, p=-25.0, v=15.0)  # <-- error
        """)
    (tmp_path / "bad.py").write_text(bad_source)
    files = ["good.py", "bad.py"] if order == "good_first" else ["bad.py", "good.py"]
    proc = run_compile(files, "out", tmp_path)
    assert_one_line_error(proc, f"bad.py:{_marked_line(bad_source)}:", "lane")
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
        capture_output=True, text=True, timeout=60, env=_env(),
    )
    assert proc.returncode == 0, proc.stderr
    assert "-o" in proc.stdout
    assert "Traceback" not in proc.stdout + proc.stderr
