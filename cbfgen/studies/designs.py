"""Controller designs for the aggressive-behaviour study (DESIGN §7 asks which ones do or do not
reduce the human's jerk, and why).

:func:`aggressive_scenario` builds the objective of ``objectives/aggressive.py`` in code, with
the design choices as arguments; with the defaults it is that objective exactly (the test
compares their digests). The variants change one thing each.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..dsl import IDM, Scenario

__all__ = ["Design", "DESIGNS", "aggressive_scenario"]


@dataclass(frozen=True)
class Design:
    name: str
    description: str
    cost: str = "effort"  # "effort": ‖u‖²; "nominal": ‖u − u_IDM‖²
    pole_scale: float = 1.0  # every pole multiplied by this
    jerk_bound: bool = True  # the |ḟ_H1| ≤ j_max rows (b = 0)
    j_max: float = 1.0  # m/s³


DESIGNS = (
    Design("paper", "the objective as in objectives/aggressive.py: ‖u‖², poles 1, 2, 3, jerk within ±1"),
    Design("nominal_cost", "cost ‖u − u_IDM‖² toward R1's normal IDM (the control's driver)", cost="nominal"),
    Design("slow_poles", "every pole halved (a gentler approach to the bounds)", pole_scale=0.5),
    Design("fast_poles", "every pole doubled", pole_scale=2.0),
    Design("no_jerk_bound", "without the jerk rows", jerk_bound=False),
    Design("tight_jerk_bound", "jerk within ±0.5 m/s³", j_max=0.5),
    Design("nominal_no_jerk", "nominal cost and no jerk rows", cost="nominal", jerk_bound=False),
)


def aggressive_scenario(design: Design = DESIGNS[0], dt: float = 0.1) -> Scenario:
    """B1 → R1 → H1 with H1 aggressive, and R1's objective in the given design."""
    sc = Scenario("aggressive", lanes=1, dt=dt, cost=design.cost)
    B1 = sc.background("B1", lane=1, p=20.0, v=30.0)
    R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
    H1 = sc.human("H1", lane=1, p=-20.0, v=30.0, model=IDM.aggressive())
    s_min = sc.param("s_min", 10.0)
    v_max = sc.param("v_max", 30.0)
    a_min = sc.param("a_min", -2.0)
    a_max = sc.param("a_max", 1.4)
    j_max = sc.param("j_max", design.j_max)
    gap_R1 = sc.param("gap_R1", 10.0)
    k = design.pole_scale

    def poles(*values):
        return [k * v for v in values]

    sc.require("gap", R1.p - H1.p - sc.ell - s_min, poles=poles(1.0, 2.0, 3.0))
    sc.require("speed", v_max - H1.v, poles=poles(1.0, 2.0))
    sc.require("accel_min", H1.f - a_min, poles=poles(1.0))
    sc.require("accel_max", a_max - H1.f, poles=poles(1.0))
    if design.jerk_bound:
        sc.require("jerk_min", H1.jerk + j_max)
        sc.require("jerk_max", j_max - H1.jerk)
    sc.require("own_gap", B1.p - R1.p - sc.ell - gap_R1, poles=poles(1.0, 2.0, 3.0))
    sc.simulate(horizon=60.0, after="continue")
    return sc
