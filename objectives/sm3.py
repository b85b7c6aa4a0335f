"""SM3: H1 is made to go right, never left.

Left alone, H1 moves left behind the faster B2. R2 blocks the left lane by staying beside H1
(within s_min - 1 m), the gap to B1 behind in the right lane is kept, and R1 slows H1 until the
slower right lane (B3) is still worth changing to.
"""
from cbfgen import IDM, Scenario

sc = Scenario("sm3", lanes=3, dt=0.01)
R1 = sc.robot("R1", lane=2, p=0.0, v=30.0)
H1 = sc.human("H1", lane=2, p=-74.3, v=30.0, model=IDM.normal())  # IDM equilibrium gap
B2 = sc.background("B2", lane=1, p=-10.0, v=34.0)
R2 = sc.robot("R2", lane=1, p=-78.3, v=28.0)  # beside H1 but slower: left alone it falls back
B3 = sc.background("B3", lane=3, p=250.0, v=26.0)
B1 = sc.background("B1", lane=3, p=-100.0, v=22.0)

s_min = sc.param("s_min", 10.0)  # m
dv_th = sc.param("dv_th", 3.0)  # m/s
block = s_min - 1.0  # R2 within ±9 m of H1 keeps the left lane unsafe

sc.require("block_ahead", block - (R2.p - H1.p), poles=[1.0, 2.0, 3.0])
sc.require("block_behind", block + (R2.p - H1.p), poles=[1.0, 2.0, 3.0])
sc.require("b1_behind", H1.p - B1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("incentive", B3.v - H1.v - dv_th, poles=[1.0, 2.0])
sc.simulate(horizon=30.0, targets={H1: 3}, after="idm")
