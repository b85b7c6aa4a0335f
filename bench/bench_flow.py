"""CPU seconds per trial of the traffic-flow study, in one process, with the compile cache warm.

For each of the first N trials of seed 0 (120 s at Δt = 0.01 s): the influenced run (the
planner of ``cbfgen/studies/flow_planner.py``, the generated C controller), the counterfactual
on the flow study's list-based stepper, and — the same-run baseline — the same counterfactual
stepped with the simulator's numpy ``World`` and lane-change code (``cbfgen.sim``), the path the
study used before. The trials are run once first so that every configuration shape they meet is
compiled and cached; the timed rounds then only load it.

Usage: ``python bench/bench_flow.py [--trials N] [--cache DIR]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from cbfgen.model import SimulationSpec
from cbfgen.sim.lanes import apply_lane_changes, decide_lane_changes
from cbfgen.sim.world import ROBOT, World, idm_acceleration
from cbfgen.studies.flow import ELL, LANES, draw_trial, run_counterfactual, run_influence


def world_counterfactual(trial, seed: int, horizon_s: float = 120.0, dt: float = 0.01) -> int:
    """The counterfactual on cbfgen.sim's World (numpy per car, per call); returns lane changes."""
    world = World.of_cars(trial.cars, LANES, ELL)
    spec = SimulationSpec(horizon_s=horizon_s, incentive=True)
    rng = np.random.default_rng(seed)
    robots, humans = np.flatnonzero(world.kind == ROBOT), world.human_idx
    v0 = np.array([trial.cars[i].desired for i in robots])
    changes = 0
    leaders = world.leaders()
    for k in range(int(round(horizon_s / dt))):
        acc = np.zeros(world.n)
        acc[humans] = world.human_accelerations(leaders) + rng.normal(0.0, 0.2, humans.size)
        lead = leaders[robots]
        gap = np.where(lead >= 0, world.p[np.maximum(lead, 0)] - world.p[robots] - ELL, np.nan)
        v_lead = np.where(lead >= 0, world.v[np.maximum(lead, 0)], np.nan)
        acc[robots] = np.clip(idm_acceleration(world.v[robots], v0, 1.5, 2.0, 1.4, 2.0, 4, gap, v_lead), -4, 2)
        changes += len(apply_lane_changes(world, decide_lane_changes(world, k * dt, spec), (k + 1) * dt))
        acc = np.where(world.v + acc * dt < 0.0, -world.v / dt, acc)
        world.p, world.v, world.a = world.p + world.v * dt + 0.5 * acc * dt * dt, world.v + acc * dt, acc
        world.colliding_pairs()
        leaders = world.leaders()
    return changes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--cache", default=None, help="compile cache (default: cbfgen's)")
    args = parser.parse_args()
    trials = []
    for k in range(args.trials):
        draw_seed, noise_seed = np.random.SeedSequence([0, k]).generate_state(2)
        trials.append((draw_trial(np.random.default_rng(draw_seed)), int(noise_seed)))
    for trial, seed in trials:  # warm the compile cache for every shape these trials meet
        run_influence(trial, seed, cache_dir=args.cache)
    cost = {"influenced": [], "counterfactual": [], "counterfactual, cbfgen.sim World": []}
    for trial, seed in trials:
        for name, fn in (("influenced", lambda: run_influence(trial, seed, cache_dir=args.cache)),
                         ("counterfactual", lambda: run_counterfactual(trial, seed)),
                         ("counterfactual, cbfgen.sim World", lambda: world_counterfactual(trial, seed))):
            start = time.process_time()
            fn()
            cost[name].append(time.process_time() - start)
    print(f"CPU s per trial over {args.trials} trials of seed 0 (median, min to max):")
    for name, values in cost.items():
        print(f"  {name:34s} {np.median(values):6.3f}  ({min(values):.3f} to {max(values):.3f})")
    both = np.array(cost["influenced"]) + np.array(cost["counterfactual"])
    print(f"  {'trial (influenced + counterfactual)':34s} {np.median(both):6.3f}  mean {both.mean():.3f}")
    ratio = np.median(cost["counterfactual, cbfgen.sim World"]) / np.median(cost["counterfactual"])
    print(f"  stepper speed-up on the counterfactual: {ratio:.1f}x")


if __name__ == "__main__":
    main()
