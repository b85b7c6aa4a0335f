"""A ``cbfgen traffic`` ring in SUMO: the network, the cars, and the engine that steps them.

The ring is :data:`RING_EDGES` edges of M / :data:`RING_EDGES` metres and K lanes each, in a loop
(the corners of a square, each edge's ``length`` given explicitly so that positions are exact),
built by SUMO's ``netconvert`` without internal junction lanes, so that a car goes straight from
the end of one edge onto the next and its lane position plus the edge's start is cbfgen's ring
coordinate x ∈ [0, M). Every car gets a route that starts on the edge of its x and goes round the
loop more often than the horizon can use; SUMO's car following and lane changing look across the
edges along it, so the leader of a lane's front-most car is its rear-most one, across the seam.

- humans: one SUMO vType each with ``carFollowModel="IDM"`` and its drawn (true) parameters
  (accel = a_max, decel = b_max, tau = T, minGap = s0, delta, maxSpeed = v0, length ℓ), no speed
  deviation, SUMO's lane-change model :data:`LANE_CHANGE_MODEL` in its default mode;
- robots: speed mode 0 and lane-change mode 0 (SUMO neither checks nor changes what they are
  told), their accelerations set every step with ``setAcceleration`` — as
  :class:`cbfgen.engines.sumo.SumoEngine` drives its robots;
- SUMO integrates with its ballistic update (``step-method.ballistic``, the core's rule) at the
  run's Δt, with the options :data:`cbfgen.engines.sumo_inputs.SUMO_OPTIONS` (collisions counted,
  never teleported away).

Everything comes from the core's arrays (:class:`cbfgen.sim.core.Traffic`: the ring, the lanes,
every car's kind, position, speed, lane and true parameters) and the engine's setting (the step,
the horizon, the seed), nothing from the traffic layer. After each step the state (x, v, the
acceleration SUMO measured, the lane) is read back into the core's arrays, which give the
controller its leaders and the run its collisions exactly as on the built-in engine; the humans'
acceleration noise is added to what SUMO's IDM did (:func:`cbfgen.engines.external.add_speed_noise`).
B trials are B SUMO runs (TraCI connections for more than one), one ring each. cbfgen's lane 1 is the leftmost, SUMO's
lane 0 the rightmost. Through libsumo the state is read by one getter per variable mapped over the
cars (in-process C++ calls, cheaper than subscriptions, which SUMO would fill inside every
``simulationStep`` and hand back as a dict per car: BENCHMARKS.md §10); over TraCI, where every
call is a round trip to the SUMO process, from one subscription per car (the same values).
"""
from __future__ import annotations

import math
import time
from typing import Sequence

import numpy as np

from cbfgen.codegen.render import render_template
from cbfgen.engines.external import add_speed_noise, noise_columns, stop_not_reverse
from cbfgen.engines.sumo_inputs import (
    HUMAN_EMERGENCY_DECEL_M_S2,
    SPEED_LIMIT_M_S,
    SUMO_OPTIONS,
    SumoError,
    VehicleType,
    build_network,
    first_error,
    sumo_api,
    sumo_binary,
    sumo_lane,
)
from cbfgen.engines.sumo_session import SumoSession, SumoTrials
from cbfgen.errors import ObjectiveError
from cbfgen.model import Limits
from cbfgen.sim.core import HUMAN, ROBOT, Traffic
from cbfgen.sim.engine import EngineSetting

__all__ = ["SumoRing", "SumoRingRoad", "ring_inputs", "RING_EDGES", "LANE_CHANGE_MODEL", "NETCONVERT_OPTIONS"]

#: Edges of the ring (the sides of a square).
RING_EDGES = 4
#: The humans' lane-change model (SUMO's default, named explicitly in their vTypes).
LANE_CHANGE_MODEL = "LC2013"
#: No internal junction lanes: a car passes from one edge's end straight onto the next edge.
NETCONVERT_OPTIONS = ("--no-internal-links", "true")
#: A speed no car reaches, to size the routes (m/s).
TOP_SPEED_M_S = 50.0
#: In the files' banners (an XML comment may not hold "--").
COMMAND = "cbfgen traffic OBJECTIVE, engine sumo"


