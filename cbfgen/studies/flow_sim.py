"""The flow study's stepper: DESIGN §2's motion, IDM and human lane changes on plain floats.

A flow trial has at most 18 cars, so numpy's per-call overhead (a few µs per call, dozens of
calls per step in :class:`cbfgen.sim.world.World`'s general stepping) dominated the trial cost;
here a step is a few loops over Python lists. The rule is the simulator's, operation for
operation (the tests check it against :mod:`cbfgen.sim.lanes` and :class:`World`): the lane
changes decided on the state at t and applied in car order (one no longer safe after those
already applied is dropped), at most one per human per 2 s, then the motion (cars stop, never
reverse), then the leaders, then the collisions, counted once per touching pair.

Each lane's cars are kept in a list sorted front to back; a step re-sorts the lists (nearly
sorted, so cheap) and reads every leader off them, instead of a lexsort over all cars.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..model import IDM, Kind
from .flow_draws import ELL, LANES, FlowTrial

__all__ = ["FlowSim", "run_flow", "robot_idm", "NOISE_SD", "ROBOT_A_MIN", "ROBOT_A_MAX",
           "LANE_CHANGE_INTERVAL_S", "flow_metrics"]

#: Standard deviation of the noise on the humans' accelerations (m/s², DESIGN §7).
NOISE_SD = 0.2
#: Robot acceleration limits (m/s², DESIGN §4); the robots' IDM is clipped to them.
ROBOT_A_MIN, ROBOT_A_MAX = -4.0, 2.0
#: A human changes lanes at most once per this interval (s, DESIGN §2).
LANE_CHANGE_INTERVAL_S = 2.0
#: The robots' IDM: the normal set (DESIGN §6), only v0 varies.
_R = IDM.normal()
_R_ROOT = 2.0 * math.sqrt(_R.a_max * _R.b_max)


class FlowSim:
    """The state of one flow run and its step.

    Parameters
    ----------
    trial : FlowTrial
        The cars (humans with their true, noisy parameters).
    noise_seed : int
        Seed of the humans' acceleration noise: one N(0, 0.2) draw per human per step, drawn
        in one block at the start, which gives the same numbers as drawing step by step.
    horizon_s, dt : float
        Length of the run and the time step (s).

    Attributes
    ----------
    p, v, a, lane : list
        Position (m, centre), speed (m/s), applied acceleration (m/s²) and lane of every car.
    leader : list of int
        Each car's leader (−1 for none), valid after every step.
    order : dict
        Lane → its cars, front to back.
    changes : list of tuple
        (t, car, from lane, to lane) of every lane change so far.
    """

    def __init__(self, trial: FlowTrial, noise_seed: int, horizon_s: float, dt: float):
        cars = trial.cars
        self.n = n = len(cars)
        self.dt, self.steps, self.k = dt, int(round(horizon_s / dt)), 0
        self.names = [c.name for c in cars]
        self.is_human = [c.kind is Kind.HUMAN for c in cars]
        self.humans = [i for i in range(n) if self.is_human[i]]
        self.robots = [i for i in range(n) if not self.is_human[i]]
        self.desired = [c.desired for c in cars]
        self.lane = [c.lane for c in cars]
        self.p = [float(c.p) for c in cars]
        self.v = [float(c.v) for c in cars]
        self.a = [0.0] * n
        # The humans' true parameters (zeros for robots, which never read them).
        hum = [c if self.is_human[i] else None for i, c in enumerate(cars)]
        self.v0 = [c.idm.v0 if c else 0.0 for c in hum]
        self.T = [c.idm.T if c else 0.0 for c in hum]
        self.s0 = [c.idm.s0 if c else 0.0 for c in hum]
        self.a_max = [c.idm.a_max if c else 0.0 for c in hum]
        self.root = [2.0 * math.sqrt(c.idm.a_max * c.idm.b_max) if c else 0.0 for c in hum]
        self.s_min = [c.s_min if c else 0.0 for c in hum]
        self.dv_th = [c.dv_th if c else 0.0 for c in hum]
        self.last_change = [-math.inf] * n
        self.noise = np.random.default_rng(noise_seed).normal(0.0, NOISE_SD, (self.steps, len(self.humans))).tolist()
        self.order = {lane: [i for i in range(n) if self.lane[i] == lane] for lane in range(1, LANES + 1)}
        self.leader = [-1] * n
        self.changes: list[tuple[float, int, int, int]] = []
        self.collisions, self._touching = 0, set()
        self._sort()

    @property
    def t(self) -> float:
        """The time of the current state (s)."""
        return self.k * self.dt

    # -- reading the state -------------------------------------------------------------------
    def _sort(self) -> None:
        p, leader = self.p, self.leader
        for members in self.order.values():
            members.sort(key=p.__getitem__, reverse=True)
            ahead = -1
            for i in members:
                leader[i] = ahead
                ahead = i

    def neighbours(self, i: int, lane: int) -> tuple[int, int]:
        """The nearest cars ahead of (p > p_i) and behind (p ≤ p_i) car i in ``lane``, −1 for none."""
        front = -1
        pi, p = self.p[i], self.p
        for j in self.order[lane]:
            if j == i:
                continue
            if p[j] > pi:
                front = j
            else:
                return front, j
        return front, -1

    def safe_to_enter(self, i: int, lane: int) -> bool:
        """z^S of DESIGN §2 for human i and ``lane``."""
        front, back = self.neighbours(i, lane)
        s_min, p = self.s_min[i], self.p
        return (front < 0 or p[front] - p[i] - s_min >= 0.0) and (back < 0 or p[i] - p[back] - s_min >= 0.0)

    def human_acceleration(self, i: int) -> float:
        """Human i's IDM acceleration f (noise-free), DESIGN §2."""
        v = self.v[i]
        r = v / self.v0[i]
        r *= r
        f = self.a_max[i] * (1.0 - r * r)
        j = self.leader[i]
        if j >= 0:
            gap = self.p[j] - self.p[i] - ELL
            q = (self.s0[i] + v * self.T[i] + v * (v - self.v[j]) / self.root[i]) / (gap if gap != 0.0 else 1e-12)
            f -= self.a_max[i] * q * q
        return f

    # -- the step ----------------------------------------------------------------------------
    def _decide(self, t: float) -> list[tuple[int, int]]:
        proposals = []
        p, v = self.p, self.v
        for i in self.humans:
            if t - self.last_change[i] < LANE_CHANGE_INTERVAL_S - 1e-9:
                continue
            lane, best, best_gain = self.lane[i], 0, -math.inf
            for new in (lane - 1, lane + 1):
                if not 1 <= new <= LANES:
                    continue
                front, back = self.neighbours(i, new)
                s_min = self.s_min[i]
                if (front >= 0 and p[front] - p[i] - s_min < 0.0) or (back >= 0 and p[i] - p[back] - s_min < 0.0):
                    continue
                gain = (self.v0[i] if front < 0 else v[front]) - v[i] - self.dv_th[i]
                if gain >= 0.0 and gain > best_gain:
                    best, best_gain = new, gain
            if best:
                proposals.append((i, best))
        return proposals

    def _apply(self, proposals: list[tuple[int, int]], t: float) -> None:
        for i, new in proposals:  # humans are visited in index order: already car order
            if self.safe_to_enter(i, new):
                self.changes.append((t, i, self.lane[i], new))
                self.order[self.lane[i]].remove(i)
                self.order[new].append(i)  # re-sorted after the motion, before anyone reads it
                self.order[new].sort(key=self.p.__getitem__, reverse=True)
                self.lane[i] = new
                self.last_change[i] = t

    def step(self, u: list) -> None:
        """Advance one step: ``u`` holds the robots' accelerations (entries of humans ignored);
        the humans get their IDM acceleration plus this step's noise."""
        dt, t = self.dt, self.k * self.dt
        acc = list(u)
        noise = self.noise[self.k]
        for n, i in enumerate(self.humans):  # on the leaders of the state at t, like u
            acc[i] = self.human_acceleration(i) + noise[n]
        proposals = self._decide(t)
        if proposals:
            self._apply(proposals, (self.k + 1) * dt)  # as the simulator: (k + 1) Δt, not t + Δt
        p, v, a = self.p, self.v, self.a
        for i in range(self.n):
            ai, vi = acc[i], v[i]
            if vi + ai * dt < 0.0:  # cars stop, never reverse
                ai = -vi / dt
            p[i] = p[i] + vi * dt + 0.5 * ai * dt * dt
            v[i] = vi + ai * dt
            a[i] = ai
        self._sort()
        touching = set()
        for members in self.order.values():
            for ahead, behind in zip(members, members[1:]):
                if p[ahead] - p[behind] - ELL <= 0.0:
                    touching.add((ahead, behind) if ahead < behind else (behind, ahead))
        if touching or self._touching:
            self.collisions += len(touching - self._touching)
            self._touching = touching
        self.k += 1

    def robot_idm(self, i: int, v0: float) -> float:
        """Robot i's IDM acceleration (normal set, desired speed ``v0``), clipped to the limits."""
        return robot_idm(self, i, v0)


