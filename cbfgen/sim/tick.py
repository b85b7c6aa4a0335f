"""The tick of docs/design.md §2, written once: every car decides on the state at t, then the world steps.

:class:`Tick` is the step order of every run — scenarios and their batches
(:class:`cbfgen.sim.batch.BatchRun`, and so the gym environments), ``cbfgen traffic`` on every
engine, the flow study — over the simulator core's (trials, cars) arrays and an
:class:`~cbfgen.sim.engine.Engine`:

Phase 1, on the state at t (nothing moves):

1. the core's part, one call (:meth:`Traffic.tick_decide`): the IDM humans' f, the robots' IDM
   jobs (:meth:`Traffic.idm_each_step`) and, when the engine uses docs/design.md §2's rule, the humans'
   lane-change proposals;
2. the humans of other models, their f from generated code (the ``humans`` hook,
   :class:`cbfgen.sim.humans.HumanModels`);
3. an observer, what the robots' controllers see of the state (the ``observer`` hook: an
   estimate in place of a measurement, :mod:`cbfgen.studies.aggressive.estimators`);
4. the robots' controls (a :class:`Robots`: a scenario's controllers and policy, traffic's role
   objectives, the flow study's planners, a gym action filter), into the core's u buffer.

Phase 2: ``engine.step``, which composes the accelerations (the humans' f with their noise, the
robots' u, 0 for background cars), applies the lane changes, moves the world, finds the leaders
and the collisions and records the new state. The tick returns what happened
(:class:`~cbfgen.sim.engine.StepOutcome`); what a run does about it (a new derivation for new
leaders, the log's events, an error for a non-finite state) is the run's.

Which log row a step writes is the run's :class:`Rows`: :class:`WholeRun` keeps every step,
:class:`LatestStep` only the last (for runs whose own records read the core's arrays).
"""
from __future__ import annotations

import time
from typing import Callable, Protocol

from cbfgen.errors import ObjectiveError
from cbfgen.sim.core import Traffic
from cbfgen.sim.engine import Engine, StepOutcome
from cbfgen.sim.noise import NoiseBlocks

__all__ = ["Tick", "Robots", "Rows", "WholeRun", "LatestStep", "SimulationError"]


class SimulationError(ObjectiveError):
    """A run that cannot go on (a non-finite state), with the step and car named."""


class Robots(Protocol):
    """Phase 1 for the robots."""

    def decide(self, k: int, t: float) -> None:
        """Write the robots' accelerations of step k (on the state at t) into the core's u
        buffer (:meth:`Traffic.bind_run`'s ``u``)."""


class Rows(Protocol):
    """Which rows of the core's log (:meth:`Traffic.bind_run`'s ``log``) a step writes."""

    #: Step k's humans' f go into row ``k * stride``, the state after the step into the next
    #: row (an attribute, not a method: the tick reads it every step of runs of 8 µs steps).
    stride: int

    def rows(self, steps: int) -> int:
        """How many rows the log of a run of ``steps`` steps needs."""


class WholeRun:
    """Every step its own rows: row k holds the state at t = k Δt (and step k's f); steps + 1 rows."""

    stride = 1

    def rows(self, steps: int) -> int:
        return steps + 1


class LatestStep:
    """Only the latest step: row 0 its f, row 1 the state after it; two rows whatever the length
    of the run. For runs that keep records of their own from the core's arrays (``cbfgen traffic``,
    the flow study)."""

    stride = 0

    def rows(self, steps: int) -> int:
        return 2


class Tick:
    """docs/design.md §2's step order over a core and an engine (module docstring).

    Parameters
    ----------
    traffic : Traffic
        The core, its run bound (:meth:`Traffic.bind_run`: robots, noisy cars, state vector, u
        buffer, log).
    engine : Engine
        Phase 2; started.
    robots : Robots
        The robots' controls of every step.
    rows : Rows
        Which log rows the steps write.
    noise : NoiseBlocks, optional
        The acceleration noise of the noisy cars, (B, W) per step (None: noise-free).
    humans : callable, optional
        ``humans(k, t)`` fills ``traffic.f`` of the humans the core does not drive by IDM.
    observer : callable, optional
        ``observer(k)``, just before the robots decide (what their controllers see).

    Attributes
    ----------
    engine_s : float
        Wall time spent in phase 2 so far (s).
    """

    def __init__(self, traffic: Traffic, engine: Engine, robots: Robots, rows: Rows, noise: NoiseBlocks | None = None,
                 humans: Callable[[int, float], None] | None = None,
                 observer: Callable[[int], None] | None = None):
        self.traffic, self.engine, self.robots, self.rows = traffic, engine, robots, rows
        self.noise, self.humans, self.observer = noise, humans, observer
        self.dt = traffic.dt
        self.rule_lane_changes, self.stride = engine.rule_lane_changes, rows.stride  # fixed for the run
        self.engine_s = 0.0

    def step(self, k: int) -> StepOutcome:
        """Step k: every car decides on the state at t = k Δt, then the world steps to t + Δt."""
        traffic, engine, t = self.traffic, self.engine, k * self.dt
        # Phase 1: every car decides on the state at t.
        decided = traffic.tick_decide(t, self.rule_lane_changes)
        if self.humans is not None:
            self.humans(k, t)
        if self.observer is not None:
            self.observer(k)
        self.robots.decide(k, t)
        # Phase 2: the world steps (the lane changes decided at t apply in car order, each
        # re-checked, docs/design.md §2, then the motion).
        tic = time.perf_counter()
        outcome = engine.step(traffic, k, t, decided, self.noise, k * self.stride)
        self.engine_s += time.perf_counter() - tic
        return outcome
