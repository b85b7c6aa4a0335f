"""Harmonization: the aggressive-driver objective (docs/design.md §7) over roles, for traffic.

Wherever a robot R has a human H directly behind it, R keeps H's gap, speed and acceleration
within bounds (no jerk-level rows: at Δt = 0.01 s they leave the QP relaxed most of the time),
and, where there is a car L ahead of R, its own gap to L. The human's model parameters in θ
are the matched human's nominal ones; L is a constant-speed car of the objective, whatever
drives it. Declared as it is, the file is the three-car scene L -> R -> H of the aggressive study.
"""
from cbfgen import IDM, RoleScenario

sc = RoleScenario("harmonize", lanes=1, dt=0.01, cost="nominal")
R = sc.role("R", robot=True, p=0.0, v=30.0)
H = sc.role("H", behind=R, kind="human", model=IDM.aggressive(), p=-20.0, v=30.0)  # 15 m bumper gaps
L = sc.role("L", ahead_of=R, optional=True, p=20.0, v=30.0)

s_min = sc.param("s_min", 10.0)  # H's bumper gap to R, m
v_max = sc.param("v_max", 30.0)  # m/s
a_min = sc.param("a_min", -2.0)  # m/s² (the normal set's comfortable limits)
a_max = sc.param("a_max", 1.4)  # m/s²
s_own = sc.param("s_own", 10.0)  # R's own bumper gap to L, m

sc.require("gap", R.p - H.p - sc.ell - s_min, poles=[1.0, 2.0, 3.0])
sc.require("speed", v_max - H.v, poles=[1.0, 2.0])
sc.require("accel_min", H.f - a_min, poles=[1.0])
sc.require("accel_max", a_max - H.f, poles=[1.0])
sc.require("own_gap", L.p - R.p - sc.ell - s_own, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=60.0, after="continue")
