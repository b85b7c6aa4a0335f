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
from dataclasses import dataclass, field

import numpy as np

from ..model import CAR_LENGTH_M
from ..sim.config import NoiseConfig
from ..sim.core import HUMAN, IDM_FORM_CODES, IDM_NONE, ROBOT, Traffic
from ..sim.run import SimulationError, _progress
from .control import IdmRobots, RoleRobots
from .draws import TrafficSpec, draw_traffic

__all__ = ["TrafficResult", "run_traffic", "AccelerationNoise", "PSI_EVERY_S"]

#: ψ of every instance (the violation statistics) is evaluated at this interval: the batched ψ
#: runs in the generated Python module, which would cost more than the rest of a step if it ran
#: every step.
PSI_EVERY_S = 0.5


@dataclass
class TrafficResult:
    """A run's recorded trajectory (every ``record_every_s``) and its summary.

    Attributes
    ----------
    t : (S,) array
    p, v : (S, N) float32 arrays
    lane : (S, N) int8 array
    controlled : (S, N) bool array
        The robots a role objective controlled in the step starting at that sample.
    kind : (N,) int array (the core's ROBOT / HUMAN codes)
    summary : dict
        What ``summary.json`` holds.
    warnings : list of str
    """

    spec: TrafficSpec
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    lane: np.ndarray
    controlled: np.ndarray
    kind: np.ndarray
    summary: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


class AccelerationNoise:
    """DESIGN §7's N(0, σ) on the humans' accelerations, drawn (steps, N) wide in blocks from
    ``rng`` whatever the kinds (so runs at different robot shares share the draws), the humans'
    columns kept; :meth:`address` is what :meth:`Traffic.tick_step` takes."""

    BLOCK = 1024

    def __init__(self, rng: np.random.Generator, sd: float, cars: int, humans: np.ndarray, steps: int):
        self.rng, self.sd, self.cars, self.humans, self.steps = rng, sd, cars, humans, steps
        self._first, self._block = 0, np.empty((0, humans.size))

    def address(self, k: int) -> int:
        if k - self._first >= len(self._block):
            size = min(self.BLOCK, self.steps - k)
            self._block = np.ascontiguousarray(self.rng.normal(0.0, self.sd, (size, self.cars))[:, self.humans])
            self._first = k
        return self._block.ctypes.data + (k - self._first) * self._block.strides[0]


def _traffic(spec: TrafficSpec, draw) -> Traffic:
    n = spec.cars
    params = {k: draw.true[k][None, :] for k in ("v0", "T", "s0", "a_max", "b_max", "delta", "s_min", "dv_th")}
    params["idm"] = np.where(draw.kind == HUMAN, IDM_FORM_CODES[spec.idm_form], IDM_NONE)[None, :]
    return Traffic(draw.kind[None, :], draw.lane[None, :], draw.p[None, :], draw.v[None, :], spec.lanes,
                   CAR_LENGTH_M, spec.dt, params, incentive=True, ring=spec.ring_m)


