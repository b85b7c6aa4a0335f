"""Objective files that load but do not derive (cbfgen.derive, docs/design.md §3), through the real command line.

A ψ (or a cost term's expression) that is not affine in u at its level, that no robot can
influence, that goes past the jerk, or that gets the wrong number of poles for its relative
degree. Each case must meet the contract of ``cbfgen compile`` on a bad file
(tests/support/cli.py): one line ``bad.py:LINE: ...`` on stderr naming the marked line, exit 2,
no traceback, nothing written.
"""
from __future__ import annotations

import pytest

from support.cli import Case, check_bad_file, compile_cases, run_compile, with_header

pytestmark = pytest.mark.xdist_group("underivable_files")  # its module-scoped fixture runs once, on one worker

CASES = [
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
    # (12) the wrong number of poles: a position psi has b = 3
    Case("wrong_number_of_poles", """
        sc = Scenario("bad", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0])  # <-- error
        """, "poles"),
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
]


@pytest.fixture(scope="module")
def case_results(tmp_path_factory):
    """Every case of CASES compiled once, in parallel (each in its own folder)."""
    return compile_cases(CASES, tmp_path_factory.mktemp("bad_input"))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_file(case: Case, case_results):
    check_bad_file(case, case_results)


def test_not_affine_order_1_really_is_affine(tmp_path):
    """Sanity check of case (4): with order=1 the same psi gives 2 v u, which is affine and
    compiles; the quadratic case needs the default b = 2."""
    (tmp_path / "ok.py").write_text(with_header("""
        sc = Scenario("speedy", lanes=1)
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("speed", R1.v**2 - 100, order=1, poles=[1.0])
        """))
    proc = run_compile(["ok.py"], "out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "speedy" / "speedy.h").is_file()
