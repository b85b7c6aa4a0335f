"""A ``cbfgen traffic`` ring in SUMO: the network, the cars of the draws, and one step.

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

After each step the state (x, v, the acceleration SUMO measured, the lane) is read back into the
core's arrays (:class:`cbfgen.sim.core.Traffic`), which give the controller its leaders and the
run its collisions exactly as on the built-in engine. cbfgen's lane 1 is the leftmost, SUMO's
lane 0 the rightmost. Through libsumo the state is read by one getter per variable mapped over the
cars (in-process C++ calls, cheaper than subscriptions, which SUMO would fill inside every
``simulationStep`` and hand back as a dict per car: BENCHMARKS.md §10); over TraCI, where every
call is a round trip to the SUMO process, from one subscription per car (the same values).
"""
from __future__ import annotations

import math
import time

import numpy as np

from cbfgen.codegen.render import render_template
from cbfgen.engines.sumo_inputs import (
    HUMAN_EMERGENCY_DECEL_M_S2,
    SPEED_LIMIT_M_S,
    SUMO_OPTIONS,
    SumoError,
    VehicleType,
    build_network,
    first_error,
    sumo_lane,
)
from cbfgen.engines.sumo_session import SumoSession
from cbfgen.model import Limits
from cbfgen.sim.core import ROBOT
from cbfgen.traffic.draws import TrafficDraw, TrafficSpec

__all__ = ["SumoRing", "ring_inputs", "RING_EDGES", "LANE_CHANGE_MODEL", "NETCONVERT_OPTIONS"]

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


def car_names(n: int) -> list[str]:
    return [f"c{i}" for i in range(n)]


