"""S2: the robot ahead slows the human below 25 m/s."""
from cbfgen import IDM, Scenario

sc = Scenario("s2", lanes=1, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-74.3, v=30.0, model=IDM.normal())  # IDM equilibrium gap

v_max = sc.param("v_max", 25.0)  # m/s

sc.require("speed", v_max - H1.v, poles=[1.0, 2.0])
sc.simulate(horizon=30.0, after="continue")
