"""SM2: H1 merges between R2 and R3 in the next lane, which R2 makes the faster one."""
from cbfgen import IDM, Scenario

sc = Scenario("sm2", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=28.0)
H1 = sc.human("H1", lane=1, p=-62.3, v=28.0, model=IDM.normal())  # IDM equilibrium gap
R2 = sc.robot("R2", lane=2, p=-57.0, v=28.0)  # only 5 m ahead of H1
R3 = sc.robot("R3", lane=2, p=-75.0, v=28.0)

s_min = sc.param("s_min", 10.0)  # m
dv_th = sc.param("dv_th", 3.0)  # m/s

sc.require("front", R2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("back", H1.p - R3.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("incentive", R2.v - H1.v - dv_th, poles=[1.0, 2.0])
sc.simulate(horizon=30.0, targets={H1: 2}, after="idm")
