"""highway-env as the world (issue 14): the compiled controllers against highway-env's drivers.

:class:`HighwayEnvEngine` puts the scenario's cars on highway-env's own straight road (the one
its ``highway-v0`` builds: ``RoadNetwork.straight_road_network``, 10 000 m, lanes 4 m wide) and
steps it as highway-env's ``AbstractEnv._simulate`` does — every vehicle acts on the state at t
(``road.act()``), then all move (``road.step(Δt)``) — at the scenario's Δt:

- humans are highway-env's ``IDMVehicle``: its IDM for the acceleration and its MOBIL for lane
  changes, with the scenario's parameters where highway-env has one (COMFORT_ACC_MAX = a_max,
  COMFORT_ACC_MIN = −b_max, TIME_WANTED = T, DISTANCE_WANTED = s0 + ℓ, DELTA = δ,
  target_speed = v0); MOBIL keeps highway-env's own politeness and thresholds;
- robots and background cars are plain kinematic ``Vehicle``s whose acceleration cbfgen sets
  every step (the QP's u; 0, plus any noise, for background cars), with steering 0;
- every step highway-env's state (longitudinal position, speed, the applied acceleration, the
  lane index of the road network) is read back into the :class:`World` the controller reads.

Coordinates: cbfgen's lane l (1 = leftmost) is highway-env's lane id l − 1 (its LANE_LEFT
lowers the id; lane id 0 is the leftmost); cbfgen's p (the car's centre, m) is the lane's
longitudinal coordinate minus :attr:`HighwayEnvEngine.offset` (highway-env's ``position`` is the
centre of the car too). docs/highway-env.md says why each choice was made.

B trials are B roads (:class:`HighwayRoad`), each with its own vehicles, stepped one after the
other in every tick; a trial's run is the one it would be alone.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from importlib.metadata import version
from typing import Sequence

import numpy as np

from cbfgen.engines.external import ExternalEngine, add_speed_noise, noise_columns, stop_not_reverse
from cbfgen.errors import ObjectiveError
from cbfgen.sim.core import Traffic
from cbfgen.sim.engine import EngineSetting
from cbfgen.sim.world import HUMAN, World

__all__ = ["HighwayEnvEngine", "HighwayRoad", "HighwayEnvError", "HIGHWAY_ENV_PIN", "ROAD_LENGTH_M", "INSTALL_HINT",
           "highway_lane_id", "cbfgen_lane", "highway_env_version"]

#: The highway-env release cbfgen is built and tested against (pyproject's ``highway`` extra).
HIGHWAY_ENV_PIN = "1.12.1"
INSTALL_HINT = (f"highway-env is not installed: run `bash scripts/setup.sh`, or `pip install "
                f"'highway-env=={HIGHWAY_ENV_PIN}' 'gymnasium==1.4.0'`")
#: highway-env's road: ``straight_road_network``'s default length, the highway-v0 road (m).
ROAD_LENGTH_M = 10000.0
#: Road behind the rearmost car at the start (m), as SUMO's engine leaves.
ROAD_BEHIND_M = 50.0
#: highway-env caps every vehicle's speed at Vehicle.MAX_SPEED = 40 m/s; a scenario's v0 (38.9 m/s
#: aggressive, plus noise) can come close, so the cap is lifted to SUMO's road limit (m/s).
SPEED_CAP_M_S = 100.0
_ROAD = ("0", "1")  # the road's two nodes, as straight_road_network names them


class HighwayEnvError(ObjectiveError):
    """highway-env cannot run the scenario: not installed, cars off its road."""


def _modules():
    try:
        import highway_env  # noqa: F401 (sets PYGAME_HIDE_SUPPORT_PROMPT before pygame loads)
        from highway_env.road.road import Road, RoadNetwork
        from highway_env.vehicle.behavior import IDMVehicle
        from highway_env.vehicle.kinematics import Vehicle
    except ImportError:
        raise HighwayEnvError(INSTALL_HINT) from None
    return Road, RoadNetwork, IDMVehicle, Vehicle


def highway_env_version() -> str:
    """The installed highway-env's version (a :class:`HighwayEnvError` if there is none)."""
    _modules()
    return version("highway-env")


