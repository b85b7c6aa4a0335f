"""The flow study's runs on the simulator core: many trials in lockstep (docs/design.md §7).

:class:`FlowBatch` puts B trials (each drawn by :mod:`.draws`) into one
:class:`cbfgen.sim.core.Traffic` (trials with fewer cars leave slots ABSENT) and steps them
together on the one tick (:class:`cbfgen.sim.tick.Tick`, the built-in engine): the humans' IDM
with their true parameters plus N(0, 0.2) noise from each trial's own stream, the lane-change
rule with the incentive, the motion, leaders and collisions are the core's, a few calls per step
for all trials. The robots either drive IDM (normal set) at a desired speed of their own — the
counterfactual — or are driven by one planner per trial (:mod:`.planner`), which reads its trial
through a :class:`FlowView`; the batch is the tick's :class:`~cbfgen.sim.tick.Robots`. The
trials' robots stand in different slots, so the run binds every slot as a robot's and as a noisy
car's (the core gives u only to a slot that holds a robot in that trial, and the noise is 0 where
no human is).

A trial's numbers depend only on the trial: the core treats every trial on its own and each
draws from its own seed, so the batch size does not change them (a test checks it).
"""
from __future__ import annotations

import numpy as np

from cbfgen.engines.builtin import BuiltinEngine
from cbfgen.model import HUMAN_PARAMS, IDM, Kind
from cbfgen.sim.config import NoiseConfig
from cbfgen.sim.core import ABSENT, BACKGROUND, HUMAN, IDM_FORM_CODES, IDM_NONE, ROBOT, Traffic
from cbfgen.sim.noise import NoiseBlocks, NoiseStream
from cbfgen.sim.tick import LatestStep, Tick
from cbfgen.studies.flow.draws import ELL, LANES, FlowTrial

__all__ = ["FlowBatch", "FlowView", "NOISE_SD", "ROBOT_A_MIN", "ROBOT_A_MAX", "LANE_CHANGE_INTERVAL_S",
           "ROBOT_IDM"]

#: Standard deviation of the noise on the humans' accelerations (m/s², docs/design.md §7's, as NoiseConfig has it).
NOISE_SD = NoiseConfig().accel
#: Robot acceleration limits (m/s², docs/design.md §4); the robots' IDM is clipped to them.
ROBOT_A_MIN, ROBOT_A_MAX = -4.0, 2.0
#: A human changes lanes at most once per this interval (s, docs/design.md §2).
LANE_CHANGE_INTERVAL_S = 2.0
#: The robots' IDM, and the controller's model of every human: the normal set (docs/design.md §6) at
#: the car's desired speed.
ROBOT_IDM = IDM.normal()
_KIND = {Kind.ROBOT: ROBOT, Kind.HUMAN: HUMAN, Kind.BACKGROUND: BACKGROUND}


