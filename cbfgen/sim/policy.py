"""Phase 1 for the robots: what they do each step of a run (docs/design.md §4, §6, §7).

With influence, the robots run the CBF-QP of the current topology (:class:`CbfController`);
once the objective is met they hand over to the scenario's ``after`` behaviour; when the QP
cannot be used (no robot can act in this topology, cars touching) they fall back to it too.
Without influence they hold their initial speed (docs/design.md §6's counterfactual) or drive IDM with
the normal parameters (docs/design.md §7's control).
"""
from __future__ import annotations

import numpy as np

from cbfgen.model import IDM, Limits
from cbfgen.output.fields import MODE_CODES
from cbfgen.sim.core import Traffic
from cbfgen.sim.qp import QpResult

__all__ = ["RobotPolicies", "NominalDriver", "MODE_CODES"]

#: The robots' nominal driver (docs/design.md §7): IDM with the normal parameters.
NORMAL_IDM = IDM.normal()


class NominalDriver:
    """The robots' nominal IDM (normal set) toward their leaders, for every trial of a core,
    computed by the core in every step's phase 1: at their initial speeds (``"initial"``, what
    ``after`` and the fallback drive) or at v0 = 35 m/s (``"normal"``, the control and u_nom),
    clipped to the robots' limits."""

    def __init__(self, traffic: Traffic, robots: np.ndarray, limits: Limits):
        cars = np.tile(robots, (traffic.B, 1))
        i = NORMAL_IDM
        self.v_initial = traffic.v[:, robots].copy()
        clip = (limits.a_min, limits.a_max)
        # computed by the core in every step's phase 1 (Traffic.tick_decide), clipped there
        self._out = {"initial": traffic.idm_each_step(cars, self.v_initial, i.T, i.s0, i.a_max, i.b_max, i.delta,
                                                      clip),
                     "normal": traffic.idm_each_step(cars, np.full(cars.shape, i.v0), i.T, i.s0, i.a_max, i.b_max,
                                                     i.delta, clip)}
        self.limits = limits

    def get(self, which: str) -> np.ndarray:
        """The (B, R) nominal accelerations ``"initial"`` or ``"normal"`` on the state of this
        step's phase 1."""
        return self._out[which]


class RobotPolicies:
    """The robots' accelerations of every step of B trials, and the counts the summaries report.

    Parameters
    ----------
    B : int
    robots : (R,) int array
        The robots' car indices (the same in every trial).
    nominal : NominalDriver
    cost : {"effort", "nominal"}
        The objective's cost (``nominal``: J = ‖u − u_IDM‖² toward the normal IDM at v0 = 35).
    influence : bool
    baseline : {"hold", "idm"}
        What the robots do without influence.
    after : {"hold", "idm", "continue"}
        What they do once the objective is met (and on a fallback).

    Attributes
    ----------
    handed_over_at : (B,) array
        When each trial handed over to ``after`` (NaN: not yet).
    infeasible, fallbacks : (B,) int arrays
        Steps with the relaxed QP (or a fallback), and steps that fell back.
    max_slack : (B,) array
    external : (B, R) array or None
        Controls supplied from outside each step (:mod:`cbfgen.gym`'s actions). When set, they
        are the QP's u_nom (J = ‖u − external‖², whatever ``cost``) and what a fallback drives;
        with ``influence=False`` and ``baseline="external"`` the robots drive them as given.
    """

    def __init__(self, B: int, robots: np.ndarray, nominal: NominalDriver, cost: str, influence: bool,
                 baseline: str, after: str):
        self.B, self.robots, self.nominal, self.cost = B, robots, nominal, cost
        self.influence, self.baseline, self.after = influence, baseline, after
        self.handed_over_at = np.full(B, np.nan)
        self.infeasible, self.fallbacks = np.zeros(B, dtype=int), np.zeros(B, dtype=int)
        self.max_slack = np.zeros(B)
        self._zeros = np.zeros((B, robots.size))
        self.u = np.zeros((B, robots.size))  # the step's u (the core reads it from here)
        self._mode = np.zeros(B, dtype=int)
        self._without = {"idm": MODE_CODES["nominal"], "hold": MODE_CODES["hold"]}
        self._every = np.ones(B, dtype=bool)
        # Kept up to date by hand_over, so that a step after it costs no array operations.
        self._needs_qp = np.ones(B, dtype=bool)  # not handed over
        self._mode_after = np.zeros(B, dtype=int)  # nominal where handed over, 0 elsewhere
        self.handed = 0  # trials handed over so far
        self.external: np.ndarray | None = None
        self._without["external"] = MODE_CODES["external"]

    def _drive(self, behaviour: str) -> np.ndarray:
        if self.external is not None:  # an action filter falls back to the action itself
            return self.external
        return self._zeros if behaviour == "hold" else self.nominal.get("initial")

    def hand_over(self, b: int, t: float) -> None:
        """Trial b met its objective at t: its robots drive ``after`` from now on."""
        self.handed_over_at[b] = t
        self.handed += 1
        self._needs_qp[b] = False
        self._mode_after[b] = MODE_CODES["nominal"]

    def plan(self) -> tuple[np.ndarray, np.ndarray | int, np.ndarray | None]:
        """(u (B, R), mode codes (B,) or one code for all, the trials that need the QP: (B,)
        bool, or None for none) of this step. u is always :attr:`u`, which the QP fills where
        it is needed; all trials need it while none has handed over (the array is
        :attr:`every`)."""
        if not self.influence:
            np.copyto(self.u, self.nominal.get("normal") if self.baseline == "idm" else
                      self.external if self.baseline == "external" else self._zeros)
            return self.u, self._without[self.baseline], None
        if not self.handed:
            return self.u, self._mode, self._every
        np.copyto(self.u, self._drive(self.after))
        if self.handed == self.B:
            return self.u, MODE_CODES["nominal"], None
        np.copyto(self._mode, self._mode_after)
        return self.u, self._mode, self._needs_qp

    @property
    def every(self) -> np.ndarray:
        """The (B,) all-True array :meth:`plan` returns while every trial needs the QP."""
        return self._every

    def u_nom(self) -> np.ndarray | None:
        """The QP's nominal controls (B, R) (J = ‖u − u_nom‖²), or None for J = ‖u‖²."""
        if self.external is not None:
            return self.external
        return self.nominal.get("normal") if self.cost == "nominal" else None

    def from_qp(self, b: int, result: QpResult | None) -> tuple[np.ndarray, int]:
        """Trial b's u and mode code from its QP's result (None: the QP could not be used)."""
        if result is None:  # no robot can act in this topology, or a collision
            self.fallbacks[b] += 1
            return self._drive(self.after)[b], MODE_CODES["fallback"]
        self.infeasible[b] += result.mode != "hard"
        self.fallbacks[b] += result.mode == "fallback"
        if result.mode == "relaxed":
            self.max_slack[b] = max(self.max_slack[b], result.max_slack)
        return result.u, MODE_CODES[result.mode]

    def from_batch(self, rows: np.ndarray, U: np.ndarray, status: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u and mode codes of the trials ``rows`` from ``<name>_control_batch``'s U and status
        (negative: the state could not be evaluated, so the trial falls back)."""
        failed = status < 0
        self.infeasible[rows] += status > 0
        self.fallbacks[rows] += (status == 2) | failed
        if failed.any():
            U = np.where(failed[:, None], self._drive(self.after)[rows], U)
        return U, np.where(failed, MODE_CODES["fallback"], status)
