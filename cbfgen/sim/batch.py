"""The tick of DESIGN §2 for B trials of one scenario in lockstep: the one run loop.

Every trial has its own initial state, noise stream, controller (its current topology),
robot policy and log; the world of all of them is one simulator core (:mod:`.core`), so the
humans' IDM, the lane-change decisions, the motion, leaders and collisions of a step are a few
C calls for all trials. With the generated C QP (``qp="c"``), the trials whose controllers are
on the same topology are solved in one ``<name>_control_batch`` call; with Clarabel each
trial's solver is its own (created once, updated every step, DESIGN §4). Trials are
independent: a trial's numbers do not depend on the others in its batch. A single run
(:func:`cbfgen.sim.simulate`) is a batch of one, on either engine.
"""
from __future__ import annotations

import time

import numpy as np

from ..qp import QpResult
from .controller import CbfController
from .humans import HumanModels
from .log import RunLog
from .policy import NominalDriver, RobotPolicy
from .world import BACKGROUND, World

__all__ = ["BatchRun", "RunLog"]

_MODES = ("hard", "relaxed", "fallback")


class BatchRun:
    """B trials of one scenario on one core, ready to step.

    Parameters
    ----------
    scenario : Scenario
    worlds : list of World
        One per trial, on one core (:meth:`World.from_objective` with ``trials=B``), with each
        trial's initial state and true parameters set.
    noise : list of NoiseStream or None
        Each trial's acceleration noise (None: noise-free); width = humans (+ background).
    noise_background : bool
        Whether the noise rows also cover the background cars.
    influence, baseline, generated, qp : as :class:`cbfgen.sim.RunOptions`
    steps : int
    engine : Engine
        Phase 2 (B must be 1 for an engine other than the built-in one).
    """

    def __init__(self, scenario, objective, worlds: list[World], noise, noise_background: bool, influence: bool,
                 baseline: str, generated: str, qp: str, steps: int, engine, spec, cache_dir=None):
        self.scenario, self.objective, self.worlds, self.spec = scenario, objective, worlds, spec
        self.traffic = traffic = worlds[0].traffic
        self.B, self.steps, self.dt, self.engine = len(worlds), steps, objective.dt, engine
        self.noise, self.qp = noise, qp
        kind = traffic.kind[0]
        self.humans = np.flatnonzero(kind == 1)
        self.noise_cars = np.r_[self.humans, np.flatnonzero(kind == BACKGROUND)] if noise_background else self.humans
        self.X = np.zeros((self.B, 3 * traffic.N))
        self.controllers = [CbfController(scenario, generated, cache_dir, qp=qp, x=self.X[b]) for b in range(self.B)]
        # The humans that do not drive by IDM: their generated model code, per trial and topology.
        models = [HumanModels(objective, worlds[b], self.X[b], generated, cache_dir) for b in range(self.B)]
        self.models = models if models[0] else None
        self.nominal = NominalDriver(traffic, np.flatnonzero(kind == 0), objective.limits)
        self.policies = [RobotPolicy(b, kind, self.nominal, objective.cost, influence, baseline, spec.after)
                         for b in range(self.B)]
        self.robots = self.policies[0].robots
        nc, n = self.controllers[0].nc, traffic.N
        targets = {worlds[0].names.index(h): lane for h, lane in spec.targets.items()}
        self.P, self.V, self.A, self.L = (np.empty((steps + 1, self.B, n)) for _ in range(4))
        self.F = np.full((steps + 1, self.B, n), np.nan)
        self.logs = [RunLog(steps, nc, self.robots.size, targets, self.P[:, b], self.V[:, b], self.A[:, b],
                            self.L[:, b], self.F[:, b]) for b in range(self.B)]
        self.controller_s = np.zeros(self.B)
        self.engine_s = 0.0

    # -- the loop -------------------------------------------------------------------------------
    def start(self) -> None:
        self.traffic.observe()
        for b, controller in enumerate(self.controllers):
            controller.update_topology(self.worlds[b], self.traffic.leader[b])
            if self.models:
                self.models[b].update_topology(self.traffic.leader[b], 0, 0.0)
        self._record(0, 0.0)

    def _record(self, k: int, t: float) -> None:
        traffic = self.traffic
        self.P[k], self.V[k], self.A[k], self.L[k] = traffic.p, traffic.v, traffic.a, traffic.lane
        traffic.state_vector(self.X)
        for b, (controller, log) in enumerate(zip(self.controllers, self.logs)):
            # met at t = 0 hands nothing over (the robots start)
            if log.record(k, self.worlds[b], controller.psi(), t) and k and self.spec.after != "continue":
                self.policies[b].handed_over_at = t

    def step(self, k: int) -> None:
        """Step k: every car decides on the state at t = k Δt, then the world steps."""
        traffic, dt, t = self.traffic, self.dt, k * self.dt
        humans = self.humans
        # Phase 1: every car decides on the state at t.
        acc = traffic.acc
        acc[:] = 0.0
        f = traffic.human_idm()
        if self.models:  # every other model, from its generated code (on the state in X)
            for b, models in enumerate(self.models):
                f[b, models.cars] = models.accelerations(k, t)
        acc[:, humans] = self.F[k][:, humans] = f[:, humans]
        human_noise = [None] * self.B
        if self.noise is not None:
            for b, stream in enumerate(self.noise):
                draws = stream.row(k)
                human_noise[b] = draws[:humans.size]
                acc[b, self.noise_cars] += draws
        decided = self.engine.rule_lane_changes and traffic.decide(t)
        self.nominal.new_step()
        self._robots(k)
        # Phase 2: the world steps (the lane changes decided at t apply in car order, each
        # re-checked, DESIGN §2, then the motion; with SUMO, SUMO drives the humans).
        tic = time.perf_counter()
        if self.engine.name == "builtin":
            if decided and traffic.apply(t + dt):
                self._lane_changes(t + dt)
            bad = traffic.integrate()
        else:
            world = self.worlds[0]
            proposal = traffic.proposal[0]
            proposals = [(int(i), int(proposal[i])) for i in np.flatnonzero(proposal)] if decided else []
            self.logs[0].events.extend(self.engine.step(world, acc[0], proposals, t, dt, human_noise[0]))
            bad = int(not np.isfinite(traffic.p.sum() + traffic.v.sum()))
        self.engine_s += time.perf_counter() - tic
        if traffic.observe():  # a lane change, or cars passing through: the new derivation
            for b in np.flatnonzero(traffic.topology):
                self.controllers[b].update_topology(self.worlds[b], traffic.leader[b])
                if self.models:
                    self.models[b].update_topology(traffic.leader[b], k + 1, t + dt)
        if bad:
            self._non_finite(k + 1, t + dt)
        for b in np.flatnonzero(traffic.n_new):
            self.logs[b].collided(self.worlds[b], t + dt)
        self._record(k + 1, t + dt)

    def _robots(self, k: int) -> None:
        """The robots' u of every trial: planned, or the QP (grouped by topology for the C QP)."""
        acc, robots = self.traffic.acc, self.robots
        qp_trials = []
        for b, policy in enumerate(self.policies):
            planned = policy.plan()
            if planned is None:
                qp_trials.append(b)
            else:
                acc[b, robots] = self.logs[b].u[k] = planned[0]
                self.logs[b].mode[k] = planned[1]
        if not qp_trials:
            return
        results = self._qp(qp_trials)
        for b, result in zip(qp_trials, results):
            u, self.logs[b].mode[k] = self.policies[b].from_qp(result)
            acc[b, robots] = self.logs[b].u[k] = u

    def _qp(self, trials: list[int]) -> list[QpResult | None]:
        if self.qp != "c" or len(trials) == 1:
            out = []
            for b in trials:
                tic = time.perf_counter()
                out.append(self.controllers[b].control(self.worlds[b].v[self.robots], self.policies[b].u_nom()))
                self.controller_s[b] += time.perf_counter() - tic
            return out
        results: dict[int, QpResult | None] = {}
        groups: dict[int, list[int]] = {}
        for b in trials:
            current = self.controllers[b].current
            if current is None:
                results[b] = None
            else:
                groups.setdefault(id(current), []).append(b)
        for members in groups.values():
            tic = time.perf_counter()
            compiled = self.controllers[members[0]].current
            u_nom = [self.policies[b].u_nom() for b in members]
            U, status = compiled.control_batch(self.X[members], self.controllers[members[0]].theta,
                                               None if u_nom[0] is None else np.array(u_nom))
            for row, b in enumerate(members):
                results[b] = None if status[row] < 0 else QpResult(U[row], _MODES[status[row]], 0.0, 0)
            self.controller_s[members] += (time.perf_counter() - tic) / len(members)
        return [results[b] for b in trials]

    def _lane_changes(self, t: float) -> None:
        from .world import LaneChangeEvent

        traffic = self.traffic
        for b, i in zip(*np.nonzero(traffic.changed)):
            world = self.worlds[b]
            self.logs[b].events.append(LaneChangeEvent(world.names[i], t, int(traffic.changed[b, i]),
                                                       int(traffic.lane[b, i])))

    def _non_finite(self, step: int, t: float) -> None:
        from .run import SimulationError

        traffic = self.traffic
        bad = ~(np.isfinite(traffic.p) & np.isfinite(traffic.v))
        b, i = (int(x[0]) for x in np.nonzero(bad))
        trial = f"trial {b}, " if self.B > 1 else ""
        raise SimulationError(f"{trial}step {step} (t = {t:.2f} s): car {self.worlds[b].names[i]} has a NaN or "
                              "infinite state")
