"""Phase 1 for the robots of a traffic run: one small interface, two implementations.

``controls(traffic, k)`` returns the robots' accelerations of step k ((B, R), the order of
``robots``) and a :class:`ControlInfo` of what produced them. It is called after
:meth:`Traffic.tick_decide`, so the core has already computed, on the state at t, the humans' f
and the robots' IDM (an IDM job of the core, :meth:`Traffic.idm_each_step`):

- :class:`IdmRobots`: every robot drives its nominal controller within the robot limits: IDM
  (normal set at its desired speed, or the humans' ``--humans`` set, in the run's IDM form), or
  FollowerStopper, PI with saturation or a user's callable (:mod:`cbfgen.sim.controllers`) after
  the warm-up;
- :class:`RoleRobots`: the role objectives (:class:`cbfgen.roles.control.RoleControl`, one
  batched generated-C QP call per shape, re-matched when leaders change) wherever they match,
  IDM elsewhere and wherever an instance's state cannot be evaluated. On the ring, the matched
  rows are unwrapped around each robot (RoleControl's ``ring_length``), since the generated
  controllers know nothing of the ring. The cost's nominal control is the robot's nominal
  controller, which also drives the robots no instance controls.

Nothing here loops over cars in Python.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cbfgen.model import IDM, Limits
from cbfgen.roles.control import NOT_CONTROLLED, RoleControl
from cbfgen.sim.core import HUMAN, Traffic

__all__ = ["ControlInfo", "IdmRobots", "RoleRobots", "robot_leaders"]


@dataclass
class ControlInfo:
    """What a step's controls were.

    Attributes
    ----------
    controlled : int
        Robots whose u is a role objective's QP this step.
    relaxed, fallback, unevaluable : int
        Of those, solved relaxed (docs/design.md §4), by the controller's fallback, or not evaluable (the
        state outside the code's domain, e.g. a bumper gap ≤ 0; IDM drove those, as it drives
        the robots of a shape without compiled code).
    per_objective : list of int
        Instances per role objective (priority order).
    uncompiled : dict
        (objective, shape) -> instances of the shapes without code this step (IDM drove them).
    mask : (B, R) bool array or None
        Which robots were controlled.
    """

    controlled: int = 0
    relaxed: int = 0
    fallback: int = 0
    unevaluable: int = 0
    per_objective: list = field(default_factory=list)
    uncompiled: dict = field(default_factory=dict)
    mask: np.ndarray | None = None


class IdmRobots:
    """Every robot drives IDM: the parameters of ``idm`` (default the normal set) at its desired
    speed ``v0`` ((B, R)), in ``form``, clipped to ``limits`` — computed by the core in every
    ``tick_decide``.

    With a nominal ``controller`` (:mod:`cbfgen.sim.controllers`: a callable ``(t, gap, v,
    v_lead) -> u`` on (R,) arrays, one trial), the robots drive it from step ``engage_step`` on
    (IDM before: the warm-up), its u clipped to the robots' box; :meth:`nominal_u` is the u of the
    step either way.
    """

    def __init__(self, traffic: Traffic, robots: np.ndarray, v0: np.ndarray, form: str = "standard",
                 limits: Limits = Limits(), idm: IDM | None = None, controller=None, engage_step: int = 0):
        self.robots = np.asarray(robots, dtype=np.intc)
        self.limits = limits
        n = IDM.normal() if idm is None else idm
        cars = np.tile(self.robots, (traffic.B, 1))
        v0 = np.broadcast_to(np.asarray(v0, dtype=float), cars.shape)
        self.u_idm = traffic.idm_each_step(cars, v0, n.T, n.s0, n.a_max, n.b_max, n.delta,
                                           (limits.a_min, limits.a_max), form)
        self._none = ControlInfo(mask=np.zeros(cars.shape, dtype=bool))
        self.controller, self.engage_step = controller, int(engage_step)
        self._record = getattr(controller, "record", None)
        self._u_nominal = np.zeros_like(self.u_idm)

    def engaged(self, k: int) -> bool:
        """Whether the robots' controller drives step k (after the warm-up)."""
        return k >= self.engage_step

    def nominal_u(self, traffic: Traffic, k: int) -> np.ndarray:
        """The robots' nominal u of step k ((B, R)): IDM, or the controller once engaged."""
        if self.controller is None:
            return self.u_idm
        robots = self.robots
        v = traffic.v[0, robots]
        if self._record is not None:
            self._record(v)
        if not self.engaged(k):
            return self.u_idm
        gap, v_lead = robot_leaders(traffic, robots)
        u = np.asarray(self.controller(k * traffic.dt, gap, v, v_lead), dtype=float).reshape(robots.size)
        lo, hi = self.limits.acceleration_bounds(v, traffic.dt)
        self._u_nominal[0] = np.clip(u, lo, hi)
        return self._u_nominal

    def controls(self, traffic: Traffic, k: int) -> tuple[np.ndarray, ControlInfo]:
        return self.nominal_u(traffic, k), self._none