def run_traffic(spec: TrafficSpec, objectives=(), cache_dir=None, progress=None) -> TrafficResult:
    """Run ``spec`` with the role objectives ``objectives`` (RoleScenario, priority order; none:
    IDM robots).

    Raises
    ------
    ObjectiveError
        For options that cannot make a traffic (one line).
    SimulationError
        When a car's state becomes NaN or infinite.
    """
    draw = draw_traffic(spec)
    traffic = _traffic(spec, draw)
    n, steps, dt = spec.cars, spec.steps, spec.dt
    kind = draw.kind
    robots, humans = np.flatnonzero(kind == ROBOT), np.flatnonzero(kind == HUMAN)
    objectives = [sc if abs(sc.dt - dt) <= 1e-12 * dt else sc.variant(dt=dt) for sc in objectives]
    if objectives and robots.size:
        nominal = {k: v[None, :] for k, v in draw.nominal.items()}
        controller = RoleRobots(traffic, robots, draw.robot_v0[None, :], objectives, nominal, spec.ring_m,
                                spec.idm_form, cache_dir=cache_dir)
    else:
        controller = IdmRobots(traffic, robots, draw.robot_v0[None, :], spec.idm_form)
    u = np.zeros((1, robots.size))
    log = {name: np.zeros((2, 1, n)) for name in ("p", "v", "a", "lane", "f")}  # rows 0 and 1 reused
    traffic.bind_run(robots, humans, np.zeros((1, 3 * n)), u, log)
    noise = AccelerationNoise(np.random.default_rng([spec.seed, 1]), NoiseConfig().accel, n, humans, steps) \
        if spec.noise else None
    every = max(1, int(round(spec.record_every_s / dt)))
    psi_every = max(1, int(round(PSI_EVERY_S / dt)))
    samples = steps // every + 1
    rec = {"p": np.empty((samples, n), np.float32), "v": np.empty((samples, n), np.float32),
           "lane": np.empty((samples, n), np.int8), "controlled": np.zeros((samples, n), bool)}
    stats = _Stats(objectives, humans, steps, samples)
    bar = _progress(steps, sys.stderr.isatty() if progress is None else progress, "traffic")
    started = time.perf_counter()
    # the humans' applied and intended accelerations of the last step, for their jerk
    a_prev, a_now = traffic.a[0, humans], np.empty(humans.size)
    f_prev, f_now = None, np.empty(humans.size)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(steps):
            t = k * dt
            decided = traffic.tick_decide(t, True)
            U, info = controller.controls(traffic, k)
            np.copyto(u, U)
            if k % every == 0:
                r = k // every
                _record(rec, r, traffic, robots, info)
            if k % psi_every == 0 and isinstance(controller, RoleRobots):
                stats.psi(controller.values(traffic))
            np.take(traffic.f[0], humans, out=f_now)
            stats.step(k, info, f_now, f_prev)
            f_prev, f_now = f_now, (np.empty(humans.size) if f_prev is None else f_prev)
            changes, bad, _, events, _ = traffic.tick_step(0, None if noise is None else noise.address(k),
                                                           t + dt, decided)
            if bad:
                raise SimulationError(f"step {k + 1} (t = {t + dt:.2f} s): a car's state is NaN or infinite")
            stats.lane_changes += changes
            if events:
                stats.collided(t + dt, traffic.new_collisions(0))
            np.take(traffic.a[0], humans, out=a_now)
            stats.applied_jerk += float(np.abs(a_now - a_prev).sum())
            a_prev, a_now = a_now, a_prev
            bar.update(1)
    wall = time.perf_counter() - started
    bar.close()
    if steps % every == 0:
        _record(rec, samples - 1, traffic, robots, None)
    else:
        samples -= 1
    rec = {k: v[:samples] for k, v in rec.items()}
    result = TrafficResult(spec, np.arange(samples) * every * dt, rec["p"], rec["v"], rec["lane"],
                           rec["controlled"], kind)
    result.summary = stats.summary(spec, result, wall, robots, humans, controller)
    result.warnings = stats.warnings(objectives, robots)
    return result


def _record(rec: dict, r: int, traffic: Traffic, robots: np.ndarray, info) -> None:
    rec["p"][r], rec["v"][r], rec["lane"][r] = traffic.p[0], traffic.v[0], traffic.lane[0]
    if info is not None and info.mask is not None:
        rec["controlled"][r, robots] = info.mask[0]


