"""One ``cbfgen traffic`` run: the drawn cars on a ring, docs/design.md §2's tick, on any engine.

The run is the one tick (:class:`cbfgen.sim.tick.Tick`) over the drawn cars' core: phase 1 is the
core's decide (the humans' IDM in the run's form, the robots' IDM, and with the built-in engine
the humans' lane-change decisions with the incentive) and the robots' controls (:mod:`.control`:
the role objectives' batched QP wherever they match, IDM elsewhere), phase 2 the engine's step:
the core's own (compose with the humans' acceleration noise, apply the lane changes, move, wrap,
observe), or SUMO's (:class:`cbfgen.engines.sumo_ring.SumoRing`: SUMO's IDM and LC2013 humans on a
ring network, the robots given the same controls). The run's records (:mod:`.log`) read the
core's arrays every step, so the core's own log keeps only the latest step
(:class:`cbfgen.sim.tick.LatestStep`). Statistics are numpy reductions over (N,) arrays per step;
the trajectory is kept every ``record_every_s``. Nothing loops over cars in Python.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from cbfgen.engines.external import stop_not_reverse
from cbfgen.errors import ObjectiveError
from cbfgen.model import CAR_LENGTH_M, HUMAN_PARAMS, IDM
from cbfgen.model.stability import string_stability
from cbfgen.output.progress import progress_bar
from cbfgen.sim.controllers import FollowerStopper, PISaturation
from cbfgen.sim.core import HUMAN, IDM_FORM_CODES, IDM_NONE, ROBOT, Traffic
from cbfgen.sim.engine import Engine, EngineSetting, make_engine
from cbfgen.sim.noise import NoiseBlocks, NoiseStream
from cbfgen.sim.tick import LatestStep, SimulationError, Tick
from cbfgen.traffic.control import ControlInfo, IdmRobots, RoleRobots
from cbfgen.traffic.draws import TrafficDraw, TrafficSpec, draw_traffic
from cbfgen.traffic.log import PSI_EVERY_S, RunLog, TrafficResult
from cbfgen.traffic.ring import Perturbation, controller_name, parse_perturbation

__all__ = ["TrafficResult", "run_traffic", "run_traffic_sumo", "check_engine", "check_sumo_spec", "PSI_EVERY_S",
           "prepare_run", "PreparedRun", "acceleration_noise", "car_names", "traffic_engine", "ring_model",
           "ring_string_stability", "robot_controller", "ring_summary"]


def car_names(n: int) -> list[str]:
    """The cars' names (in SUMO's files and messages): c0, c1, …"""
    return [f"c{i}" for i in range(n)]


def acceleration_noise(spec: TrafficSpec, humans: np.ndarray) -> NoiseBlocks | None:
    """docs/design.md §7's N(0, σ) on the humans' accelerations (σ: ``--accel-noise``, or 0.2 with
    ``--noise``), from its own generator seeded (seed, 1), drawn for every car whatever its kind
    (so runs at different robot shares share the draws), the humans' columns kept; None without
    noise."""
    sd = spec.accel_sd  # --accel-noise, or docs/design.md §7's 0.2 with --noise
    if sd <= 0.0:
        return None
    stream = NoiseStream(np.random.default_rng([spec.seed, 1]), sd, spec.cars, spec.steps, keep=humans)
    return NoiseBlocks([stream], spec.steps)


def _traffic(spec: TrafficSpec, draw) -> Traffic:
    params = {k: draw.true[k][None, :] for k in HUMAN_PARAMS}
    params["idm"] = np.where(draw.kind == HUMAN, IDM_FORM_CODES[spec.idm_form], IDM_NONE)[None, :]
    return Traffic(draw.kind[None, :], draw.lane[None, :], draw.p[None, :], draw.v[None, :], spec.lanes,
                   CAR_LENGTH_M, spec.dt, params, incentive=True, ring=spec.ring_m)


def traffic_engine(spec: TrafficSpec, engine: str = "builtin", api: str = "auto") -> Engine:
    """The engine ``engine`` for the ring of ``spec`` (its one-line checks: ``--idm paper`` with
    SUMO, SUMO not installed), made before anything is drawn, compiled or written."""
    setting = EngineSetting(f"traffic ({spec.cars} cars, {spec.lanes} lanes, {spec.ring_m:g} m ring)", spec.dt,
                            spec.horizon_s, (spec.seed,), sumo_api=api, ring_m=spec.ring_m, idm_form=spec.idm_form)
    return make_engine(engine, setting)


def check_engine(spec: TrafficSpec, engine: str = "builtin", api: str = "auto") -> None:
    """One-line errors, before anything runs: options the engine does not take, the engine not
    installed, a perturbed human on an engine whose own model drives the humans."""
    stepper = traffic_engine(spec, engine, api)
    name = stepper.name
    stepper.close()
    perturbation = parse_perturbation(spec.perturb)
    if perturbation is not None and name != "builtin" and draw_traffic(spec).kind[perturbation.car] == HUMAN:
        raise ObjectiveError(f"--perturb of a human needs --engine builtin ({name}'s own model drives its "
                             "humans); perturb a robot instead")


def check_sumo_spec(spec: TrafficSpec) -> None:
    """:func:`check_engine` of ``--engine sumo``."""
    check_engine(spec, "sumo")


def ring_model(spec: TrafficSpec, draw: TrafficDraw) -> IDM:
    """The humans' model of the ring's uniform flow: ``--humans``' set, or (by default, where the
    desired speeds differ) the normal set at the humans' mean nominal desired speed."""
    if spec.humans is not None:
        return spec.human_model
    humans = draw.kind == HUMAN
    v0 = float(draw.nominal["v0"][humans].mean()) if humans.any() else IDM.normal().v0
    return IDM.normal(v0=v0, form=spec.idm_form)


