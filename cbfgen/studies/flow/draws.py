"""Traffic-flow trials (paper §V-A, docs/design.md §7): the draws, the starting state and the lane
assignment.

A trial is three lanes, each with 1–3 robots and 1–3 humans in random order. Every car draws a
desired speed U(25, 40); humans also a lane-change threshold Δv_th U(2, 5) and the IDM noise of
docs/design.md §7 (their lane-change space threshold is their s0, a bumper gap, so s_min = s0 + ℓ).
At the start, each lane's cars are spaced at their IDM equilibrium gaps and all drive at the
lowest desired speed among the cars at or ahead of them. One-dimensional k-means (k = 3) on the
humans' desired speeds assigns lanes, the fastest cluster to lane 1 (the leftmost).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.vq import kmeans2

from cbfgen.model import CAR_LENGTH_M, IDM, IDM_PARAMS, Kind
from cbfgen.sim.config import NoiseConfig
from cbfgen.sim.noise import draw_idm_params

__all__ = ["FlowCar", "FlowTrial", "draw_trial", "assign_lanes", "equilibrium_gap", "LANES", "ELL"]

LANES = 3
ELL = CAR_LENGTH_M


@dataclass(frozen=True)
class FlowCar:
    name: str
    kind: Kind
    lane: int
    p: float
    v: float
    desired: float  # the desired speed drawn for the car (m/s)
    dv_th: float = float("nan")  # humans: lane-change speed threshold (m/s)
    idm: IDM = field(default_factory=IDM.normal)  # humans: the true, noisy parameters

    @property
    def s_min(self) -> float:
        """The lane-change space threshold: s0 as a bumper gap, in centre distance (docs/design.md §7)."""
        return self.idm.s0 + ELL


@dataclass(frozen=True)
class FlowTrial:
    cars: tuple[FlowCar, ...]
    assigned: dict  # human name -> assigned lane


def equilibrium_gap(v: float, idm: IDM) -> float:
    """The bumper gap at which this IDM driver keeps speed v behind a leader at the same speed:
    :meth:`cbfgen.model.IDM.equilibrium_gap` (kept under this name for its callers)."""
    return idm.equilibrium_gap(v)


def _noisy_idm(desired: float, rng: np.random.Generator) -> IDM:
    """A human's true IDM: the normal set at its desired speed with docs/design.md §7's noise, drawn in
    IDM_PARAMS order (v0, T, s0, a_max, b_max; the simulator draws in another, each keeps its own)."""
    nominal = IDM.normal(v0=desired).parameter_defaults()
    return IDM(**draw_idm_params(nominal, NoiseConfig(), rng, order=IDM_PARAMS))


def draw_trial(rng: np.random.Generator) -> FlowTrial:
    """One trial's cars (draws in a fixed order from ``rng``) and its lane assignment."""
    cars: list[FlowCar] = []
    counts = {"robot": 0, "human": 0}
    for lane in range(1, LANES + 1):
        kinds = ["robot"] * int(rng.integers(1, 4)) + ["human"] * int(rng.integers(1, 4))
        order = rng.permutation(len(kinds))
        p, v_lane = 0.0, np.inf
        for position, index in enumerate(order):
            kind = kinds[index]
            counts[kind] += 1
            name = f"{'R' if kind == 'robot' else 'H'}{counts[kind]}"
            desired = float(rng.uniform(25.0, 40.0))
            if kind == "human":
                idm, dv_th = _noisy_idm(desired, rng), float(rng.uniform(2.0, 5.0))
            else:
                idm, dv_th = IDM.normal(v0=desired), float("nan")
            v_lane = min(v_lane, desired)  # stuck behind the slowest car at or ahead of it
            if position > 0:
                p -= ELL + idm.equilibrium_gap(v_lane)
            cars.append(FlowCar(name, Kind.HUMAN if kind == "human" else Kind.ROBOT, lane, float(p),
                                float(v_lane), desired, dv_th, idm))
    return FlowTrial(tuple(cars), assign_lanes(cars, rng))


def assign_lanes(cars, rng: np.random.Generator) -> dict:
    """k-means (k = 3) on the humans' desired speeds; the fastest cluster goes to lane 1."""
    humans = [c for c in cars if c.kind is Kind.HUMAN]
    speeds = np.array([c.desired for c in humans])
    k = min(LANES, len(np.unique(speeds)))
    centroids, labels = kmeans2(speeds, k, minit="++", seed=rng)
    rank = {int(cluster): lane for lane, cluster in enumerate(np.argsort(-centroids), start=1)}
    return {c.name: rank[int(label)] for c, label in zip(humans, labels)}
