"""A human who does not drive by IDM, simulated: an optimal-velocity driver kept 30 m back.

H1 drives by the optimal velocity model of Bando et al. (1995), written here as a user model:
it relaxes, with rate k, toward a speed that depends on its bumper gap s to its leader,

    f = k (V(s) − v),   V(s) = v_max (tanh(s / s_c − 1) + tanh 1) / (1 + tanh 1).

Behind R1 at 15 m/s it settles about 21 m back (V(20.8 m) = 15 m/s). The objective asks for a
30 m following distance: R1 speeds up, and the driver, whose preferred gap grows with its
speed, drops back (V(30 m) = 22.9 m/s). The simulator moves H1 by this model, evaluated every
step from the code cbfgen generates for it (``ovm_follower_human_accel``), and the derivation
uses the same expression (the direct-influence rule: f depends on its leader R1):

    cbfgen simulate examples/ovm_follower.py --out out/ovm_follower
    cbfgen simulate examples/ovm_follower.py --no-influence --out out/ovm_follower_alone

With ``--noise`` the driver's true relaxation rate is drawn once per run, k + N(0, 0.05) and
at least 0.3 (``noise=``), and its speed v_max + N(0, 2) m/s; the controller keeps the declared
values. Without ``--noise`` nothing is drawn.
"""
import sympy

from cbfgen import Scenario, UserModel

sc = Scenario("ovm_follower", lanes=1, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)


def optimal_velocity(me, P):
    """Relax (rate k, 1/s) toward the optimal speed V(s) of the gap s to the leader."""
    s = me.leader.p - me.p - sc.ell
    v_opt = P.v_max * (sympy.tanh(s / P.s_c - 1) + sympy.tanh(1)) / (1 + sympy.tanh(1))
    return P.k * (v_opt - me.v)


H1 = sc.human("H1", lane=1, p=-25.8, v=15.0,
              model=UserModel(optimal_velocity, params={"k": 0.6, "v_max": 33.0, "s_c": 20.0}, name="ovm",
                              noise={"k": (0.05, 0.3), "v_max": 2.0}))

d_min = sc.param("d_min", 30.0)  # following distance (bumper gap), m
sc.require("follow_gap", R1.p - H1.p - sc.ell - d_min, poles=[1.0, 2.0, 3.0])
sc.simulate(horizon=30.0)
