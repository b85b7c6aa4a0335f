"""Per-step cost of a scenario in SUMO against the built-in engine, in the same run.

For each scenario, ``cbfgen.sim.simulate`` runs it on the built-in engine and in SUMO (libsumo,
and TraCI over a socket), alternating for R rounds; each run's summary says how much of its wall
time went to the controller (generated A, b and the Clarabel QP) and to the engine (phase 2:
the built-in integrator, or SUMO's step plus the TraCI calls that set the robots' accelerations,
request lane changes and read the state back). Figures are medians over the rounds, per step.

Usage: ``python bench/bench_sumo.py [--rounds R] [--scenarios s1 m1 ...] [--backend clarabel|c]``.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from cbfgen.authoring.loader import load_objective_file
from cbfgen.sim import RunOptions, simulate

REPO = Path(__file__).resolve().parent.parent
ENGINES = (("built-in", {}), ("SUMO libsumo", {"engine": "sumo", "sumo_api": "libsumo"}),
           ("SUMO TraCI", {"engine": "sumo", "sumo_api": "traci"}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--scenarios", nargs="+", default=["s1", "m1", "sm3"])
    parser.add_argument("--backend", choices=("clarabel", "c"), default="clarabel",
                        help="who solves the QP (default Clarabel)")
    args = parser.parse_args()
    cache = Path(tempfile.mkdtemp(prefix="cbfgen-bench-"))
    print(f"QP solved by {args.backend}; medians of {args.rounds} rounds; µs per step")
    print(f"{'scenario':8} {'engine':14} {'total':>8} {'engine':>8} {'controller':>10} {'rest':>7} "
          f"{'engine share':>12} {'vs built-in':>11}")
    for name in args.scenarios:
        (scenario,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
        samples = {label: [] for label, _ in ENGINES}
        simulate(scenario, RunOptions(qp=args.backend), cache_dir=cache)  # warm: every topology compiled
        for _ in range(args.rounds):
            for label, extra in ENGINES:
                s = simulate(scenario, RunOptions(qp=args.backend, **extra), cache_dir=cache).summary
                samples[label].append((s["wall_s"], s["engine_s"], s["controller_s"], s["steps"]))
        base = None
        for label, _ in ENGINES:
            wall, engine, controller, steps = (statistics.median(x[i] for x in samples[label]) for i in range(4))
            per = 1e6 / steps
            base = base or wall
            print(f"{name:8} {label:14} {wall * per:8.1f} {engine * per:8.1f} {controller * per:10.1f} "
                  f"{(wall - engine - controller) * per:7.1f} {engine / wall:12.0%} {wall / base:10.2f}x")


if __name__ == "__main__":
    main()
