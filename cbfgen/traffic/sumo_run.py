"""One ``cbfgen traffic`` run with SUMO stepping the ring (``--engine sumo``).

The same draws, controller and records as the built-in run (:func:`.run.prepare_run`,
:class:`.log.RunLog`); only who moves the cars differs. Each step:

1. the core's arrays hold SUMO's state at t (:meth:`SumoRing.read`); :meth:`Traffic.observe`
   sorts them and finds every car's leader around the ring and the pairs that touch;
2. :meth:`Traffic.tick_decide` without lane-change decisions: the robots' IDM (their nominal
   driver, and where no instance matches) and the humans' model accelerations f (the
   noise-free IDM of their true parameters on SUMO's state, what the controller is given for a
   human's acceleration, as on the built-in engine; SUMO's IDM drives the humans);
3. the robots' controls (the role objectives' batched QP where they match, IDM elsewhere),
   stopping rather than reversing, set in SUMO (:meth:`SumoRing.step`), which then steps: its
   IDM humans follow and change lanes by LC2013, the robots move by the ballistic update.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from cbfgen.engines.sumo_inputs import sumo_api, sumo_binary
from cbfgen.errors import ObjectiveError
from cbfgen.sim.engine import stop_not_reverse
from cbfgen.sim.run import SimulationError, _progress
from cbfgen.traffic.draws import TrafficSpec
from cbfgen.traffic.log import RunLog, TrafficResult
from cbfgen.traffic.run import prepare_run
from cbfgen.traffic.sumo_ring import SumoRing

__all__ = ["run_traffic_sumo", "check_sumo_spec"]


def check_sumo_spec(spec: TrafficSpec) -> None:
    """One-line errors, before anything runs: an IDM form SUMO does not have, SUMO not installed."""
    if spec.idm_form != "standard":
        raise ObjectiveError(f"--engine sumo drives the humans by SUMO's IDM, which is the standard form: "
                             f"--idm {spec.idm_form} needs the built-in engine")
    sumo_api("auto")
    sumo_binary("netconvert")


def run_traffic_sumo(spec: TrafficSpec, objectives=(), cache_dir=None, progress=None, api: str = "auto",
                     probe=None) -> TrafficResult:
    """Run ``spec`` in SUMO with the role objectives ``objectives`` (as :func:`run_traffic`).

    Parameters
    ----------
    api : {"auto", "libsumo", "traci"}
    probe : callable, optional
        Called as ``probe(k, run, robot_acc, info, sumo)`` once step k's robot accelerations
        are known, before SUMO steps (``run.traffic`` at t = k Δt; ``run``: the
        :class:`~.run.PreparedRun`; ``sumo``: the libsumo/TraCI module, SUMO open), for tests
        that look inside a run.

    Raises
    ------
    ObjectiveError
        For options that cannot make a traffic, and :class:`SumoError` (one line) when SUMO is
        not installed or cannot run the ring.
    SimulationError
        When a car's state becomes NaN or infinite.
    """
    check_sumo_spec(spec)
    run = prepare_run(spec, objectives, cache_dir)
    traffic, robots, humans, controller, noise = run.traffic, run.robots, run.humans, run.controller, run.noise
    steps, dt = spec.steps, spec.dt
    ring = SumoRing(spec, run.draw, api)
    ring.start(traffic)
    try:
        traffic.observe()
        traffic.n_new[:] = 0  # as the built-in engine: pairs touching at t = 0 count when a step finds them
        record = RunLog(spec, run.objectives, traffic, robots, humans)
        bar = _progress(steps, sys.stderr.isatty() if progress is None else progress, "traffic (sumo)")
        lanes = traffic.lane[0].copy()
        started = time.perf_counter()
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for k in range(steps):
                t = k * dt
                traffic.tick_decide(t, False)
                U, info = controller.controls(traffic, k)
                record.before(k, traffic, controller, info)
                acc = stop_not_reverse(traffic.v[0, robots], U[0], dt)
                if probe is not None:
                    probe(k, run, acc, info, ring.traci)
                ring.step(traffic, acc, None if noise is None else noise.row(k), humans)
                if not (np.isfinite(traffic.p).all() and np.isfinite(traffic.v).all()):
                    raise SimulationError(f"step {k + 1} (t = {t + dt:.2f} s): a car's state is NaN or infinite")
                changes = int(np.count_nonzero(traffic.lane[0] != lanes))
                np.copyto(lanes, traffic.lane[0])
                traffic.observe()
                record.after(t + dt, traffic, changes, int(traffic.n_new[0]))
                bar.update(1)
        wall = time.perf_counter() - started
        bar.close()
    finally:
        ring.close()
    result = record.finish(traffic, run.draw.kind, wall, controller, run.objectives, ring.info())
    result.files = {f"sumo/{name}": text for name, text in ring.files.items()}
    return result
