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
    """What a step's controls were, per trial (B trials in lockstep; B = 1 for one run).

    Attributes
    ----------
    controlled : (B,) int array
        Robots whose u is a role objective's QP this step.
    relaxed, fallback, unevaluable : (B,) int arrays
        Of those, solved relaxed (docs/design.md §4), by the controller's fallback, or not evaluable (the
        state outside the code's domain, e.g. a bumper gap ≤ 0; IDM drove those, as it drives
        the robots of a shape without compiled code).
    per_objective : (B, J) int array or None
        Instances per role objective (priority order); None without objectives.
    uncompiled : dict
        (objective, shape) -> (B,) instances of the shapes without code this step (IDM drove them).
    mask : (B, R) bool array or None
        Which robots were controlled.
    """

    controlled: np.ndarray
    relaxed: np.ndarray
    fallback: np.ndarray
    unevaluable: np.ndarray
    per_objective: np.ndarray | None = None
    uncompiled: dict = field(default_factory=dict)
    mask: np.ndarray | None = None

    @classmethod
    def none(cls, trials: int, robots: int) -> "ControlInfo":
        """No robot controlled by an objective (IDM or the nominal controller drove them all)."""
        zeros = np.zeros(trials, dtype=np.int64)
        return cls(zeros, zeros, zeros, zeros, mask=np.zeros((trials, robots), dtype=bool))


class IdmRobots:
    """Every robot drives IDM: the parameters of ``idm`` (default the normal set) at its desired
    speed ``v0`` ((B, R)), in ``form``, clipped to ``limits`` — computed by the core in every
    ``tick_decide``.

    ``robots`` is (B, R): each trial's robots (their slots differ from trial to trial of a lockstep
    batch), or (R,) for the same robots in every trial.

    With a nominal ``controller`` (:mod:`cbfgen.sim.controllers`: a callable ``(t, gap, v,
    v_lead) -> u`` on (B·R,) arrays, every trial's robots trial by trial), the robots drive it
    from step ``engage_step`` on (IDM before: the warm-up), its u clipped to the robots' box;
    :meth:`nominal_u` is the u of the step either way.
    """

    def __init__(self, traffic: Traffic, robots: np.ndarray, v0: np.ndarray, form: str = "standard",
                 limits: Limits = Limits(), idm: IDM | None = None, controller=None, engage_step: int = 0):
        robots = np.asarray(robots, dtype=np.intc)
        self.robots = np.ascontiguousarray(np.broadcast_to(robots, (traffic.B, robots.shape[-1])))
        self.limits = limits
        n = IDM.normal() if idm is None else idm
        cars = self.robots
        # the robots' entries of the core's flat (B·N) arrays, trial by trial
        self.flat = (np.arange(traffic.B)[:, None] * traffic.N + cars).ravel()
        v0 = np.broadcast_to(np.asarray(v0, dtype=float), cars.shape)
        self.u_idm = traffic.idm_each_step(cars, v0, n.T, n.s0, n.a_max, n.b_max, n.delta,
                                           (limits.a_min, limits.a_max), form)
        self._none = ControlInfo.none(*cars.shape)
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
        v = traffic.v.ravel()[self.flat]
        if self._record is not None:
            self._record(v)
        if not self.engaged(k):
            return self.u_idm
        gap, v_lead = robot_leaders(traffic, self.robots)
        u = np.asarray(self.controller(k * traffic.dt, gap.ravel(), v, v_lead.ravel()), dtype=float).reshape(v.size)
        lo, hi = self.limits.acceleration_bounds(v, traffic.dt)
        self._u_nominal.ravel()[:] = np.clip(u, lo, hi)
        return self._u_nominal

    def controls(self, traffic: Traffic, k: int) -> tuple[np.ndarray, ControlInfo]:
        return self.nominal_u(traffic, k), self._none