def highway_lane_id(lane: int) -> int:
    """highway-env's lane id of cbfgen's lane (both count from the left: 1 ↔ 0)."""
    return int(lane) - 1


def cbfgen_lane(lane_id: int) -> int:
    """cbfgen's lane of highway-env's lane id (inverse of :func:`highway_lane_id`)."""
    return int(lane_id) + 1


@dataclass
class _Blocked:
    """Why a human outside its target lane is not moving there: MOBIL's own tests toward the
    adjacent lane on the target's side, evaluated with highway-env's IDM at the instants MOBIL
    itself checks (once per LANE_CHANGE_DELAY, when no lane change is under way)."""

    route: bool = False  # the target lane is its MOBIL route (incentive off): no gain test
    steps: int = 0  # steps outside the target lane
    changing: int = 0  # of them, steps in the middle of a lane change (target lane index set)
    checks: int = 0  # MOBIL's checks meanwhile
    unsafe_for_follower: int = 0  # the new follower would brake harder than MAX_BRAKING_IMPOSED
    unsafe_for_self: int = 0  # with a route: it would itself brake harder than that
    no_gain: int = 0  # without a route: acceleration gain below LANE_CHANGE_MIN_ACC_GAIN
    mobil_yes: int = 0  # checks at which ``mobil`` recommends the lane
    decided_at: list = field(default_factory=list)  # times MOBIL set a new target lane
    #: MOBIL's quantities at each decision (m/s²): the gain, the new follower's acceleration
    #: behind the human, the human's own behind its new leader
    decisions: list = field(default_factory=list)
    last: dict = field(default_factory=dict, repr=False)


class HighwayEnvEngine(ExternalEngine):
    """highway-env stepping B trials of a scenario; see the module docstring.

    Parameters
    ----------
    scenario : str
        The scenario's name (in error messages).
    dt, horizon_s : float
        The step (highway-env's physics step) and how far the run goes (checked against the road).
    targets : dict, optional
        Target lanes of humans (name -> lane).
    incentive : bool
        The scenario's lane-change incentive. Off (M1–M3): a human with a target lane gets it as
        its MOBIL *route* (MOBIL then moves toward it whenever safe, without an incentive test)
        and the other humans keep their lanes; on: every human runs MOBIL freely.
    v_max : float
        The robots' top speed (sizes the road check).
    seed : int
        Seed of the road's ``np_random`` (nothing random is drawn from it here; recorded);
        ``seeds``, one per trial, overrides it.
    seeds : sequence of int, optional
    """

    name = "highway-env"
    rule_lane_changes = False  # MOBIL decides

    def __init__(self, scenario: str, dt: float, horizon_s: float, targets: dict | None = None,
                 incentive: bool = True, v_max: float = 35.0, seed: int = 0, seeds: Sequence[int] | None = None):
        self.classes = _modules()
        self.scenario, self.dt, self.horizon_s = scenario, float(dt), float(horizon_s)
        self.targets, self.incentive, self.v_max = dict(targets or {}), bool(incentive), float(v_max)
        self.seeds = [int(seed)] if seeds is None else [int(s) for s in seeds]
        self.roads: list[HighwayRoad] = []

    @classmethod
    def from_setting(cls, setting: EngineSetting) -> "HighwayEnvEngine":
        """The registry's factory: refuses SUMO's options (one line)."""
        if setting.lane_change != "rule" or setting.sumo_api != "auto":
            raise ObjectiveError("--lane-change and --sumo-api need --engine sumo: on highway-env the humans "
                                 "change lanes by highway-env's MOBIL")
        return cls(setting.scenario, setting.dt, setting.horizon_s, targets=dict(setting.targets),
                   incentive=setting.incentive, v_max=setting.limits.v_max, seeds=setting.seeds)

    def start(self, traffic: Traffic, names: Sequence[str]) -> None:
        """Put each trial's cars on a road of their own (:meth:`HighwayRoad.start`)."""
        if len(self.seeds) != traffic.B:
            raise ValueError(f"{traffic.B} trials need {traffic.B} seeds, got {len(self.seeds)}")
        self.roads = [HighwayRoad(self, seed) for seed in self.seeds]
        for b, road in enumerate(self.roads):
            road.start(World(names, traffic, b))

    def move(self, traffic: Traffic, t: float, noise: np.ndarray | None) -> int:
        return sum(road.move(t, None if noise is None else noise[b]) for b, road in enumerate(self.roads))

    def info(self, b: int) -> dict:
        return self.roads[b].info()

    def files(self, b: int) -> dict[str, str]:
        return {}

    def close(self) -> None:
        for road in self.roads:
            road.road = None


