"""B episodes of one scenario on the simulator's one run loop, the robots' QP as an action filter.

:class:`Trials` is what both environments of :mod:`cbfgen.gym` stand on. It drives a
:class:`cbfgen.sim.batch.BatchRun` — the tick of docs/design.md §2 (every car decides on the state at t,
then the world steps), its controller, core and log — and gives that run the actions as the
robots' external controls (:attr:`cbfgen.sim.policy.RobotPolicies.external`): each step the QP
of the current topology is solved with J = ‖u − action‖² and its u applied (``filter=True``),
or the action is applied as given and the same QP only solved to report what it would have done
(``filter=False``). The objective is never handed over: the filter stays on for the whole
episode.

Episodes of different trials need not start together (a vector environment resets a trial that
collided while the others drive on). A batch run has one clock and a log of fixed length, so
starting some trials anew builds a new run in which the other trials carry on from their current
state: positions, speeds, measured accelerations, lanes, the time since each human's last lane
change, their drawn parameters, the robots' nominal speeds and the rest of their noise stream.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cbfgen.authoring.dsl import Scenario
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import compile_objective
from cbfgen.engines.builtin import BuiltinEngine
from cbfgen.errors import InternalError
from cbfgen.model import HUMAN_PARAMS
from cbfgen.sim.batch import BatchRun
from cbfgen.sim.config import NoiseConfig, RunOptions
from cbfgen.sim.noise import NoiseStream, draw_run_noise
from cbfgen.sim.policy import MODE_CODES
from cbfgen.sim.run import checked_scenario
from cbfgen.sim.world import World

__all__ = ["Trials", "StepResult", "load_scenario", "MODES"]

#: The filter's modes, by the log's codes.
MODES = {MODE_CODES["hard"]: "hard", MODE_CODES["relaxed"]: "relaxed", MODE_CODES["fallback"]: "fallback"}

def load_scenario(objective, scenario: str | None = None) -> Scenario:
    """The scenario an environment runs.

    Parameters
    ----------
    objective : str, path or Scenario
        An objective file (``objectives/m1.py``) or a scenario built in Python.
    scenario : str, optional
        Which scenario of a file that defines several (by name).

    Raises
    ------
    ValueError
        For a file that cannot be loaded (:class:`cbfgen.errors.ObjectiveError`, a
        ``ValueError``), an unknown scenario name, or one of several scenarios not chosen.
    """
    if isinstance(objective, Scenario):
        return objective
    if not isinstance(objective, (str, Path)):
        raise ValueError(f"objective must be an objective file or a cbfgen.Scenario, got {type(objective).__name__}")
    scenarios = {s.name: s for s in load_objective_file(str(objective)).scenarios}
    if scenario is not None:
        if scenario not in scenarios:
            raise ValueError(f"{objective}: no scenario {scenario!r} (it defines {', '.join(scenarios)})")
        return scenarios[scenario]
    if len(scenarios) > 1:
        raise ValueError(f"{objective} defines several scenarios ({', '.join(scenarios)}): pass scenario=NAME")
    return next(iter(scenarios.values()))


class _Offset:
    """A trial's episode noise stream read from its step ``offset`` on (in a run built
    mid-episode), zeros past the episode's end (rows a batch reads ahead but never uses)."""

    def __init__(self, stream: NoiseStream, offset: int):
        self.stream, self.offset, self.width = stream, offset, stream.width
        self._zeros = np.zeros(stream.width)

    def row(self, k: int) -> np.ndarray:
        j = k + self.offset
        return self.stream.row(j) if j < self.stream.steps else self._zeros

    def rows(self, k: int, size: int) -> np.ndarray:
        """(size, width): :meth:`row` of steps k … k + size − 1 (as NoiseStream.rows)."""
        j = k + self.offset
        n = max(0, min(size, self.stream.steps - j))
        out = np.zeros((size, self.width))
        if n:
            out[:n] = self.stream.rows(j, n)
        return out


@dataclass
class StepResult:
    """What one step did in every trial (arrays over the B trials).

    Attributes
    ----------
    obs : (B, 3N) array
        The state after the step, in the manifest's order.
    u : (B, R) array
        The robots' applied accelerations.
    u_filter : (B, R) array
        The filter's u (equal to ``u`` with the filter on).
    mode : list of str
        "hard", "relaxed" or "fallback": how the filter's u was obtained.
    psi : (B, NC) array
        ψ after the step (NaN where it cannot be evaluated).
    lane_changes : list of list of dict
        Each trial's lane changes of the step: ``{"car", "from", "to"}``.
    collisions : list of list of tuple
        The pairs of cars that started touching in the step.
    """

    obs: np.ndarray
    u: np.ndarray
    u_filter: np.ndarray
    mode: list
    psi: np.ndarray
    lane_changes: list
    collisions: list


