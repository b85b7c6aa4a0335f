"""What a ``cbfgen traffic`` run (or a lockstep batch of its seeds) records, whichever engine
steps it: the trajectory every ``record_every_s``, the counts and sums of the summary (numpy
reductions per step over the (B, N) arrays, no car loop), ψ of every instance every
:data:`PSI_EVERY_S`, and the :class:`TrafficResult` of each trial.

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
    """The recordings and statistics of B trials in lockstep (B = 1 for one run): ``specs``, one
    per trial, equal but for the seed; ``traffic``: the core's (B, N) arrays the engine keeps
    current; ``robots``, ``humans``: each trial's car indices, (B, R) and (B, H)."""

    def __init__(self, specs, objectives, traffic, robots: np.ndarray, humans: np.ndarray):
        spec = specs[0]
        self.specs, self.spec, self.robots, self.humans = list(specs), spec, robots, humans
        self.B = B = len(self.specs)
        dt, n = spec.dt, spec.cars
        self.every = max(1, int(round(spec.record_every_s / dt)))
        self.psi_every = max(1, int(round(PSI_EVERY_S / dt)))
        self.samples = spec.steps // self.every + 1
        S = self.samples
        self.rec = {"p": np.empty((S, B, n), np.float32), "v": np.empty((S, B, n), np.float32),
                    "lane": np.empty((S, B, n), np.int8), "controlled": np.zeros((S, B, n), bool)}
        self._rows = np.arange(B)[:, None]
        self.stats = _Stats(objectives, B, spec.steps)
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
        pairs touch (all trials; :meth:`Traffic.new_collisions` names them)."""
        k, self._k = self._k, self._k + 1
        if lane_changes:
            self.stats.lane_changes += np.count_nonzero(traffic.changed, axis=1)
        if touching:
            for b in np.flatnonzero(traffic.n_new).tolist():
                self.stats.collided(b, t_next, traffic.new_collisions(b))
        # the humans' jerks too are the wave metrics' (summary's human_mean_abs_jerk)
        if self.waves is not None:
            if not self.waves.bound:  # the first measured step: the core's arrays, overwritten in place each step
                self.waves.bind(traffic.v, traffic.a, traffic.f, traffic.p, traffic.leader)
            self.waves.step(t_next)
        elif k + 1 == self.warmup:  # the last step of the warm-up: the measurement starts after it
            self.waves = WaveStats(self.humans, self.spec.dt, self.spec.ring_m, self._ell, self.warmup * self.spec.dt,
                                   traffic.a, traffic.f[self._rows, self.humans])

    def finish(self, traffic, kinds: np.ndarray, wall: float, controller, objectives,
               engine: list[dict]) -> list[TrafficResult]:
        """Each trial's result: the last sample recorded, the summary (with ``engine[b]``'s
        entries); ``kinds``: (B, N), ``wall``: each trial's share of the wall time."""
        spec, samples = self.spec, self.samples
        if spec.steps % self.every == 0:  # the end falls on a sample: record it (else the last is k // every)
            self._record(samples - 1, traffic, None)
        t = np.arange(samples) * self.every * spec.dt
        results = []
        for b, trial_spec in enumerate(self.specs):
            rec = {k: np.ascontiguousarray(v[:samples, b]) for k, v in self.rec.items()}
            result = TrafficResult(trial_spec, t, rec["p"], rec["v"], rec["lane"], rec["controlled"], kinds[b])
            late = sum(1 for when, _, _ in self.stats.events[b] if when > spec.warmup_s + 1e-9)
            waves = self.waves.summary(late, b)
            jerk = {"applied": waves["human_jerk_applied"] or 0.0, "intended": waves["human_jerk"] or 0.0}
            result.summary = {**self.stats.summary(b, trial_spec, result, wall, self.robots[b], self.humans[b],
                                                   controller, jerk),
                              **engine[b], "waves": waves}
            result.warnings = self.stats.warnings(b, objectives, self.robots[b], controller)
            results.append(result)
        return results

    def _record(self, r: int, traffic, info) -> None:
        rec = self.rec
        rec["p"][r], rec["v"][r], rec["lane"][r] = traffic.p, traffic.v, traffic.lane
        if info is not None and info.mask is not None:
            rec["controlled"][r][self._rows, self.robots] = info.mask