class FlowView:
    """One trial of a :class:`FlowBatch` as its planner reads it (plain lists, refreshed every
    step before the planner runs).

    Attributes
    ----------
    p, v, a, lane, leader : list
        The trial's state by car (m, m/s, m/s², lane, leader or −1).
    order : dict
        Lane → its cars, front to back.
    is_robot : list of bool
        Per car, whether a planner drives it (not a human), and False at index −1 (no car).
    nominal : list
        Every car's normal IDM acceleration toward its leader at its nominal desired speed
        (:attr:`v0_nominal`), unclipped: for a human the controller's model of it.
    v0_nominal : ndarray
        The nominal desired speed of every car (its drawn desired speed until a planner changes
        a robot's); read by the batch before the planners act.
    changes : list of tuple
        (t, car, from lane, to lane) of every lane change so far.
    """

    def __init__(self, batch: "FlowBatch", b: int, trial: FlowTrial):
        cars = trial.cars
        self.batch, self.b, self.trial = batch, b, trial
        self.n, self.dt = len(cars), batch.dt
        self.names = [c.name for c in cars]
        self.is_human = [c.kind is Kind.HUMAN for c in cars]
        self.humans = [i for i in range(self.n) if self.is_human[i]]
        self.robots = [i for i in range(self.n) if not self.is_human[i]]
        # Indexed by a car or −1 (no car: the last entry), so a role's test needs no j >= 0.
        self.is_robot = [not human for human in self.is_human] + [False]
        self.desired = [c.desired for c in cars]
        self.dv_th = [c.dv_th if c.kind is Kind.HUMAN else 0.0 for c in cars]
        self.v0_nominal = batch.v0_nominal[b]
        self._drive_v0 = batch._drive_v0[b]  # this trial's row of the step's drive_idm speeds
        self.changes: list[tuple[float, int, int, int]] = []
        self.k, self.t = 0, 0.0

    def refresh(self) -> None:
        """Read this trial's state (alone; :meth:`FlowBatch.refresh_views` does every trial)."""
        batch, b, n = self.batch, self.b, self.n
        traffic = batch.traffic
        self._read(batch, traffic.p[b, :n].tolist(), traffic.v[b, :n].tolist(), traffic.a[b, :n].tolist(),
                   traffic.lane[b, :n].tolist(), traffic.leader[b, :n].tolist(), traffic.order[b].tolist(),
                   traffic.lane_start[b].tolist())
        self.nominal = batch.nominal[b, :n].tolist()

    def _read(self, batch: "FlowBatch", p, v, a, lane, leader, order, start) -> None:
        # The rows may be the batch's full width N (slots past n are never indexed).
        self.k, self.t = batch.k, batch.k * batch.dt
        self.p, self.v, self.a, self.lane, self.leader = p, v, a, lane, leader
        self._order, self._start = order, start  # sliced per lane on demand (lane_cars)

    @property
    def order(self) -> dict[int, list[int]]:
        return {lane: self.lane_cars(lane) for lane in range(1, LANES + 1)}

    def lane_cars(self, lane: int) -> list[int]:
        """The cars of ``lane``, front to back."""
        return self._order[self._start[lane]:self._start[lane + 1]]

    @property
    def collisions(self) -> int:
        return int(self.batch.collisions[self.b])

    def neighbours(self, i: int, lane: int) -> tuple[int, int]:
        """The nearest cars ahead of (p > p_i) and behind (p ≤ p_i) car i in ``lane``, −1 for none."""
        front, pi, p = -1, self.p[i], self.p
        for j in self.lane_cars(lane):
            if j == i:
                continue
            if p[j] > pi:
                front = j
            else:
                return front, j
        return front, -1

    def drive_idm(self, i: int, v0: float) -> None:
        """Command robot i, this step, to drive its normal IDM toward its leader at desired speed
        ``v0`` (the core's formula), clipped to the robot limits. The value is written into the
        step's u after every planner of the batch has run, by one core call for all of them
        (:meth:`FlowBatch.step`), before ``settle`` reads u."""
        self._drive_v0[i] = v0
        self.batch._drive_cars[0].append(self.b)
        self.batch._drive_cars[1].append(i)


