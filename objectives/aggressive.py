"""Aggressive-behaviour mitigation (paper §V-B, docs/design.md §7): B1 -> R1 -> H1 in one lane.

H1 drives with the aggressive IDM set; R1 keeps H1's gap, speed, acceleration and, as in the
authors' own code, its jerk (a jerk-level constraint, used as it is: b = 0) within bounds,
while keeping its own gap to B1. Δt = 0.1 s as in the authors' aggression code.
"""
from cbfgen import IDM, Scenario

sc = Scenario("aggressive", lanes=1, dt=0.1)
B1 = sc.background("B1", lane=1, p=20.0, v=30.0)
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-20.0, v=30.0, model=IDM.aggressive())  # 15 m bumper gaps

s_min = sc.param("s_min", 10.0)  # bumper gap, m
v_max = sc.param("v_max", 30.0)  # m/s
a_min = sc.param("a_min", -2.0)  # m/s² (the normal set's comfortable limits)
a_max = sc.param("a_max", 1.4)  # m/s²
j_max = sc.param("j_max", 1.0)  # m/s³
gap_R1 = sc.param("gap_R1", 10.0)  # R1's own bumper gap to B1, m

sc.require("gap", R1.p - H1.p - sc.ell - s_min, poles=[1.0, 2.0, 3.0])
sc.require("speed", v_max - H1.v, poles=[1.0, 2.0])
sc.require("accel_min", H1.f - a_min, poles=[1.0])
sc.require("accel_max", a_max - H1.f, poles=[1.0])
sc.require("jerk_min", H1.jerk + j_max)
sc.require("jerk_max", j_max - H1.jerk)
sc.require("own_gap", B1.p - R1.p - sc.ell - gap_R1, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=60.0, after="continue")