class Trials:
    """B episodes of a scenario, started and stepped on one batch run.

    Parameters
    ----------
    scenario : Scenario
    B : int
        Number of trials.
    horizon_s : float, optional
        Episode length (default: the horizon of the scenario's ``sc.simulate``, which it must
        have, as for ``cbfgen simulate``).
    noise : NoiseConfig, bool or None
        docs/design.md §7's noise (``True``: :class:`cbfgen.sim.NoiseConfig` defaults), as
        ``cbfgen simulate --noise``.
    filter : bool
        Apply the filter's u (default) or the action as given.
    generated, qp : as :class:`cbfgen.sim.RunOptions`
    cache_dir : path, optional
        cbfgen's compile cache.

    Raises
    ------
    ValueError
        :class:`cbfgen.errors.ObjectiveError` for a scenario without robots, without
        ``sc.simulate`` or initial states, or a horizon that is not positive.
    """

    def __init__(self, scenario: Scenario, B: int = 1, horizon_s: float | None = None, noise=None,
                 filter: bool = True, generated: str = "c", qp: str = "clarabel", cache_dir=None):
        self.scenario = scenario
        # The checks of `cbfgen simulate` (a simulate spec, initial states, the horizon), raised
        # as ObjectiveError (a ValueError); building fails for a scenario without robots.
        spec, objective, horizon = checked_scenario(scenario, RunOptions(horizon_s=horizon_s))
        self.objective = objective
        steps = int(round(horizon / objective.dt))
        # The filter stays on once the objective holds ("continue": no hand-over).
        self.spec = replace(spec, after="continue")
        if generated not in ("c", "python") or qp not in ("clarabel", "c") or (qp == "c" and generated != "c"):
            raise ValueError("generated must be 'c' or 'python', qp 'clarabel' or 'c' (which needs generated='c')")
        self.noise = NoiseConfig() if noise is True else (noise or None)
        if self.noise is not None and not isinstance(self.noise, NoiseConfig):
            raise ValueError(f"noise must be a cbfgen.sim.NoiseConfig, True or None, got {noise!r}")
        self.B, self.steps, self.dt, self.horizon_s = int(B), steps, objective.dt, steps * objective.dt
        self.filter, self.generated, self.qp, self.cache_dir = bool(filter), generated, qp, cache_dir
        self.names = [car.name for car in objective.cars]
        self.robot_names = [car.name for car in objective.robots()]
        # The names of the generated code, whose x the core fills (p, v, a of every car in order).
        manifest = compile_objective(objective, backend=generated, cache_dir=cache_dir).manifest
        self.state_names, self.control_names = list(manifest["state"]), list(manifest["controls"])
        self.constraint_names = [c["name"] for c in manifest["constraints"]]
        if self.state_names != [f"{q}_{name}" for name in self.names for q in "pva"]:
            raise InternalError(f"the manifest's state order {self.state_names} is not the simulator's")
        self.limits = objective.limits
        self.nx, self.nu = 3 * len(self.names), len(self.robot_names)
        self.k = np.zeros(self.B, dtype=int)  # each trial's steps in its episode
        self.streams: list[NoiseStream | None] = [None] * self.B
        self.action = np.zeros((self.B, self.nu))  # the policy's external controls (bound)
        self.run: BatchRun | None = None
        self._j = 0  # steps of the current run

    # -- episodes ------------------------------------------------------------------------------
    def start(self, fresh: np.ndarray, rngs: list, initial: list) -> np.ndarray:
        """Start new episodes in the trials ``fresh`` ((B,) bool), each with its generator (the
        noise draws) and initial positions and speeds (``{"p": {car: m}, "v": {car: m/s}}`` or
        None: the declared ones); the other trials carry on. Returns the state (B, 3N)."""
        old, B = self.run, self.B
        if old is None and not fresh.all():
            raise RuntimeError("the first start must start every trial")
        for b in np.flatnonzero(fresh):  # checked before anything changes
            self._check_initial(initial[b])
        worlds = World.from_objective(self.objective, self.spec, trials=B)
        worlds = worlds if isinstance(worlds, list) else [worlds]
        traffic = worlds[0].traffic
        carried = np.flatnonzero(~fresh)
        if carried.size:  # the same state, on the new run's clock (t = 0 now)
            src = old.traffic
            for name in ("p", "v", "a", "lane", "last_change"):
                getattr(traffic, name)[carried] = getattr(src, name)[carried]
            traffic.last_change[carried] -= self._j * self.dt
            for name in HUMAN_PARAMS:  # a carried-on trial keeps its noisy draws (root follows from them)
                traffic.params[name][carried] = src.params[name][carried]
            for b in carried:  # and their user models' drawn parameters
                worlds[b].model_theta = old.worlds[b].model_theta
        for b in np.flatnonzero(fresh):
            self.k[b] = 0
            for what, values in (initial[b] or {}).items():
                for name, value in values.items():
                    getattr(traffic, what)[b, self.names.index(name)] = float(value)
        if self.noise is not None:  # the draws of `cbfgen simulate --noise` (its own code), in its order
            started = np.flatnonzero(fresh)
            streams = draw_run_noise([worlds[b] for b in started], [rngs[b] for b in started], self.noise, self.steps)
            for b, stream in zip(started, streams):
                self.streams[b] = stream
        traffic.prepare()
        traffic.observe()
        streams = None if self.noise is None else [_Offset(s, int(k)) for s, k in zip(self.streams, self.k)]
        engine = BuiltinEngine()  # the core steps every trial (the tick of every run, cbfgen.sim.tick)
        engine.start(traffic, self.names)
        run = BatchRun(self.scenario, self.objective, worlds, streams, self.noise is not None and self.noise.background,
                       self.filter, "external", self.generated, self.qp, int(self.steps - self.k.min()),
                       engine, self.spec, self.cache_dir)
        run.policy.external = self.action
        if carried.size:
            run.nominal.v_initial[carried] = old.nominal.v_initial[carried]
        run.start()
        self.run, self._j = run, 0
        self._seen = [0] * B  # lane-change events and collisions already reported, per trial
        self._hits = [0] * B
        return run.X.copy()

    def _check_initial(self, initial: dict | None) -> None:
        for what, values in (initial or {}).items():
            if what not in ("p", "v") or not isinstance(values, dict):
                raise ValueError(f"initial state: give 'p' and 'v' as {{car: value}}, got {what!r}: {values!r}")
            for name, value in values.items():
                if name not in self.names:
                    raise ValueError(f"initial state: no car {name!r} (cars: {', '.join(self.names)})")
                if not np.isfinite(float(value)) or (what == "v" and float(value) < 0):
                    bound = " and >= 0" if what == "v" else ""
                    raise ValueError(f"initial state: {what} of {name} must be finite{bound}, got {value!r}")

    # -- a step --------------------------------------------------------------------------------
    def check_action(self, action, batched: bool) -> np.ndarray:
        """The action as a (B, R) float array, clipped to the acceleration limits.

        Raises
        ------
        ValueError
            For an action of the wrong shape or with a NaN or infinite entry (naming the shape
            expected).
        """
        shape = (self.B, self.nu) if batched else (self.nu,)
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"the action must be an array of shape {shape} (the robots' nominal accelerations, "
                             f"m/s²), got {action!r}") from None
        if a.shape != shape:
            each = " per environment" if batched else ""
            raise ValueError(f"the action must have shape {shape} (the nominal accelerations of "
                             f"{', '.join(self.robot_names)}{each}), got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"the action (shape {shape}) has a NaN or infinite entry: {a.tolist()}")
        return np.clip(a.reshape(self.B, self.nu), self.limits.a_min, self.limits.a_max)

    def step(self, action: np.ndarray) -> StepResult:
        """One tick of every trial with the (B, R) ``action`` (from :meth:`check_action`)."""
        run, j = self.run, self._j
        np.copyto(self.action, action)
        report = None
        if not self.filter:  # what the filter would do, at the state the robots decide on
            report = [run.controllers[b].control(run.worlds[b].v[run.robots], self.action[b]) for b in range(self.B)]
        run.step(j)
        self._j += 1
        self.k += 1
        u = run.log.u[j].copy()
        if report is None:
            u_filter, modes = u, [MODES[int(c)] for c in np.broadcast_to(run.log.mode[j], self.B)]
        else:
            u_filter = np.array([action[b] if r is None else r.u for b, r in enumerate(report)])
            modes = ["fallback" if r is None else r.mode for r in report]
        changes, collisions = [], []
        for b, log in enumerate(run.logs):
            changes.append([{"car": e.car, "from": e.from_lane, "to": e.to_lane} for e in log.events[self._seen[b]:]])
            collisions.append([tuple(c["cars"]) for c in log.collision_events[self._hits[b]:]])
            self._seen[b], self._hits[b] = len(log.events), len(log.collision_events)
        return StepResult(run.X.copy(), u, u_filter, modes, run.log.psi[j + 1].copy(), changes, collisions)

    def psi(self) -> np.ndarray:
        """ψ (B, NC) at the current state."""
        return self.run.log.psi[self._j].copy()

    def lanes(self) -> np.ndarray:
        """Every car's lane (B, N) at the current state."""
        return self.run.traffic.lane.astype(int)
