"""The situation (docs/design.md §2): cars, lanes, leaders, the robots' limits and how a scenario is run.

The symbols of a car's state are in :mod:`cbfgen.model.symbols`, the humans' behaviour models in
:mod:`cbfgen.model.behaviour`; :mod:`cbfgen.model` gathers all three.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cbfgen.errors import ObjectiveError, SourceLocation, caller_location
from cbfgen.model.behaviour import IDM_PARAMS, BehaviourModel
from cbfgen.model.expressions import check_values
from cbfgen.model.symbols import CarSymbols, Kind

__all__ = ["Car", "Limits", "LaneChange", "SimulationSpec", "leaders_of", "CAR_LENGTH_M", "SLACK_WEIGHT",
           "HUMAN_PARAMS"]

#: Car length ℓ (m), docs/design.md §2.
CAR_LENGTH_M = 5.0

#: ρ of the relaxed QP (docs/design.md §4), the same in Clarabel and in the generated C solver: a unit
#: of CBF violation costs as much as 1000 m/s² of control.
SLACK_WEIGHT = 1.0e6


@dataclass(frozen=True)
class Limits:
    """Robot limits of docs/design.md §4 (the defaults of every paper scenario)."""

    a_min: float = -4.0  # m/s²
    a_max: float = 2.0  # m/s²
    v_min: float = 0.0  # m/s
    v_max: float = 35.0  # m/s

    def __post_init__(self) -> None:
        self.validate(caller_location())

    def validate(self, where: SourceLocation | None) -> None:
        """Finite numbers with ``a_min < 0 < a_max`` and ``0 <= v_min < v_max``."""
        check_values(self, "robot limit", {"a_min": "", "a_max": "", "v_min": ">=", "v_max": ""}, where)
        if not (self.a_min < 0.0 < self.a_max):
            raise ObjectiveError(
                f"robot acceleration limits need a_min < 0 < a_max, got [{self.a_min}, {self.a_max}]",
                where,
            )
        if not self.v_min < self.v_max:
            raise ObjectiveError(
                f"robot speed limits need v_min < v_max, got [{self.v_min}, {self.v_max}]", where
            )

    def acceleration_bounds(self, v, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The box ``lo ≤ u ≤ hi`` of docs/design.md §4 for robots at speeds ``v``: the acceleration
        limits and ``v_min ≤ v + u Δt ≤ v_max``.

        This is the generated C controller's ``<name>_box`` (templates/c/source.c.j2) operation
        for operation, so that the Python QP and the C one bound u by the same doubles:
        ``(v_min − v)/Δt`` and ``(v_max − v)/Δt`` (not ``v_min/Δt − v/Δt``, which rounds
        differently), taken over the acceleration limit only when strictly tighter. A robot
        already outside its speed range gets the acceleration limit that returns it (a_min above
        v_max, a_max below v_min), with ``hi`` raised to ``lo`` if need be.

        Parameters
        ----------
        v : array_like
            The robots' speeds (m/s).
        dt : float
            The time step of the speed limits (s): the objective's Δt, the C code's ``DT``.

        Returns
        -------
        lo, hi : ndarray
            Float arrays of ``v``'s shape (m/s²).
        """
        v = np.asarray(v, dtype=float)
        down, up = (self.v_min - v) / dt, (self.v_max - v) / dt
        lo = np.where(down > self.a_min, down, self.a_min)
        hi = np.where(up < self.a_max, up, self.a_max)
        outside = lo > hi
        if outside.any():
            lo = np.where(outside, np.where(v > self.v_max, self.a_min, self.a_max), lo)
            hi = np.where(outside, np.where(hi > lo, hi, lo), hi)
        return lo, hi


@dataclass(frozen=True)
class LaneChange:
    """A human's lane-change rule of docs/design.md §2 (centre-to-centre distances); both thresholds are
    finite and non-negative."""

    s_min: float = 10.0  # space needed to the nearest cars ahead and behind in the new lane, m
    dv_th: float = 3.0  # speed gain the new lane must offer, m/s

    def __post_init__(self) -> None:
        check_values(self, "LaneChange", {"s_min": ">=", "dv_th": ">="}, caller_location())


