"""SUMO as the world (issue: controllers tested against drivers nobody here wrote).

:class:`SumoEngine` builds a straight road of the scenario's lanes with SUMO's own
``netconvert``, inserts every car at its initial state, and steps SUMO through ``libsumo``
(TraCI as the fallback) at the scenario's Δt:

- humans are SUMO vehicles with ``carFollowModel="IDM"`` and each human's parameters
  (accel = a_max, decel = b_max, tau = T, minGap = s0, delta, maxSpeed = v0; no speed deviation);
  their lane changes come from the docs/design.md §2 rule applied through ``changeLane`` (lane-change
  mode 0, so SUMO neither changes lanes on its own nor vetoes the rule) or, with
  ``lane_change="sumo"``, from SUMO's own lane-change model (its default mode);
- robots and background cars have SUMO's control switched off (speed mode 0, lane-change
  mode 0) and receive their accelerations through ``setAcceleration``: the QP's u, and 0 (plus
  any noise) for background cars;
- every step SUMO's state (position, speed, measured acceleration, lane) is read back into the
  :class:`World` that the controller reads, so one controller serves both engines.

SUMO integrates with its ballistic update (``step-method.ballistic``: p += v Δt + a Δt²/2, the
built-in engine's rule). Lanes: cbfgen's lane 1 is the leftmost, SUMO's lane 0 the rightmost.

B trials are B SUMO runs, each its own road (:class:`SumoRoad`) in its own SUMO (libsumo for one
trial, TraCI connections for several: :func:`cbfgen.engines.sumo_session.trial_api`), stepped one
after the other in every tick; a trial's run is the one it would be alone. :func:`sumo_engine` is
the registry's factory: this engine on a straight road, :class:`cbfgen.engines.sumo_ring.SumoRing`
on ``cbfgen traffic``'s ring.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from cbfgen.engines.external import add_speed_noise, noise_columns, stop_not_reverse
from cbfgen.engines.sumo_inputs import (
    HUMAN_EMERGENCY_DECEL_M_S2,
    SPEED_LIMIT_M_S,
    SUMO_PIN,
    SumoError,
    build_network,
    first_error,
    sumo_api,
    sumo_inputs,
    sumo_lane,
    sumo_version,
)
from cbfgen.engines.sumo_ring import SumoRing
from cbfgen.engines.sumo_session import SumoSession, SumoTrials
from cbfgen.sim.core import HUMAN, Traffic
from cbfgen.sim.engine import EngineSetting
from cbfgen.sim.world import World

__all__ = ["SumoEngine", "SumoRoad", "SumoError", "sumo_engine", "sumo_version", "SUMO_PIN", "SPEED_LIMIT_M_S",
           "HUMAN_EMERGENCY_DECEL_M_S2"]


def sumo_engine(setting: EngineSetting) -> "SumoEngine | SumoRing":
    """The registry's factory of ``sumo``: :class:`SumoEngine` on a straight road,
    :class:`~cbfgen.engines.sumo_ring.SumoRing` on a ring (``setting.ring_m`` > 0)."""
    if setting.ring_m > 0.0:
        return SumoRing.from_setting(setting)
    return SumoEngine.from_setting(setting)


class SumoEngine(SumoTrials):
    """SUMO stepping B trials of a scenario; see the module docstring.

    Parameters
    ----------
    scenario : str
        The scenario's name (in file banners and error messages).
    dt, horizon_s : float
        SUMO's step length and how far the run goes (sizes the road).
    seed : int
        SUMO's own random seed (nothing random is left on in SUMO; recorded for repeatability);
        ``seeds``, one per trial, overrides it.
    lane_change : {"rule", "sumo"}
        Who decides the humans' lane changes: docs/design.md §2's rule, or SUMO's lane-change model.
    api : {"auto", "libsumo", "traci"}
        How to talk to SUMO; "auto" prefers libsumo (one trial) and uses TraCI for several.
    robot_accel, robot_decel : float
        The robots' limits (m/s², both positive), SUMO's vType bounds for them.
    targets : dict, optional
        Target lanes of humans (name -> lane): with ``lane_change="sumo"`` the run records how
        often SUMO reports the move toward it blocked (``summary.json``'s
        ``sumo_lane_change_blocked``).
    seeds : sequence of int, optional
        Each trial's seed.
    """

    name = "sumo"

    def __init__(self, scenario: str, dt: float, horizon_s: float, seed: int = 0,
                 lane_change: str = "rule", api: str = "auto", robot_accel: float = 2.0,
                 robot_decel: float = 4.0, targets: dict | None = None, seeds: Sequence[int] | None = None):
        if lane_change not in ("rule", "sumo"):
            raise ValueError(f"lane_change must be 'rule' or 'sumo', got {lane_change!r}")
        sumo_api(api)  # SUMO installed (a SumoError saying how to install it), before anything runs
        self.scenario, self.dt, self.horizon_s = scenario, float(dt), float(horizon_s)
        self.seeds = [int(seed)] if seeds is None else [int(s) for s in seeds]
        self.lane_change, self.api = lane_change, api
        self.rule_lane_changes = lane_change == "rule"
        self.robot_accel, self.robot_decel = float(robot_accel), float(robot_decel)
        self.targets = dict(targets or {})
        self.roads: list[SumoRoad] = []

    @classmethod
    def from_setting(cls, setting: EngineSetting) -> "SumoEngine":
        limits = setting.limits
        return cls(setting.scenario, setting.dt, setting.horizon_s, lane_change=setting.lane_change,
                   api=setting.sumo_api, robot_accel=limits.a_max, robot_decel=-limits.a_min,
                   targets=dict(setting.targets), seeds=setting.seeds)

    def start(self, traffic: Traffic, names: Sequence[str]) -> None:
        """Build each trial's road, insert its cars at the core's state and check that SUMO has
        them exactly there (a :class:`SumoError` naming the car otherwise)."""
        def open_road(b: int, seed: int, api: str) -> None:
            road = SumoRoad(self, api, seed)
            self.roads.append(road)
            road.start(World(names, traffic, b))

        self._start_roads(traffic, open_road)

    def move(self, traffic: Traffic, t: float, noise: np.ndarray | None) -> int:
        return sum(road.move(t, None if noise is None else noise[b]) for b, road in enumerate(self.roads))


class SumoRoad(SumoSession):
    """One trial of a :class:`SumoEngine`: its road in its own SUMO, on a :class:`World` view of
    its row of the core's arrays."""

    def __init__(self, engine: SumoEngine, api: str, seed: int):
        SumoSession.__init__(self, engine.scenario, api)
        self.engine, self.seed = engine, seed
        self.rule_lane_changes = engine.rule_lane_changes
        tc = self.constants
        self._vars = (tc.VAR_LANEPOSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_INDEX)
        self.files: dict[str, str] = {}
        self.lane_change_blocked: dict[str, dict] = {}
        self._colliding: set = set()
        self.sumo_collisions = 0

    def sumo_lane(self, lane: int) -> int:
        """SUMO's lane index of cbfgen's lane (1 = leftmost; SUMO's 0 = rightmost)."""
        return sumo_lane(self.lanes, lane)

    def start(self, world: World) -> None:
        self.world = world
        engine = self.engine
        self.make_folder()
        made = sumo_inputs(world, self.scenario, engine.dt, engine.horizon_s, self.seed, self.rule_lane_changes,
                           engine.robot_accel, engine.robot_decel)
        self.offset, self._cars, self.lanes, inputs = made.offset, made.cars, world.lanes, made.files
        for name, text in inputs.items():
            (self._folder / name).write_text(text)
        build_network(self._folder, self.scenario)
        self.files = dict(inputs, **{"road.net.xml": (self._folder / "road.net.xml").read_text()})
        self._launch()
        self._advance("insert the cars of")  # cars with depart = 0 enter during the first step
        self.t0 = self.traci.simulation.getTime()
        self.version = self.traci.getVersion()[1].split()[-1]  # "SUMO 1.28.0"
        present = set(self.traci.vehicle.getIDList())
        missing = [n for n in world.names if n not in present]
        if missing:
            raise SumoError(f"SUMO did not insert car {missing[0]} of scenario {self.scenario}: "
                            f"{first_error(self._log())}")
        self._prepare_vehicles(world)
        before = (world.p.copy(), world.v.copy(), world.lane.copy())
        self._read(world)
        self._check_start(world, before)
        world.a[:] = 0.0  # SUMO reports 0 for a car just inserted, as the built-in engine starts

    def _prepare_vehicles(self, world: World) -> None:
        v = self.traci.vehicle
        # robots, background cars and the humans whose model is not IDM: cbfgen sets their
        # accelerations (SUMO's IDM drives the IDM humans)
        self._driven = np.array([i for i in range(world.n) if world.kind[i] != HUMAN or i not in world.idm_humans],
                                dtype=int)
        self._sumo_driven = np.array(world.idm_humans, dtype=int)
        self._noise = None  # their entries of a noise row (the run binds the noisy cars after the start)
        for car in self._cars:
            if car.enter_speed != car.speed:
                v.setPreviousSpeed(car.id, car.speed, 0.0)  # as if it had been driving at that speed
        for i, name in enumerate(world.names):
            v.subscribe(name, self._vars)
            if world.kind[i] != HUMAN:
                v.setSpeedMode(name, 0)  # no SUMO safety checks: the acceleration is the command
                v.setLaneChangeMode(name, 0)
            elif i not in world.idm_humans:
                v.setSpeedMode(name, 0)
                if self.rule_lane_changes:
                    v.setLaneChangeMode(name, 0)
            elif self.rule_lane_changes:
                v.setLaneChangeMode(name, 0)  # only TraCI requests, executed as given

    def _check_start(self, world: World, before) -> None:
        p, v, lane = before
        for i, name in enumerate(world.names):
            if abs(world.p[i] - p[i]) > 1e-6 or abs(world.v[i] - v[i]) > 1e-6 or world.lane[i] != lane[i]:
                raise SumoError(
                    f"SUMO inserted car {name} of scenario {self.scenario} at p = {world.p[i]:.3f} m, "
                    f"v = {world.v[i]:.3f} m/s, lane {world.lane[i]} instead of p = {p[i]:.3f}, "
                    f"v = {v[i]:.3f}, lane {lane[i]}")

    def _read(self, world: World) -> None:
        results = self.traci.vehicle.getAllSubscriptionResults()
        pos_var, speed_var, acc_var, lane_var = self._vars
        for i, name in enumerate(world.names):
            values = results.get(name)
            if values is None:
                raise SumoError(f"car {name} left SUMO's road of scenario {self.scenario} "
                                f"at t = {self.traci.simulation.getTime() - self.t0:.2f} s")
            world.p[i] = values[pos_var] - self.offset
            world.v[i] = values[speed_var]
            world.a[i] = values[acc_var]
            world.lane[i] = self.lanes - values[lane_var]

    # -- stepping -------------------------------------------------------------------------------
    def move(self, t: float, noise: np.ndarray | None) -> int:
        """This trial's step from t (:meth:`ExternalEngine.move`)."""
        world, dt, v = self.world, self.engine.dt, self.traci.vehicle
        traffic, b = world.traffic, world.b
        changed = traffic.changed[b]
        lanes_before = world.lane.copy()
        # the rule's lane changes, applied by the core (ExternalEngine.step), requested in car order
        requested = np.flatnonzero(changed) if self.engine.applied else ()  # (none: no search, no copy)
        for i in requested:
            v.changeLane(world.names[i], self.sumo_lane(int(world.lane[i])), dt)
        acc = stop_not_reverse(world.v, world.acc, dt)
        for i in self._driven:
            v.setAcceleration(world.names[i], float(acc[i]), dt)
        self._advance("step")
        # SUMO lists a colliding pair in every step the two overlap: count each pair once.
        now = {frozenset((c.collider, c.victim)) for c in self.traci.simulation.getCollisions()}
        self.sumo_collisions += len(now - self._colliding)
        self._colliding = now
        to_lanes = world.lane.copy() if len(requested) else None
        self._read(world)
        if noise is not None and self._sumo_driven.size:
            # SUMO's IDM drove these humans: their noise on top (cbfgen's accelerations have it already)
            if self._noise is None:
                self._noise = noise_columns(traffic, self._sumo_driven)
            speeds, accs = add_speed_noise(traffic, b, self._sumo_driven, noise[self._noise], dt)
            for i, speed, a in zip(self._sumo_driven.tolist(), speeds.tolist(), accs.tolist()):
                v.setPreviousSpeed(world.names[i], speed, a)
        if self.rule_lane_changes:
            # SUMO carries out every request in mode 0; one it did not is not reported, and the
            # human may try again at once.
            done = 0
            for i in requested:
                if world.lane[i] == to_lanes[i]:
                    done += 1
                else:
                    changed[i] = 0
                    world.last_change[i] = self.engine.last_change_before[b, i]
            return done
        self._diagnose_lane_changes(world)
        moved = np.flatnonzero(world.lane != lanes_before)
        changed[moved] = lanes_before[moved]
        world.last_change[moved] = t + dt
        return int(moved.size)

    def _diagnose_lane_changes(self, world: World) -> None:
        """With SUMO's lane-change model: for each human with a target lane, count the steps in
        which it is not there and those in which SUMO reports the move toward it blocked by the
        leader or the follower in the next lane (``getLaneChangeState``)."""
        tc = self.constants
        for name, target in self.engine.targets.items():
            i = world.names.index(name)
            if world.lane[i] == target:
                continue
            left = target < world.lane[i]  # cbfgen's lane 1 is the leftmost
            state = self.traci.vehicle.getLaneChangeState(name, 1 if left else -1)[0]
            counts = self.lane_change_blocked.setdefault(name, {"steps": 0, "blocked_by_leader": 0,
                                                               "blocked_by_follower": 0})
            counts["steps"] += 1
            leader = tc.LCA_BLOCKED_BY_LEFT_LEADER if left else tc.LCA_BLOCKED_BY_RIGHT_LEADER
            follower = tc.LCA_BLOCKED_BY_LEFT_FOLLOWER if left else tc.LCA_BLOCKED_BY_RIGHT_FOLLOWER
            counts["blocked_by_leader"] += bool(state & leader)
            counts["blocked_by_follower"] += bool(state & follower)

    def info(self) -> dict:
        return {"engine": "sumo", "sumo_version": getattr(self, "version", None), "sumo_api": self.api,
                "lane_change": self.engine.lane_change, "sumo_collisions": self.sumo_collisions,
                "sumo_lane_change_blocked": self.lane_change_blocked,
                "sumo_offset_m": getattr(self, "offset", None)}
