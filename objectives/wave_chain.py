"""Wave damping down the chain: the robot keeps the two humans behind it from braking hard.

Wherever a robot R has a human H1 directly behind it and a human H2 behind H1, R keeps both
humans' model accelerations above a_min, and its own bumper gap to the car L ahead (where there
is one) above s_own. H2's model depends on H1, not on R, so its bound needs chain influence
(docs/design.md §3.3, ``influence="chain"``): ψ = f_H2 − a_min is differentiated until R's u
appears. Humans: ``IDM.flow`` (standard form), Δt = 0.1 s, as on the wave ring. a_min and s_own
were chosen on development seeds over a grid fixed beforehand (bench/wave_objectives_grid.py,
every candidate in BENCHMARKS.md §14): on the wave ring the objective barely changes the waves.
"""
from cbfgen import IDM, RoleScenario

sc = RoleScenario("wave_chain", lanes=1, dt=0.1, cost="nominal", influence="chain")
R = sc.role("R", robot=True, p=0.0, v=3.0)
H1 = sc.role("H1", behind=R, kind="human", model=IDM.flow(form="standard"), p=-10.5, v=3.0)
H2 = sc.role("H2", behind=H1, kind="human", model=IDM.flow(form="standard"), p=-21.0, v=3.0)
L = sc.role("L", ahead_of=R, optional=True, p=10.5, v=3.0)

a_min = sc.param("a_min", -2.0)  # m/s²; chosen on development seeds (bench/wave_objectives_grid.py)
s_own = sc.param("s_own", 4.0)  # R's own bumper gap to L, m; chosen with a_min

sc.require("brake_H1", H1.f - a_min, poles=[1.0])
sc.require("brake_H2", H2.f - a_min, poles=[1.0, 2.0])
sc.require("own_gap", L.p - R.p - sc.ell - s_own, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=60.0, after="continue")
