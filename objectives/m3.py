"""M3: both humans of lane 1 move to lane 2 between R2 and R3.

H2 follows a human, so the discrete rule applies to its jerk; when H1 leaves, H2's leader
becomes R1 and a new derivation is needed (the simulator compiles one per topology).
"""
from cbfgen import IDM, Scenario

sc = Scenario("m3", lanes=2, dt=0.01)
# IDM equilibrium gaps (69.3 m at 30 m/s); R2 is just ahead of H1 and R3 just behind H2, so
# neither human can move until the robots make room.
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-74.3, v=30.0, model=IDM.normal())
H2 = sc.human("H2", lane=1, p=-148.6, v=30.0, model=IDM.normal())
R2 = sc.robot("R2", lane=2, p=-70.0, v=30.0)
R3 = sc.robot("R3", lane=2, p=-152.0, v=30.0)

s_min = sc.param("s_min", 10.0)  # m

sc.require("r2_h1", R2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("h1_h2", H1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("h2_r3", H2.p - R3.p - s_min, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=30.0, targets={H1: 2, H2: 2}, incentive=False, after="idm")