def robot_leaders(traffic: Traffic, robots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The robots' bumper gaps to their leaders (``inf`` without one) and the leaders' speeds
    (the robot's own without one), across the seam on a ring: (B, R) for ``robots`` (B, R) (each
    trial's robots), (R,) of trial 0 for ``robots`` (R,)."""
    one = np.ndim(robots) == 1
    robots = np.atleast_2d(robots)
    rows = np.arange(robots.shape[0])[:, None]
    lead = traffic.leader[rows, robots]
    has = lead >= 0
    ahead_of = np.where(has, lead, robots)
    ahead = traffic.p[rows, ahead_of] - traffic.p[rows, robots]
    if traffic.ring > 0:
        ahead = np.mod(ahead, traffic.ring)
    gap = np.where(has, ahead - traffic.ell, np.inf)
    v_lead = traffic.v[rows, ahead_of]
    return (gap[0], v_lead[0]) if one else (gap, v_lead)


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
        self._counted: tuple | None = None  # (match, per-trial instances per objective, uncompiled per trial)

    def controls(self, traffic: Traffic, k: int) -> tuple[np.ndarray, ControlInfo]:
        flat = self.flat
        u_nominal = self.nominal_u(traffic, k)
        if not self.engaged(k):  # the warm-up: the robots drive IDM, no objective yet
            return self.u_idm, self._none
        self._u_nom.ravel()[flat] = u_nominal.ravel()
        # The humans' noise-free model accelerations, not the measured (noisy) ones, for the
        # discrete rule (as the flow study does); robots and others: their measured a.
        accel = np.where(self._human, traffic.f, traffic.a)
        step = self.control.step(traffic, u_nom=self._u_nom, accel=accel, nominal=self.nominal)
        B, R = self.robots.shape
        status = step.status.ravel()[flat].reshape(B, R)
        solved = status >= 0
        np.copyto(self._u, np.where(solved, step.u.ravel()[flat].reshape(B, R), u_nominal))
        per_objective, uncompiled = self._instances(step.match, B)
        # one pass over each trial's statuses (>= NOT_CONTROLLED): solved 0, relaxed 1, fallback 2,
        # < 0 not evaluable or not controlled
        width = 3 - NOT_CONTROLLED
        counts = np.bincount((status - NOT_CONTROLLED + width * np.arange(B)[:, None]).ravel(),
                             minlength=B * width).reshape(B, width)
        ok = counts[:, -NOT_CONTROLLED:]
        info = ControlInfo(controlled=ok.sum(axis=1), relaxed=ok[:, 1], fallback=ok[:, 2],
                           unevaluable=counts[:, 1:-NOT_CONTROLLED].sum(axis=1), per_objective=per_objective,
                           uncompiled=uncompiled, mask=solved)
        return self._u, info

    def _instances(self, match, B: int) -> tuple[np.ndarray, dict]:
        """Per trial, the instances of each objective (B, J) and of each shape without code
        ((objective, shape) -> (B,)); counted once per match (a match lasts until leaders change)."""
        if self._counted is None or self._counted[0] is not match:
            per_objective = np.zeros((B, len(self.control.objectives)), dtype=np.int64)
            uncompiled: dict = {}
            for group in match.groups:
                count = np.bincount(group.trial, minlength=B)
                per_objective[:, group.objective] += count
                if self.control.layout(group.objective, group.shape) is None:
                    key = (group.objective, group.shape)
                    uncompiled[key] = uncompiled.get(key, 0) + count
            self._counted = (match, per_objective, uncompiled)
        return self._counted[1], self._counted[2]

    def values(self, traffic: Traffic):
        """ψ of every instance now: (each instance's trial (M,), constraint names of its group,
        ψ (M, NC)) per group."""
        accel = np.where(self._human, traffic.f, traffic.a)
        return [(group.trial, names, psi)
                for group, names, psi in self.control.values(traffic, accel=accel, nominal=self.nominal)]