def ring_string_stability(spec: TrafficSpec, draw: TrafficDraw) -> dict:
    """:func:`cbfgen.model.stability.string_stability` of the ring's uniform flow: the humans'
    model (:func:`ring_model`) at the fullest lane's cars on the ring's length, with ``model``
    (its parameters) and ``cars_per_lane``; ``{"error": …}`` where the flow has no equilibrium."""
    model = ring_model(spec, draw)
    per_lane = -(-spec.cars // spec.lanes)
    try:
        result = string_stability(model, cars=per_lane, ring_length=spec.ring_m, ell=CAR_LENGTH_M)
    except ObjectiveError as exc:
        return {"error": str(exc)}
    out = {k: (v if isinstance(v, bool) else round(float(v), 6)) for k, v in result.items()}
    return {**out, "cars_per_lane": per_lane, "model": {**model.parameter_defaults(), "delta": model.delta,
                                                         "form": model.form}}


def robot_controller(spec: TrafficSpec, draw: TrafficDraw, robots: int):
    """The robots' nominal controller of ``spec`` (None: IDM): :class:`FollowerStopper` at
    ``fs_speed`` (default: the ring's uniform equilibrium speed, :func:`ring_string_stability`),
    :class:`PISaturation`, or the user's callable."""
    c = spec.robot_controller
    if callable(c):
        return c
    if c == "followerstopper":
        U = spec.fs_speed
        if U is None:
            U = ring_string_stability(spec, draw).get("equilibrium_speed")
            if not U:
                raise ObjectiveError("--robot-controller followerstopper: the ring has no uniform equilibrium "
                                     "speed to drive at; give --fs-speed")
        return FollowerStopper(U, spec.dt)
    if c == "pi-saturation":
        return PISaturation(robots, spec.dt)
    return None


class _Perturbation:
    """The ``humans`` hook of the tick: during ``--perturb``'s window its human's f is −DECEL (its
    acceleration noise is still added). A perturbed robot is :class:`_Robots`' to brake."""

    def __init__(self, traffic: Traffic, perturbation: Perturbation):
        self.traffic, self.p = traffic, perturbation

    def __call__(self, k: int, t: float) -> None:
        if self.p.active(t):
            self.traffic.f[0, self.p.car] = -self.p.decel


@dataclass
class PreparedRun:
    """What a run starts from: the draws, the core's arrays of them (the engine steps them, or
    with SUMO they mirror SUMO's state for the controller), the robots' and humans' indices, the
    objectives at the run's Δt, the robots' controller and the humans' acceleration noise (None
    without ``--noise``)."""

    draw: TrafficDraw
    traffic: Traffic
    robots: np.ndarray
    humans: np.ndarray
    objectives: list
    controller: IdmRobots
    noise: NoiseBlocks | None


def prepare_run(spec: TrafficSpec, objectives=(), cache_dir=None, params=None) -> PreparedRun:
    """The draws of ``spec``, the core, the controller (the shapes compiled now) and the noise;
    ``params``: per objective, θ values by name (default: the files')."""
    draw = draw_traffic(spec)
    traffic = _traffic(spec, draw)
    dt, kind = spec.dt, draw.kind
    robots, humans = np.flatnonzero(kind == ROBOT), np.flatnonzero(kind == HUMAN)
    objectives = [sc if abs(sc.dt - dt) <= 1e-12 * dt else sc.variant(dt=dt) for sc in objectives]
    nominal_controller = robot_controller(spec, draw, robots.size)
    common = {"idm": spec.human_model, "controller": nominal_controller, "engage_step": spec.warmup_steps}
    if objectives and robots.size:
        nominal = {k: v[None, :] for k, v in draw.nominal.items()}
        controller = RoleRobots(traffic, robots, draw.robot_v0[None, :], objectives, nominal, spec.ring_m,
                                spec.idm_form, cache_dir=cache_dir, params=params, **common)
    else:
        controller = IdmRobots(traffic, robots, draw.robot_v0[None, :], spec.idm_form, **common)
    return PreparedRun(draw, traffic, robots, humans, objectives, controller, acceleration_noise(spec, humans))


class _Robots:
    """Phase 1 for the robots of a traffic run (:class:`cbfgen.sim.tick.Robots`): the controller's
    u into the core's buffer, then the step's records (its controls are known, the state is at t)
    and the probe."""

    def __init__(self, run: PreparedRun, u: np.ndarray, record: RunLog, engine: Engine, probe=None,
                 perturbation: Perturbation | None = None):
        self.run, self.u, self.record, self.engine, self.probe = run, u, record, engine, probe
        self.perturbation, self._slot = None, None
        if perturbation is not None and run.draw.kind[perturbation.car] == ROBOT:
            self.perturbation, self._slot = perturbation, int(np.flatnonzero(run.robots == perturbation.car)[0])

    def decide(self, k: int, t: float) -> None:
        run = self.run
        U, info = run.controller.controls(run.traffic, k)
        np.copyto(self.u, U)
        if self.perturbation is not None and self.perturbation.active(t):
            self.u[0, self._slot] = -self.perturbation.decel
        self.record.before(k, run.traffic, run.controller, info)
        if self.probe is not None:
            self._probe(k, U, info)

    def _probe(self, k: int, U: np.ndarray, info: ControlInfo) -> None:
        run = self.run
        acc = stop_not_reverse(run.traffic.v[0, run.robots], U[0], run.traffic.dt)  # what the robots are given
        self.probe(k, run, acc, info, getattr(self.engine, "traci", None))


def run_traffic(spec: TrafficSpec, objectives=(), cache_dir=None, progress=None, engine: str = "builtin",
                api: str = "auto", probe=None, params=None) -> TrafficResult:
    """Run ``spec`` with the role objectives ``objectives`` (RoleScenario, priority order; none:
    IDM robots) on ``engine`` ("builtin", "sumo", or a registered engine).

    Parameters
    ----------
    api : {"auto", "libsumo", "traci"}
        With SUMO: how to talk to it.
    probe : callable, optional
        Called as ``probe(k, run, robot_acc, info, sumo)`` once step k's robot accelerations
        are known, before the world steps (``run.traffic`` at t = k Δt; ``run``: the
        :class:`PreparedRun`; ``robot_acc``: the robots' u, stopping rather than reversing;
        ``sumo``: SUMO's API, SUMO open, or None on an engine without one), for tests that look
        inside a run.
    params : sequence of mapping, optional
        Per objective, θ values by name that replace the file's defaults (``[{"a_min": -1.5}]``).

    Raises
    ------
    ObjectiveError
        For options that cannot make a traffic (one line), and :class:`SumoError` (one line) when
        SUMO is not installed or cannot run the ring.
    SimulationError
        When a car's state becomes NaN or infinite.
    """
    spec.validate()
    perturbation = parse_perturbation(spec.perturb)
    stepper = traffic_engine(spec, engine, api)  # its checks, before anything is compiled
    try:
        run = prepare_run(spec, objectives, cache_dir, params)
        traffic, robots, humans, controller = run.traffic, run.robots, run.humans, run.controller
        human_hook = None
        if perturbation is not None and run.draw.kind[perturbation.car] == HUMAN:
            if stepper.name != "builtin":
                raise ObjectiveError(f"--perturb of a human needs --engine builtin ({stepper.name}'s own model "
                                     "drives its humans); perturb a robot instead")
            human_hook = _Perturbation(traffic, perturbation)
        stepper.start(traffic, car_names(spec.cars))
        # pairs touching at the start count when a step finds them touching, as every new pair
        traffic.observe()
        traffic.n_new[:] = 0
        n, steps, dt, rows = spec.cars, spec.steps, spec.dt, LatestStep()
        u = np.zeros((1, robots.size))
        log = {name: np.zeros((rows.rows(steps), 1, n)) for name in ("p", "v", "a", "lane", "f")}
        traffic.bind_run(robots, humans, np.zeros((1, 3 * n)), u, log)
        record = RunLog(spec, run.objectives, traffic, robots, humans)
        tick = Tick(traffic, stepper, _Robots(run, u, record, stepper, probe, perturbation), rows, run.noise,
                    humans=human_hook)
        label = "traffic" if stepper.name == "builtin" else f"traffic ({stepper.name})"
        bar = progress_bar(steps, sys.stderr.isatty() if progress is None else progress, label)
        started = time.perf_counter()
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for k in range(steps):
                out = tick.step(k)
                t_next = k * dt + dt
                if out.non_finite:
                    raise SimulationError(f"step {k + 1} (t = {t_next:.2f} s): a car's state is NaN or infinite")
                record.after(t_next, traffic, out.lane_changes, out.touching)
                bar.update(1)
        wall = time.perf_counter() - started
        bar.close()
        result = record.finish(traffic, run.draw.kind, wall, controller, run.objectives, stepper.info(0))
        result.summary.update(ring_summary(spec, run.draw, perturbation))
        result.files = stepper.files(0)
        return result
    finally:
        stepper.close()


def ring_summary(spec: TrafficSpec, draw: TrafficDraw, perturbation: Perturbation | None) -> dict:
    """The wave ring's entries of ``summary.json``: the options as run and the string stability."""
    return {"humans_set": spec.humans, "start": spec.start,
            "start_speed": (0.0 if spec.start_speed is None else spec.start_speed) if spec.start == "uniform" else None,
            "accel_noise": spec.accel_sd, "warmup_s": spec.warmup_s,
            "robot_controller": controller_name(spec.robot_controller),
            "fs_speed": spec.fs_speed,
            "perturb": None if perturbation is None else dict(perturbation.__dict__),
            "string_stability": ring_string_stability(spec, draw)}


def run_traffic_sumo(spec: TrafficSpec, objectives=(), cache_dir=None, progress=None, api: str = "auto",
                     probe=None) -> TrafficResult:
    """:func:`run_traffic` on SUMO (``--engine sumo``)."""
    return run_traffic(spec, objectives, cache_dir, progress, engine="sumo", api=api, probe=probe)
