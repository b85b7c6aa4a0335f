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

from .controller import CbfController, TopologyCache
from .humans import HumanModels
from .log import BatchLog, RunLog
from .policy import NominalDriver, RobotPolicies
from .noise import NoiseBlocks
from .world import BACKGROUND, World

__all__ = ["BatchRun", "RunLog"]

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
    observer : callable, optional
        ``observer(run)``, called once at :meth:`start`, may return ``hook(k)``, which is called
        every step just before the robots' QP, with the state of t = k Δt in :attr:`X`: what the
        controllers see of that state (e.g. an estimate of the humans' accelerations instead of
        the measured ones, :mod:`cbfgen.studies.estimators`). The hook may overwrite rows of
        :attr:`X` (the core refills them when it records the next state; the logged state and ψ
        are the true ones) and the controllers' ``theta``.
    """

    def __init__(self, scenario, objective, worlds: list[World], noise, noise_background: bool, influence: bool,
                 baseline: str, generated: str, qp: str, steps: int, engine, spec, cache_dir=None, observer=None):
        self.scenario, self.objective, self.worlds, self.spec = scenario, objective, worlds, spec
        self.observer, self._hook = observer, None
        self.traffic = traffic = worlds[0].traffic
        self.B, self.steps, self.dt, self.engine = len(worlds), steps, objective.dt, engine
        self.noise, self.qp = noise, qp
        kind = traffic.kind[0]
        self.humans = np.flatnonzero(kind == 1)
        self.noise_cars = np.r_[self.humans, np.flatnonzero(kind == BACKGROUND)] if noise_background else self.humans
        self.X = np.zeros((self.B, 3 * traffic.N))
        topologies = TopologyCache(objective, generated, cache_dir)  # compiled once for all trials
        self.controllers = [CbfController(scenario, generated, cache_dir, qp=qp, x=self.X[b], topologies=topologies)
                            for b in range(self.B)]
        # The humans that do not drive by IDM: their generated model code, per trial and topology.
        models = [HumanModels(objective, worlds[b], self.X[b], generated, cache_dir) for b in range(self.B)]
        self.models = models if models[0] else None
        self.robots = np.flatnonzero(kind == 0)
        self.nominal = NominalDriver(traffic, self.robots, objective.limits)
        self.policy = RobotPolicies(self.B, self.robots, self.nominal, objective.cost, influence, baseline,
                                    spec.after)
        nc, n = self.controllers[0].nc, traffic.N
        targets = {worlds[0].names.index(h): lane for h, lane in spec.targets.items()}
        self.log = BatchLog(steps, self.B, n, nc, self.robots.size)
        self.logs = [RunLog(self.log, b, targets) for b in range(self.B)]
        self.noise_rows = None if noise is None else NoiseBlocks(noise, steps)
        self._all = np.arange(self.B)
        log = self.log
        traffic.bind_run(self.robots, self.noise_cars, self.X, self.policy.u, {"p": log.p, "v": log.v, "a": log.a, "lane": log.lane,
                                                                 "f": log.f})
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
        self._hook = self.observer(self) if self.observer is not None else None

    def _record(self, k: int, t: float) -> None:
        traffic, log = self.traffic, self.log
        traffic.record(k)  # p, v, a, lane into the logs, and X
        psi = log.psi[k]
        for b, controller in enumerate(self.controllers):
            psi[b] = controller.psi()
        if self.B == 1:  # the common single run, without the array checks
            if log.met[0] or not (psi[0] >= 0.0).all():
                return
            holds = (0,)
        else:
            holds = np.flatnonzero((psi >= 0.0).all(axis=1) & ~log.met)
        for b in holds:
            if self.logs[b].holds(self.worlds[b], t):
                log.met[b] = True
                # met at t = 0 hands nothing over (the robots start)
                if k and self.spec.after != "continue":
                    self.policy.hand_over(b, t)

    def step(self, k: int) -> None:
        """Step k: every car decides on the state at t = k Δt, then the world steps."""
        traffic, dt, t = self.traffic, self.dt, k * self.dt
        humans = self.humans
        # Phase 1: every car decides on the state at t.
        f = traffic.human_idm()
        if self.models:  # every other model, from its generated code (on the state in X)
            for b, models in enumerate(self.models):
                f[b, models.cars] = models.accelerations(k, t)
        decided = self.engine.rule_lane_changes and traffic.decide(t)
        self.nominal.new_step()
        if self._hook is not None:
            self._hook(k)
        self._robots(k)
        # humans' f (+ noise: (B, humans [+ background]) of this step), robots' u, background 0
        traffic.compose(k, None if self.noise_rows is None else self.noise_rows.address(k))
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
            human_noise = None if self.noise_rows is None else self.noise_rows.row(k)[0, :humans.size]
            self.logs[0].events.extend(self.engine.step(world, traffic.acc[0], proposals, t, dt, human_noise))
            bad = int(not np.isfinite(traffic.p.sum() + traffic.v.sum()))
        self.engine_s += time.perf_counter() - tic
        if traffic.observe():  # a lane change, or cars passing through: the new derivation
            for b in np.flatnonzero(traffic.topology):
                self.controllers[b].update_topology(self.worlds[b], traffic.leader[b])
                if self.models:
                    self.models[b].update_topology(traffic.leader[b], k + 1, t + dt)
        if bad:
            self._non_finite(k + 1, t + dt)
        if traffic.events:
            for b in np.flatnonzero(traffic.n_new):
                self.logs[b].collided(self.worlds[b], t + dt)
        self._record(k + 1, t + dt)

    def _robots(self, k: int) -> None:
        """The robots' u (B, R) of every trial, into the policy's buffer and the log: planned,
        or the QP (grouped by topology for the C QP)."""
        u, mode, needs_qp = self.policy.plan()
        if needs_qp is self.policy._every:
            self._qp(self._all, u, mode)
        elif needs_qp.any():
            self._qp(np.flatnonzero(needs_qp), u, mode)
        self.log.u[k], self.log.mode[k] = u, mode

    def _qp(self, trials: np.ndarray, u: np.ndarray, mode: np.ndarray) -> None:
        """Solve the QP of the trials ``trials`` into their rows of u and mode."""
        policy, u_nom = self.policy, self.policy.u_nom()
        if self.qp != "c" or trials.size == 1:
            for b in trials.tolist():
                tic = time.perf_counter()
                result = self.controllers[b].control(self.worlds[b].v[self.robots],
                                                     None if u_nom is None else u_nom[b])
                self.controller_s[b] += time.perf_counter() - tic
                u[b], mode[b] = policy.from_qp(b, result)
            return
        groups: dict[int, list[int]] = {}
        for b in trials:
            current = self.controllers[b].current
            if current is None:  # no robot can act in this topology
                u[b], mode[b] = policy.from_qp(b, None)
            else:  # one call per topology and parameter vector (trials may have their own theta)
                groups.setdefault((id(current), self.controllers[b].theta.tobytes()), []).append(b)
        for members in groups.values():
            rows = np.array(members)
            tic = time.perf_counter()
            U, status = self.controllers[members[0]].current.control_batch(
                self.X[rows], self.controllers[members[0]].theta, None if u_nom is None else u_nom[rows])
            self.controller_s[rows] += (time.perf_counter() - tic) / rows.size
            u[rows], mode[rows] = policy.from_batch(rows, U, status)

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
