"""One closed-loop run: the two-phase tick of docs/design.md §2 with the controller of §4.

Each tick (:mod:`.tick`), every car decides on the state at t (humans: their model and the
lane-change rule; robots: the CBF-QP, or their nominal behaviour, :mod:`.policy`; background:
constant speed), then the world steps: accelerations are integrated, lane changes applied in car
order, leaders recomputed and collisions counted (the rules are the simulator core's, :mod:`.core`;
the engine moves the world, chosen by name from the registry of :mod:`.engine`). What the run logs
is :mod:`.log`; :mod:`.batch` runs the trials. Every random draw comes from one
``numpy.random.Generator(seed)`` per trial.
"""
from __future__ import annotations

import numbers
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from cbfgen.authoring.dsl import Scenario
from cbfgen.errors import ObjectiveError
from cbfgen.model import IDM, IDM_PARAMS, Kind, real_symbol
from cbfgen.output.memory import physical_memory, size_text, too_big
from cbfgen.output.progress import progress_bar
from cbfgen.sim.batch import BatchRun
from cbfgen.sim.config import RunOptions
from cbfgen.sim.engine import Engine, EngineSetting, make_engine
from cbfgen.sim.log import BatchLog
from cbfgen.sim.noise import NoiseStream, draw_human_params, draw_run_noise
from cbfgen.sim.policy import MODE_CODES
from cbfgen.sim.tick import SimulationError
from cbfgen.sim.world import LaneChangeEvent, World

__all__ = ["simulate", "simulate_batch", "SimulationResult", "SimulationError", "MODE_CODES", "draw_human_params",
           "NoiseStream", "checked_scenario", "engine_setting"]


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


def _check_initial_state(objective) -> None:
    for car in objective.cars:
        if car.p is None or car.v is None:
            raise ObjectiveError(f"car {car.name} has no initial position and speed: give p= and v=", car.where)
        if car.v < 0:
            raise ObjectiveError(f"car {car.name} starts with a negative speed", car.where)


def checked_scenario(scenario: Scenario, options: RunOptions, trials: int = 1):
    """``(spec, objective, horizon_s)`` of a scenario that can be simulated with ``options``: its
    ``sc.simulate`` spec, its built objective (every car with an initial state) and the horizon;
    an :class:`ObjectiveError` (one line) otherwise, also when the logs of ``trials`` trials would
    not fit in the machine's memory (with the estimate, before anything is allocated)."""
    spec = scenario.simulation
    if spec is None:
        raise ObjectiveError(f"scenario {scenario.name!r} does not say how to simulate it: add "
                             "sc.simulate(horizon=..., targets=...)", scenario.where)
    objective = scenario.build().with_precision("double")  # the world's; the controller's precision is the run's
    _check_initial_state(objective)
    if isinstance(options.seed, bool) or not isinstance(options.seed, numbers.Integral) or options.seed < 0:
        raise ObjectiveError(f"the seed must be a whole number >= 0, got {options.seed!r}")
    horizon = spec.horizon_s if options.horizon_s is None else float(options.horizon_s)
    if not np.isfinite(horizon) or horizon <= 0:
        raise ObjectiveError(f"the horizon must be positive, got {horizon}")
    if int(round(horizon / objective.dt)) < 1:
        raise ObjectiveError(f"the horizon {horizon:g} s is shorter than one step of the scenario "
                             f"(dt = {objective.dt:g} s)")
    need = BatchLog.bytes_needed(horizon / objective.dt, trials, len(objective.cars), len(objective.constraints),
                                 len(objective.control_symbols()))
    if too_big(need):
        raise ObjectiveError(f"the trajectory would need {size_text(need)} ({horizon:g} s at dt = {objective.dt:g} s, "
                             f"more than this machine's {size_text(physical_memory())}); use a shorter --horizon")
    return spec, objective, horizon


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
    spec, objective, horizon = checked_scenario(scenario, options)
    world = World.from_objective(objective, spec)
    engine = make_engine(options.engine, engine_setting(options, objective, scenario.name, horizon, spec))
    rng = np.random.default_rng(options.seed)
    try:
        streams = draw_run_noise([world], [rng], options.noise, int(round(horizon / objective.dt)))
        engine.start(world.traffic, world.names)
        return _run(scenario, objective, spec, [world], streams, options, engine, horizon, progress, cache_dir)[0]
    finally:
        engine.close()


def simulate_batch(scenario: Scenario, options: RunOptions, seeds: list[int], positions: list[dict] | None = None,
                   speeds: list[dict] | None = None, cache_dir=None, observer=None) -> list[SimulationResult]:
    """Run ``len(seeds)`` trials of ``scenario`` in lockstep on ``options.engine``: trial k
    with ``RunOptions(seed=seeds[k])`` (otherwise ``options``) from the initial positions and
    speeds ``positions[k]``, ``speeds[k]`` (by car name; default the declared ones). Each
    result equals ``simulate`` of that trial alone (the same draws from the same seed).
    ``observer``: see :class:`cbfgen.sim.batch.BatchRun` (what the controllers see)."""
    if not seeds:
        raise ObjectiveError("a batch needs at least one trial")
    spec, objective, horizon = checked_scenario(scenario, options, trials=len(seeds))
    worlds = World.from_objective(objective, spec, trials=len(seeds))
    worlds = worlds if isinstance(worlds, list) else [worlds]
    traffic = worlds[0].traffic
    for b, world in enumerate(worlds):
        for what, values in (("p", positions), ("v", speeds)):
            for name, value in ((values or [{}] * len(seeds))[b]).items():
                getattr(traffic, what)[b, world.names.index(name)] = float(value)
    if positions:
        traffic.observe()
    engine = make_engine(options.engine, engine_setting(options, objective, scenario.name, horizon, spec, seeds))
    try:
        streams = draw_run_noise(worlds, [np.random.default_rng(s) for s in seeds], options.noise,
                                 int(round(horizon / objective.dt)))
        engine.start(traffic, worlds[0].names)
        results = _run(scenario, objective, spec, worlds, streams, options, engine, horizon, False, cache_dir,
                       observer)
    finally:
        engine.close()
    for result, seed in zip(results, seeds):
        result.summary["seed"] = int(seed)
    return results


