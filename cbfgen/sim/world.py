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


def _power(x: np.ndarray, delta) -> np.ndarray:
    """x**delta; δ = 4 (every IDM here) as two squarings, much cheaper than pow. A plain number
    is checked directly: the array check costs more than the squarings."""
    if (delta == 4) if isinstance(delta, (int, float)) else np.all(np.asarray(delta) == 4):
        x = x * x
        return x * x
    return x ** delta


def idm_acceleration(v, v0, T, s0, a_max, b_max, delta, gap=None, v_lead=None):
    """DESIGN §2's IDM, numerically; ``gap=None`` (or NaN entries) means no leader."""
    v = np.asarray(v, dtype=float)
    free = a_max * (1.0 - _power(v / v0, delta))
    if gap is None:
        return free
    gap, v_lead = np.asarray(gap, dtype=float), np.asarray(v_lead, dtype=float)
    # No leader: an infinite gap, so the interaction term is exactly 0 (no masks, no copies).
    none = np.isnan(gap)
    gap, v_lead = np.where(none, np.inf, gap), np.where(none, v, v_lead)
    s_star = s0 + v * T + v * (v - v_lead) / (2.0 * np.sqrt(a_max * b_max))
    return free - a_max * (s_star / gap) ** 2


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
class _CarRecord:
    name: str
    kind: Kind
    lane: int
    p: float
    v: float
    idm: IDM | None
    s_min: float
    dv_th: float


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
    def of_cars(cls, cars, lanes: int, ell: float) -> "World":
        """A world from cars with ``name``, ``kind``, ``lane``, ``p``, ``v`` and, for humans,
        ``idm`` (an :class:`IDM`), ``s_min`` and ``dv_th`` (their lane-change rule)."""
        n = len(cars)
        nan = np.full(n, np.nan)
        params = HumanParams(*(nan.copy() for _ in range(8)))
        for i, car in enumerate(cars):
            if car.kind is Kind.HUMAN:
                for name, value in car.idm.parameter_defaults().items():
                    getattr(params, name)[i] = value
                params.delta[i] = car.idm.delta
                params.s_min[i], params.dv_th[i] = car.s_min, car.dv_th
        world = cls(
            names=[c.name for c in cars],
            kind=np.array([_KIND_CODE[c.kind] for c in cars]),
            lane=np.array([c.lane for c in cars]),
            p=np.array([c.p for c in cars], dtype=float),
            v=np.array([c.v for c in cars], dtype=float),
            a=np.zeros(n),
            lanes=lanes,
            ell=ell,
            humans=params,
            last_change=np.full(n, -np.inf),
        )
        world.prepare()
        return world

    @classmethod
    def from_objective(cls, objective: Objective) -> "World":
        cars = []
        for car in objective.cars:
            if car.kind is Kind.HUMAN and not isinstance(car.model, IDM):
                raise ValueError(f"the simulator drives humans with IDM; {car.name} has {car.model.type_name}")
            rule = car.lane_change or LaneChange()
            cars.append(_CarRecord(car.name, car.kind, car.lane, car.p, car.v, car.model, rule.s_min, rule.dv_th))
        return cls.of_cars(cars, objective.lanes, objective.ell)

    @property
    def n(self) -> int:
        return len(self.names)

    def prepare(self) -> None:
        """Cache the humans' parameters as arrays over the humans (call after any change to
        :attr:`humans`, e.g. the noise draws)."""
        h = self.human_idx = np.flatnonzero(self.kind == HUMAN)
        H = self.humans
        self._v0, self._T, self._s0, self._a_max = H.v0[h], H.T[h], H.s0[h], H.a_max[h]
        # One δ for all (4 in every IDM here): a number, so _power skips its array check.
        self._delta = float(H.delta[h][0]) if h.size and np.all(H.delta[h] == H.delta[h][0]) else H.delta[h]
        self._root = 2.0 * np.sqrt(H.a_max[h] * H.b_max[h])
        self._followers_key = None

    def lane_order(self) -> np.ndarray:
        """The cars by lane, then front to back (what :meth:`leaders` and
        :meth:`colliding_pairs` read; pass it to both when the state has not changed)."""
        return np.lexsort((-self.p, self.lane))

    def leaders(self, order: np.ndarray | None = None) -> np.ndarray:
        """Index of each car's leader (nearest car ahead in its lane), −1 for none."""
        order = self.lane_order() if order is None else order
        in_lane = self.lane[order]
        same = in_lane[1:] == in_lane[:-1]
        leaders = np.full(self.n, -1)
        leaders[order[1:][same]] = order[:-1][same]
        return leaders

    def gaps(self, leaders: np.ndarray) -> np.ndarray:
        """Bumper gap to the leader, NaN without one."""
        lead_p = np.where(leaders >= 0, self.p[np.maximum(leaders, 0)], np.nan)
        return lead_p - self.p - self.ell

    def human_accelerations(self, leaders: np.ndarray) -> np.ndarray:
        """The IDM acceleration f of every human, in the order of :attr:`human_idx`."""
        h = self.human_idx
        v = self.v[h]
        f = self._a_max * (1.0 - _power(v / self._v0, self._delta))
        key = leaders.tobytes()
        if key != self._followers_key:  # index arrays of who follows whom, per topology
            lead = leaders[h]
            has = np.flatnonzero(lead >= 0)
            self._followers = (has, h[has], lead[has], self._s0[has], self._T[has], self._root[has],
                               self._a_max[has])
            self._followers_key = key
        has, hh, li, s0, T, root, a_max = self._followers
        if has.size:
            vh = v[has]
            gap = self.p[li] - self.p[hh] - self.ell
            s_star = s0 + vh * T + vh * (vh - self.v[li]) / root
            f[has] -= a_max * (s_star / gap) ** 2
        return f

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

    def colliding_pairs(self, order: np.ndarray | None = None) -> set[tuple[int, int]]:
        """Unordered pairs (i < j) of cars of one lane that touch (a bumper gap ≤ 0): counted
        once however the two then move, even if one passes through the other."""
        order = self.lane_order() if order is None else order
        ahead, behind = order[:-1], order[1:]
        touching = (self.lane[ahead] == self.lane[behind]) & (self.p[ahead] - self.p[behind] - self.ell <= 0.0)
        if not touching.any():  # the usual case, without a Python loop
            return set()
        return {(int(min(a, b)), int(max(a, b))) for a, b in zip(ahead[touching], behind[touching])}
