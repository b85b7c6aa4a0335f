"""Wave damping: the robot keeps the human directly behind it from braking hard.

Wherever a robot R has a human H directly behind it, R keeps H's model acceleration above a_min
(H brakes no harder than |a_min|) and, where there is a car L ahead of R, its own bumper gap to L
above s_own. H is the open benchmark rings' driver (``IDM.flow``, standard form, as
``cbfgen traffic --humans flow`` drives it); Δt = 0.1 s as on that ring. The cost is "nominal":
the robot drives its nominal controller wherever the bounds allow. a_min and s_own were chosen
on development seeds over a grid fixed beforehand (bench/wave_objectives_grid.py, every candidate
in BENCHMARKS.md §14): on the wave ring the objective barely changes the waves.
"""
from cbfgen import IDM, RoleScenario

sc = RoleScenario("wave_brake", lanes=1, dt=0.1, cost="nominal")
R = sc.role("R", robot=True, p=0.0, v=3.0)
H = sc.role("H", behind=R, kind="human", model=IDM.flow(form="standard"), p=-10.5, v=3.0)
L = sc.role("L", ahead_of=R, optional=True, p=10.5, v=3.0)

a_min = sc.param("a_min", -2.0)  # m/s²; chosen on development seeds (bench/wave_objectives_grid.py)
s_own = sc.param("s_own", 4.0)  # R's own bumper gap to L, m; chosen with a_min

sc.require("brake", H.f - a_min, poles=[1.0])
sc.require("own_gap", L.p - R.p - sc.ell - s_own, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=60.0, after="continue")
