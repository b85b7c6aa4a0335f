"""The rules of docs/design.md §3 on leaders of every kind, user models and jerk-level constraints.

Expectations are independent of the compiler: hand-written IDM partials (idm_closed_form.py)
and, for user models, central finite differences of the model along the dynamics.
"""
from __future__ import annotations

import numpy as np
import pytest

import cbfgen
from cbfgen import Scenario
from cbfgen.derive import alpha_from_poles, derive

from support.idm_closed_form import IDMParams, idm, idm_free
from support.user_model import jerk_by_finite_differences, model_value, random_user_state, user_scenario

NORMAL = IDMParams(35.0, 1.5, 2.0, 1.4, 2.0)
DT = 0.01


def state_of(compiled, values: dict[str, float]) -> np.ndarray:
    return np.array([values[n] for n in compiled.manifest["state"]], dtype=float)


@pytest.mark.parametrize("poles, alpha", [
    ([1, 2, 3], (6, 11, 6)), ([2], (2,)), ([0.5, 4], (2, 4.5)), ([1, 1], (1, 2)),
])
def test_alpha_from_poles(poles, alpha):
    assert tuple(float(a) for a in alpha_from_poles(tuple(poles))) == pytest.approx(alpha)


def test_alpha_given_directly_equals_poles(cache_dir):
    def build(**design):
        sc = Scenario("alpha_vs_poles")
        R = sc.robot("R", lane=1, p=0.0, v=20.0)
        H = sc.human("H", lane=1, p=-30.0, v=20.0)
        sc.require("gap", R.p - H.p - 20.0, **design)
        return sc.build()

    a = derive(build(poles=[1.0, 2.0, 3.0]))
    b = derive(build(alpha=[6.0, 11.0, 6.0]))
    assert a.A_matrix() == b.A_matrix() and a.b_vector() == b.b_vector()


def test_leader_is_a_robot_direct_rule(cache_dir, rng):
    """S1-like: ψ = p_R − p_H − ℓ − d, H directly influenced by its leader R."""
    sc = Scenario("lead_robot")
    R = sc.robot("R", lane=1, p=0.0, v=20.0)
    H = sc.human("H", lane=1, p=-30.0, v=20.0)
    d = sc.param("d", 30.0)
    sc.require("gap", R.p - H.p - sc.ell - d, poles=[1, 2, 3])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    for _ in range(50):
        s = dict(p_R=0.0, v_R=rng.uniform(5, 35), a_R=rng.uniform(-3, 2), p_H=-rng.uniform(6, 60),
                 v_H=rng.uniform(5, 35), a_H=rng.uniform(-3, 2))
        f, dp, dv, dpl, dvl = idm(s["p_H"], s["v_H"], s["p_R"], s["v_R"], NORMAL)
        lam = dp * s["v_H"] + dv * s["a_H"] + dpl * s["v_R"]
        psi = s["p_R"] - s["p_H"] - 5.0 - 30.0
        A, b = compiled.qp_setup(state_of(compiled, s))
        assert A[0, 0] == pytest.approx(1 / DT + 6 - dvl, rel=1e-10)
        expected = s["a_R"] / DT + lam + 6 * f - 11 * (s["v_R"] - s["v_H"]) - 6 * psi
        assert b[0] == pytest.approx(expected, rel=1e-9, abs=1e-8)


def test_leader_is_a_human_discrete_rule(cache_dir, rng):
    """R → H1 → H2: H2 is not directly influenced, so ḟ2 = (f2 − a2)/Δt."""
    sc = Scenario("lead_human")
    sc.robot("R", lane=1, p=0.0, v=20.0)
    H1 = sc.human("H1", lane=1, p=-30.0, v=20.0)
    H2 = sc.human("H2", lane=1, p=-60.0, v=20.0)
    sc.require("gap", H1.p - H2.p - 10.0, poles=[1, 2, 3])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    (jerk_rules,) = [dc.jerk_rules for dc in derive(sc.build()).constraints]
    assert {r.human: r.rule for r in jerk_rules} == {"H1": "direct", "H2": "discrete"}
    for _ in range(50):
        s = dict(p_R=0.0, v_R=rng.uniform(5, 35), a_R=rng.uniform(-3, 2))
        s.update(p_H1=-rng.uniform(6, 40), v_H1=rng.uniform(5, 35), a_H1=rng.uniform(-3, 2))
        s.update(p_H2=s["p_H1"] - rng.uniform(6, 40), v_H2=rng.uniform(5, 35), a_H2=rng.uniform(-3, 2))
        f1, dp, dv, dpl, dvl = idm(s["p_H1"], s["v_H1"], s["p_R"], s["v_R"], NORMAL)
        f2 = idm(s["p_H2"], s["v_H2"], s["p_H1"], s["v_H1"], NORMAL)[0]
        lam1 = dp * s["v_H1"] + dv * s["a_H1"] + dpl * s["v_R"]
        jerk2 = (f2 - s["a_H2"]) / DT
        psi = s["p_H1"] - s["p_H2"] - 10.0
        A, b = compiled.qp_setup(state_of(compiled, s))
        assert A[0, 0] == pytest.approx(dvl, rel=1e-10)
        g0 = lam1 - jerk2 + 6 * (f1 - f2) + 11 * (s["v_H1"] - s["v_H2"]) + 6 * psi
        assert b[0] == pytest.approx(-g0, rel=1e-9, abs=1e-8)