#: The true-parameter names of a human in the simulator, in this order wherever they are listed
#: (the core's per-car arrays): its IDM's (:data:`~cbfgen.model.behaviour.IDM_PARAMS`, then δ),
#: then its lane-change rule's (:class:`LaneChange`), docs/design.md §2.
HUMAN_PARAMS = (*IDM_PARAMS, "delta", "s_min", "dv_th")


@dataclass(frozen=True)
class SimulationSpec:
    """How a scenario is run in closed loop (docs/design.md §6).

    Attributes
    ----------
    horizon_s : float
        Simulated time (s).
    targets : dict of str to int
        Humans the scenario wants in another lane, and that lane. Objective met means every
        constraint holds and every target human is in its target lane.
    incentive : bool
        Whether humans need the speed incentive z^I to change lanes. Without it (M1–M3), the
        target humans move toward their target lane as soon as it is safe and the others keep
        their lanes.
    after : {"hold", "idm", "continue"}
        What the robots do once the objective is met: hold their speed, follow IDM, or keep
        enforcing the constraints (for objectives that must keep holding, such as a speed cap).
    lane_change_interval_s : float
        A human changes lanes at most once per this interval.
    """

    horizon_s: float
    targets: dict[str, int] = field(default_factory=dict)
    incentive: bool = True
    after: str = "hold"
    lane_change_interval_s: float = 2.0
    where: SourceLocation | None = None


@dataclass
class Car:
    """A declared car: who drives it, where it is, and (for humans) its model."""

    name: str
    kind: Kind
    lane: int
    p: float | None  # initial position, m
    v: float | None  # initial speed, m/s
    order: int | None  # 1 = front of its lane, when no position is given
    model: BehaviourModel | None
    where: SourceLocation | None
    lane_change: LaneChange | None = None  # humans only
    symbols: CarSymbols = field(init=False)

    def __post_init__(self) -> None:
        self.symbols = CarSymbols.of(self.name, self.kind)


def leaders_of(cars: list[Car], ell: float = CAR_LENGTH_M) -> dict[str, str | None]:
    """Who follows whom: the nearest car ahead in the same lane (docs/design.md §2).

    Cars are ordered in a lane by position, or by ``order`` (1 = front) in lanes declared without
    positions. Two cars of one lane closer than a car length are an error.
    """
    by_lane: dict[int, list[Car]] = {}
    for car in cars:
        by_lane.setdefault(car.lane, []).append(car)
    leaders: dict[str, str | None] = {}
    for lane, members in sorted(by_lane.items()):
        with_p = [c for c in members if c.p is not None]
        if with_p and len(with_p) != len(members):
            bad = next(c for c in members if c.p is None)
            raise ObjectiveError(
                f"lane {lane} mixes positions and order: give car {bad.name} a position p=",
                bad.where,
            )
        if with_p:
            ranked = sorted(members, key=lambda c: -float(c.p))  # front first
            for ahead, behind in zip(ranked, ranked[1:]):
                if float(ahead.p) - float(behind.p) < ell:
                    raise ObjectiveError(
                        f"cars {ahead.name} and {behind.name} overlap in lane {lane} "
                        f"(positions {ahead.p} and {behind.p} are less than a car length "
                        f"{ell} m apart)",
                        behind.where,
                    )
        else:
            ranked = sorted(members, key=lambda c: c.order)
            for ahead, behind in zip(ranked, ranked[1:]):
                if ahead.order == behind.order:
                    raise ObjectiveError(
                        f"cars {ahead.name} and {behind.name} are in the same place in lane "
                        f"{lane} (both order={ahead.order})",
                        behind.where,
                    )
        leaders[ranked[0].name] = None
        for ahead, behind in zip(ranked, ranked[1:]):
            leaders[behind.name] = ahead.name
    return {car.name: leaders[car.name] for car in cars}
