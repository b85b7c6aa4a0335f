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

import contextlib
import io
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..codegen.render import render_template
from ..errors import ObjectiveError
from .engine import stop_not_reverse
from .lanes import apply_lane_changes
from .world import HUMAN, LaneChangeEvent, World

__all__ = ["SumoEngine", "SumoError", "sumo_version", "SUMO_PIN"]

#: The SUMO release cbfgen is built and tested against (pyproject's ``sumo`` extra pins it).
SUMO_PIN = "1.28.0"
INSTALL_HINT = (f"SUMO is not installed: run `bash scripts/setup.sh`, or `pip install "
                f"'eclipse-sumo=={SUMO_PIN}' 'libsumo=={SUMO_PIN}'`")
#: Room behind the rearmost car and ahead of the front one at the end of the horizon (m).
ROAD_MARGIN_M = 500.0
#: The road's speed limit: far above any v0, so each driver's maxSpeed is its desired speed (m/s).
SPEED_LIMIT_M_S = 100.0
#: SUMO's default emergency deceleration for passenger cars (m/s²): the hardest a human brakes.
HUMAN_EMERGENCY_DECEL_M_S2 = 9.0
#: What cbfgen runs SUMO with (also written into run.sumocfg). Collisions are only counted
#: (cbfgen counts them the same way on both engines), never resolved by teleporting cars away.
SUMO_OPTIONS = (
    ("step-method.ballistic", "true"),
    ("collision.action", "warn"),
    ("collision.mingap-factor", "0"),
    ("time-to-teleport", "-1"),
    # SUMO's warnings (emergency braking, mostly) would flood the console; cbfgen reports the
    # hardest braking itself, and SUMO's errors still reach its error log.
    ("no-warnings", "true"),
    ("no-step-log", "true"),
    ("duration-log.disable", "true"),
)


class SumoError(ObjectiveError):
    """SUMO could not be run: not installed, a network that did not build, a car not inserted."""


@dataclass(frozen=True)
class _VehicleType:
    id: str
    length: float
    min_gap: float
    accel: float
    decel: float
    emergency_decel: float
    max_speed: float
    idm: bool
    tau: float = 1.0
    delta: float = 4.0
    overtake_right: bool = False
    speed_factor: float = 1.0


@dataclass(frozen=True)
class _Vehicle:
    id: str
    type: str
    lane_index: int
    pos: float
    speed: float
    enter_speed: float  # SUMO refuses a car faster than its desired speed: it enters slower, then is set


def _api(prefer: str):
    """libsumo (in-process, fast) or TraCI (a SUMO process over a socket)."""
    if prefer not in ("auto", "libsumo", "traci"):
        raise ValueError(f"unknown SUMO API {prefer!r}: use auto, libsumo or traci")
    try:
        if prefer in ("auto", "libsumo"):
            try:
                import libsumo

                return libsumo, "libsumo"
            except ImportError:
                if prefer == "libsumo":
                    raise
        import traci

        return traci, "traci"
    except ImportError:
        raise SumoError(INSTALL_HINT) from None


def _binary(name: str) -> str:
    try:
        import sumo
    except ImportError:
        raise SumoError(INSTALL_HINT) from None
    path = Path(sumo.SUMO_HOME) / "bin" / name
    if not path.exists():
        raise SumoError(f"{INSTALL_HINT} ({path} is missing)")
    return str(path)


def sumo_version() -> str:
    """The installed SUMO's version, e.g. "1.28.0" (a :class:`SumoError` if there is none)."""
    out = subprocess.run([_binary("sumo"), "--version"], capture_output=True, text=True, check=False)
    first = out.stdout.splitlines()[0] if out.stdout else ""
    # "Eclipse SUMO sumo 1.28.0" (possibly with a build suffix)
    return first.split()[-1] if first else "unknown"


