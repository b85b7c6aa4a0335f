"""M2: a zipper: both humans join the middle lane in the order R1, H1, H2, R2."""
from cbfgen import IDM, Scenario

sc = Scenario("m2", lanes=3, dt=0.01)
# Humans at their IDM equilibrium gap (69.3 m at 30 m/s) behind R3 and R4; R1 and R2 sit next
# to them, so neither can join lane 2 until the robots open the zipper.
R1 = sc.robot("R1", lane=2, p=0.0, v=30.0)
R2 = sc.robot("R2", lane=2, p=-34.0, v=30.0)
R3 = sc.robot("R3", lane=1, p=70.3, v=30.0)
H1 = sc.human("H1", lane=1, p=-4.0, v=30.0, model=IDM.normal())
R4 = sc.robot("R4", lane=3, p=44.3, v=30.0)
H2 = sc.human("H2", lane=3, p=-30.0, v=30.0, model=IDM.normal())

s_min = sc.param("s_min", 10.0)  # m

sc.require("r1_h1", R1.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("h1_h2", H1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("h2_r2", H2.p - R2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=30.0, targets={H1: 2, H2: 2}, incentive=False, after="idm")
