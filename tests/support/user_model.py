"""A user model that reacts to two robots and a background car, its value written out with numpy,
and its derivative along the dynamics by central finite differences: the independent expectation
of the chain-rule tests (tests/derive/test_derivation_rules.py, tests/derive/test_minimize.py)."""
from __future__ import annotations

import numpy as np
import sympy

from cbfgen import Scenario, UserModel


def user_scenario():
    """A human whose user model reacts to two robots (one ahead in each lane) — and a
    background car — so the chain rule must sum over several cars."""
    sc = Scenario("user_model", lanes=2)
    R1 = sc.robot("R1", lane=1, p=0.0, v=25.0)
    R2 = sc.robot("R2", lane=2, p=5.0, v=25.0)
    B = sc.background("B", lane=2, p=40.0, v=25.0)

    def model(me, P):
        return (P.k1 * (R1.v - me.v) + P.k2 * (R2.v - me.v) ** 2 / 10
                + P.c * (R1.p - me.p - P.d) + 0.01 * (B.p - me.p) + 0.1 * sympy.sin(me.v / 10))

    H = sc.human("H", lane=1, p=-30.0, v=25.0,
                 model=UserModel(model, params={"k1": 0.4, "k2": 0.2, "c": 0.05, "d": 25.0}, name="two_robot"))
    return sc, H


def model_value(s):
    k1, k2, c, d = 0.4, 0.2, 0.05, 25.0
    return (k1 * (s["v_R1"] - s["v_H"]) + k2 * (s["v_R2"] - s["v_H"]) ** 2 / 10
            + c * (s["p_R1"] - s["p_H"] - d) + 0.01 * (s["p_B"] - s["p_H"]) + 0.1 * np.sin(s["v_H"] / 10))


def jerk_by_finite_differences(s, u, h=1e-4):
    """d/dt f along the dynamics: ṗ = v, v̇ = u (robots), a (humans), 0 (background)."""
    rate = {"p_R1": s["v_R1"], "p_R2": s["v_R2"], "p_B": s["v_B"], "p_H": s["v_H"],
            "v_R1": u[0], "v_R2": u[1], "v_B": 0.0, "v_H": s["a_H"]}
    fwd = {k: s[k] + h * rate.get(k, 0.0) for k in s}
    bwd = {k: s[k] - h * rate.get(k, 0.0) for k in s}
    return (model_value(fwd) - model_value(bwd)) / (2 * h)


def random_user_state(rng):
    return dict(p_R1=0.0, v_R1=rng.uniform(10, 30), a_R1=rng.uniform(-2, 2), p_R2=5.0,
                v_R2=rng.uniform(10, 30), a_R2=rng.uniform(-2, 2), p_B=40.0, v_B=rng.uniform(10, 30),
                a_B=0.0, p_H=rng.uniform(-40, -10), v_H=rng.uniform(10, 30), a_H=rng.uniform(-2, 2))
