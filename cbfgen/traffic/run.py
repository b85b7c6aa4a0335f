"""One ``cbfgen traffic`` run on the built-in engine: the drawn cars on a ring, DESIGN §2's tick.

Each step is three calls into the simulator core plus the robots' controller:
:meth:`Traffic.tick_decide` (the humans' IDM in the run's form, the robots' IDM, the humans'
lane-change decisions with the incentive), the robots' controls (:mod:`.control`: the role
objectives' batched QP wherever they match, IDM elsewhere), then :meth:`Traffic.tick_step`
(compose with the humans' acceleration noise, apply the lane changes, move, wrap, observe).
Statistics are numpy reductions over (N,) arrays per step; the trajectory is kept every
``record_every_s``. Nothing loops over cars in Python.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from cbfgen.model import CAR_LENGTH_M, HUMAN_PARAMS
from cbfgen.sim.config import NoiseConfig
from cbfgen.sim.core import HUMAN, IDM_FORM_CODES, IDM_NONE, ROBOT, Traffic
from cbfgen.sim.run import SimulationError, _progress
from cbfgen.traffic.control import IdmRobots, RoleRobots
from cbfgen.traffic.draws import TrafficDraw, TrafficSpec, draw_traffic
from cbfgen.traffic.log import PSI_EVERY_S, RunLog, TrafficResult

__all__ = ["TrafficResult", "run_traffic", "AccelerationNoise", "PSI_EVERY_S", "prepare_run", "PreparedRun"]


class AccelerationNoise:
    """DESIGN §7's N(0, σ) on the humans' accelerations, drawn (steps, N) wide in blocks from
    ``rng`` whatever the kinds (so runs at different robot shares share the draws), the humans'
    columns kept; :meth:`address` is what :meth:`Traffic.tick_step` takes."""

    BLOCK = 1024

    def __init__(self, rng: np.random.Generator, sd: float, cars: int, humans: np.ndarray, steps: int):
        self.rng, self.sd, self.cars, self.humans, self.steps = rng, sd, cars, humans, steps
        self._first, self._block = 0, np.empty((0, humans.size))

    def row(self, k: int) -> np.ndarray:
        """The humans' noise of step k, (H,) (steps asked for in order)."""
        if k - self._first >= len(self._block):
            size = min(self.BLOCK, self.steps - k)
            self._block = np.ascontiguousarray(self.rng.normal(0.0, self.sd, (size, self.cars))[:, self.humans])
            self._first = k
        return self._block[k - self._first]

    def address(self, k: int) -> int:
        return self.row(k).ctypes.data


def _traffic(spec: TrafficSpec, draw) -> Traffic:
    n = spec.cars
    params = {k: draw.true[k][None, :] for k in HUMAN_PARAMS}
    params["idm"] = np.where(draw.kind == HUMAN, IDM_FORM_CODES[spec.idm_form], IDM_NONE)[None, :]
    return Traffic(draw.kind[None, :], draw.lane[None, :], draw.p[None, :], draw.v[None, :], spec.lanes,
                   CAR_LENGTH_M, spec.dt, params, incentive=True, ring=spec.ring_m)


@dataclass
class PreparedRun:
    """What both engines' loops start from: the draws, the core's arrays of them (the built-in
    engine steps them; with SUMO they mirror SUMO's state for the controller), the robots' and
    humans' indices, the objectives at the run's Δt, the robots' controller and the humans'
    acceleration noise (None without ``--noise``)."""

    draw: TrafficDraw
    traffic: Traffic
    robots: np.ndarray
    humans: np.ndarray
    objectives: list
    controller: IdmRobots
    noise: AccelerationNoise | None


def prepare_run(spec: TrafficSpec, objectives=(), cache_dir=None) -> PreparedRun:
    """The draws of ``spec``, the core, the controller (the shapes compiled now) and the noise."""
    draw = draw_traffic(spec)
    traffic = _traffic(spec, draw)
    dt, kind = spec.dt, draw.kind
    robots, humans = np.flatnonzero(kind == ROBOT), np.flatnonzero(kind == HUMAN)
    objectives = [sc if abs(sc.dt - dt) <= 1e-12 * dt else sc.variant(dt=dt) for sc in objectives]
    if objectives and robots.size:
        nominal = {k: v[None, :] for k, v in draw.nominal.items()}
        controller = RoleRobots(traffic, robots, draw.robot_v0[None, :], objectives, nominal, spec.ring_m,
                                spec.idm_form, cache_dir=cache_dir)
    else:
        controller = IdmRobots(traffic, robots, draw.robot_v0[None, :], spec.idm_form)
    noise = AccelerationNoise(np.random.default_rng([spec.seed, 1]), NoiseConfig().accel, spec.cars, humans,
                              spec.steps) if spec.noise else None
    return PreparedRun(draw, traffic, robots, humans, objectives, controller, noise)


def run_traffic(spec: TrafficSpec, objectives=(), cache_dir=None, progress=None) -> TrafficResult:
    """Run ``spec`` on the built-in engine with the role objectives ``objectives``
    (RoleScenario, priority order; none: IDM robots).

    Raises
    ------
    ObjectiveError
        For options that cannot make a traffic (one line).
    SimulationError
        When a car's state becomes NaN or infinite.
    """
    run = prepare_run(spec, objectives, cache_dir)
    traffic, robots, humans, controller, noise = run.traffic, run.robots, run.humans, run.controller, run.noise
    n, steps, dt = spec.cars, spec.steps, spec.dt
    u = np.zeros((1, robots.size))
    log = {name: np.zeros((2, 1, n)) for name in ("p", "v", "a", "lane", "f")}  # rows 0 and 1 reused
    traffic.bind_run(robots, humans, np.zeros((1, 3 * n)), u, log)
    record = RunLog(spec, run.objectives, traffic, robots, humans)
    bar = _progress(steps, sys.stderr.isatty() if progress is None else progress, "traffic")
    started = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(steps):
            t = k * dt
            decided = traffic.tick_decide(t, True)
            U, info = controller.controls(traffic, k)
            np.copyto(u, U)
            record.before(k, traffic, controller, info)
            changes, bad, _, events, _ = traffic.tick_step(0, None if noise is None else noise.address(k),
                                                           t + dt, decided)
            if bad:
                raise SimulationError(f"step {k + 1} (t = {t + dt:.2f} s): a car's state is NaN or infinite")
            record.after(t + dt, traffic, changes, events)
            bar.update(1)
    wall = time.perf_counter() - started
    bar.close()
    return record.finish(traffic, run.draw.kind, wall, controller, run.objectives, {"engine": "builtin"})