def _first_error(text: str) -> str:
    for line in text.splitlines():
        if line.startswith("Error"):
            return line.split(":", 1)[-1].strip()
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1].strip() if lines else "no message"


class SumoEngine:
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
        self.traci, self.api = _api(api)
        self._files: dict[str, str] = {}
        self._open = False
        self._process = None  # the SUMO process, with TraCI
        self.targets = dict(targets or {})
        self.lane_change_blocked: dict[str, dict] = {}
        self._colliding: set = set()
        self.sumo_collisions = 0

    # -- building the road and the cars -------------------------------------------------------
    def _inputs(self, world: World) -> dict[str, str]:
        ell = world.ell
        self.offset = float(2.0 * ell + 50.0 - world.p.min())
        top_speed = max(float(world.v.max()), float(np.nanmax(world.humans.v0, initial=0.0)), 40.0)
        length = self.offset + float(world.p.max()) + self.horizon_s * (top_speed + 10.0) + ROAD_MARGIN_M
        self.lanes = world.lanes
        types = [
            _VehicleType("robot", ell, 0.0, self.robot_accel, self.robot_decel,
                         max(self.robot_decel, HUMAN_EMERGENCY_DECEL_M_S2), SPEED_LIMIT_M_S, idm=False),
            _VehicleType("background", ell, 0.0, 2.0, 4.0, HUMAN_EMERGENCY_DECEL_M_S2, SPEED_LIMIT_M_S, idm=False),
        ]
        cars = []
        H = world.humans
        for i, name in enumerate(world.names):
            speed = enter = float(world.v[i])
            if world.kind[i] == HUMAN:
                # One type per human: each has its own (possibly perturbed) parameters. A human
                # faster than its v0 (a perturbed v0, say) cannot have maxSpeed = v0 (SUMO would
                # brake it to v0 at once); its desired speed is then set as speedFactor × the
                # road's limit, which SUMO's IDM uses as v0 the same way.
                kind, v0 = f"human_{name}", float(H.v0[i])
                faster = speed > v0
                types.append(_VehicleType(kind, ell, float(H.s0[i]), float(H.a_max[i]), float(H.b_max[i]),
                                          HUMAN_EMERGENCY_DECEL_M_S2, SPEED_LIMIT_M_S if faster else v0,
                                          idm=True, tau=float(H.T[i]), delta=float(H.delta[i]),
                                          overtake_right=self.rule_lane_changes,
                                          speed_factor=v0 / SPEED_LIMIT_M_S if faster else 1.0))
                enter = 0.0 if faster else speed
            else:
                kind = "robot" if world.kind[i] == 0 else "background"
            cars.append(_Vehicle(name, kind, self.sumo_lane(int(world.lane[i])),
                                 float(world.p[i]) + self.offset, speed, enter))
        self._cars = cars
        context = dict(scenario=self.scenario, lanes=world.lanes, length_m=length, speed_limit=SPEED_LIMIT_M_S,
                       types=types, cars=cars, offset=self.offset, dt=self.dt, end_s=self.horizon_s + 10 * self.dt,
                       processing=SUMO_OPTIONS, seed=self.seed, rule=self.rule_lane_changes)
        return {name: render_template(f"sumo/{name}.j2", **context)
                for name in ("road.nod.xml", "road.edg.xml", "cars.rou.xml", "run.sumocfg")}

    def sumo_lane(self, lane: int) -> int:
        """SUMO's lane index of cbfgen's lane (1 = leftmost; SUMO's 0 = rightmost)."""
        return self.lanes - lane

    def _build_network(self, folder: Path) -> None:
        command = [_binary("netconvert"), "--node-files", "road.nod.xml", "--edge-files", "road.edg.xml",
                   "--output-file", "road.net.xml", "--no-turnarounds", "true", "--no-warnings", "true"]
        done = subprocess.run(command, cwd=folder, capture_output=True, text=True, check=False)
        if done.returncode != 0 or not (folder / "road.net.xml").exists():
            raise SumoError(f"netconvert could not build the road of scenario {self.scenario}: "
                            f"{_first_error(done.stderr + done.stdout)}")

    def start(self, world: World) -> None:
        """Build the road, insert the cars at the world's state and check that SUMO has them
        exactly there (a :class:`SumoError` naming the car otherwise)."""
        self._folder = Path(tempfile.mkdtemp(prefix="cbfgen-sumo-"))
        try:
            inputs = self._inputs(world)
            for name, text in inputs.items():
                (self._folder / name).write_text(text)
            self._build_network(self._folder)
            self._files = dict(inputs, **{"road.net.xml": (self._folder / "road.net.xml").read_text()})
            self._launch()
            self._advance("insert the cars of")  # cars with depart = 0 enter during the first step
            self.t0 = self.traci.simulation.getTime()
            self.version = self.traci.getVersion()[1].split()[-1]  # "SUMO 1.28.0"
            present = set(self.traci.vehicle.getIDList())
            missing = [n for n in world.names if n not in present]
            if missing:
                raise SumoError(f"SUMO did not insert car {missing[0]} of scenario {self.scenario}: "
                                f"{_first_error(self._log())}")
            self._prepare_vehicles(world)
            before = (world.p.copy(), world.v.copy(), world.lane.copy())
            self._read(world)
            self._check_start(world, before)
            world.a[:] = 0.0  # SUMO reports 0 for a car just inserted, as the built-in engine starts
        except BaseException:
            self.close()
            raise

    def _launch(self) -> None:
        tc = self.traci.constants
        self._vars = (tc.VAR_LANEPOSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_INDEX)
        command = [_binary("sumo"), "-c", str(self._folder / "run.sumocfg"),
                   "--error-log", str(self._folder / "sumo.log")]
        try:
            if self.api == "libsumo":
                self.traci.start(command)
            else:  # our own SUMO process, so that its console stays quiet (messages go to the log)
                from sumolib.miscutils import getFreeSocketPort

                port = getFreeSocketPort()
                process = subprocess.Popen(command + ["--remote-port", str(port)],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                self._process = process
                with contextlib.redirect_stdout(io.StringIO()):  # TraCI's "Retrying in 1 seconds"
                    self.traci.init(port, proc=process)
        except Exception:
            raise SumoError(f"SUMO could not start scenario {self.scenario}: {_first_error(self._log())}") from None
        self._open = True

    def _advance(self, doing: str) -> None:
        try:
            self.traci.simulationStep()
        except Exception as exc:  # libsumo's message is SUMO's; TraCI's is in the error log
            message = str(exc).strip()
            if self._process is not None:  # let the SUMO process finish writing its error log
                try:
                    self._process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self._process.kill()
            if not message or "connection" in message.lower() or message == "Process Error":
                message = _first_error(self._log())
            self._open = False
            raise SumoError(f"SUMO could not {doing} scenario {self.scenario}: {message.rstrip('.')}") from None

    def _log(self) -> str:
        path = self._folder / "sumo.log"
        return path.read_text() if path.exists() else ""

    def _prepare_vehicles(self, world: World) -> None:
        v = self.traci.vehicle
        self._driven = np.flatnonzero(world.kind != HUMAN)  # robots and background cars
        for car in self._cars:
            if car.enter_speed != car.speed:
                v.setPreviousSpeed(car.id, car.speed, 0.0)  # as if it had been driving at that speed
        for i, name in enumerate(world.names):
            v.subscribe(name, self._vars)
            if world.kind[i] != HUMAN:
                v.setSpeedMode(name, 0)  # no SUMO safety checks: the acceleration is the command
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

    def close(self) -> None:
        if self._open:
            self._open = False
            try:
                self.traci.close()
            except Exception:  # a SUMO that already ended; nothing left to release
                pass
        folder = getattr(self, "_folder", None)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
            self._folder = None
