"""One ``cbfgen traffic`` run, or a lockstep batch of its seeds: the drawn cars on a ring,
docs/design.md §2's tick, on any engine.

A batch (:func:`run_traffic_batch`) runs B specs that differ only in their seed as B trials of one
core: one tick a step for all of them (the core's decide and step, the robots' controllers
vectorised over every trial's robots, one wave-metric call), each trial with its own draws,
noise stream and records. Trials are independent: a trial's numbers are those of its seed run
alone (:func:`run_traffic` is a batch of one), but for the wall time and the role matcher's
re-match count, which a batch shares.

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
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from cbfgen.engines.external import stop_not_reverse
from cbfgen.errors import ObjectiveError
from cbfgen.model import CAR_LENGTH_M, HUMAN_PARAMS, IDM
from cbfgen.model.stability import string_stability
from cbfgen.output.memory import physical_memory, size_text, too_big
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

__all__ = ["TrafficResult", "run_traffic", "run_traffic_batch", "run_traffic_sumo", "prepare_batch",
           "check_engine", "check_sumo_spec", "PSI_EVERY_S",
           "prepare_run", "PreparedRun", "acceleration_noise", "car_names", "traffic_engine", "ring_model",
           "ring_string_stability", "robot_controller", "ring_summary"]


def car_names(n: int) -> list[str]:
    """The cars' names (in SUMO's files and messages): c0, c1, …"""
    return [f"c{i}" for i in range(n)]


def acceleration_noise(specs: Sequence[TrafficSpec]) -> NoiseBlocks | None:
    """docs/design.md §7's N(0, σ) on the humans' accelerations (σ: ``--accel-noise``, or 0.2 with
    ``--noise``) of each trial of ``specs``: (B, N) a step, trial b's from its own generator seeded
    (seed, 1), drawn for every car whatever its kind (so runs at different robot shares share the
    draws; the core adds none to a robot); None without noise."""
    spec = specs[0]
    sd = spec.accel_sd  # --accel-noise, or docs/design.md §7's 0.2 with --noise
    if sd <= 0.0:
        return None
    streams = [NoiseStream(np.random.default_rng([s.seed, 1]), sd, s.cars, s.steps) for s in specs]
    return NoiseBlocks(streams, spec.steps)


def _traffic(spec: TrafficSpec, draws: Sequence[TrafficDraw]) -> Traffic:
    """The core of the trials ``draws`` (one per seed of ``spec``'s ring)."""
    kinds = np.stack([d.kind for d in draws])
    params = {k: np.stack([d.true[k] for d in draws]) for k in HUMAN_PARAMS}
    params["idm"] = np.where(kinds == HUMAN, IDM_FORM_CODES[spec.idm_form], IDM_NONE)
    return Traffic(kinds, np.stack([d.lane for d in draws]), np.stack([d.p for d in draws]),
                   np.stack([d.v for d in draws]), spec.lanes, CAR_LENGTH_M, spec.dt, params, incentive=True,
                   ring=spec.ring_m)


def traffic_engine(spec: TrafficSpec, engine: str = "builtin", api: str = "auto",
                   seeds: Sequence[int] | None = None) -> Engine:
    """The engine ``engine`` for the ring of ``spec`` (its one-line checks: ``--idm paper`` with
    SUMO, SUMO not installed), made before anything is drawn, compiled or written; ``seeds``: a
    batch's trials (default ``spec``'s seed alone)."""
    seeds = (spec.seed,) if seeds is None else tuple(int(s) for s in seeds)
    setting = EngineSetting(f"traffic ({spec.cars} cars, {spec.lanes} lanes, {spec.ring_m:g} m ring)", spec.dt,
                            spec.horizon_s, seeds, sumo_api=api, ring_m=spec.ring_m, idm_form=spec.idm_form)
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


def robot_controller(spec: TrafficSpec, draws: Sequence[TrafficDraw], robots: int):
    """The robots' nominal controller of ``spec`` (None: IDM) for the trials ``draws``, ``robots``
    robots each (the controller is given every trial's robots, trial by trial):
    :class:`FollowerStopper` at ``fs_speed`` (default: each trial's ring's uniform equilibrium
    speed, :func:`ring_string_stability`), :class:`PISaturation`, or the user's callable."""
    c = spec.robot_controller
    if callable(c):
        return c
    if c == "followerstopper":
        U = spec.fs_speed
        if U is None:
            speeds = [ring_string_stability(spec, draw).get("equilibrium_speed") for draw in draws]
            if not all(speeds):
                raise ObjectiveError("--robot-controller followerstopper: the ring has no uniform equilibrium "
                                     "speed to drive at; give --fs-speed")
            U = np.repeat(speeds, robots)
        return FollowerStopper(U, spec.dt)
    if c == "pi-saturation":
        return PISaturation(len(draws) * robots, spec.dt)
    return None


class _Perturbation:
    """The ``humans`` hook of the tick: during ``--perturb``'s window its human's f is −DECEL (its
    acceleration noise is still added), in the trials where the car is a human. A perturbed robot
    is :class:`_Robots`' to brake."""

    def __init__(self, traffic: Traffic, perturbation: Perturbation):
        self.traffic, self.p = traffic, perturbation
        self.trials = np.flatnonzero(traffic.kind[:, perturbation.car] == HUMAN)

    def __call__(self, k: int, t: float) -> None:
        if self.p.active(t):
            self.traffic.f[self.trials, self.p.car] = -self.p.decel


@dataclass
class PreparedRun:
    """What a run (B trials in lockstep, B = 1 for one run) starts from: each trial's draws, the
    core's arrays of them (the engine steps them, or with SUMO they mirror SUMO's state for the
    controller), each trial's robots' and humans' indices ((B, R), (B, H)), the objectives at the
    run's Δt, the robots' controller and the humans' acceleration noise (None without noise)."""

    draws: list
    traffic: Traffic
    robots: np.ndarray
    humans: np.ndarray
    objectives: list
    controller: IdmRobots
    noise: NoiseBlocks | None

    @property
    def draw(self) -> TrafficDraw:
        """The first trial's draws (a run's only one)."""
        return self.draws[0]


def prepare_run(spec: TrafficSpec, objectives=(), cache_dir=None, params=None) -> PreparedRun:
    """:func:`prepare_batch` of ``spec`` alone."""
    return prepare_batch([spec], objectives, cache_dir, params)


def prepare_batch(specs: Sequence[TrafficSpec], objectives=(), cache_dir=None, params=None) -> PreparedRun:
    """The draws of each of ``specs`` (equal but for the seed), the core of them all, the
    controller (the shapes compiled now) and the noise; ``params``: per objective, θ values by
    name (default: the files')."""
    spec = specs[0]
    draws = [draw_traffic(s) for s in specs]
    traffic = _traffic(spec, draws)
    dt, kinds = spec.dt, traffic.kind
    B = len(draws)
    # every trial has round(share × cars) robots, in slots of its own
    robots = np.flatnonzero(kinds == ROBOT).reshape(B, -1) % spec.cars
    humans = np.flatnonzero(kinds == HUMAN).reshape(B, -1) % spec.cars
    objectives = [sc if abs(sc.dt - dt) <= 1e-12 * dt else sc.variant(dt=dt) for sc in objectives]
    nominal_controller = robot_controller(spec, draws, robots.shape[1])
    common = {"idm": spec.human_model, "controller": nominal_controller, "engage_step": spec.warmup_steps}
    v0 = np.stack([d.robot_v0 for d in draws])
    if objectives and robots.size:
        nominal = {k: np.stack([d.nominal[k] for d in draws]) for k in draws[0].nominal}
        controller = RoleRobots(traffic, robots, v0, objectives, nominal, spec.ring_m, spec.idm_form,
                                cache_dir=cache_dir, params=params, **common)
    else:
        controller = IdmRobots(traffic, robots, v0, spec.idm_form, **common)
    return PreparedRun(draws, traffic, robots, humans, objectives, controller, acceleration_noise(specs))


class _Robots:
    """Phase 1 for the robots of a traffic run (:class:`cbfgen.sim.tick.Robots`): the controller's
    u into the core's buffer, then the step's records (its controls are known, the state is at t)
    and the probe."""

    def __init__(self, run: PreparedRun, u: np.ndarray, record: RunLog, engine: Engine, probe=None,
                 perturbation: Perturbation | None = None):
        self.run, self.u, self.record, self.engine, self.probe = run, u, record, engine, probe
        self._flat = run.controller.flat  # the robots' entries of u (B, N), trial by trial
        self.perturbation, self._braking = None, None
        if perturbation is not None:
            braking = np.flatnonzero(run.traffic.kind[:, perturbation.car] == ROBOT)  # the trials where it is a robot
            if braking.size:
                self.perturbation, self._braking = perturbation, braking

    def decide(self, k: int, t: float) -> None:
        run = self.run
        U, info = run.controller.controls(run.traffic, k)
        self.u.ravel()[self._flat] = U.ravel()
        if self.perturbation is not None and self.perturbation.active(t):
            self.u[self._braking, self.perturbation.car] = -self.perturbation.decel
        self.record.before(k, run.traffic, run.controller, info)
        if self.probe is not None:
            self._probe(k, info)

    def _probe(self, k: int, info: ControlInfo) -> None:
        run = self.run
        robots = run.robots[0]
        # what the robots are given (a perturbed robot's braking included)
        acc = stop_not_reverse(run.traffic.v[0, robots], self.u[0, robots], run.traffic.dt)
        self.probe(k, run, acc, info, getattr(self.engine, "traci", None))


def run_traffic(spec: TrafficSpec, objectives=(), cache_dir=None, progress=None, engine: str = "builtin",
                api: str = "auto", probe=None, params=None) -> TrafficResult:
    """Run ``spec`` with the role objectives ``objectives`` (RoleScenario, priority order; none:
    the robots' nominal controller) on ``engine`` ("builtin", "sumo", or a registered engine): a
    :func:`run_traffic_batch` of one.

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
    return run_traffic_batch([spec], objectives, cache_dir, progress, engine, api, probe, params)[0]


def _check_batch(specs: Sequence[TrafficSpec]) -> None:
    """A lockstep batch: at least one spec, each valid, all equal but for the seed, and the
    records of them all within this machine's memory (one line each)."""
    if not specs:
        raise ObjectiveError("a traffic batch needs at least one spec")
    for spec in specs:
        spec.validate()
    first = {k: v for k, v in asdict(specs[0]).items() if k != "seed"}
    for spec in specs[1:]:
        other = {k: v for k, v in asdict(spec).items() if k != "seed"}
        if other != first:
            differ = sorted(k for k in first if first[k] != other[k])
            raise ObjectiveError(f"a traffic batch runs one ring over several seeds: its specs differ in "
                                 f"{', '.join(differ)} as well; run those separately")
    need = sum(spec.bytes_needed() for spec in specs)
    if len(specs) > 1 and too_big(need):
        raise ObjectiveError(f"a batch of {len(specs)} seeds would need {size_text(need)}, more than this machine's "
                             f"{size_text(physical_memory())}; run fewer seeds at a time")


def run_traffic_batch(specs: Sequence[TrafficSpec], objectives=(), cache_dir=None, progress=None,
                      engine: str = "builtin", api: str = "auto", probe=None, params=None) -> list[TrafficResult]:
    """Run the seeds of ``specs`` (equal but for the seed) as one lockstep batch: B trials of one
    core, one tick a step for all (module docstring). Each trial's result is the one
    :func:`run_traffic` gives its spec alone (but ``wall_s``, each trial's share of the batch's
    wall time, and ``instances.rematches``, the batch's). The arguments are :func:`run_traffic`'s;
    ``probe`` only for a batch of one. On SUMO each trial is its own SUMO, stepped in lockstep."""
    specs = list(specs)
    _check_batch(specs)
    if probe is not None and len(specs) > 1:
        raise ValueError("a probe looks inside a run of one trial: run_traffic, not a batch")
    spec = specs[0]
    perturbation = parse_perturbation(spec.perturb)
    stepper = traffic_engine(spec, engine, api, [s.seed for s in specs])  # its checks, before anything is compiled
    try:
        run = prepare_batch(specs, objectives, cache_dir, params)
        traffic, controller, B = run.traffic, run.controller, len(specs)
        human_hook = None
        if perturbation is not None and (traffic.kind[:, perturbation.car] == HUMAN).any():
            if stepper.name != "builtin":
                raise ObjectiveError(f"--perturb of a human needs --engine builtin ({stepper.name}'s own model "
                                     "drives its humans); perturb a robot instead")
            human_hook = _Perturbation(traffic, perturbation)
        stepper.start(traffic, car_names(spec.cars))
        # pairs touching at the start count when a step finds them touching, as every new pair
        traffic.observe()
        traffic.n_new[:] = 0
        n, steps, dt, rows = spec.cars, spec.steps, spec.dt, LatestStep()
        # every car a slot of u and of the noise: each trial's robots are in slots of their own,
        # and the core gives a robot its u and a human its noise by the car's kind
        u = np.zeros((B, n))
        log = {name: np.zeros((rows.rows(steps), B, n)) for name in ("p", "v", "a", "lane", "f")}
        every_car = np.arange(n)
        traffic.bind_run(every_car, every_car, np.zeros((B, 3 * n)), u, log)
        record = RunLog(specs, run.objectives, traffic, run.robots, run.humans)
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
                    raise SimulationError(_non_finite(traffic, specs, k + 1, t_next))
                record.after(t_next, traffic, out.lane_changes, out.touching)
                bar.update(1)
        wall = (time.perf_counter() - started) / B
        bar.close()
        results = record.finish(traffic, traffic.kind, wall, controller, run.objectives,
                                [stepper.info(b) for b in range(B)])
        for b, (result, draw) in enumerate(zip(results, run.draws)):
            result.summary.update(ring_summary(specs[b], draw, perturbation))
            result.files = stepper.files(b)
        return results
    finally:
        stepper.close()


def _non_finite(traffic: Traffic, specs: Sequence[TrafficSpec], step: int, t: float) -> str:
    """The one line of a state that became NaN or infinite (the seed named in a batch)."""
    bad = ~(np.isfinite(traffic.p) & np.isfinite(traffic.v))
    b = int(np.flatnonzero(bad.any(axis=1))[0]) if bad.any() else 0
    seed = f"seed {specs[b].seed}, " if len(specs) > 1 else ""
    return f"{seed}step {step} (t = {t:.2f} s): a car's state is NaN or infinite"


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
