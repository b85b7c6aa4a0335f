"""SM1: R2 drops back to open the adjacent lane while R1 slows H1 below the far car's speed."""
from cbfgen import IDM, Scenario

sc = Scenario("sm1", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=29.0)
H1 = sc.human("H1", lane=1, p=-67.6, v=29.0, model=IDM.normal())  # IDM equilibrium gap
B1 = sc.background("B1", lane=2, p=150.0, v=30.0)
R2 = sc.robot("R2", lane=2, p=-67.6, v=29.0)  # beside H1: the lane is not safe

s_min = sc.param("s_min", 10.0)  # lane-change space, centre to centre, m
dv_th = sc.param("dv_th", 3.0)  # m/s

sc.require("r2_behind", H1.p - R2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("incentive", B1.v - H1.v - dv_th, poles=[1.0, 2.0])
sc.simulate(horizon=30.0, targets={H1: 2}, after="idm")