class _Stats:
    """The counts and sums a run's summary reports, accumulated per step (numpy, no car loop)."""

    def __init__(self, objectives, humans: np.ndarray, steps: int, samples: int):
        self.names = [sc.name for sc in objectives]
        self.instances = np.zeros(steps, dtype=np.int64)  # matched, all objectives
        self.controlled = 0  # robot-steps whose u was a QP's
        self.per_objective = np.zeros((steps, len(objectives)), dtype=np.int64)
        self.relaxed = self.fallback = self.unevaluable = self.steps_relaxed = 0
        self.lane_changes, self.events = 0, []
        self.applied_jerk = self.intended_jerk = 0.0
        self.humans = humans
        self.violations: dict[str, dict] = {}

    def step(self, k: int, info, f_now: np.ndarray, f_prev) -> None:
        self.controlled += info.controlled
        if info.per_objective:
            self.per_objective[k] = info.per_objective
            self.instances[k] = sum(info.per_objective)
        self.relaxed += info.relaxed
        self.fallback += info.fallback
        self.unevaluable += info.unevaluable
        self.steps_relaxed += info.relaxed > 0
        if f_prev is not None:
            self.intended_jerk += float(np.abs(f_now - f_prev).sum())

    def collided(self, t: float, pairs) -> None:
        self.events.extend((round(t, 6), int(i), int(j)) for i, j in pairs)

    def psi(self, groups) -> None:
        for names, psi in groups:
            for c, name in enumerate(names):
                col = psi[:, c]
                entry = self.violations.setdefault(name, {"samples": 0, "violated": 0, "unevaluable": 0,
                                                          "min_psi": None})
                finite = col[np.isfinite(col)]
                entry["samples"] += int(col.size)
                entry["violated"] += int(np.sum(finite < 0.0))
                entry["unevaluable"] += int(col.size - finite.size)
                if finite.size:
                    low = float(finite.min())
                    entry["min_psi"] = low if entry["min_psi"] is None else min(entry["min_psi"], low)

    def summary(self, spec: TrafficSpec, result: TrafficResult, wall: float, robots, humans, controller) -> dict:
        v = result.v[1:].astype(float) if len(result.v) > 1 else result.v.astype(float)

        def speeds(cols):
            x = v[:, cols]
            return {"mean": _r(x.mean()), "std": _r(x.std())} if x.size else None

        steps, dt, ring = spec.steps, spec.dt, spec.ring_m
        jerk_terms = max(1, (steps - 1) * humans.size)
        violations = {name: {**e, "share": _r(e["violated"] / e["samples"]) if e["samples"] else None,
                             "min_psi": None if e["min_psi"] is None else _r(e["min_psi"])}
                      for name, e in self.violations.items()}
        rematches = controller.control.matcher.rematches if isinstance(controller, RoleRobots) else 0
        return {
            "cars": spec.cars, "robots": int(robots.size), "humans": int(humans.size), "lanes": spec.lanes,
            "ring_m": _r(ring), "robot_share": spec.robot_share, "objectives": self.names,
            "idm": spec.idm_form, "noise": spec.noise, "seed": spec.seed, "dt": dt, "steps": steps,
            "horizon_s": spec.horizon_s, "wall_s": round(wall, 3),
            "real_time_factor": _r(spec.horizon_s / wall) if wall > 0 else None,
            "instances": {"mean": _r(self.instances.mean()), "min": int(self.instances.min()),
                          "max": int(self.instances.max()),
                          "per_objective_mean": {name: _r(self.per_objective[:, j].mean())
                                                 for j, name in enumerate(self.names)},
                          "rematches": int(rematches)},
            "robot_qp_steps": int(self.controlled),
            "relaxed_robot_steps": int(self.relaxed), "steps_with_relaxed": int(self.steps_relaxed),
            "fallback_robot_steps": int(self.fallback), "unevaluable_robot_steps": int(self.unevaluable),
            "violations": violations, "violations_every_s": max(dt, PSI_EVERY_S),
            "collisions": len(self.events),
            "collision_events": [{"t": t, "cars": [i, j]} for t, i, j in self.events[:100]],
            "lane_changes": int(self.lane_changes),
            "speed": {"all": speeds(slice(None)), "humans": speeds(humans), "robots": speeds(robots)},
            "final_speed": {"mean": _r(result.v[-1].mean()), "std": _r(result.v[-1].std())},
            # flow on a ring: density times speed, all lanes, averaged over the recorded samples
            "throughput_veh_per_h": _r(float(v.sum(axis=1).mean()) / ring * 3600.0),
            "human_mean_abs_jerk": {"applied": _r(self.applied_jerk / dt / jerk_terms),
                                    "intended": _r(self.intended_jerk / dt / jerk_terms)},
        }

    def warnings(self, objectives, robots) -> list[str]:
        out = []
        if not objectives or not robots.size:
            return out
        for j, name in enumerate(self.names):
            total = int(self.per_objective[:, j].sum())
            if total == 0:
                out.append(f"role objective {name} matched nothing: 0 instances in {self.instances.size} steps "
                           f"of {robots.size} robots (every robot drove IDM)")
        return out


def _r(x: float) -> float:
    return round(float(x), 6)

