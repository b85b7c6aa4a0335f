"""M3: both humans of lane 1 move to lane 2 between R2 and R3.

H2 follows a human, so the discrete rule applies to its jerk; when H1 leaves, H2's leader
becomes R1 and a new derivation is needed (the simulator compiles one per topology).
"""
from cbfgen import IDM, Scenario

sc = Scenario("m3", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-30.0, v=30.0, model=IDM.normal())
H2 = sc.human("H2", lane=1, p=-60.0, v=30.0, model=IDM.normal())
R2 = sc.robot("R2", lane=2, p=-20.0, v=30.0)
R3 = sc.robot("R3", lane=2, p=-65.0, v=30.0)

s_min = sc.param("s_min", 10.0)  # m

sc.require("r2_h1", R2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("h1_h2", H1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("h2_r3", H2.p - R3.p - s_min, poles=[1.0, 2.0, 3.0])
