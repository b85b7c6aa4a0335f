"""S1: a human tailgates a robot; the robot makes it keep a following distance of at least 30 m.

At 15 m/s a normal IDM driver settles about 25 m behind its leader, so the gap has to be
*influenced* open: the robot can only act on the human's jerk through its own speed.
"""
from cbfgen import IDM, Scenario

sc = Scenario("s1", lanes=1, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
H1 = sc.human("H1", lane=1, p=-25.0, v=15.0, model=IDM.normal())

d_min = sc.param("d_min", 30.0)  # following distance (bumper gap), m

sc.require("follow_gap", R1.p - H1.p - sc.ell - d_min, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=30.0)