class FlowBatch:
    """B flow trials stepped in lockstep on the core.

    Parameters
    ----------
    trials : list of FlowTrial
    noise_seeds : list of int
        Each trial's seed of its N(0, 0.2) acceleration noise (one draw per human per step, in
        car order: the trial's own stream, whatever else is in the batch).
    horizon_s, dt : float
    """

    def __init__(self, trials: list[FlowTrial], noise_seeds: list[int], horizon_s: float, dt: float):
        self.trials, self.dt = trials, dt
        self.steps, self.k = int(round(horizon_s / dt)), 0
        B, N = len(trials), max(len(t.cars) for t in trials)
        kind = np.full((B, N), ABSENT)
        lane, p, v = np.ones((B, N), dtype=int), np.zeros((B, N)), np.zeros((B, N))
        params = {k: np.zeros((B, N)) for k in HUMAN_PARAMS}
        params["b_max"][:] = params["a_max"][:] = params["v0"][:] = params["T"][:] = 1.0  # unused slots stay finite
        params["idm"] = np.full((B, N), IDM_NONE, dtype=np.intc)
        self.v0_nominal = np.ones((B, N))
        for b, trial in enumerate(trials):
            for i, c in enumerate(trial.cars):
                kind[b, i], lane[b, i], p[b, i], v[b, i] = _KIND[c.kind], c.lane, c.p, c.v
                self.v0_nominal[b, i] = c.desired
                if c.kind is Kind.HUMAN:
                    for name, value in c.idm.parameter_defaults().items():
                        params[name][b, i] = value
                    params["delta"][b, i], params["s_min"][b, i], params["dv_th"][b, i] = c.idm.delta, c.s_min, c.dv_th
                    params["idm"][b, i] = IDM_FORM_CODES[c.idm.form]
        self.traffic = Traffic(kind, lane, p, v, LANES, ELL, dt, params, incentive=True,
                               lane_change_interval_s=LANE_CHANGE_INTERVAL_S)
        self.human = kind == HUMAN
        self.robot = kind == ROBOT
        humans = [np.flatnonzero(self.human[b]) for b in range(B)]
        #: (B, N) rows of step k's noise of every trial's humans (each from its own stream), 0 elsewhere
        self.noise = NoiseBlocks([NoiseStream(np.random.default_rng(s), NOISE_SD, h.size, self.steps)
                                  for s, h in zip(noise_seeds, humans)], self.steps, columns=humans, width=N)
        self._all = np.ascontiguousarray(np.where(kind == ABSENT, -1, np.arange(N)[None, :]), dtype=np.intc)
        i = ROBOT_IDM
        self._nominal = self.traffic.bind_idm_cars(self._all, self.v0_nominal, i.T, i.s0, i.a_max, i.b_max, i.delta)
        # FlowView.drive_idm: the cars' IDM at the speeds the planners ask for this step (written
        # in place into _drive_v0; every car is evaluated, the ones that asked are used), and the
        # (trials, cars) that asked.
        self._drive_v0 = np.ones((B, N))
        self._drive = self.traffic.bind_idm_cars(self._all, self._drive_v0, i.T, i.s0, i.a_max, i.b_max, i.delta,
                                                 clip=(ROBOT_A_MIN, ROBOT_A_MAX), form=i.form)
        self._drive_cars: tuple[list[int], list[int]] = ([], [])
        self.collisions = np.zeros(B, dtype=int)
        self.views = [FlowView(self, b, t) for b, t in enumerate(trials)]
        self.nominal = np.zeros((B, N))
        # The tick: every slot bound as a robot's (u, (B, N)) and a noisy car's; the records are
        # the views' and the statistics', so the core's log keeps the latest step only.
        slots, rows = np.arange(N), LatestStep()
        self.u = np.zeros((B, N))
        log = {name: np.zeros((rows.rows(self.steps), B, N)) for name in ("p", "v", "a", "lane", "f")}
        self.traffic.bind_run(slots, slots, np.zeros((B, 3 * N)), self.u, log)
        self.tick = Tick(self.traffic, BuiltinEngine(), self, rows, self.noise)
        self._drives, self._settle = None, None

    def refresh_views(self) -> None:
        """Every trial's :class:`FlowView` at the current state: one list conversion per array for
        the whole batch (each view reads its row), not one per trial."""
        t = self.traffic
        rows = (t.p.tolist(), t.v.tolist(), t.a.tolist(), t.lane.tolist(), t.leader.tolist(), t.order.tolist(),
                t.lane_start.tolist())
        for view, *row in zip(self.views, *rows):
            view._read(self, *row)

    def _drive_idm(self, u: np.ndarray) -> None:
        """Write this step's :meth:`FlowView.drive_idm` commands into ``u`` (B, N): one core call
        (cbf_idm_cars: cbf_idm_value and the clip) for every car at the requested speeds, of which
        the requesting cars' are taken."""
        cars, self._drive_cars = self._drive_cars, ([], [])
        u[cars] = self._drive()[cars]

    def step(self, drives=None, settle=None) -> None:
        """One tick: every car decides on the state at t, then the world steps.

        ``drives`` (one planner per trial, or None) is called as ``drive.prepare(view)`` and
        ``drive(view, u)``; ``u`` holds the robots' IDM at their nominal speed (clipped), which
        the planner may override. Without drives the robots drive that IDM. ``settle(batch, u)``,
        if given, runs after every drive, on the (B, N) array ``u`` of this step's commands (the
        planners' deferred QPs, solved for all trials at once), before the world steps.
        """
        traffic, k = self.traffic, self.k
        self._drives, self._settle = drives, settle
        out = self.tick.step(k)
        if out.lane_changes:
            for b, i in zip(*np.nonzero(traffic.changed)):
                self.views[b].changes.append(((k + 1) * self.dt, int(i), int(traffic.changed[b, i]),
                                              int(traffic.lane[b, i])))
        self.collisions += traffic.n_new
        self.k += 1

    def decide(self, k: int, t: float) -> None:
        """Phase 1 for the robots (:class:`cbfgen.sim.tick.Robots`): the planners of this step's
        :meth:`step`, or the robots' IDM, into the bound u."""
        drives, settle = self._drives, self._settle
        if drives is not None:
            self.refresh_views()
            for drive, view in zip(drives, self.views):
                drive.prepare(view)
        self.nominal = self._nominal()
        u = np.clip(self.nominal, ROBOT_A_MIN, ROBOT_A_MAX)
        if drives is not None:
            rows, nominal = u.tolist(), self.nominal.tolist()
            for drive, view, row, nominal_row in zip(drives, self.views, rows, nominal):
                view.nominal = nominal_row
                drive(view, row)
            u = np.array(rows)
            if self._drive_cars[0]:
                self._drive_idm(u)
            if settle is not None:
                settle(self, u)
        np.copyto(self.u, u)  # the robots' slots of it: humans and absent slots keep f or 0