def robot_leaders(traffic: Traffic, robots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The robots' bumper gaps to their leaders (``inf`` without one) and the leaders' speeds
    (the robot's own without one), trial 0, across the seam on a ring."""
    lead = traffic.leader[0, robots]
    has = lead >= 0
    ahead = traffic.p[0, np.where(has, lead, robots)] - traffic.p[0, robots]
    if traffic.ring > 0:
        ahead = np.mod(ahead, traffic.ring)
    gap = np.where(has, ahead - traffic.ell, np.inf)
    v_lead = np.where(has, traffic.v[0, np.where(has, lead, robots)], traffic.v[0, robots])
    return gap, v_lead


class RoleRobots(IdmRobots):
    """The role objectives ``objectives`` (priority order) wherever they match, IDM elsewhere.

    Parameters
    ----------
    traffic, robots, v0, form, limits
        As :class:`IdmRobots` (the IDM of the robots no instance controls, and u_nom).
    objectives : list of RoleScenario
        With Δt equal to the traffic's.
    nominal : dict of (B, N) arrays
        The humans' nominal model parameters, what θ is given (not the true, noisy ones).
    ring : float
        The ring's length (0: a straight road).
    idm, controller, engage_step
        As :class:`IdmRobots`: the nominal controller (u_nom, and the robots no instance
        controls) and when it engages; no instance before.
    params : sequence of mapping, optional
        Per objective, θ values by name that replace the file's defaults (:class:`RoleControl`).
    """

    def __init__(self, traffic: Traffic, robots: np.ndarray, v0: np.ndarray, objectives, nominal: dict,
                 ring: float = 0.0, form: str = "standard", limits: Limits = Limits(), cache_dir=None,
                 idm: IDM | None = None, controller=None, engage_step: int = 0, params=None):
        super().__init__(traffic, robots, v0, form, limits, idm, controller, engage_step)
        # every shape compiled (or loaded) now, not in the loop; a user error in one is raised here
        self.control = RoleControl(objectives, cache_dir=cache_dir, ring_length=ring or None, params=params)
        self.nominal = nominal
        self._u_nom = np.zeros((traffic.B, traffic.N))
        self._human = traffic.kind == HUMAN
        self._u = np.zeros_like(self.u_idm)

    def controls(self, traffic: Traffic, k: int) -> tuple[np.ndarray, ControlInfo]:
        robots = self.robots
        u_nominal = self.nominal_u(traffic, k)
        if not self.engaged(k):  # the warm-up: the robots drive IDM, no objective yet
            return self.u_idm, self._none
        self._u_nom[:, robots] = u_nominal
        # The humans' noise-free model accelerations, not the measured (noisy) ones, for the
        # discrete rule (as the flow study does); robots and others: their measured a.
        accel = np.where(self._human, traffic.f, traffic.a)
        step = self.control.step(traffic, u_nom=self._u_nom, accel=accel, nominal=self.nominal)
        status = step.status[:, robots]
        solved = status >= 0
        np.copyto(self._u, np.where(solved, step.u[:, robots], u_nominal))
        match = step.match
        per_objective = [match.count(j) for j in range(len(self.control.objectives))]
        # one pass over the statuses (>= NOT_CONTROLLED): solved 0, relaxed 1, fallback 2, < 0 not
        # evaluable or not controlled
        counts = np.bincount(status.ravel() - NOT_CONTROLLED, minlength=3 - NOT_CONTROLLED)
        ok = counts[-NOT_CONTROLLED:]
        info = ControlInfo(controlled=int(ok.sum()), relaxed=int(ok[1]), fallback=int(ok[2]),
                           unevaluable=int(counts[1:-NOT_CONTROLLED].sum()), per_objective=per_objective,
                           uncompiled=step.uncompiled_shapes, mask=solved)
        return self._u, info

    def values(self, traffic: Traffic):
        """ψ of every instance now: (constraint names of each group, ψ (M, NC)) per group."""
        accel = np.where(self._human, traffic.f, traffic.a)
        return [(names, psi) for _, names, psi in self.control.values(traffic, accel=accel, nominal=self.nominal)]