def ring_inputs(spec: TrafficSpec, draw: TrafficDraw, ell: float, limits: Limits = Limits()) -> dict[str, str]:
    """SUMO's input files of the ring and the drawn cars (name -> text), from the templates."""
    ring, lanes, n = spec.ring_m, spec.lanes, spec.cars
    edge_m = ring / RING_EDGES
    corners = [(0.0, 0.0), (edge_m, 0.0), (edge_m, edge_m), (0.0, edge_m)]
    nodes = [{"id": f"n{j}", "x": x, "y": y} for j, (x, y) in enumerate(corners)]
    edges = [{"id": f"e{j}", "start": f"n{j}", "end": f"n{(j + 1) % RING_EDGES}"} for j in range(RING_EDGES)]
    routes = [{"id": f"from_e{j}", "edges": [f"e{(j + i) % RING_EDGES}" for i in range(RING_EDGES)]}
              for j in range(RING_EDGES)]
    laps = math.ceil(spec.horizon_s * TOP_SPEED_M_S / ring) + 2
    types = [VehicleType("robot", ell, 0.0, limits.a_max, -limits.a_min,
                          max(-limits.a_min, HUMAN_EMERGENCY_DECEL_M_S2), SPEED_LIMIT_M_S, idm=False)]
    cars = []
    T = draw.true
    for i, name in enumerate(car_names(n)):
        if draw.kind[i] == ROBOT:
            kind = "robot"
        else:
            kind = f"human_{name}"
            types.append(VehicleType(kind, ell, float(T["s0"][i]), float(T["a_max"][i]), float(T["b_max"][i]),
                                      HUMAN_EMERGENCY_DECEL_M_S2, float(T["v0"][i]), idm=True, tau=float(T["T"][i]),
                                      delta=float(T["delta"][i]), lane_change_model=LANE_CHANGE_MODEL))
        edge = min(int(draw.p[i] // edge_m), RING_EDGES - 1)
        cars.append({"id": name, "type": kind, "route": f"from_e{edge}",
                     "lane_index": sumo_lane(lanes, int(draw.lane[i])), "pos": float(draw.p[i]) - edge * edge_m,
                     "speed": float(draw.v[i])})
    scenario = f"cbfgen traffic, {n} cars on {lanes} lane(s) of a {ring:g} m ring"
    context = dict(scenario=scenario, command=COMMAND, lanes=lanes, edge_m=edge_m, nodes=nodes, edges=edges,
                   routes=routes, laps=laps, types=types, cars=cars, speed_limit=SPEED_LIMIT_M_S, dt=spec.dt,
                   end_s=spec.horizon_s + 10 * spec.dt, processing=SUMO_OPTIONS, seed=spec.seed)
    files = {"road.nod.xml": "ring.nod.xml", "road.edg.xml": "ring.edg.xml", "cars.rou.xml": "ring.rou.xml",
             "run.sumocfg": "run.sumocfg"}
    return {name: render_template(f"sumo/{source}.j2", **context) for name, source in files.items()}


class SumoRing(SumoSession):
    """SUMO stepping a ``cbfgen traffic`` run's ring (module docstring).

    Parameters
    ----------
    spec : TrafficSpec
    draw : TrafficDraw
        The cars (the same draws as on the built-in engine).
    api : {"auto", "libsumo", "traci"}
        "auto" prefers libsumo (in-process).
    """

    def __init__(self, spec: TrafficSpec, draw: TrafficDraw, api: str = "auto"):
        super().__init__(f"traffic ({spec.cars} cars, {spec.lanes} lanes, {spec.ring_m:g} m ring)", api)
        self.spec, self.draw = spec, draw
        self.names = car_names(spec.cars)
        self.robot_names = [self.names[i] for i in np.flatnonzero(draw.kind == ROBOT)]
        self.edge_m = spec.ring_m / RING_EDGES
        self._edge_start = {f"e{j}": j * self.edge_m for j in range(RING_EDGES)}
        tc, vehicle = self.traci.constants, self.traci.vehicle
        # what read() takes of every car, in this order: TraCI's variables, libsumo's getters
        self._vars = (tc.VAR_ROAD_ID, tc.VAR_LANEPOSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_INDEX)
        self._getters = (vehicle.getRoadID, vehicle.getLanePosition, vehicle.getSpeed, vehicle.getAcceleration,
                         vehicle.getLaneIndex)
        self.files: dict[str, str] = {}
        self.sumo_collisions = 0
        self._colliding: set = set()
        self.step_wall_s = 0.0  # inside SUMO's simulationStep, of the run's wall time
        self._humans, self._human_names = None, []  # step()'s humans and their SUMO names

    def start(self, traffic) -> None:
        """Build the ring, insert the cars and read them back into ``traffic`` (the core's
        arrays); a one-line :class:`SumoError` if SUMO did not put a car exactly at its draw."""
        folder = self.make_folder()
        try:
            inputs = ring_inputs(self.spec, self.draw, traffic.ell)
            for name, text in inputs.items():
                (folder / name).write_text(text)
            build_network(folder, self.scenario, NETCONVERT_OPTIONS)
            self.files = dict(inputs, **{"road.net.xml": (folder / "road.net.xml").read_text()})
            self._launch()
            self._advance("insert the cars of")  # cars with depart = 0 enter during the first step
            self.version = self.traci.getVersion()[1].split()[-1]  # "SUMO 1.28.0"
            present = set(self.traci.vehicle.getIDList())
            missing = [name for name in self.names if name not in present]
            if missing:
                raise SumoError(f"SUMO did not insert car {missing[0]} of {self.scenario}: {first_error(self._log())}")
            vehicle = self.traci.vehicle
            if self.api == "traci":
                for name in self.names:
                    vehicle.subscribe(name, self._vars)
            for name in self.robot_names:
                vehicle.setSpeedMode(name, 0)  # no SUMO safety checks: the acceleration is the command
                vehicle.setLaneChangeMode(name, 0)
            self.read(traffic)
            self._check_start(traffic)
            traffic.a[:] = 0.0  # SUMO reports 0 for a car just inserted, as the built-in engine starts
        except BaseException:
            self.close()
            raise

    def _check_start(self, traffic) -> None:
        d = self.draw
        p, v, lane = traffic.p[0], traffic.v[0], traffic.lane[0]
        # the ring coordinate of a car at the seam may read as M − ε or 0: compare around the ring
        dp = np.abs(np.mod(p - d.p + 0.5 * self.spec.ring_m, self.spec.ring_m) - 0.5 * self.spec.ring_m)
        bad = np.flatnonzero((dp > 1e-6) | (np.abs(v - d.v) > 1e-6) | (lane != d.lane))
        if bad.size:
            i = int(bad[0])
            raise SumoError(f"SUMO inserted car {self.names[i]} of {self.scenario} at x = {p[i]:.3f} m, "
                            f"v = {v[i]:.3f} m/s, lane {lane[i]} instead of x = {d.p[i]:.3f}, v = {d.v[i]:.3f}, "
                            f"lane {d.lane[i]}")

    def _columns(self) -> list[list]:
        """Every car's road, lane position, speed, acceleration and SUMO lane index (a list each,
        in the order of ``names``); a one-line :class:`SumoError` for a car SUMO no longer has."""
        names = self.names
        if self.api == "libsumo":
            try:
                return [list(map(get, names)) for get in self._getters]
            except self.traci.TraCIException:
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

    def read(self, traffic) -> None:
        """SUMO's state into ``traffic.p``, ``v``, ``a``, ``lane`` (trial 0)."""
        road, pos, speed, acc, lane = self._columns()
        x = np.array(list(map(self._edge_start.__getitem__, road))) + np.array(pos)
        ring = self.spec.ring_m
        traffic.p[0] = np.where(x >= ring, x - ring, x)
        traffic.v[0] = speed
        traffic.a[0] = acc
        traffic.lane[0] = self.spec.lanes - np.array(lane, np.intc)

    def step(self, traffic, robot_acc: np.ndarray, noise: np.ndarray | None, humans: np.ndarray) -> None:
        """Set the robots' accelerations ``robot_acc`` (already stopping rather than reversing),
        step SUMO, read its state into ``traffic``, then add the humans' acceleration ``noise``
        ((H,), or None) as :meth:`cbfgen.engines.sumo.SumoEngine` does: the speed v + n Δt (never
        below 0) set with ``setPreviousSpeed``, its n Δt²/2 of position left out."""
        vehicle, dt = self.traci.vehicle, self.spec.dt
        set_acceleration = vehicle.setAcceleration
        for name, a in zip(self.robot_names, robot_acc.tolist()):
            set_acceleration(name, a, dt)
        started = time.perf_counter()
        self._advance("step")
        self.step_wall_s += time.perf_counter() - started
        now = {frozenset((c.collider, c.victim)) for c in self.traci.simulation.getCollisions()}
        self.sumo_collisions += len(now - self._colliding)  # SUMO lists a pair every step it overlaps
        self._colliding = now
        self.read(traffic)
        if noise is not None:
            v = traffic.v[0, humans]
            new = np.maximum(v + noise * dt, 0.0)
            a = traffic.a[0, humans] + (new - v) / dt
            traffic.v[0, humans], traffic.a[0, humans] = new, a
            if self._humans is not humans:
                self._humans, self._human_names = humans, [self.names[i] for i in humans.tolist()]
            set_speed = vehicle.setPreviousSpeed
            for name, speed, acc in zip(self._human_names, new.tolist(), a.tolist()):
                set_speed(name, speed, acc)

    def info(self) -> dict:
        """The summary's SUMO entries."""
        return {"engine": "sumo", "sumo_version": getattr(self, "version", None), "sumo_api": self.api,
                "lane_change_model": LANE_CHANGE_MODEL, "sumo_collisions": self.sumo_collisions,
                "ring_edges": RING_EDGES, "sumo_step_wall_s": round(self.step_wall_s, 3)}
