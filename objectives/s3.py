"""S3: the robot slows the human until the faster lane beside it is worth changing to.

H1 changes lanes by its own rule once v_B1 - v_H1 >= dv_th (the incentive) and there is room.
"""
from cbfgen import IDM, Scenario

sc = Scenario("s3", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=29.0)
H1 = sc.human("H1", lane=1, p=-67.6, v=29.0, model=IDM.normal())  # IDM equilibrium gap
B1 = sc.background("B1", lane=2, p=40.0, v=30.0)

dv_th = sc.param("dv_th", 3.0)  # lane-change speed threshold, m/s

sc.require("incentive", B1.v - H1.v - dv_th, poles=[1.0, 2.0])
sc.simulate(horizon=30.0, targets={H1: 2}, after="idm")
