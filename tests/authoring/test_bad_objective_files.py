"""Objective files that say something wrong, through the real command line.

What the file itself states is refused while it is loaded (cbfgen.authoring: the loader, the DSL,
the spellings of ψ, roles; names, numbers and expressions checked by cbfgen.model): a Python
error, no objective, an unknown car or symbol, a name that is not a C identifier, overlapping cars,
a non-positive pole, a lane that does not exist, a ψ that cannot be differentiated or is
infinite or complex, clashing names, bad role relations and bad ``sc.minimize`` weights. Each case
must meet the contract of ``cbfgen compile`` on a bad file (tests/support/cli.py): one line
``bad.py:LINE: ...`` on stderr naming the marked line, exit 2, no traceback, nothing written.
What the derivation refuses is in tests/derive/test_underivable_files.py; the command line's own
handling of files and folders in tests/cli/test_bad_input.py.
"""
from __future__ import annotations

import pytest

from support.cli import Case, check_bad_file, compile_cases

pytestmark = pytest.mark.xdist_group("bad_objective_files")  # its module-scoped fixture runs once, on one worker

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


@pytest.fixture(scope="module")
def case_results(tmp_path_factory):
    """Every case of CASES compiled once, in parallel (each in its own folder)."""
    return compile_cases(CASES, tmp_path_factory.mktemp("bad_input"))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_file(case: Case, case_results):
    check_bad_file(case, case_results)
