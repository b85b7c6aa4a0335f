"""One closed-loop run: the two-phase tick of DESIGN §2 with the controller of §4.

Each tick, every car decides on the state at t (humans: IDM and the lane-change rule; robots:
the CBF-QP, or their nominal behaviour; background: constant speed), then the world steps:
accelerations are integrated, lane changes applied in car order, leaders recomputed and
collisions counted. Every random draw comes from one ``numpy.random.Generator(seed)``.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..dsl import Scenario
from ..errors import ObjectiveError
from ..model import IDM
from .config import NoiseConfig, RunOptions
from .controller import CbfController
from .engine import BuiltinEngine, Engine
from .lanes import decide_lane_changes
from .world import BACKGROUND, HUMAN, ROBOT, LaneChangeEvent, World, idm_acceleration

__all__ = ["simulate", "SimulationResult", "SimulationError", "MODE_CODES"]

#: How the robots' controls of a step were obtained (the ``mode`` column of the log).
MODE_CODES = {"hard": 0, "relaxed": 1, "fallback": 2, "nominal": 3, "hold": 4}


class SimulationError(ObjectiveError):
    """A run that cannot go on (a non-finite state), with the step and car named."""


@dataclass
class SimulationResult:
    """Everything a run logged; ``summary`` is what ``summary.json`` holds."""

    name: str
    t: np.ndarray  # (steps+1,)
    names: list[str]
    kinds: list[str]
    p: np.ndarray  # (steps+1, cars)
    v: np.ndarray
    a: np.ndarray
    lane: np.ndarray
    psi: np.ndarray  # (steps+1, constraints)
    f: np.ndarray  # (steps+1, cars): humans' intended accelerations at each step's start (NaN otherwise)
    constraint_names: list[str]
    mode: np.ndarray  # (steps,) MODE_CODES
    lane_changes: list[LaneChangeEvent]
    u: np.ndarray = None  # (steps, robots): the robots' commanded accelerations of each step
    psi_exprs: list = field(default_factory=list)  # ψ_i with the parameters at their defaults
    targets: dict = field(default_factory=dict)
    ell: float = 5.0
    summary: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)  # the engine's input files worth keeping (name -> text)


def _draw_human_params(world: World, noise: NoiseConfig, rng: np.random.Generator) -> None:
    """Perturb each human's true IDM parameters once (the controller keeps the nominal ones)."""
    H = world.humans
    for i in np.flatnonzero(world.kind == HUMAN):
        H.s0[i] += rng.normal(0.0, noise.s0)
        H.v0[i] += rng.normal(0.0, noise.v0)
        H.a_max[i] = max(H.a_max[i] + rng.normal(0.0, noise.a_max), 0.1)
        H.b_max[i] = max(H.b_max[i] + rng.normal(0.0, noise.b_max), 0.1)
        H.T[i] = max(H.T[i] + rng.normal(0.0, noise.T), 0.1)
        H.s0[i] = max(H.s0[i], 0.0)


def _check_initial_state(scenario: Scenario) -> None:
    for car in scenario.build().cars:
        if car.p is None or car.v is None:
            raise ObjectiveError(f"car {car.name} has no initial position and speed: give p= and v=", car.where)
        if car.v < 0:
            raise ObjectiveError(f"car {car.name} starts with a negative speed", car.where)


#: The robots' nominal driver (DESIGN §7: IDM with the normal parameters), built once.
_NORMAL_IDM = IDM.normal()


def _robot_nominal(world: World, robots: np.ndarray, leaders: np.ndarray, behaviour: str,
                   v_initial: np.ndarray, limits) -> np.ndarray:
    if behaviour == "hold":
        return np.zeros(len(robots))
    idm = _NORMAL_IDM
    lead = leaders[robots]
    gap = np.where(lead >= 0, world.p[np.maximum(lead, 0)] - world.p[robots] - world.ell, np.nan)
    v_lead = np.where(lead >= 0, world.v[np.maximum(lead, 0)], np.nan)
    u = idm_acceleration(world.v[robots], v_initial, idm.T, idm.s0, idm.a_max, idm.b_max,
                         idm.delta, gap, v_lead)
    return np.clip(u, limits.a_min, limits.a_max)  # a robot stays within its own limits


