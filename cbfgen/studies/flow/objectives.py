"""The flow study's influence objectives: one CBF objective per configuration shape, built in
code with the DSL and compiled through the on-disk cache.

A configuration is the human being moved (H) and the cars around it, named by role: L, its
leader; LL, L's leader; F and B, the nearest cars ahead and behind it in the next lane toward its
assigned lane; FL, F's leader. Lanes are relative (H's lane is 1, the next lane 2), the human's
thresholds, the planner's gaps and every human's IDM parameters are θ, so the generated code
depends only on the shape (which roles exist, which are acting robots, which constraints are on)
and one compiled objective serves every trial and both directions of a lane change.

θ holds the humans' nominal, noise-free IDM values (the normal set at their drawn desired
speed): the controller does not know the noise on the parameters. Cars that no constraint's
dynamics needs in full (L when it is a human, LL, FL) are background cars of the objective:
constant speed in its model.
"""
from __future__ import annotations

from dataclasses import dataclass

from cbfgen.model import IDM

__all__ = ["Shape", "ROLES", "GAP_POLES", "SPEED_POLES", "build_objective", "theta_values"]

#: The roles in declaration order (the order of x in the generated code).
ROLES = ("H", "L", "LL", "F", "FL", "B")
#: Poles of the gap constraints (b = 3: jerk level) and of the incentive (b = 2), 1/s.
GAP_POLES = (1.0, 2.0, 3.0)
SPEED_POLES = (1.0, 2.0)


@dataclass(frozen=True)
class Shape:
    """What the generated code depends on.

    ``kinds`` maps every present role to ``"human"``, ``"robot"`` (acting) or ``"background"``;
    ``constraints`` names the constraints on (``front``, ``back``, ``incentive``,
    ``own_L``, ``own_F``, ``own_B``), in a fixed order.
    """

    kinds: tuple[tuple[str, str], ...]
    constraints: tuple[str, ...]

    @property
    def name(self) -> str:
        """A C identifier unique to the shape (the cache keys on the content, this is for people)."""
        code = {"human": "h", "robot": "r", "background": "b"}
        cars = "".join(f"{role}{code[kind]}" for role, kind in self.kinds)
        cons = "".join(c[0] if not c.startswith("own") else "o" + c[-1] for c in self.constraints)
        return f"flow_{cars}_{cons}"


def build_objective(shape: Shape, positions: dict[str, float], dt: float):
    """The DSL scenario of ``shape``; ``positions`` (role → p, m) only fix who follows whom.

    Constraints (all ≥ 0):

    - ``front``: p_F − p_H − s_gap, ``back``: p_H − p_B − s_gap — the planner's room ahead of and
      behind the human in the next lane (centre distances; s_gap above the human's own s_min, so a
      robot never opens a gap that only just satisfies the human's rule);
    - ``incentive``: v_F − v_H − dv (v_free − v_H − dv with no F: the human's own desired speed);
    - ``own_X``: p_leader − p_X − s_own for each acting robot X: its own gap to its leader.
    """
    from cbfgen.authoring.dsl import Scenario

    kinds = dict(shape.kinds)
    sc = Scenario(shape.name, lanes=2, dt=dt)
    car = {}
    for role in ROLES:
        if role not in kinds:
            continue
        place = dict(lane=1 if role in ("H", "L", "LL") else 2, p=float(positions[role]))
        if kinds[role] == "human":
            car[role] = sc.human(role, model=IDM.normal(), **place)
        elif kinds[role] == "robot":
            car[role] = sc.robot(role, **place)
        else:
            car[role] = sc.background(role, **place)
    s_gap = sc.param("s_gap", 15.0)
    dv = sc.param("dv", 3.0)
    s_own = sc.param("s_own", 9.0)
    H = car["H"]
    for name in shape.constraints:
        if name == "front":
            sc.require("front", car["F"].p - H.p - s_gap, poles=list(GAP_POLES))
        elif name == "back":
            sc.require("back", H.p - car["B"].p - s_gap, poles=list(GAP_POLES))
        elif name == "incentive":
            if "F" in car:
                sc.require("incentive", car["F"].v - H.v - dv, poles=list(SPEED_POLES))
            else:
                v_free = sc.param("v_free", 35.0)
                sc.require("incentive", v_free - H.v - dv, poles=list(SPEED_POLES))
        else:
            me = name[len("own_"):]
            ahead = {"L": "LL", "F": "FL", "B": "F"}[me]
            sc.require(name, car[ahead].p - car[me].p - s_own, poles=list(GAP_POLES))
    return sc


def theta_values(desired: dict[str, float], s_gap: float, dv: float, s_own: float,
                 v_free: float) -> dict[str, float]:
    """θ by name: the planner's values and each human role's nominal IDM (desired speed ``desired[role]``)."""
    values = {"s_gap": s_gap, "dv": dv, "s_own": s_own, "v_free": v_free}
    normal = IDM.normal()
    for role, v0 in desired.items():
        values.update({f"v0_{role}": v0, f"T_{role}": normal.T, f"s0_{role}": normal.s0,
                       f"a_max_{role}": normal.a_max, f"b_max_{role}": normal.b_max})
    return values

