"""M1 in the CasADi spelling: the same objective as objectives/m1.py, written with SX symbols.

`cbfgen compile examples/m1_casadi.py -o /tmp/out` generates the same m1.c, m1.h and m1.py as
the SymPy file does.
"""
import casadi as ca

from cbfgen import IDM, Scenario

sc = Scenario("m1", lanes=2, dt=0.01, symbols="casadi")
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-30.0, v=30.0, model=IDM.normal())
R2 = sc.robot("R2", lane=2, p=-5.0, v=30.0)
H2 = sc.human("H2", lane=2, p=-35.0, v=30.0, model=IDM.normal())

s_min = sc.param("s_min", 10.0)  # m
assert isinstance(s_min, ca.SX)

sc.require("front", R1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])  # psi_F
sc.require("back", H2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])  # psi_B