def simulate(scenario: Scenario, options: RunOptions = RunOptions(), cache_dir=None,
             progress: bool | None = None) -> SimulationResult:
    """Run ``scenario`` (which must declare ``sc.simulate(...)``) in closed loop.

    Raises
    ------
    ObjectiveError
        For a scenario that cannot be simulated (no ``simulate`` spec, missing initial states,
        a non-positive horizon).
    SimulationError
        When a car's state becomes NaN or infinite (the step and car are named).
    """
    spec = scenario.simulation
    if spec is None:
        raise ObjectiveError(f"scenario {scenario.name!r} does not say how to simulate it: add "
                             "sc.simulate(horizon=..., targets=...)", scenario.where)
    _check_initial_state(scenario)
    horizon = spec.horizon_s if options.horizon_s is None else float(options.horizon_s)
    if not np.isfinite(horizon) or horizon <= 0:
        raise ObjectiveError(f"the horizon must be positive, got {horizon}")
    if int(round(horizon / scenario.build().dt)) < 1:
        raise ObjectiveError(f"the horizon {horizon:g} s is shorter than one step of the scenario "
                             f"(dt = {scenario.build().dt:g} s)")
    objective = scenario.build()
    world = World.from_objective(objective)
    rng = np.random.default_rng(options.seed)
    if options.noise is not None:
        _draw_human_params(world, options.noise, rng)
        world.prepare()
    engine = _engine(options, objective, scenario.name, horizon, dict(spec.targets))
    engine.start(world)
    try:
        return _run(scenario, options, objective, world, rng, engine, spec, horizon, progress, cache_dir)
    finally:
        engine.close()


def _engine(options: RunOptions, objective, name: str, horizon: float, objective_targets: dict) -> Engine:
    if options.engine == "builtin":
        if options.lane_change != "rule":
            raise ObjectiveError("--lane-change sumo needs --engine sumo: the built-in engine "
                                 "changes lanes by DESIGN §2's rule")
        if options.sumo_api != "auto":
            raise ObjectiveError(f"--sumo-api {options.sumo_api} needs --engine sumo")
        return BuiltinEngine()
    if options.engine == "sumo":
        from .sumo import SumoEngine

        return SumoEngine(name, objective.dt, horizon, seed=options.seed, lane_change=options.lane_change,
                          api=options.sumo_api, robot_accel=objective.limits.a_max,
                          robot_decel=-objective.limits.a_min, targets=objective_targets)
    raise ObjectiveError(f"unknown engine {options.engine!r}: use builtin or sumo")


