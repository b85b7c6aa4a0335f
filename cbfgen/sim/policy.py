"""Phase 1 for the robots: what they do each step of a run (DESIGN §4, §6, §7).

With influence, the robots run the CBF-QP of the current topology (:class:`CbfController`);
once the objective is met they hand over to the scenario's ``after`` behaviour; when the QP
cannot be used (no robot can act in this topology, cars touching) they fall back to it too.
Without influence they hold their initial speed (DESIGN §6's counterfactual) or drive IDM with
the normal parameters (DESIGN §7's control).
"""
from __future__ import annotations

import numpy as np

from ..model import IDM, Limits
from ..qp import QpResult
from .core import Traffic
from .world import ROBOT

__all__ = ["RobotPolicy", "NominalDriver", "MODE_CODES"]

#: How the robots' controls of a step were obtained (the ``mode`` column of the log).
MODE_CODES = {"hard": 0, "relaxed": 1, "fallback": 2, "nominal": 3, "hold": 4}
#: The robots' nominal driver (DESIGN §7): IDM with the normal parameters.
NORMAL_IDM = IDM.normal()


class NominalDriver:
    """The robots' nominal IDM (normal set) toward their leaders, for every trial of a core,
    computed at most once per step: at their initial speeds (``"initial"``, what ``after`` and
    the fallback drive) or at v0 = 35 m/s (``"normal"``, the control and u_nom), clipped to the
    robots' limits."""

    def __init__(self, traffic: Traffic, robots: np.ndarray, limits: Limits):
        cars = np.tile(robots, (traffic.B, 1))
        i = NORMAL_IDM
        self.v_initial = traffic.v[:, robots].copy()
        self._fns = {"initial": traffic.bind_idm_cars(cars, self.v_initial, i.T, i.s0, i.a_max, i.b_max, i.delta),
                     "normal": traffic.bind_idm_cars(cars, np.full(cars.shape, i.v0), i.T, i.s0, i.a_max, i.b_max,
                                                     i.delta)}
        self.limits = limits
        self._cache: dict[str, np.ndarray] = {}

    def new_step(self) -> None:
        self._cache.clear()

    def get(self, which: str) -> np.ndarray:
        if which not in self._cache:
            # np.minimum/np.maximum: np.clip costs several µs on arrays this small
            self._cache[which] = np.minimum(np.maximum(self._fns[which](), self.limits.a_min), self.limits.a_max)
        return self._cache[which]


class RobotPolicy:
    """The robots' accelerations of every step of one trial, and the counts the summary reports.

    Parameters
    ----------
    b : int
        The trial's row in the core.
    nominal : NominalDriver
    cost : {"effort", "nominal"}
        The objective's cost (``nominal``: J = ‖u − u_IDM‖² toward the normal IDM at v0 = 35).
    influence : bool
    baseline : {"hold", "idm"}
        What the robots do without influence.
    after : {"hold", "idm", "continue"}
        What they do once the objective is met (and on a fallback).
    """

    def __init__(self, b: int, kind: np.ndarray, nominal: NominalDriver, cost: str, influence: bool,
                 baseline: str, after: str):
        self.b, self.robots = b, np.flatnonzero(kind == ROBOT)
        self.nominal, self.cost = nominal, cost
        self.influence, self.baseline, self.after = influence, baseline, after
        self.handed_over_at: float | None = None
        self.infeasible = self.fallbacks = 0
        self.max_slack = 0.0

    def _drive(self, behaviour: str) -> np.ndarray:
        if behaviour == "hold":
            return np.zeros(self.robots.size)
        return self.nominal.get("initial")[self.b]

    def plan(self) -> tuple[np.ndarray, int] | None:
        """u and the mode code when no QP is needed this step; None when it is."""
        if not self.influence:
            if self.baseline == "idm":
                return self.nominal.get("normal")[self.b], MODE_CODES["nominal"]
            return np.zeros(self.robots.size), MODE_CODES["hold"]
        if self.handed_over_at is not None:
            return self._drive(self.after), MODE_CODES["nominal"]
        return None

    def u_nom(self) -> np.ndarray | None:
        """The QP's nominal control (J = ‖u − u_nom‖²), or None for J = ‖u‖²."""
        return self.nominal.get("normal")[self.b] if self.cost == "nominal" else None

    def from_qp(self, result: QpResult | None) -> tuple[np.ndarray, int]:
        """u and the mode code from the QP's result (None: it could not be used)."""
        if result is None:  # no robot can act in this topology, or a collision
            self.fallbacks += 1
            return self._drive(self.after), MODE_CODES["fallback"]
        self.infeasible += result.mode != "hard"
        self.fallbacks += result.mode == "fallback"
        if result.mode == "relaxed":
            self.max_slack = max(self.max_slack, result.max_slack)
        return result.u, MODE_CODES[result.mode]