def engine_setting(options: RunOptions, objective, name: str, horizon: float, spec,
                   seeds: list[int] | None = None) -> EngineSetting:
    """What a scenario's engine is made from (:func:`cbfgen.sim.engine.make_engine`)."""
    return EngineSetting(name, objective.dt, horizon, tuple(int(s) for s in (seeds or [options.seed])),
                         lane_change=options.lane_change, sumo_api=options.sumo_api, limits=objective.limits,
                         targets=dict(spec.targets), incentive=spec.incentive)


def _run(scenario: Scenario, objective, spec, worlds: list[World], streams, options: RunOptions, engine: Engine,
         horizon: float, progress, cache_dir, observer=None) -> list[SimulationResult]:
    steps = int(round(horizon / objective.dt))
    noise_background = options.noise is not None and options.noise.background
    run = BatchRun(scenario, objective, worlds, streams, noise_background, options.influence, options.baseline,
                   options.generated, options.qp, steps, engine, spec, cache_dir, observer=observer,
                   precision=options.precision or getattr(scenario, "precision", "double"))
    run.start()
    show = sys.stderr.isatty() if progress is None else progress
    bar = progress_bar(steps, show, scenario.name)
    started = time.perf_counter()
    # A state that overflows is reported with its step and car, not a warning.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(steps):
            run.step(k)
            bar.update(1)
    bar.close()
    wall = (time.perf_counter() - started) / len(worlds)
    psi_exprs = _psi_with_defaults(objective)
    return [_result(scenario, options, objective, engine, spec, horizon, steps, run, b, wall, psi_exprs)
            for b in range(len(worlds))]


def _result(scenario, options, objective, engine, spec, horizon, steps, run, b: int, wall: float,
            psi_exprs: list) -> SimulationResult:
    dt = objective.dt
    log, policy, controller, world = run.logs[b], run.policy, run.controllers[b], run.worlds[b]
    result = SimulationResult(
        name=scenario.name, t=np.arange(steps + 1) * dt, names=world.names,
        kinds=[c.kind.value for c in objective.cars], p=log.p, v=log.v, a=log.a, lane=log.lane,
        psi=log.psi, constraint_names=[c.name for c in objective.constraints], mode=log.mode, f=log.f,
        lane_changes=log.events, psi_exprs=psi_exprs, targets=dict(spec.targets),
        ell=objective.ell, u=log.u, files=engine.files(b),
    )
    met_at, objective_met_at = log.met_at, log.objective_met_at
    handed_over_at = None if np.isnan(policy.handed_over_at[b]) else float(policy.handed_over_at[b])
    batched_c = options.qp == "c" and run.B > 1  # control_batch reports no slack
    result.summary = {
        "scenario": scenario.name,
        "objective_met": objective_met_at is not None,
        "met_at_s": None if met_at is None else round(met_at, 6),
        "objective_met_at_s": None if objective_met_at is None else round(objective_met_at, 6),
        "handed_over_at_s": None if handed_over_at is None else round(handed_over_at, 6),
        "lane_changes": [{"car": e.car, "t": round(e.t, 6), "from": e.from_lane, "to": e.to_lane} for e in log.events],
        "collisions": log.collisions,
        "collision_events": log.collision_events,
        "infeasible_steps": int(policy.infeasible[b]),
        "fallback_steps": int(policy.fallbacks[b]),
        "max_slack": None if batched_c else float(policy.max_slack[b]),
        "steps": steps,
        "dt": dt,
        "horizon_s": horizon,
        "influence": options.influence,
        "baseline": None if options.influence else options.baseline,
        "noise": options.noise is not None,
        "seed": options.seed,
        "generated": options.generated,
        "qp": options.qp,
        "precision": run.precision,  # of the robots' controller; the world and ψ are double
        "compiled_topologies": controller.compiles,
        "human_parameters": _true_parameters(objective, world),
        "wall_s": round(wall, 3),
        "controller_s": round(float(run.controller_s[b]), 4),  # A, b and the QP, every step
        "engine_s": round(run.engine_s / run.B, 4),  # phase 2: the built-in integrator, or SUMO through its API
        "trials_in_batch": run.B,
        **engine.info(b),
    }
    return result


def _true_parameters(objective, world: World) -> dict[str, dict[str, float]]:
    """The parameters every human drove with (drawn under ``--noise``, else the declared ones):
    IDM's five from the core, a user model's from its θ (the controller kept the declared ones)."""
    humans = {}
    for i, car in enumerate(objective.cars):  # the world's cars are the objective's, in order
        if car.kind is not Kind.HUMAN:
            continue
        if isinstance(car.model, IDM):
            humans[car.name] = {k: float(world.params[k][i]) for k in IDM_PARAMS}
        else:
            humans[car.name] = {base: float(world.model_theta.get(f"{base}_{car.name}", default))
                                for base, default in car.model.parameter_defaults().items()}
    return humans


def _psi_with_defaults(objective) -> list:
    defaults = {real_symbol(p.name): p.default for p in objective.params}
    return [c.psi.xreplace(defaults) for c in objective.constraints]