def ring_inputs(traffic: Traffic, b: int, names: Sequence[str], horizon_s: float, dt: float, seed: int,
                limits: Limits = Limits()) -> dict[str, str]:
    """SUMO's input files of trial b's ring and cars (name -> text), from the templates: the road
    is the core's ring (``traffic.ring``, ``traffic.lanes``), the cars its row b (kind, position,
    speed, lane and, for the humans, their true parameters)."""
    ring, lanes, n, ell = traffic.ring, traffic.lanes, traffic.N, traffic.ell
    kind, p, v, lane, T = traffic.kind[b], traffic.p[b], traffic.v[b], traffic.lane[b], traffic.params
    edge_m = ring / RING_EDGES
    corners = [(0.0, 0.0), (edge_m, 0.0), (edge_m, edge_m), (0.0, edge_m)]
    nodes = [{"id": f"n{j}", "x": x, "y": y} for j, (x, y) in enumerate(corners)]
    edges = [{"id": f"e{j}", "start": f"n{j}", "end": f"n{(j + 1) % RING_EDGES}"} for j in range(RING_EDGES)]
    routes = [{"id": f"from_e{j}", "edges": [f"e{(j + i) % RING_EDGES}" for i in range(RING_EDGES)]}
              for j in range(RING_EDGES)]
    laps = math.ceil(horizon_s * TOP_SPEED_M_S / ring) + 2
    types = [VehicleType("robot", ell, 0.0, limits.a_max, -limits.a_min,
                          max(-limits.a_min, HUMAN_EMERGENCY_DECEL_M_S2), SPEED_LIMIT_M_S, idm=False)]
    cars = []
    for i, name in enumerate(names):
        if kind[i] == ROBOT:
            vtype = "robot"
        else:
            vtype = f"human_{name}"
            types.append(VehicleType(vtype, ell, float(T["s0"][b, i]), float(T["a_max"][b, i]),
                                      float(T["b_max"][b, i]), HUMAN_EMERGENCY_DECEL_M_S2, float(T["v0"][b, i]),
                                      idm=True, tau=float(T["T"][b, i]), delta=float(T["delta"][b, i]),
                                      lane_change_model=LANE_CHANGE_MODEL))
        edge = min(int(p[i] // edge_m), RING_EDGES - 1)
        cars.append({"id": name, "type": vtype, "route": f"from_e{edge}",
                     "lane_index": sumo_lane(lanes, int(lane[i])), "pos": float(p[i]) - edge * edge_m,
                     "speed": float(v[i])})
    scenario = f"cbfgen traffic, {n} cars on {lanes} lane(s) of a {ring:g} m ring"
    context = dict(scenario=scenario, command=COMMAND, lanes=lanes, edge_m=edge_m, nodes=nodes, edges=edges,
                   routes=routes, laps=laps, types=types, cars=cars, speed_limit=SPEED_LIMIT_M_S, dt=dt,
                   end_s=horizon_s + 10 * dt, processing=SUMO_OPTIONS, seed=seed)
    files = {"road.nod.xml": "ring.nod.xml", "road.edg.xml": "ring.edg.xml", "cars.rou.xml": "ring.rou.xml",
             "run.sumocfg": "run.sumocfg"}
    return {name: render_template(f"sumo/{source}.j2", **context) for name, source in files.items()}


class SumoRing(SumoTrials):
    """SUMO stepping B rings of ``cbfgen traffic`` (module docstring): SUMO's IDM humans with
    LC2013, the robots given the composed accelerations.

    Parameters
    ----------
    scenario : str
        The run's name (in error messages).
    dt, horizon_s : float
    seeds : sequence of int
        Each trial's seed (in its ``run.sumocfg``).
    api : {"auto", "libsumo", "traci"}
        "auto" prefers libsumo (in-process) for one trial; several need TraCI.
    limits : Limits
        The robots' limits (their vType).
    """

    name = "sumo"
    rule_lane_changes = False  # SUMO's LC2013 changes the humans' lanes

    def __init__(self, scenario: str, dt: float, horizon_s: float, seeds: Sequence[int] = (0,), api: str = "auto",
                 limits: Limits = Limits()):
        sumo_api(api)  # SUMO installed (a SumoError saying how to install it), before anything runs
        sumo_binary("netconvert")
        self.scenario, self.dt, self.horizon_s = scenario, float(dt), float(horizon_s)
        self.seeds, self.api, self.limits = [int(s) for s in seeds], api, limits
        self.roads: list[SumoRingRoad] = []

    @classmethod
    def from_setting(cls, setting: EngineSetting) -> "SumoRing":
        """The ring's factory (through :func:`cbfgen.engines.sumo.sumo_engine`): SUMO's IDM is
        IDM's standard form, so a run that asks every human for another form is refused."""
        if setting.idm_form not in (None, "standard"):
            raise ObjectiveError(f"--engine sumo drives the humans by SUMO's IDM, which is the standard form: "
                                 f"--idm {setting.idm_form} needs the built-in engine")
        return cls(setting.scenario, setting.dt, setting.horizon_s, setting.seeds, setting.sumo_api,
                   setting.limits)

    def start(self, traffic: Traffic, names: Sequence[str]) -> None:
        """Build each trial's ring, insert its cars and read them back into the core's arrays; a
        one-line :class:`SumoError` if SUMO did not put a car exactly where the core has it."""
        def open_road(b: int, seed: int, api: str) -> None:
            road = SumoRingRoad(self, api, seed)
            self.roads.append(road)
            road.start(traffic, b, list(names))

        self._start_roads(traffic, open_road)

    def move(self, traffic: Traffic, t: float, noise: np.ndarray | None) -> int:
        return sum(road.move(traffic, None if noise is None else noise[b]) for b, road in enumerate(self.roads))


class SumoRingRoad(SumoSession):
    """One trial of a :class:`SumoRing`: its ring in its own SUMO, on row b of the core's arrays."""

    def __init__(self, engine: SumoRing, api: str, seed: int):
        SumoSession.__init__(self, engine.scenario, api)
        self.engine, self.seed = engine, seed
        tc = self.constants
        # what read() takes of every car, in this order: TraCI's variables (libsumo's getters)
        self._vars = (tc.VAR_ROAD_ID, tc.VAR_LANEPOSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_INDEX)
        self.files: dict[str, str] = {}
        self.sumo_collisions = 0
        self._colliding: set = set()
        self.step_wall_s = 0.0  # inside SUMO's simulationStep, of the run's wall time

    def start(self, traffic: Traffic, b: int, names: list[str]) -> None:
        self.traffic, self.b, self.names = traffic, b, names
        self.lanes, self.ring = traffic.lanes, traffic.ring
        self.edge_m = self.ring / RING_EDGES
        self._edge_start = {f"e{j}": j * self.edge_m for j in range(RING_EDGES)}
        kind = traffic.kind[b]
        self.robots = np.flatnonzero(kind == ROBOT)
        self.robot_names = [names[i] for i in self.robots.tolist()]
        # SUMO's IDM drives every human: their acceleration noise goes on top of it
        self.humans = np.flatnonzero(kind == HUMAN)
        self.human_names = [names[i] for i in self.humans.tolist()]
        self._noise = None  # their entries of a noise row (the run binds the noisy cars after the start)
        folder = self.make_folder()
        engine = self.engine
        inputs = ring_inputs(traffic, b, names, engine.horizon_s, engine.dt, self.seed, engine.limits)
        for name, text in inputs.items():
            (folder / name).write_text(text)
        build_network(folder, self.scenario, NETCONVERT_OPTIONS)
        self.files = dict(inputs, **{"road.net.xml": (folder / "road.net.xml").read_text()})
        self._launch()
        self._advance("insert the cars of")  # cars with depart = 0 enter during the first step
        self.version = self.traci.getVersion()[1].split()[-1]  # "SUMO 1.28.0"
        vehicle = self.traci.vehicle
        present = set(vehicle.getIDList())
        missing = [name for name in names if name not in present]
        if missing:
            raise SumoError(f"SUMO did not insert car {missing[0]} of {self.scenario}: {first_error(self._log())}")
        if self.api == "traci":
            for name in names:
                vehicle.subscribe(name, self._vars)
        else:  # one getter per variable mapped over the cars (in-process calls, cheaper than subscriptions)
            self._getters = (vehicle.getRoadID, vehicle.getLanePosition, vehicle.getSpeed, vehicle.getAcceleration,
                             vehicle.getLaneIndex)
        for name in self.robot_names:
            vehicle.setSpeedMode(name, 0)  # no SUMO safety checks: the acceleration is the command
            vehicle.setLaneChangeMode(name, 0)
        before = (traffic.p[b].copy(), traffic.v[b].copy(), traffic.lane[b].copy())
        self.read()
        self._check_start(before)
        traffic.a[b] = 0.0  # SUMO reports 0 for a car just inserted, as the built-in engine starts

    def _check_start(self, before) -> None:
        traffic, b, ring = self.traffic, self.b, self.ring
        p0, v0, lane0 = before
        p, v, lane = traffic.p[b], traffic.v[b], traffic.lane[b]
        # the ring coordinate of a car at the seam may read as M − ε or 0: compare around the ring
        dp = np.abs(np.mod(p - p0 + 0.5 * ring, ring) - 0.5 * ring)
        bad = np.flatnonzero((dp > 1e-6) | (np.abs(v - v0) > 1e-6) | (lane != lane0))
        if bad.size:
            i = int(bad[0])
            raise SumoError(f"SUMO inserted car {self.names[i]} of {self.scenario} at x = {p[i]:.3f} m, "
                            f"v = {v[i]:.3f} m/s, lane {lane[i]} instead of x = {p0[i]:.3f}, v = {v0[i]:.3f}, "
                            f"lane {lane0[i]}")

    def _columns(self) -> list[list]:
        """Every car's road, lane position, speed, acceleration and SUMO lane index (a list each,
        in the order of ``names``); a one-line :class:`SumoError` for a car SUMO no longer has."""
        names = self.names
        if self.api == "libsumo":
            try:
                return [list(map(get, names)) for get in self._getters]
            except self.module.TraCIException:
                present = set(self.traci.vehicle.getIDList())
                gone = next((name for name in names if name not in present), None)
                if gone is None:
                    raise
                raise SumoError(f"car {gone} left SUMO's ring of {self.scenario}") from None
        results = self.traci.vehicle.getAllSubscriptionResults()
        try:
            rows = list(map(results.__getitem__, names))
        except KeyError as exc:
            raise SumoError(f"car {exc.args[0]} left SUMO's ring of {self.scenario}") from None
        return [[row[var] for row in rows] for var in self._vars]

    def read(self) -> None:
        """SUMO's state into the core's ``p``, ``v``, ``a``, ``lane`` of this trial."""
        road, pos, speed, acc, lane = self._columns()
        traffic, b = self.traffic, self.b
        x = np.array(list(map(self._edge_start.__getitem__, road))) + np.array(pos)
        traffic.p[b] = np.where(x >= self.ring, x - self.ring, x)
        traffic.v[b] = speed
        traffic.a[b] = acc
        traffic.lane[b] = self.lanes - np.array(lane, np.intc)

    def move(self, traffic: Traffic, noise: np.ndarray | None) -> int:
        """Set the robots' composed accelerations (stopping rather than reversing), step SUMO,
        read its state back and add the humans' acceleration ``noise`` (a noise row, or None) to
        what SUMO's IDM did (its speed set with ``setPreviousSpeed``); the lane changes LC2013
        made, into ``traffic.changed``."""
        vehicle, dt, b = self.traci.vehicle, self.engine.dt, self.b
        lanes = traffic.lane[b].copy()
        robot_acc = stop_not_reverse(traffic.v[b, self.robots], traffic.acc[b, self.robots], dt)
        set_acceleration = vehicle.setAcceleration
        for name, a in zip(self.robot_names, robot_acc.tolist()):
            set_acceleration(name, a, dt)
        started = time.perf_counter()
        self._advance("step")
        self.step_wall_s += time.perf_counter() - started
        now = {frozenset((c.collider, c.victim)) for c in self.traci.simulation.getCollisions()}
        self.sumo_collisions += len(now - self._colliding)  # SUMO lists a pair every step it overlaps
        self._colliding = now
        self.read()
        if noise is not None:
            if self._noise is None:
                self._noise = noise_columns(traffic, self.humans)
            speeds, accs = add_speed_noise(traffic, b, self.humans, noise[self._noise], dt)
            set_speed = vehicle.setPreviousSpeed
            for name, speed, a in zip(self.human_names, speeds.tolist(), accs.tolist()):
                set_speed(name, speed, a)
        moved = traffic.lane[b] != lanes
        traffic.changed[b] = np.where(moved, lanes, 0)
        return int(np.count_nonzero(moved))

    def info(self) -> dict:
        """The summary's SUMO entries."""
        return {"engine": "sumo", "sumo_version": getattr(self, "version", None), "sumo_api": self.api,
                "lane_change_model": LANE_CHANGE_MODEL, "sumo_collisions": self.sumo_collisions,
                "ring_edges": RING_EDGES, "sumo_step_wall_s": round(self.step_wall_s, 3)}
