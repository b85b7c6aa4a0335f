"""M1 (objectives/m1.py) with two cost terms on the humans' predicted jerks, for two robots.

``H1.jerk + H2.jerk`` involves both controls (R1 leads H1, R2 leads H2), so the QP's Hessian
2(I + Σ w c cᵀ) is dense; ``H2.jerk`` alone is a second term. A test objective for the general
positive-definite Hessian of the Clarabel and the generated C QP (tests/build/test_c_controller.py).
"""
from cbfgen import IDM, Scenario

sc = Scenario("m1_jerk", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-74.3, v=30.0, model=IDM.normal())
R2 = sc.robot("R2", lane=2, p=-5.0, v=30.0)
H2 = sc.human("H2", lane=2, p=-79.3, v=30.0, model=IDM.normal())

s_min = sc.param("s_min", 10.0)  # m

sc.require("front", R1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("back", H2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.minimize(H1.jerk + H2.jerk, weight=0.5, name="both_jerks")
sc.minimize(H2.jerk, weight=2.0, name="merging_jerk")
sc.simulate(horizon=30.0, targets={H2: 1}, incentive=False, after="idm")