class _Stats:
    """The counts and sums the trials' summaries report, accumulated per step ((B,) numpy arrays,
    no car loop)."""

    def __init__(self, objectives, B: int, steps: int):
        self.names = [sc.name for sc in objectives]
        self.B = B
        self.instances = np.zeros((steps, B), dtype=np.int64)  # matched, all objectives
        self.per_objective = np.zeros((steps, B, len(objectives)), dtype=np.int64)
        # robot-steps whose u was a QP's; of them relaxed, fallback, unevaluable; steps with relaxed
        self.controlled, self.relaxed, self.fallback, self.unevaluable, self.steps_relaxed, self.lane_changes = (
            np.zeros(B, dtype=np.int64) for _ in range(6))
        self.events: list[list] = [[] for _ in range(B)]
        self.violations: dict[str, dict] = {}
        self.uncompiled: dict[tuple, np.ndarray] = {}  # (objective, shape) -> instance-steps IDM drove

    def step(self, k: int, info) -> None:
        self.controlled += info.controlled
        if info.per_objective is not None:
            self.per_objective[k] = info.per_objective
            self.instances[k] = info.per_objective.sum(axis=1)
        for key, count in info.uncompiled.items():
            self.uncompiled[key] = self.uncompiled.get(key, 0) + count
        self.relaxed += info.relaxed
        self.fallback += info.fallback
        self.unevaluable += info.unevaluable
        self.steps_relaxed += info.relaxed > 0

    def collided(self, b: int, t: float, pairs) -> None:
        self.events[b].extend((round(t, 6), int(i), int(j)) for i, j in pairs)

    def psi(self, groups) -> None:
        B = self.B
        for trial, names, psi in groups:
            for c, name in enumerate(names):
                col = psi[:, c]
                entry = self.violations.get(name)
                if entry is None:
                    entry = self.violations[name] = {key: np.zeros(B, np.int64)
                                                     for key in ("samples", "violated", "unevaluable")}
                    entry["min_psi"] = np.full(B, np.inf)
                finite = np.isfinite(col)
                entry["samples"] += np.bincount(trial, minlength=B)
                entry["violated"] += np.bincount(trial[finite], weights=col[finite] < 0.0, minlength=B).astype(np.int64)
                entry["unevaluable"] += np.bincount(trial[~finite], minlength=B)
                np.minimum.at(entry["min_psi"], trial[finite], col[finite])

    def summary(self, b: int, spec: TrafficSpec, result: TrafficResult, wall: float, robots, humans, controller,
                jerk: dict) -> dict:
        """Trial b's summary; ``jerk``: the humans' mean |jerk|, applied and intended (the wave
        metrics', :class:`cbfgen.traffic.waves.WaveStats`)."""
        late = result.t > spec.warmup_s + 1e-9  # after t = 0, and after the warm-up
        v = result.v[late].astype(float) if late.any() else result.v.astype(float)

        def speeds(cols):
            x = v[:, cols]
            return {"mean": _r(x.mean()), "std": _r(x.std())} if x.size else None

        steps, dt, ring = spec.steps, spec.dt, spec.ring_m
        violations = {}
        for name, e in self.violations.items():
            samples, low = int(e["samples"][b]), float(e["min_psi"][b])
            violations[name] = {"samples": samples, "violated": int(e["violated"][b]),
                                "unevaluable": int(e["unevaluable"][b]), "min_psi": _r(low) if low < np.inf else None,
                                "share": _r(e["violated"][b] / samples) if samples else None}
        # a lockstep batch re-matches all its trials together: the batch's count
        rematches = controller.control.matcher.rematches if isinstance(controller, RoleRobots) else 0
        measured = slice(min(spec.warmup_steps, steps - 1), None)  # the instances after the warm-up
        instances, per_objective = self.instances[measured, b], self.per_objective[measured, b]
        uncompiled = self.uncompiled_shapes(b, controller)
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
            "robot_qp_steps": int(self.controlled[b]),
            "relaxed_robot_steps": int(self.relaxed[b]), "steps_with_relaxed": int(self.steps_relaxed[b]),
            "fallback_robot_steps": int(self.fallback[b]), "unevaluable_robot_steps": int(self.unevaluable[b]),
            "violations": violations, "violations_every_s": max(dt, PSI_EVERY_S),
            "collisions": len(self.events[b]),
            "collision_events": [{"t": t, "cars": [i, j]} for t, i, j in self.events[b][:100]],
            "lane_changes": int(self.lane_changes[b]),
            "speed": {"all": speeds(slice(None)), "humans": speeds(humans), "robots": speeds(robots)},
            "final_speed": {"mean": _r(result.v[-1].mean()), "std": _r(result.v[-1].std())},
            # flow on a ring: density times speed, all lanes, averaged over the recorded samples
            "throughput_veh_per_h": _r(float(v.sum(axis=1).mean()) / ring * 3600.0),
            "human_mean_abs_jerk": jerk,
        }

    def uncompiled_shapes(self, b: int, controller) -> list[dict]:
        """Every shape without code (no robot can influence one of its constraints there): its
        objective, name and roles, trial b's instance-steps IDM drove instead, and the reason."""
        if not isinstance(controller, RoleRobots):
            return []
        control = controller.control
        return [{"objective": control.objectives[key[0]].name, "shape": control.shape_name(key), "roles": list(key[1]),
                 "instance_steps": int(np.broadcast_to(self.uncompiled.get(key, 0), (self.B,))[b]),
                 "reason": reason}
                for key, reason in control.uncompiled.items()]

    def warnings(self, b: int, objectives, robots, controller=None) -> list[str]:
        out = [f"shape {u['shape']} of role objective {u['objective']} has no code ({u['instance_steps']} "
               f"instance-steps drove IDM; see uncompiled in summary.json): {u['reason']}"
               for u in self.uncompiled_shapes(b, controller)]
        if not objectives or not robots.size:
            return out
        for j, name in enumerate(self.names):
            total = int(self.per_objective[:, b, j].sum())
            if total == 0:
                out.append(f"role objective {name} matched nothing: 0 instances in {self.instances.shape[0]} steps "
                           f"of {robots.size} robots (every robot drove IDM)")
        return out


def _r(x: float) -> float:
    return round(float(x), 6)

