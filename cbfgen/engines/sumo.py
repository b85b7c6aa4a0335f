"""SUMO as the world (issue: controllers tested against drivers nobody here wrote).

:class:`SumoEngine` builds a straight road of the scenario's lanes with SUMO's own
``netconvert``, inserts every car at its initial state, and steps SUMO through ``libsumo``
(TraCI as the fallback) at the scenario's Δt:

- humans are SUMO vehicles with ``carFollowModel="IDM"`` and each human's parameters
  (accel = a_max, decel = b_max, tau = T, minGap = s0, delta, maxSpeed = v0; no speed deviation);
  their lane changes come from the DESIGN §2 rule applied through ``changeLane`` (lane-change
  mode 0, so SUMO neither changes lanes on its own nor vetoes the rule) or, with
  ``lane_change="sumo"``, from SUMO's own lane-change model (its default mode);
- robots and background cars have SUMO's control switched off (speed mode 0, lane-change
  mode 0) and receive their accelerations through ``setAcceleration``: the QP's u, and 0 (plus
  any noise) for background cars;
- every step SUMO's state (position, speed, measured acceleration, lane) is read back into the
  :class:`World` that the controller reads, so one controller serves both engines.

SUMO integrates with its ballistic update (``step-method.ballistic``: p += v Δt + a Δt²/2, the
built-in engine's rule). Lanes: cbfgen's lane 1 is the leftmost, SUMO's lane 0 the rightmost.
"""
from __future__ import annotations

import numpy as np

from cbfgen.engines.sumo_inputs import (
    HUMAN_EMERGENCY_DECEL_M_S2,
    SPEED_LIMIT_M_S,
    SUMO_PIN,
    SumoError,
    build_network,
    first_error,
    sumo_inputs,
    sumo_lane,
    sumo_version,
)
from cbfgen.engines.sumo_session import SumoSession
from cbfgen.sim.engine import stop_not_reverse
from cbfgen.sim.lanes import apply_lane_changes
from cbfgen.sim.world import HUMAN, LaneChangeEvent, World

__all__ = ["SumoEngine", "SumoError", "sumo_version", "SUMO_PIN", "SPEED_LIMIT_M_S", "HUMAN_EMERGENCY_DECEL_M_S2"]

