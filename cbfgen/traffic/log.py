"""What a ``cbfgen traffic`` run records, whichever engine steps it: the trajectory every
``record_every_s``, the counts and sums of the summary (numpy reductions per step, no car loop),
ψ of every instance every :data:`PSI_EVERY_S`, and the :class:`TrafficResult` they make.

The run (:mod:`.run`, the one tick on any engine) calls :meth:`RunLog.before` once it has the
step's controls (the state at t) and :meth:`RunLog.after` once the world has moved to t + Δt;
:meth:`RunLog.finish` makes the result.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cbfgen.traffic.control import RoleRobots
from cbfgen.traffic.draws import TrafficSpec
from cbfgen.traffic.waves import WaveStats

__all__ = ["TrafficResult", "RunLog", "PSI_EVERY_S"]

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
    files : dict
        Further files of the run (name -> text), e.g. SUMO's inputs under ``sumo/``.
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
    files: dict = field(default_factory=dict)


class RunLog:
    """The recording and statistics of one run of ``spec`` (``traffic``: the core's arrays the
    engine keeps current; ``robots``, ``humans``: car indices)."""

    def __init__(self, spec: TrafficSpec, objectives, traffic, robots: np.ndarray, humans: np.ndarray):
        self.spec, self.robots, self.humans = spec, robots, humans
        dt, n = spec.dt, spec.cars
        self.every = max(1, int(round(spec.record_every_s / dt)))
        self.psi_every = max(1, int(round(PSI_EVERY_S / dt)))
        self.samples = spec.steps // self.every + 1
        S = self.samples
        self.rec = {"p": np.empty((S, n), np.float32), "v": np.empty((S, n), np.float32),
                    "lane": np.empty((S, n), np.int8), "controlled": np.zeros((S, n), bool)}
        self.stats = _Stats(objectives, humans, spec.steps)
        self.warmup = spec.warmup_steps  # steps 0 … warmup − 1 are in no statistic
        self._k = 0  # the step after() reports
        self._ell = traffic.ell
        self.waves = WaveStats(humans, dt, spec.ring_m, self._ell, self.warmup * dt) if self.warmup == 0 else None

    def before(self, k: int, traffic, controller, info) -> None:
        """Step k's controls are known (``info``), the state is at t = k Δt."""
        if k % self.every == 0:
            self._record(k // self.every, traffic, info)
        if k % self.psi_every == 0 and isinstance(controller, RoleRobots) and k >= self.warmup:
            self.stats.psi(controller.values(traffic))
        self.stats.step(k, info)

    def after(self, t_next: float, traffic, lane_changes: int, touching: int) -> None:
        """The world moved to ``t_next``: ``lane_changes`` cars changed lanes, ``touching`` new
        pairs touch (:meth:`Traffic.new_collisions` names them)."""
        k, self._k = self._k, self._k + 1
        self.stats.lane_changes += lane_changes
        if touching:
            self.stats.collided(t_next, traffic.new_collisions(0))
        # the humans' jerks too are the wave metrics' (summary's human_mean_abs_jerk)
        if self.waves is not None:
            if not self.waves.bound:  # the first measured step: the core's rows, overwritten in place each step
                self.waves.bind(traffic.v[0], traffic.a[0], traffic.f[0], traffic.p[0], traffic.leader[0])
            self.waves.step(t_next)
        elif k + 1 == self.warmup:  # the last step of the warm-up: the measurement starts after it
            self.waves = WaveStats(self.humans, self.spec.dt, self.spec.ring_m, self._ell, self.warmup * self.spec.dt,
                                   traffic.a[0], traffic.f[0, self.humans])

    def finish(self, traffic, kind: np.ndarray, wall: float, controller, objectives, engine: dict) -> TrafficResult:
        """The result: the last sample recorded, the summary (with ``engine``'s entries)."""
        spec, samples = self.spec, self.samples
        if spec.steps % self.every == 0:  # the end falls on a sample: record it (else the last is k // every)
            self._record(samples - 1, traffic, None)
        rec = {k: v[:samples] for k, v in self.rec.items()}
        result = TrafficResult(spec, np.arange(samples) * self.every * spec.dt, rec["p"], rec["v"], rec["lane"],
                               rec["controlled"], kind)
        late = sum(1 for t, _, _ in self.stats.events if t > spec.warmup_s + 1e-9)
        waves = self.waves.summary(late)
        jerk = {"applied": waves["human_jerk_applied"] or 0.0, "intended": waves["human_jerk"] or 0.0}
        result.summary = {**self.stats.summary(spec, result, wall, self.robots, self.humans, controller, jerk),
                          **engine, "waves": waves}
        result.warnings = self.stats.warnings(objectives, self.robots, controller)
        return result

    def _record(self, r: int, traffic, info) -> None:
        rec = self.rec
        rec["p"][r], rec["v"][r], rec["lane"][r] = traffic.p[0], traffic.v[0], traffic.lane[0]
        if info is not None and info.mask is not None:
            rec["controlled"][r, self.robots] = info.mask[0]


class _Stats:
    """The counts and sums a run's summary reports, accumulated per step (numpy, no car loop)."""

    def __init__(self, objectives, humans: np.ndarray, steps: int):
        self.names = [sc.name for sc in objectives]
        self.instances = np.zeros(steps, dtype=np.int64)  # matched, all objectives
        self.controlled = 0  # robot-steps whose u was a QP's
        self.per_objective = np.zeros((steps, len(objectives)), dtype=np.int64)
        self.relaxed = self.fallback = self.unevaluable = self.steps_relaxed = 0
        self.lane_changes, self.events = 0, []
        self.humans = humans
        self.violations: dict[str, dict] = {}
        self.uncompiled: dict[tuple, int] = {}  # (objective, shape) -> instance-steps IDM drove

    def step(self, k: int, info) -> None:
        self.controlled += info.controlled
        if info.per_objective:
            self.per_objective[k] = info.per_objective
            self.instances[k] = sum(info.per_objective)
        for key, count in info.uncompiled.items():
            self.uncompiled[key] = self.uncompiled.get(key, 0) + count
        self.relaxed += info.relaxed
        self.fallback += info.fallback
        self.unevaluable += info.unevaluable
        self.steps_relaxed += info.relaxed > 0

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

    def summary(self, spec: TrafficSpec, result: TrafficResult, wall: float, robots, humans, controller,
                jerk: dict) -> dict:
        """The run's summary; ``jerk``: the humans' mean |jerk|, applied and intended (the wave
        metrics', :class:`cbfgen.traffic.waves.WaveStats`)."""
        late = result.t > spec.warmup_s + 1e-9  # after t = 0, and after the warm-up
        v = result.v[late].astype(float) if late.any() else result.v.astype(float)

        def speeds(cols):
            x = v[:, cols]
            return {"mean": _r(x.mean()), "std": _r(x.std())} if x.size else None

        steps, dt, ring = spec.steps, spec.dt, spec.ring_m
        violations = {name: {**e, "share": _r(e["violated"] / e["samples"]) if e["samples"] else None,
                             "min_psi": None if e["min_psi"] is None else _r(e["min_psi"])}
                      for name, e in self.violations.items()}
        rematches = controller.control.matcher.rematches if isinstance(controller, RoleRobots) else 0
        measured = slice(min(spec.warmup_steps, steps - 1), None)  # the instances after the warm-up
        instances, per_objective = self.instances[measured], self.per_objective[measured]
        uncompiled = self.uncompiled_shapes(controller)
        return {
            "cars": spec.cars, "robots": int(robots.size), "humans": int(humans.size), "lanes": spec.lanes,
            "ring_m": _r(ring), "robot_share": spec.robot_share, "objectives": self.names,
            "idm": spec.idm_form, "noise": spec.noise, "seed": spec.seed, "dt": dt, "steps": steps,
            "horizon_s": spec.horizon_s, "wall_s": round(wall, 3),
            "real_time_factor": _r(spec.horizon_s / wall) if wall > 0 else None,
            "instances": {"mean": _r(instances.mean()), "min": int(instances.min()),
                          "max": int(instances.max()),
                          "per_objective_mean": {name: _r(per_objective[:, j].mean())
                                                 for j, name in enumerate(self.names)},
                          "rematches": int(rematches)},
            "uncompiled": uncompiled,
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
            "human_mean_abs_jerk": jerk,
        }

    def uncompiled_shapes(self, controller) -> list[dict]:
        """Every shape without code (no robot can influence one of its constraints there): its
        objective, name and roles, the instance-steps IDM drove instead, and the reason."""
        if not isinstance(controller, RoleRobots):
            return []
        control = controller.control
        return [{"objective": control.objectives[key[0]].name, "shape": control.shape_name(key), "roles": list(key[1]),
                 "instance_steps": int(self.uncompiled.get(key, 0)), "reason": reason}
                for key, reason in control.uncompiled.items()]

    def warnings(self, objectives, robots, controller=None) -> list[str]:
        out = [f"shape {u['shape']} of role objective {u['objective']} has no code ({u['instance_steps']} "
               f"instance-steps drove IDM; see uncompiled in summary.json): {u['reason']}"
               for u in self.uncompiled_shapes(controller)]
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