class HighwayRoad:
    """One trial of a :class:`HighwayEnvEngine`: its cars on highway-env's road, on a
    :class:`World` view of its row of the core's arrays."""

    def __init__(self, engine: HighwayEnvEngine, seed: int):
        self.engine, self.seed = engine, seed
        self.scenario, self.dt, self.horizon_s = engine.scenario, engine.dt, engine.horizon_s
        self.targets, self.incentive, self.v_max = engine.targets, engine.incentive, engine.v_max
        self.crashed: list[dict] = []
        self.blocked: dict[str, _Blocked] = {}

    # -- the road and the cars ------------------------------------------------------------------
    def start(self, world: World) -> None:
        """Put the cars on highway-env's road at the world's state and check that highway-env
        reports exactly that state back (a :class:`HighwayEnvError` naming the car otherwise)."""
        Road, RoadNetwork, IDMVehicle, Vehicle = self.engine.classes
        self.world = world
        self.offset = float(2.0 * world.ell + ROAD_BEHIND_M - world.p.min())
        self._check_fits(world)
        network = RoadNetwork.straight_road_network(world.lanes, start=0.0, length=ROAD_LENGTH_M,
                                                    speed_limit=None, nodes_str=_ROAD)
        self.road = Road(network=network, np_random=np.random.RandomState(self.seed), record_history=False)
        self.lanes = world.lanes
        idm = set(world.idm_humans.tolist())
        H = world.humans
        self.vehicles = []
        for i, name in enumerate(world.names):
            lane = network.get_lane((*_ROAD, highway_lane_id(world.lane[i])))
            s = float(world.p[i]) + self.offset
            position, heading = lane.position(s, 0.0), lane.heading_at(s)
            if world.kind[i] == HUMAN and i in idm:
                vehicle = IDMVehicle(self.road, position, heading, float(world.v[i]), target_speed=float(H.v0[i]),
                                     route=self._route(name), enable_lane_change=self._may_change(name))
                # docs/design.md §2's IDM parameters; highway-env measures the distance to the leader
                # between centres (lane_distance_to), so its jam distance is s0 + ℓ.
                vehicle.COMFORT_ACC_MAX, vehicle.COMFORT_ACC_MIN = float(H.a_max[i]), -float(H.b_max[i])
                vehicle.TIME_WANTED, vehicle.DELTA = float(H.T[i]), float(H.delta[i])
                vehicle.DISTANCE_WANTED = float(H.s0[i]) + world.ell
            else:  # robots, background cars, humans of another model: cbfgen sets the acceleration
                vehicle = Vehicle(self.road, position, heading, float(world.v[i]))
            vehicle.LENGTH = world.ell
            vehicle.diagonal = float(np.hypot(vehicle.LENGTH, vehicle.WIDTH))
            vehicle.MAX_SPEED, vehicle.MIN_SPEED = SPEED_CAP_M_S, 0.0  # cars stop, never reverse
            vehicle.name = name
            self.road.vehicles.append(vehicle)
            self.vehicles.append(vehicle)
        self._driven = [i for i in range(world.n) if not (world.kind[i] == HUMAN and i in idm)]
        self._idm = sorted(idm)
        self._idm_cars = np.array(self._idm, dtype=int)
        self._noise = None  # their entries of a noise row (the run binds the noisy cars after the start)
        before = (world.p.copy(), world.v.copy(), world.lane.copy())
        self._read(world, world.v.copy())
        self._check_start(world, before)
        world.a[:] = 0.0

    def _route(self, name: str):
        if self.incentive or name not in self.targets:
            return None
        return [(*_ROAD, highway_lane_id(self.targets[name]))]

    def _may_change(self, name: str) -> bool:
        # docs/design.md §2: with the incentive off only the humans the scenario targets change lanes
        return self.incentive or name in self.targets

    def _check_fits(self, world: World) -> None:
        s = world.p + self.offset
        top = max(float(world.v.max()), float(np.nanmax(world.humans.v0, initial=0.0)), self.v_max)
        front = int(np.argmax(s))
        reach = float(s[front]) + self.horizon_s * top
        if reach > ROAD_LENGTH_M - world.ell:
            raise HighwayEnvError(
                f"scenario {self.scenario} does not fit highway-env's {ROAD_LENGTH_M:.0f} m road: car "
                f"{world.names[front]} (p = {float(world.p[front]):g} m) could be {reach:.0f} m along it at the end "
                f"of the {self.horizon_s:g} s horizon (at {top:g} m/s)")

    def _check_start(self, world: World, before) -> None:
        p, v, lane = before
        for i, name in enumerate(world.names):
            if abs(world.p[i] - p[i]) > 1e-9 or world.v[i] != v[i] or world.lane[i] != lane[i]:
                raise HighwayEnvError(
                    f"highway-env placed car {name} of scenario {self.scenario} at p = {world.p[i]:.3f} m, "
                    f"v = {world.v[i]:.3f} m/s, lane {world.lane[i]} instead of p = {p[i]:.3f}, "
                    f"v = {v[i]:.3f}, lane {lane[i]}")

    def _read(self, world: World, v_before: np.ndarray) -> None:
        for i, vehicle in enumerate(self.vehicles):
            # the lane the road network puts it in (its closest lane), and its coordinate along it
            world.p[i] = vehicle.lane.local_coordinates(vehicle.position)[0] - self.offset
            world.v[i] = vehicle.speed
            world.a[i] = (vehicle.speed - v_before[i]) / self.dt  # what was applied (after highway-env's clips)
            world.lane[i] = cbfgen_lane(vehicle.lane_index[2])

    # -- stepping -------------------------------------------------------------------------------
    def move(self, t: float, noise: np.ndarray | None) -> int:
        """This trial's step from t (:meth:`ExternalEngine.move`): everyone acts, then moves."""
        world, dt = self.world, self.dt
        lanes_before, v_before = world.lane.copy(), world.v.copy()
        acc = stop_not_reverse(world.v, world.acc, dt)
        for i in self._driven:
            vehicle = self.vehicles[i]
            vehicle.action = {"steering": 0.0, "acceleration": float(acc[i])}
            # MOBIL judges a lane change by the new follower's IDM toward its target_speed; a
            # plain Vehicle has none, which highway-env's IDM reads as 0 m/s (a free-road term of
            # −a (v/0.01)^δ, braking of 1e13 m/s²) and so vetoes every move in front of a robot.
            # To MOBIL a robot or background car is a driver content with its current speed.
            vehicle.target_speed = vehicle.speed
        self._diagnose(world, t)
        targets_before = [getattr(v, "target_lane_index", None) for v in self.vehicles]
        self.road.act()  # highway-env's AbstractEnv._simulate: everyone acts, then everyone moves
        self.road.step(dt)
        self._record_decisions(targets_before, t)
        self._read(world, v_before)
        if noise is not None and self._idm_cars.size:
            # highway-env's IDM drove these humans: their noise on top (the others' have it already)
            if self._noise is None:
                self._noise = noise_columns(world.traffic, self._idm_cars)
            speeds, _ = add_speed_noise(world.traffic, world.b, self._idm_cars, noise[self._noise], dt)
            for i, speed in zip(self._idm, speeds.tolist()):
                self.vehicles[i].speed = speed
        for vehicle, i in ((v, i) for i, v in enumerate(self.vehicles) if v.crashed):
            if not any(c["car"] == world.names[i] for c in self.crashed):
                self.crashed.append({"car": world.names[i], "t": round(t + dt, 6)})
        end = np.flatnonzero(world.p + self.offset > ROAD_LENGTH_M - world.ell)
        if end.size:
            raise HighwayEnvError(f"car {world.names[end[0]]} reached the end of highway-env's road in scenario "
                                  f"{self.scenario} at t = {t + dt:.2f} s")
        moved = np.flatnonzero(world.lane != lanes_before)  # a lane change: the lane index changed
        world.traffic.changed[world.b, moved] = lanes_before[moved]
        world.last_change[moved] = t + dt
        return int(moved.size)

    def _diagnose(self, world: World, t: float) -> None:
        """For each human with a target lane, outside it, at the steps where its MOBIL checks
        (its timer past LANE_CHANGE_DELAY, no change under way): MOBIL's tests toward the
        adjacent lane on the target's side, on the state at t (highway-env's IDM and ``mobil``)."""
        for name, target in self.targets.items():
            i = world.names.index(name)
            h = self.vehicles[i]
            if world.lane[i] == target or i not in self._idm:
                continue
            b = self.blocked.setdefault(name, _Blocked(route=bool(h.route)))
            b.steps += 1
            if h.target_lane_index != h.lane_index:
                b.changing += 1
                continue
            if not (h.enable_lane_change and h.timer > h.LANE_CHANGE_DELAY):  # utils.do_every
                continue
            b.checks += 1
            step = 1 if target > world.lane[i] else -1
            side = (*_ROAD, h.lane_index[2] + step)
            ahead, behind = self.road.neighbour_vehicles(h, side)
            limit = h.LANE_CHANGE_MAX_BRAKING_IMPOSED
            follower = float(h.acceleration(ego_vehicle=behind, front_vehicle=h))
            mine = float(h.acceleration(ego_vehicle=h, front_vehicle=ahead))
            now = float(h.acceleration(ego_vehicle=h, front_vehicle=self.road.neighbour_vehicles(h)[0]))
            b.unsafe_for_follower += follower < -limit
            if h.route:
                b.unsafe_for_self += mine < -limit
            else:
                b.no_gain += mine - now < h.LANE_CHANGE_MIN_ACC_GAIN
            b.mobil_yes += bool(h.mobil(side))
            b.last = {"gain": round(mine - now, 4), "new_follower_a": round(follower, 4),
                      "own_a_new_lane": round(mine, 4)}

    def _record_decisions(self, targets_before: list, t: float) -> None:
        for vehicle, before in zip(self.vehicles, targets_before):
            after = getattr(vehicle, "target_lane_index", None)
            if after is not None and after != before and vehicle.name in self.targets:
                b = self.blocked.setdefault(vehicle.name, _Blocked(route=bool(vehicle.route)))
                b.decided_at.append(round(t, 6))
                b.decisions.append({"t": round(t, 6), "to": cbfgen_lane(after[2]), **b.last})

    def info(self) -> dict:
        human = next((v for v in self.vehicles if hasattr(v, "mobil")), None) if hasattr(self, "vehicles") else None
        mobil = None if human is None else {
            "politeness": human.POLITENESS, "lane_change_min_acc_gain": human.LANE_CHANGE_MIN_ACC_GAIN,
            "lane_change_max_braking_imposed": human.LANE_CHANGE_MAX_BRAKING_IMPOSED,
            "lane_change_delay_s": human.LANE_CHANGE_DELAY, "acc_max": human.ACC_MAX}
        return {"engine": self.engine.name, "highway_env_version": highway_env_version(),
                "highway_env_offset_m": getattr(self, "offset", None), "highway_env_road_m": ROAD_LENGTH_M,
                "highway_env_crashed": self.crashed, "highway_env_mobil": mobil,
                "highway_env_lane_change_blocked": {k: {f: x for f, x in asdict(v).items() if f != "last"}
                                                    for k, v in self.blocked.items()}}