class SumoEngine(SumoSession):
    """SUMO stepping the world; see the module docstring.

    Parameters
    ----------
    scenario : str
        The scenario's name (in file banners and error messages).
    dt, horizon_s : float
        SUMO's step length and how far the run goes (sizes the road).
    seed : int
        SUMO's own random seed (nothing random is left on in SUMO; recorded for repeatability).
    lane_change : {"rule", "sumo"}
        Who decides the humans' lane changes: DESIGN §2's rule, or SUMO's lane-change model.
    api : {"auto", "libsumo", "traci"}
        How to talk to SUMO; "auto" prefers libsumo.
    robot_accel, robot_decel : float
        The robots' limits (m/s², both positive), SUMO's vType bounds for them.
    targets : dict, optional
        Target lanes of humans (name -> lane): with ``lane_change="sumo"`` the run records how
        often SUMO reports the move toward it blocked (``summary.json``'s
        ``sumo_lane_change_blocked``).
    """

    name = "sumo"
    applies_human_accelerations = False

    def __init__(self, scenario: str, dt: float, horizon_s: float, seed: int = 0,
                 lane_change: str = "rule", api: str = "auto", robot_accel: float = 2.0,
                 robot_decel: float = 4.0, targets: dict | None = None):
        if lane_change not in ("rule", "sumo"):
            raise ValueError(f"lane_change must be 'rule' or 'sumo', got {lane_change!r}")
        self.scenario, self.dt, self.horizon_s, self.seed = scenario, float(dt), float(horizon_s), int(seed)
        self.lane_change = lane_change
        self.rule_lane_changes = lane_change == "rule"
        self.robot_accel, self.robot_decel = float(robot_accel), float(robot_decel)
        SumoSession.__init__(self, scenario, api)
        tc = self.traci.constants
        self._vars = (tc.VAR_LANEPOSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_INDEX)
        self._files: dict[str, str] = {}
        self.targets = dict(targets or {})
        self.lane_change_blocked: dict[str, dict] = {}
        self._colliding: set = set()
        self.sumo_collisions = 0

    def sumo_lane(self, lane: int) -> int:
        """SUMO's lane index of cbfgen's lane (1 = leftmost; SUMO's 0 = rightmost)."""
        return sumo_lane(self.lanes, lane)

    def start(self, world: World) -> None:
        """Build the road, insert the cars at the world's state and check that SUMO has them
        exactly there (a :class:`SumoError` naming the car otherwise)."""
        self.make_folder()
        try:
            made = sumo_inputs(world, self.scenario, self.dt, self.horizon_s, self.seed, self.rule_lane_changes,
                               self.robot_accel, self.robot_decel)
            self.offset, self._cars, self.lanes, inputs = made.offset, made.cars, world.lanes, made.files
            for name, text in inputs.items():
                (self._folder / name).write_text(text)
            build_network(self._folder, self.scenario)
            self._files = dict(inputs, **{"road.net.xml": (self._folder / "road.net.xml").read_text()})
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
        except BaseException:
            self.close()
            raise

    def _prepare_vehicles(self, world: World) -> None:
        v = self.traci.vehicle
        # robots, background cars and the humans whose model is not IDM: cbfgen sets their
        # accelerations (SUMO's IDM drives the IDM humans)
        self._driven = np.array([i for i in range(world.n) if world.kind[i] != HUMAN or i not in world.idm_humans],
                                dtype=int)
        self._sumo_driven = [int(i) for i in world.idm_humans]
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
    def step(self, world: World, acc: np.ndarray, proposals: list[tuple[int, int]], t: float,
             dt: float, human_noise: np.ndarray | None = None) -> list[LaneChangeEvent]:
        v = self.traci.vehicle
        lanes_before = world.lane.copy()
        self._last_change_before = world.last_change.copy()
        requested = apply_lane_changes(world, proposals, t + dt) if self.rule_lane_changes else []
        for event in requested:
            v.changeLane(event.car, self.sumo_lane(event.to_lane), dt)
        acc = stop_not_reverse(world.v, acc, dt)
        for i in self._driven:
            v.setAcceleration(world.names[i], float(acc[i]), dt)
        self._advance("step")
        # SUMO lists a colliding pair in every step the two overlap: count each pair once.
        now = {frozenset((c.collider, c.victim)) for c in self.traci.simulation.getCollisions()}
        self.sumo_collisions += len(now - self._colliding)
        self._colliding = now
        self._read(world)
        if human_noise is not None:
            self._add_noise(world, human_noise, dt)
        if self.rule_lane_changes:
            # SUMO carries out every request in mode 0; one it did not is not reported, and the
            # human may try again at once.
            done = []
            for e in requested:
                i = world.names.index(e.car)
                if world.lane[i] == e.to_lane:
                    done.append(e)
                else:
                    world.last_change[i] = self._last_change_before[i]
            return done
        self._diagnose_lane_changes(world)
        events = []
        for i in np.flatnonzero(world.lane != lanes_before):
            events.append(LaneChangeEvent(world.names[i], t + dt, int(lanes_before[i]), int(world.lane[i])))
            world.last_change[i] = t + dt
        return events

    def _add_noise(self, world: World, noise: np.ndarray, dt: float) -> None:
        """Add each human's acceleration noise of this step to what SUMO's IDM did: its speed
        becomes v + n Δt (never below 0), set with ``setPreviousSpeed`` so that SUMO's next step
        starts from it. The noise's share of the position, n Δt²/2 (1e-5 m at Δt = 0.01 s), is
        left out: moving a car along the lane would disturb SUMO's lane-change state."""
        for n, i in zip(noise, world.human_idx):
            if i not in self._sumo_driven:  # its acceleration, set by cbfgen, has the noise already
                continue
            v = max(world.v[i] + n * dt, 0.0)
            world.a[i] += (v - world.v[i]) / dt
            world.v[i] = v
            self.traci.vehicle.setPreviousSpeed(world.names[i], v, world.a[i])

    def _diagnose_lane_changes(self, world: World) -> None:
        """With SUMO's lane-change model: for each human with a target lane, count the steps in
        which it is not there and those in which SUMO reports the move toward it blocked by the
        leader or the follower in the next lane (``getLaneChangeState``)."""
        tc = self.traci.constants
        for name, target in self.targets.items():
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
        return {"engine": self.name, "sumo_version": getattr(self, "version", None), "sumo_api": self.api,
                "lane_change": self.lane_change, "sumo_collisions": self.sumo_collisions,
                "sumo_lane_change_blocked": self.lane_change_blocked,
                "sumo_offset_m": self.offset}

    def files(self) -> dict[str, str]:
        return {f"sumo/{name}": text for name, text in self._files.items()}
