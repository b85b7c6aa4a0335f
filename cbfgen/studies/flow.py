"""Traffic-flow optimisation (paper §V-A, DESIGN §7): the trial draws, the lane assignment, the
no-influence counterfactual and the metrics.

A trial is three lanes, each with 1–3 robots and 1–3 humans in random order. Every car draws a
desired speed U(25, 40); humans also a lane-change threshold Δv_th U(2, 5) and the IDM noise of
DESIGN §7 (their lane-change space threshold is their s0, a bumper gap, so s_min = s0 + ℓ).
At the start, each lane's cars are spaced at their IDM equilibrium gaps and all drive at the
lowest desired speed among the cars at or ahead of them. One-dimensional k-means (k = 3) on the
humans' desired speeds assigns lanes, the fastest cluster to lane 1 (the leftmost).

Not here yet: the influence itself (humans moved one at a time by the robots around them). The
counterfactual — robots driving IDM at their own desired speeds, humans changing lanes by their
own rule — and the metrics are.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.vq import kmeans2

from ..model import CAR_LENGTH_M, IDM, Kind, SimulationSpec
from ..sim.lanes import apply_lane_changes, decide_lane_changes
from ..sim.world import HUMAN, ROBOT, HumanParams, World, idm_acceleration

__all__ = ["FlowCar", "FlowTrial", "draw_trial", "assign_lanes", "equilibrium_gap", "world_of",
           "run_counterfactual", "flow_metrics"]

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


@dataclass(frozen=True)
class FlowTrial:
    cars: tuple[FlowCar, ...]
    assigned: dict  # human name -> assigned lane


#: The speed ratio v/v0 at which the equilibrium gap is capped. The gap grows without bound as v
#: approaches v0 (a car at its own desired speed follows no one); at 0.95 it is 2.3 s*.
EQUILIBRIUM_RATIO_CAP = 0.95


def equilibrium_gap(v: float, idm: IDM) -> float:
    """The bumper gap at which this IDM driver keeps speed v behind a leader at the same speed
    (capped at the ratio :data:`EQUILIBRIUM_RATIO_CAP`)."""
    ratio = min(v / idm.v0, EQUILIBRIUM_RATIO_CAP)
    return (idm.s0 + v * idm.T) / np.sqrt(1.0 - ratio**idm.delta)


def _noisy_idm(desired: float, rng: np.random.Generator) -> IDM:
    n = IDM.normal()
    return IDM(v0=desired + rng.normal(0.0, 2.0), T=max(n.T + rng.normal(0.0, 0.1), 0.1),
               s0=max(n.s0 + rng.normal(0.0, 0.2), 0.0), a_max=max(n.a_max + rng.normal(0.0, 0.1), 0.1),
               b_max=max(n.b_max + rng.normal(0.0, 0.1), 0.1))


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
                p -= ELL + equilibrium_gap(v_lane, idm)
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


def world_of(trial: FlowTrial) -> World:
    """The simulator's world for a trial (humans with their true parameters)."""
    cars = trial.cars
    n = len(cars)
    nan = np.full(n, np.nan)
    params = HumanParams(*(nan.copy() for _ in range(8)))
    for i, c in enumerate(cars):
        if c.kind is Kind.HUMAN:
            for key, value in c.idm.parameter_defaults().items():
                getattr(params, key)[i] = value
            params.delta[i] = c.idm.delta
            params.s_min[i] = c.idm.s0 + ELL  # the lane-change space threshold s0, as a bumper gap
            params.dv_th[i] = c.dv_th
    world = World(names=[c.name for c in cars], kind=np.array([HUMAN if c.kind is Kind.HUMAN else ROBOT for c in cars]),
                  lane=np.array([c.lane for c in cars]), p=np.array([c.p for c in cars]),
                  v=np.array([c.v for c in cars]), a=np.zeros(n), lanes=LANES, ell=ELL, humans=params,
                  last_change=np.full(n, -np.inf))
    world.prepare()
    return world


def flow_metrics(world: World, trial: FlowTrial) -> tuple[float, float]:
    """Mean speed of all cars, and mean (desired − actual) speed of the humans."""
    humans = world.kind == HUMAN
    desired = np.array([c.desired for c in trial.cars])
    return float(world.v.mean()), float(np.mean(desired[humans] - world.v[humans]))


def run_counterfactual(trial: FlowTrial, seed: int, horizon_s: float = 120.0, dt: float = 0.01,
                       record_every: int = 100) -> dict:
    """The trial without influence: robots drive IDM at their own desired speeds, humans change
    lanes by their own rule (with the incentive). Acceleration noise N(0, 0.2) on the humans."""
    world = world_of(trial)
    rng = np.random.default_rng(seed)
    spec = SimulationSpec(horizon_s=horizon_s, incentive=True)
    robots = np.flatnonzero(world.kind == ROBOT)
    humans = world.human_idx
    robot_v0 = np.array([trial.cars[i].desired for i in robots])
    normal = IDM.normal()
    mean_speed = [world.v.mean()]
    start = flow_metrics(world, trial)
    leaders = world.leaders()
    collisions, colliding = 0, set()
    for k in range(int(round(horizon_s / dt))):
        acc = np.zeros(world.n)
        acc[humans] = world.human_accelerations(leaders) + rng.normal(0.0, 0.2, humans.size)
        lead = leaders[robots]
        gap = np.where(lead >= 0, world.p[np.maximum(lead, 0)] - world.p[robots] - ELL, np.nan)
        v_lead = np.where(lead >= 0, world.v[np.maximum(lead, 0)], np.nan)
        acc[robots] = np.clip(idm_acceleration(world.v[robots], robot_v0, normal.T, normal.s0, normal.a_max,
                                               normal.b_max, normal.delta, gap, v_lead), -4.0, 2.0)
        proposals = decide_lane_changes(world, k * dt, spec)
        apply_lane_changes(world, proposals, (k + 1) * dt)
        acc = np.where(world.v + acc * dt < 0.0, -world.v / dt, acc)
        world.p = world.p + world.v * dt + 0.5 * acc * dt * dt
        world.v = world.v + acc * dt
        world.a = acc
        leaders = world.leaders()
        now = world.colliding_pairs()
        collisions += len(now - colliding)
        colliding = now
        if (k + 1) % record_every == 0:
            mean_speed.append(world.v.mean())
    end = flow_metrics(world, trial)
    return {"mean_speed_t0": start[0], "speed_gap_t0": start[1], "mean_speed_end": end[0],
            "speed_gap_end": end[1], "collisions": collisions, "mean_speed_curve": mean_speed,
            "in_assigned_lane": float(np.mean([world.lane[world.names.index(h)] == lane
                                               for h, lane in trial.assigned.items()]))}