def _metrics(batch: FlowBatch) -> tuple[np.ndarray, np.ndarray]:
    """Per trial: the mean speed of all cars, and the mean (desired − actual) speed of the humans."""
    v = batch.traffic.v
    present = batch.traffic.kind != ABSENT
    desired = np.where(present, batch.v0_desired, 0.0)
    speed = np.where(present, v, 0.0).sum(axis=1) / present.sum(axis=1)
    gap = np.where(batch.human, desired - v, 0.0).sum(axis=1) / batch.human.sum(axis=1)
    return speed, gap


def run_flow_batch(trials: list[FlowTrial], noise_seeds: list[int], planners=None, horizon_s: float = 120.0,
                   dt: float = 0.01, record_every_s: float = 1.0, settle=None) -> tuple[FlowBatch, list[dict]]:
    """Run trials in lockstep, the robots driven by ``planners`` (one per trial, built as
    ``planner(trial, view)``) or, with None, by their IDM at their own desired speeds;
    ``settle`` is :meth:`FlowBatch.step`'s.

    Returns the batch and, per trial, the common results: the metrics at t = 0 and at the end,
    the mean-speed curve (every ``record_every_s``), the collisions, the lane changes and the
    share of humans in their assigned lane at the end and averaged over the run (sampled every
    ``record_every_s``).
    """
    batch = FlowBatch(trials, noise_seeds, horizon_s, dt)
    batch.v0_desired = batch.v0_nominal.copy()
    drives = None if planners is None else [planners(t, v) for t, v in zip(trials, batch.views)]
    every = max(1, int(round(record_every_s / dt)))
    assigned = np.zeros(batch.human.shape, dtype=int)
    for b, trial in enumerate(trials):
        for i, c in enumerate(trial.cars):
            assigned[b, i] = trial.assigned.get(c.name, 0)
    counted = assigned > 0

    def share() -> np.ndarray:
        return (counted & (batch.traffic.lane == assigned)).sum(axis=1) / counted.sum(axis=1)

    speed0, gap0 = _metrics(batch)
    curves, shares = [speed0], [share()]
    for k in range(batch.steps):
        batch.step(drives, settle)
        if (k + 1) % every == 0:
            curves.append(_metrics(batch)[0])
            shares.append(share())
    speed, gap = _metrics(batch)
    curves, shares, last = np.array(curves), np.array(shares), share()
    results = [{"mean_speed_t0": float(speed0[b]), "speed_gap_t0": float(gap0[b]), "mean_speed_end": float(speed[b]),
                "speed_gap_end": float(gap[b]), "collisions": int(batch.collisions[b]),
                "mean_speed_curve": curves[:, b].tolist(), "in_assigned_lane": float(last[b]),
                "in_assigned_lane_mean": float(shares[:, b].mean()), "lane_changes": len(batch.views[b].changes)}
               for b in range(len(trials))]
    return batch, results
