"""A user-written human model: a driver who reacts to the robots in *both* lanes.

The model is an expression of any cars' positions and speeds (here its leader R1 and R2 in the
next lane), with parameters that become k_H1, c_H1, d_H1 in θ. Because it depends on two robots,
the direct-influence rule sums the chain rule over both.

The objective caps H1's speed at 22 m/s and keeps R2 at most 15 m behind it, and it is enforced
for the whole run (``after="continue"``). Simulated, H1 soon changes to R2's faster lane; its
model is then resolved again with R2 as its leader, the derivation switches with it, and R2
holds H1 at the cap (the jump in H1's acceleration at the switch costs an overshoot of about
0.3 m/s, which the constraint then removes):

    cbfgen compile examples/custom_model.py -o /tmp/out && less /tmp/out/wary/derivation.md
    cbfgen simulate examples/custom_model.py --out out/wary
"""
from cbfgen import Scenario, UserModel

sc = Scenario("wary", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=21.0)
R2 = sc.robot("R2", lane=2, p=-20.0, v=25.0)


def wary_driver(me, P):
    """Track the leader's speed and a gap of d metres, and slow down when R2 is alongside."""
    follow = P.k * (me.leader.v - me.v) + P.c * (me.leader.p - me.p - P.d)
    nervous = -0.02 * (R2.v - me.v)
    return follow + nervous


H1 = sc.human("H1", lane=1, p=-25.0, v=21.0,
              model=UserModel(wary_driver, params={"k": 0.6, "c": 0.05, "d": 20.0}, name="wary"))

v_max = sc.param("v_max", 22.0)  # m/s
sc.require("slow_down", v_max - H1.v, poles=[0.5, 1.0])
sc.require("keep_left_clear", R2.p - H1.p + 15.0, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=20.0, after="continue")