def robot_idm(sim: FlowSim, i: int, v0: float, leader: int | None = None, clip: bool = True) -> float:
    """The normal IDM of DESIGN §6 for car i at desired speed ``v0``, behind ``leader`` (default:
    its leader in its lane), clipped to [ROBOT_A_MIN, ROBOT_A_MAX] unless ``clip`` is false."""
    v = sim.v[i]
    r = v / v0
    r *= r
    f = _R.a_max * (1.0 - r * r)
    j = sim.leader[i] if leader is None else leader
    if j >= 0:
        gap = sim.p[j] - sim.p[i] - ELL
        q = (_R.s0 + v * _R.T + v * (v - sim.v[j]) / _R_ROOT) / (gap if gap != 0.0 else 1e-12)
        f -= _R.a_max * q * q
    if not clip:
        return f
    return ROBOT_A_MIN if f < ROBOT_A_MIN else ROBOT_A_MAX if f > ROBOT_A_MAX else f


def flow_metrics(sim: FlowSim) -> tuple[float, float]:
    """Mean speed of all cars, and mean (desired − actual) speed of the humans (m/s)."""
    v = np.array(sim.v)
    humans = sim.humans
    return float(v.mean()), float(np.mean(np.array(sim.desired)[humans] - v[humans]))


def run_flow(trial: FlowTrial, noise_seed: int, drive: Callable[[FlowSim, list], None], horizon_s: float,
             dt: float, record_every_s: float = 1.0) -> tuple[FlowSim, dict]:
    """Run a trial with ``drive(sim, u)`` filling the robots' accelerations ``u`` every step.

    Returns the final simulation and the common results: the metrics at t = 0 and at the end,
    the mean-speed curve (every ``record_every_s``), the collisions and the share of humans in
    their assigned lane at the end and averaged over the run (sampled every ``record_every_s``).
    """
    sim = FlowSim(trial, noise_seed, horizon_s, dt)
    every = max(1, int(round(record_every_s / dt)))
    assigned = [(sim.names.index(h), lane) for h, lane in trial.assigned.items()]

    def share() -> float:
        return sum(sim.lane[i] == lane for i, lane in assigned) / len(assigned)

    curve, shares = [float(np.mean(sim.v))], [share()]
    start = flow_metrics(sim)
    u = [0.0] * sim.n
    for k in range(sim.steps):
        drive(sim, u)
        sim.step(u)
        if (k + 1) % every == 0:
            curve.append(float(np.mean(sim.v)))
            shares.append(share())
    end = flow_metrics(sim)
    return sim, {"mean_speed_t0": start[0], "speed_gap_t0": start[1], "mean_speed_end": end[0],
                 "speed_gap_end": end[1], "collisions": sim.collisions, "mean_speed_curve": curve,
                 "in_assigned_lane": share(), "in_assigned_lane_mean": float(np.mean(shares))}