def _run(scenario: Scenario, options: RunOptions, objective, world: World, rng, engine: Engine, spec,
         horizon: float, progress, cache_dir) -> SimulationResult:
    dt = objective.dt
    steps = int(round(horizon / dt))
    n = world.n
    robots = np.flatnonzero(world.kind == ROBOT)
    humans = np.flatnonzero(world.kind == HUMAN)
    backgrounds = np.flatnonzero(world.kind == BACKGROUND)
    v_initial = world.v[robots].copy()
    normal_v0 = np.full(robots.size, IDM.normal().v0)
    controller = CbfController(scenario, options.generated, cache_dir, qp=options.qp)
    nc = controller.nc
    log_p, log_v, log_a, log_lane = (np.empty((steps + 1, n)) for _ in range(4))
    log_f = np.full((steps + 1, n), np.nan)  # the humans' intended (model, noise-free) accelerations
    log_psi = np.empty((steps + 1, nc))
    log_u = np.empty((steps, robots.size))
    mode = np.empty(steps, dtype=int)
    events: list[LaneChangeEvent] = []
    leaders = world.leaders()
    controller.update_topology(world, leaders)

    def record(k: int) -> None:
        log_p[k], log_v[k], log_a[k], log_lane[k] = world.p, world.v, world.a, world.lane
        controller.load_state(world)
        log_psi[k] = controller.psi()

    record(0)
    met_at = None if not (log_psi[0] >= 0).all() else 0.0
    objective_met_at = met_at if met_at is not None and _targets_reached(world, spec) else None
    handed_over_at = None
    colliding: set[tuple[int, int]] = set()  # unordered pairs of cars overlapping in a lane
    collisions = infeasible = fallbacks = 0
    collision_log: list[dict] = []
    max_slack = 0.0
    show = sys.stderr.isatty() if progress is None else progress
    bar = _progress(steps, show, scenario.name)
    started = time.perf_counter()
    controller_s = engine_s = 0.0  # where the wall time goes (summary.json)
    # A state that overflows is reported by _check_finite with its step and car, not a warning.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(steps):
            t = k * dt
            # Phase 1: every car decides on the state at t.
            acc = np.zeros(n)
            acc[humans] = log_f[k, humans] = world.human_accelerations(leaders)
            human_noise = None
            if options.noise is not None:
                human_noise = rng.normal(0.0, options.noise.accel, humans.size)
                acc[humans] += human_noise
                if options.noise.background and backgrounds.size:
                    acc[backgrounds] += rng.normal(0.0, options.noise.accel, backgrounds.size)
            proposals = decide_lane_changes(world, t, spec) if engine.rule_lane_changes else []
            if not options.influence and options.baseline == "idm":
                u = _robot_nominal(world, robots, leaders, "idm", normal_v0, objective.limits)
                mode[k] = MODE_CODES["nominal"]
            elif not options.influence:
                u, mode[k] = np.zeros(robots.size), MODE_CODES["hold"]
            elif handed_over_at is not None:
                u = _robot_nominal(world, robots, leaders, spec.after, v_initial, objective.limits)
                mode[k] = MODE_CODES["nominal"]
            else:
                # J = ‖u − u_nom‖² toward the robots' nominal driver: IDM, normal parameters
                u_nom = (_robot_nominal(world, robots, leaders, "idm", normal_v0, objective.limits)
                         if objective.cost == "nominal" else None)
                tic = time.perf_counter()
                result = controller.control(world.v[robots], u_nom)  # at the state loaded by record()
                controller_s += time.perf_counter() - tic
                if result is None:  # no robot can act in this topology, or a collision
                    u, mode[k] = _robot_nominal(world, robots, leaders, spec.after, v_initial, objective.limits), MODE_CODES["fallback"]
                    fallbacks += 1
                else:
                    u, mode[k] = result.u, MODE_CODES[result.mode]
                    infeasible += result.mode != "hard"
                    fallbacks += result.mode == "fallback"
                    if result.mode == "relaxed":
                        max_slack = max(max_slack, result.max_slack)
            acc[robots] = log_u[k] = u
            # Phase 2: the world steps (the engine applies the lane changes decided at t in car
            # order, each re-checked, DESIGN §2; with SUMO, SUMO drives the humans).
            tic = time.perf_counter()
            events.extend(engine.step(world, acc, proposals, t, dt, human_noise))
            engine_s += time.perf_counter() - tic
            order = world.lane_order()  # one sort for the leaders and the collision check
            new_leaders = world.leaders(order)
            if not np.array_equal(new_leaders, leaders):  # a lane change, or cars passing through
                controller.update_topology(world, new_leaders)
            leaders = new_leaders
            _check_finite(world, k + 1, t + dt)
            now = world.colliding_pairs(order)
            for first, second in sorted(now - colliding):
                collision_log.append({"t": round(t + dt, 6), "cars": [world.names[first], world.names[second]],
                                      "lane": int(world.lane[first])})
            collisions += len(now - colliding)
            colliding = now
            record(k + 1)
            holds = bool((log_psi[k + 1] >= 0).all())
            if met_at is None and holds:
                met_at = t + dt
            if objective_met_at is None and holds and _targets_reached(world, spec):
                objective_met_at = t + dt
                if spec.after != "continue":
                    handed_over_at = t + dt
            bar.update(1)
    bar.close()
    wall = time.perf_counter() - started
    result = SimulationResult(
        name=scenario.name, t=np.arange(steps + 1) * dt, names=world.names,
        kinds=[c.kind.value for c in objective.cars], p=log_p, v=log_v, a=log_a, lane=log_lane,
        psi=log_psi, constraint_names=[c.name for c in objective.constraints], mode=mode, f=log_f,
        lane_changes=events, psi_exprs=_psi_with_defaults(objective), targets=dict(spec.targets),
        ell=objective.ell, u=log_u, files=engine.files(),
    )
    result.summary = {
        "scenario": scenario.name,
        "objective_met": objective_met_at is not None,
        "met_at_s": None if met_at is None else round(met_at, 6),
        "objective_met_at_s": None if objective_met_at is None else round(objective_met_at, 6),
        "handed_over_at_s": None if handed_over_at is None else round(handed_over_at, 6),
        "lane_changes": [{"car": e.car, "t": round(e.t, 6), "from": e.from_lane, "to": e.to_lane} for e in events],
        "collisions": collisions,
        "collision_events": collision_log,
        "infeasible_steps": int(infeasible),
        "fallback_steps": int(fallbacks),
        "max_slack": max_slack,
        "steps": steps,
        "dt": dt,
        "horizon_s": horizon,
        "influence": options.influence,
        "baseline": None if options.influence else options.baseline,
        "noise": options.noise is not None,
        "seed": options.seed,
        "generated": options.generated,
        "qp": options.qp,
        "compiled_topologies": controller.compiles,
        "wall_s": round(wall, 3),
        "controller_s": round(controller_s, 4),  # A, b and the QP, every step
        "engine_s": round(engine_s, 4),  # phase 2: the built-in integrator, or SUMO through its API
        **engine.info(),
    }
    return result


def _psi_with_defaults(objective) -> list:
    from ..model import real_symbol

    defaults = {real_symbol(p.name): p.default for p in objective.params}
    return [c.psi.xreplace(defaults) for c in objective.constraints]


def _targets_reached(world: World, spec) -> bool:
    return all(world.lane[world.names.index(h)] == lane for h, lane in spec.targets.items())


def _check_finite(world: World, step: int, t: float) -> None:
    bad = ~(np.isfinite(world.p) & np.isfinite(world.v))
    if bad.any():
        car = world.names[int(np.flatnonzero(bad)[0])]
        raise SimulationError(f"step {step} (t = {t:.2f} s): car {car} has a NaN or infinite state")


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(steps: int, show: bool, name: str):
    if not show:
        return _NoBar()
    from tqdm import tqdm

    # delay: only runs longer than a couple of seconds show a bar at all.
    return tqdm(total=steps, desc=name, unit="step", delay=2.0, leave=False, file=sys.stderr)
