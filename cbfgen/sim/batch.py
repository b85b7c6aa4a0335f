"""B trials of one scenario in lockstep on the one tick (:class:`cbfgen.sim.tick.Tick`): the
scenarios' run.

Every trial has its own initial state, noise stream, controller (its current topology),
robot policy and log; the world of all of them is one simulator core (:mod:`.core`), so the
humans' IDM, the lane-change decisions, the motion, leaders and collisions of a step are a few
C calls for all trials (on the built-in engine; an external engine moves each trial in its own
simulator). With the generated C QP (``qp="c"``), the trials whose controllers are on the same
topology are solved in one ``<name>_control_batch`` call; with Clarabel each trial's solver is
its own (created once, updated every step, docs/design.md §4). Trials are independent: a trial's numbers
do not depend on the others in its batch. A single run (:func:`cbfgen.sim.simulate`) is a batch
of one, on any engine.
"""
from __future__ import annotations

import time

import numpy as np

from cbfgen.sim.controller import CbfController, TopologyCache
from cbfgen.sim.engine import Engine
from cbfgen.sim.humans import HumanModels
from cbfgen.sim.log import BatchLog, RunLog
from cbfgen.sim.noise import NoiseBlocks
from cbfgen.sim.policy import NominalDriver, RobotPolicies
from cbfgen.sim.tick import SimulationError, Tick, WholeRun
from cbfgen.sim.world import BACKGROUND, LaneChangeEvent, World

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
    influence, baseline, generated, qp, precision : as :class:`cbfgen.sim.RunOptions`
    steps : int
    engine : Engine
        Phase 2, started on the worlds' core (:meth:`Engine.start`).
    observer : callable, optional
        ``observer(run)``, called once at :meth:`start`, may return ``hook(k)``, which is called
        every step just before the robots' QP, with the state of t = k Δt in :attr:`X`: what the
        controllers see of that state (e.g. an estimate of the humans' accelerations instead of
        the measured ones, :mod:`cbfgen.studies.aggressive.estimators`). The hook may overwrite rows of
        :attr:`X` (the core refills them when it records the next state; the logged state and ψ
        are the true ones) and the controllers' ``theta``.
    """

    def __init__(self, scenario, objective, worlds: list[World], noise, noise_background: bool, influence: bool,
                 baseline: str, generated: str, qp: str, steps: int, engine: Engine, spec, cache_dir=None,
                 observer=None, precision: str | None = None):
        # The world (ψ, the human models) is double; only the robots' controller has ``precision``
        # (default: the objective's own, i.e. the scenario's).
        precision = precision or getattr(objective, "precision", "double")
        objective = objective.with_precision("double")
        self.precision = precision
        self.scenario, self.objective, self.worlds, self.spec = scenario, objective, worlds, spec
        self.observer = observer
        self.traffic = traffic = worlds[0].traffic
        self.B, self.steps, self.dt, self.engine = len(worlds), steps, objective.dt, engine
        self.noise, self.qp = noise, qp
        kind = traffic.kind[0]
        self.humans = np.flatnonzero(kind == 1)
        self.noise_cars = np.r_[self.humans, np.flatnonzero(kind == BACKGROUND)] if noise_background else self.humans
        self.X = np.zeros((self.B, 3 * traffic.N))
        topologies = TopologyCache(objective, generated, cache_dir, precision)  # compiled once for all trials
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
        traffic.bind_run(self.robots, self.noise_cars, self.X, self.policy.u,
                         {"p": log.p, "v": log.v, "a": log.a, "lane": log.lane, "f": log.f})
        # docs/design.md §2's step order; the log keeps every step (row k: the state at t = k Δt)
        self.tick = Tick(traffic, engine, self, WholeRun(), self.noise_rows,
                         humans=self._human_models if self.models else None)
        # ψ in the core (one call for every trial) with the generated C code; else here.
        self._holds = np.zeros(self.B, dtype=np.intc)
        self._group = np.full(self.B, -1)  # each trial's derivation, as a key (-1: none usable)
        self._group_keys: dict[int, int] = {}
        self._core_psi = generated == "c"
        if self._core_psi:
            traffic.bind_psi(nc, log.psi, log.met, self._holds)
        self.controller_s = np.zeros(self.B)

    @property
    def engine_s(self) -> float:
        """Wall time in phase 2 so far (s): the core's step, or the external engine's."""
        return self.tick.engine_s

    # -- the loop -------------------------------------------------------------------------------
    def start(self) -> None:
        self.traffic.observe()
        # the observer first: an oracle's theta is in place before the C QP groups are keyed
        self.tick.observer = self.observer(self) if self.observer is not None else None
        for b in range(self.B):
            self._new_topology(b, 0, 0.0)
        self.traffic.record(0)  # p, v, a, lane into the logs, and X
        self._check(0, 0.0)

    def _new_topology(self, b: int, k: int, t: float) -> None:
        """Trial b's leaders changed (or the run starts): its derivation for them."""
        controller = self.controllers[b]
        controller.update_topology(self.worlds[b], self.traffic.leader[b])
        if self._core_psi:
            self.traffic.set_psi(b, controller.psi_address(), controller.theta)
        if self.models:
            self.models[b].update_topology(self.traffic.leader[b], k, t)
        # the group of trials whose C QPs are solved in one call: one key per derivation and
        # parameter vector (an observer may give each trial its own theta)
        current = controller.current
        self._group[b] = -1 if current is None else self._group_keys.setdefault(
            (id(current), controller.theta.tobytes()), len(self._group_keys))

    def _check(self, k: int, t: float, holding: int = -1) -> None:
        """ψ at the state of row k (recorded; ``holding`` ≥ 0: the core's :meth:`Traffic.check`
        count, already done), and whether the objective is now met."""
        log = self.log
        if self._core_psi:
            if holding < 0:
                holding = self.traffic.check(k)
            if not holding:
                return
            holds = np.flatnonzero(self._holds)
        else:
            psi = log.psi[k]
            for b, controller in enumerate(self.controllers):
                psi[b] = controller.psi()
            holds = np.flatnonzero((psi >= 0.0).all(axis=1) & (log.met == 0))
        for b in holds:
            if self.logs[b].holds(self.worlds[b], t):
                log.met[b] = True
                # met at t = 0 hands nothing over (the robots start)
                if k and self.spec.after != "continue":
                    self.policy.hand_over(b, t)

    def step(self, k: int) -> None:
        """Step k: every car decides on the state at t = k Δt, then the world steps (the tick);
        then what the step did: new derivations, lane changes and collisions into the logs, ψ."""
        out = self.tick.step(k)
        t_next = k * self.dt + self.dt
        if out.lane_changes:
            self._lane_changes(t_next)
        if out.topology:  # a lane change, or cars passing through: the new derivation
            for b in np.flatnonzero(self.traffic.topology):
                self._new_topology(b, k + 1, t_next)
        if out.non_finite:
            self._non_finite(k + 1, t_next)
        if out.touching:
            for b in np.flatnonzero(self.traffic.n_new):
                self.logs[b].collided(self.worlds[b], t_next)
        if out.holding:  # 0: the core checked ψ and no trial newly holds (most steps)
            self._check(k + 1, t_next, out.holding)

    def _human_models(self, k: int, t: float) -> None:
        """Phase 1 for the humans the core does not drive: their models' f, from generated code."""
        f = self.traffic.f
        for b, models in enumerate(self.models):
            f[b, models.cars] = models.accelerations(k, t)

    def decide(self, k: int, t: float) -> None:
        """Phase 1 for the robots (:class:`cbfgen.sim.tick.Robots`): their u (B, R) of every
        trial, into the policy's buffer and the log: planned, or the QP (grouped by topology for
        the C QP)."""
        u, mode, needs_qp = self.policy.plan()
        if needs_qp is not None:
            self._qp(self._all if needs_qp is self.policy.every else np.flatnonzero(needs_qp), u, mode)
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
        keys = self._group[trials]
        if (keys == keys[0]).all():  # the common case: every trial on one derivation
            groups = ((keys[0], trials),)
        else:
            groups = ((key, trials[keys == key]) for key in np.unique(keys))
        for key, rows in groups:
            if key < 0:  # no robot can act in this topology
                for b in rows.tolist():
                    u[b], mode[b] = policy.from_qp(b, None)
                continue
            controller = self.controllers[rows[0]]
            tic = time.perf_counter()
            U, status = controller.current.control_batch(self.X[rows], controller.theta,
                                                         None if u_nom is None else u_nom[rows])
            self.controller_s[rows] += (time.perf_counter() - tic) / rows.size
            u[rows], mode[rows] = policy.from_batch(rows, U, status)

    def _lane_changes(self, t: float) -> None:
        traffic = self.traffic
        for b, i in zip(*np.nonzero(traffic.changed)):
            world = self.worlds[b]
            self.logs[b].events.append(LaneChangeEvent(world.names[i], t, int(traffic.changed[b, i]),
                                                       int(traffic.lane[b, i])))

    def _non_finite(self, step: int, t: float) -> None:
        traffic = self.traffic
        bad = ~(np.isfinite(traffic.p) & np.isfinite(traffic.v))
        b, i = (int(x[0]) for x in np.nonzero(bad))
        trial = f"trial {b}, " if self.B > 1 else ""
        raise SimulationError(f"{trial}step {step} (t = {t:.2f} s): car {self.worlds[b].names[i]} has a NaN or "
                              "infinite state")