@pytest.mark.parametrize("leader", ["background", "none"])
def test_human_not_influenced_discrete_rule(leader, cache_dir, rng):
    """H follows a background car (or no one); the robot in the next lane acts on ψ directly."""
    sc = Scenario(f"lead_{leader}", lanes=2)
    R = sc.robot("R", lane=2, p=0.0, v=20.0)
    H = sc.human("H", lane=1, p=-20.0, v=20.0)
    if leader == "background":
        sc.background("B", lane=1, p=30.0, v=25.0)
    sc.require("ahead", R.p - H.p - 10.0, poles=[1, 2, 3])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    for _ in range(50):
        s = dict(p_R=0.0, v_R=rng.uniform(5, 35), a_R=rng.uniform(-3, 2), p_H=rng.uniform(-40, 0),
                 v_H=rng.uniform(5, 35), a_H=rng.uniform(-3, 2))
        if leader == "background":
            s.update(p_B=s["p_H"] + rng.uniform(6, 50), v_B=rng.uniform(5, 35), a_B=0.0)
            f = idm(s["p_H"], s["v_H"], s["p_B"], s["v_B"], NORMAL)[0]
        else:
            f = idm_free(s["v_H"], NORMAL)
        A, b = compiled.qp_setup(state_of(compiled, s))
        psi = s["p_R"] - s["p_H"] - 10.0
        assert A[0, 0] == pytest.approx(1 / DT + 6, rel=1e-12)
        expected = s["a_R"] / DT + (f - s["a_H"]) / DT + 6 * f - 11 * (s["v_R"] - s["v_H"]) - 6 * psi
        assert b[0] == pytest.approx(expected, rel=1e-9, abs=1e-8)


def test_user_model_of_several_cars_sums_the_chain_rule(cache_dir, rng):
    sc, H = user_scenario()
    sc.require("accel_floor", H.f + 3.0, poles=[2.0])  # b = 1: g = ḟ + 2 (f + 3)
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    assert compiled.manifest["cars"][-1]["model"]["type"] == "two_robot"
    for _ in range(30):
        s = random_user_state(rng)
        A, b = compiled.qp_setup(state_of(compiled, s))
        for u in rng.uniform(-4, 2, (3, 2)):
            g = jerk_by_finite_differences(s, u) + 2.0 * (model_value(s) + 3.0)
            assert A[0] @ u - b[0] == pytest.approx(g, rel=1e-6, abs=1e-6)


def test_jerk_level_constraint_is_its_own_g(cache_dir, rng):
    """|ḟ| ≤ j_max as two rows with b = 0: g = j_max ∓ ḟ, ḟ by the direct rule."""
    sc, H = user_scenario()
    j_max = sc.param("j_max", 1.0)
    sc.require("jerk_max", j_max - H.jerk)
    sc.require("jerk_min", H.jerk + j_max)
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    assert [c["order"] for c in compiled.manifest["constraints"]] == [0, 0]
    for _ in range(30):
        s = random_user_state(rng)
        A, b = compiled.qp_setup(state_of(compiled, s))
        for u in rng.uniform(-4, 2, (3, 2)):
            jerk = jerk_by_finite_differences(s, u)
            assert A[0] @ u - b[0] == pytest.approx(1.0 - jerk, rel=1e-6, abs=1e-6)
            assert A[1] @ u - b[1] == pytest.approx(1.0 + jerk, rel=1e-6, abs=1e-6)
        # ψ of a jerk-level constraint is evaluated with the discrete rule (f − a)/Δt.
        psi = compiled.psi(state_of(compiled, s))
        assert psi[0] == pytest.approx(1.0 - (model_value(s) - s["a_H"]) / DT, rel=1e-9)


def test_order_override(cache_dir, rng):
    """ψ = v_R − 20 with order=1: g = u + α0 (v_R − 20)."""
    sc = Scenario("order_override")
    R = sc.robot("R", lane=1, p=0.0, v=20.0)
    sc.human("H", lane=1, p=-30.0, v=20.0)
    sc.require("robot_speed", R.v - 20.0, poles=[3.0], order=1)
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    x = state_of(compiled, dict(p_R=0.0, v_R=27.0, a_R=0.5, p_H=-30.0, v_H=20.0, a_H=0.0))
    A, b = compiled.qp_setup(x)
    assert A[0, 0] == 1.0 and b[0] == pytest.approx(-3.0 * 7.0)


def test_deeper_than_jerk_is_an_error():
    sc = Scenario("too_deep")
    R = sc.robot("R", lane=1, p=0.0, v=20.0)
    H = sc.human("H", lane=1, p=-30.0, v=20.0)
    sc.require("gap", R.p - H.p - 10.0, poles=[1, 2, 3, 4], order=4)
    with pytest.raises(cbfgen.DerivationError, match="past the jerk level"):
        derive(sc.build())
