"""The numeric world: cars on lanes, leaders, the human IDM, lane changes, collisions.

Arrays are indexed by car in declaration order. Positions are centres along the lane (m); a
car's bumper gap to its leader is p_leader − p − ℓ.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import IDM, Kind, LaneChange
from ..objective import Objective

__all__ = ["World", "HumanParams", "idm_acceleration", "LaneChangeEvent"]

ROBOT, HUMAN, BACKGROUND = 0, 1, 2
_KIND_CODE = {Kind.ROBOT: ROBOT, Kind.HUMAN: HUMAN, Kind.BACKGROUND: BACKGROUND}


def idm_acceleration(v, v0, T, s0, a_max, b_max, delta, gap=None, v_lead=None):
    """DESIGN §2's IDM, numerically; ``gap=None`` (or NaN entries) means no leader."""
    free = a_max * (1.0 - (v / v0) ** delta)
    if gap is None:
        return free
    s_star = s0 + v * T + v * (v - v_lead) / (2.0 * np.sqrt(a_max * b_max))
    with np.errstate(invalid="ignore", divide="ignore"):
        interaction = a_max * (s_star / gap) ** 2
    return np.where(np.isnan(gap), free, free - np.nan_to_num(interaction, nan=0.0))


@dataclass
class HumanParams:
    """The humans' true IDM parameters (possibly noisy), one entry per car (NaN if not human)."""

    v0: np.ndarray
    T: np.ndarray
    s0: np.ndarray
    a_max: np.ndarray
    b_max: np.ndarray
    delta: np.ndarray
    s_min: np.ndarray
    dv_th: np.ndarray


@dataclass(frozen=True)
class LaneChangeEvent:
    car: str
    t: float
    from_lane: int
    to_lane: int


@dataclass
class World:
    """State of every car; :meth:`leaders` and :meth:`lane_neighbours` read it."""

    names: list[str]
    kind: np.ndarray
    lane: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    lanes: int
    ell: float
    humans: HumanParams
    last_change: np.ndarray = field(default=None)

    @classmethod
    def from_objective(cls, objective: Objective) -> "World":
        cars = objective.cars
        n = len(cars)
        nan = np.full(n, np.nan)
        params = HumanParams(*(nan.copy() for _ in range(8)))
        for i, car in enumerate(cars):
            if car.kind is Kind.HUMAN:
                model = car.model
                if not isinstance(model, IDM):
                    raise ValueError(f"the simulator drives humans with IDM; {car.name} has {model.type_name}")
                for name, value in model.parameter_defaults().items():
                    getattr(params, name)[i] = value
                params.delta[i] = model.delta
                lc = car.lane_change or LaneChange()
                params.s_min[i], params.dv_th[i] = lc.s_min, lc.dv_th
        return cls(
            names=[c.name for c in cars],
            kind=np.array([_KIND_CODE[c.kind] for c in cars]),
            lane=np.array([c.lane for c in cars]),
            p=np.array([c.p for c in cars], dtype=float),
            v=np.array([c.v for c in cars], dtype=float),
            a=np.zeros(n),
            lanes=objective.lanes,
            ell=objective.ell,
            humans=params,
            last_change=np.full(n, -np.inf),
        )

    @property
    def n(self) -> int:
        return len(self.names)

    def leaders(self) -> np.ndarray:
        """Index of each car's leader (nearest car ahead in its lane), −1 for none."""
        leaders = np.full(self.n, -1)
        for lane in np.unique(self.lane):
            members = np.flatnonzero(self.lane == lane)
            ordered = members[np.argsort(-self.p[members], kind="stable")]
            leaders[ordered[1:]] = ordered[:-1]
        return leaders

    def gaps(self, leaders: np.ndarray) -> np.ndarray:
        """Bumper gap to the leader, NaN without one."""
        lead_p = np.where(leaders >= 0, self.p[np.maximum(leaders, 0)], np.nan)
        return lead_p - self.p - self.ell

    def human_accelerations(self, leaders: np.ndarray) -> np.ndarray:
        """Every human's IDM acceleration f (NaN for other cars)."""
        H = self.humans
        gap = self.gaps(leaders)
        v_lead = np.where(leaders >= 0, self.v[np.maximum(leaders, 0)], np.nan)
        f = idm_acceleration(self.v, H.v0, H.T, H.s0, H.a_max, H.b_max, H.delta, gap, v_lead)
        return np.where(self.kind == HUMAN, f, np.nan)

    def lane_neighbours(self, i: int, lane: int) -> tuple[int, int]:
        """The nearest cars ahead of and behind car i in ``lane`` (−1 where there is none)."""
        others = np.flatnonzero((self.lane == lane) & (np.arange(self.n) != i))
        ahead = others[self.p[others] > self.p[i]]
        behind = others[self.p[others] <= self.p[i]]
        front = ahead[np.argmin(self.p[ahead])] if ahead.size else -1
        back = behind[np.argmax(self.p[behind])] if behind.size else -1
        return int(front), int(back)

    def safe_to_enter(self, i: int, lane: int) -> bool:
        """z^S of DESIGN §2: room ahead and behind in ``lane`` (a missing car is room)."""
        front, back = self.lane_neighbours(i, lane)
        s_min = self.humans.s_min[i]
        ok_front = front < 0 or self.p[front] - self.p[i] - s_min >= 0
        ok_back = back < 0 or self.p[i] - self.p[back] - s_min >= 0
        return bool(ok_front and ok_back)

    def incentive(self, i: int, lane: int) -> float:
        """z^I of DESIGN §2: v^F − v_H − Δv_th (v0 of the human when nobody is ahead there)."""
        front, _ = self.lane_neighbours(i, lane)
        v_front = self.humans.v0[i] if front < 0 else self.v[front]
        return float(v_front - self.v[i] - self.humans.dv_th[i])

    def colliding_pairs(self, leaders: np.ndarray) -> set[tuple[int, int]]:
        """(follower, leader) pairs whose bumper gap is ≤ 0."""
        gaps = self.gaps(leaders)
        return {(int(i), int(leaders[i])) for i in np.flatnonzero(gaps <= 0.0)}
