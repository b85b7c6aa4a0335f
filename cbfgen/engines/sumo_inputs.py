"""SUMO's inputs for a scenario: the road (nodes and edges, built by netconvert), one vehicle
type per human, the cars at their initial states and the configuration — all from the Jinja
templates in ``templates/sumo/`` — plus finding SUMO and its binaries.
"""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cbfgen.codegen.render import render_template
from cbfgen.errors import ObjectiveError
from cbfgen.sim.world import HUMAN, ROBOT, World

__all__ = ["SumoError", "SumoInputs", "VehicleType", "sumo_inputs", "build_network", "sumo_api", "sumo_binary",
           "sumo_version", "first_error", "sumo_lane", "SUMO_PIN", "INSTALL_HINT", "SPEED_LIMIT_M_S",
           "HUMAN_EMERGENCY_DECEL_M_S2", "SUMO_OPTIONS"]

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
class VehicleType:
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
    lane_change_model: str | None = None  # None: SUMO's default (LC2013)


@dataclass(frozen=True)
class _Vehicle:
    id: str
    type: str
    lane_index: int
    pos: float
    speed: float
    enter_speed: float  # SUMO refuses a car faster than its desired speed: it enters slower, then is set


def sumo_api(prefer: str):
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


def sumo_binary(name: str) -> str:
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
    out = subprocess.run([sumo_binary("sumo"), "--version"], capture_output=True, text=True, check=False)
    first = out.stdout.splitlines()[0] if out.stdout else ""
    # "Eclipse SUMO sumo 1.28.0" (possibly with a build suffix)
    return first.split()[-1] if first else "unknown"


def first_error(text: str) -> str:
    for line in text.splitlines():
        if line.startswith("Error"):
            return line.split(":", 1)[-1].strip()
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1].strip() if lines else "no message"


@dataclass(frozen=True)
class SumoInputs:
    """What :func:`sumo_inputs` made: the files (name -> text), SUMO's position of cbfgen's
    p = 0 (``offset``, m) and the cars as inserted."""

    files: dict
    offset: float
    cars: tuple


def sumo_lane(lanes: int, lane: int) -> int:
    """SUMO's lane index of cbfgen's lane (1 = leftmost; SUMO's 0 = rightmost)."""
    return lanes - lane


def sumo_inputs(world: World, scenario: str, dt: float, horizon_s: float, seed: int, rule: bool,
                robot_accel: float, robot_decel: float) -> SumoInputs:
    """The road, vehicle types, cars and configuration of a run (``rule``: the design's
    lane-change rule is in charge, not SUMO's model)."""
    ell = world.ell
    offset = float(2.0 * ell + 50.0 - world.p.min())  # 50 m of road behind the rearmost car
    top_speed = max(float(world.v.max()), float(np.nanmax(world.humans.v0[world.idm_humans], initial=0.0)), 40.0)
    length = offset + float(world.p.max()) + horizon_s * (top_speed + 10.0) + ROAD_MARGIN_M
    types = [
        VehicleType("robot", ell, 0.0, robot_accel, robot_decel,
                     max(robot_decel, HUMAN_EMERGENCY_DECEL_M_S2), SPEED_LIMIT_M_S, idm=False),
        VehicleType("background", ell, 0.0, 2.0, 4.0, HUMAN_EMERGENCY_DECEL_M_S2, SPEED_LIMIT_M_S, idm=False),
        # A human whose model is not IDM: cbfgen evaluates its model and sets its acceleration,
        # like a robot's, so SUMO must not cap it.
        VehicleType("human_model", ell, 0.0, HUMAN_EMERGENCY_DECEL_M_S2, HUMAN_EMERGENCY_DECEL_M_S2,
                     HUMAN_EMERGENCY_DECEL_M_S2, SPEED_LIMIT_M_S, idm=False),
    ]
    idm_humans = set(world.idm_humans.tolist())
    cars = []
    H = world.humans
    for i, name in enumerate(world.names):
        speed = enter = float(world.v[i])
        if world.kind[i] == HUMAN and i not in idm_humans:
            kind = "human_model"
        elif world.kind[i] == HUMAN:
            # One type per human: each has its own (possibly perturbed) parameters. A human
            # faster than its v0 (a perturbed v0, say) cannot have maxSpeed = v0 (SUMO would
            # not insert it); its desired speed is then speedFactor × the road's limit, which
            # SUMO's IDM uses as v0 — and, like maxSpeed, as a cap it brakes down to (README).
            kind, v0 = f"human_{name}", float(H.v0[i])
            faster = speed > v0
            types.append(VehicleType(kind, ell, float(H.s0[i]), float(H.a_max[i]), float(H.b_max[i]),
                                      HUMAN_EMERGENCY_DECEL_M_S2, SPEED_LIMIT_M_S if faster else v0,
                                      idm=True, tau=float(H.T[i]), delta=float(H.delta[i]),
                                      overtake_right=rule, speed_factor=v0 / SPEED_LIMIT_M_S if faster else 1.0))
            enter = 0.0 if faster else speed
        else:
            kind = "robot" if world.kind[i] == ROBOT else "background"
        cars.append(_Vehicle(name, kind, sumo_lane(world.lanes, int(world.lane[i])),
                             float(world.p[i]) + offset, speed, enter))
    context = dict(scenario=scenario, lanes=world.lanes, length_m=length, speed_limit=SPEED_LIMIT_M_S,
                   types=types, cars=cars, offset=offset, dt=dt, end_s=horizon_s + 10 * dt,
                   processing=SUMO_OPTIONS, seed=seed, rule=rule,
                   command="cbfgen simulate FILE, engine sumo")
    files = {name: render_template(f"sumo/{name}.j2", **context)
             for name in ("road.nod.xml", "road.edg.xml", "cars.rou.xml", "run.sumocfg")}
    return SumoInputs(files, offset, tuple(cars))


def build_network(folder: Path, scenario: str, options: tuple[str, ...] = ()) -> None:
    """``netconvert`` the road files in ``folder`` into ``road.net.xml`` (a :class:`SumoError`,
    one line, if it cannot); ``options``: more netconvert options."""
    command = [sumo_binary("netconvert"), "--node-files", "road.nod.xml", "--edge-files", "road.edg.xml",
               "--output-file", "road.net.xml", "--no-turnarounds", "true", "--no-warnings", "true", *options]
    done = subprocess.run(command, cwd=folder, capture_output=True, text=True, check=False)
    if done.returncode != 0 or not (Path(folder) / "road.net.xml").exists():
        raise SumoError(f"netconvert could not build the road of scenario {scenario}: "
                        f"{first_error(done.stderr + done.stdout)}")
