"""M1: H2 merges between R1 and H1 in the next lane (the paper's Example Derivation)."""
from cbfgen import IDM, Scenario

sc = Scenario("m1", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-74.3, v=30.0, model=IDM.normal())  # IDM equilibrium gap
R2 = sc.robot("R2", lane=2, p=-5.0, v=30.0)
H2 = sc.human("H2", lane=2, p=-79.3, v=30.0, model=IDM.normal())  # 5 m behind H1

s_min = sc.param("s_min", 10.0)  # m

sc.require("front", R1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])  # psi_F
sc.require("back", H2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])  # psi_B
sc.simulate(horizon=30.0, targets={H2: 1}, incentive=False, after="idm")
