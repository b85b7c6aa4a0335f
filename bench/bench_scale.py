"""Wall time per simulated second of ``cbfgen traffic`` on the built-in engine (issue 13's targets).

N cars on 3 lanes of the default ring (25 cars per km per lane), a third of them robots running
``objectives/harmonize.py`` wherever it matches, DESIGN §7's noise, Δt = 0.01 s, the standard
IDM. Same-run baselines at each N: the same traffic with IDM robots (no QP: the core's share) and
with no robots. The targets: linear in N (the 1000-car figure at most 12× the 100-car one) and
300 cars at ≥ 10× real time with the robots' QP solved every step (the QP runs for every robot
an instance matches — a robot with no human directly behind it has nothing to keep within
bounds and drives IDM; the table says how many robots that is).

The shapes are compiled (or loaded from the cache) before the clock starts. Each figure is the
median of ``--repeat`` runs of ``--horizon`` simulated seconds.

Usage: ``python bench/bench_scale.py [--cars 30 100 300 1000] [--horizon 3] [--repeat 3]``.
"""
from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

from cbfgen.loader import load_objective_file
from cbfgen.traffic import TrafficSpec, run_traffic

REPO = Path(__file__).resolve().parent.parent


def per_second(spec: TrafficSpec, objectives, repeat: int) -> tuple[float, dict]:
    """Median wall seconds per simulated second, and the last run's summary."""
    walls, summary = [], None
    for _ in range(repeat):
        summary = run_traffic(spec, objectives, progress=False).summary
        walls.append(summary["wall_s"] / spec.horizon_s)
    return statistics.median(walls), summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, nargs="+", default=[30, 100, 300, 1000])
    parser.add_argument("--horizon", type=float, default=3.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    (harmonize,) = load_objective_file(str(REPO / "objectives" / "harmonize.py")).scenarios
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; horizon {args.horizon:g} s, "
          f"median of {args.repeat}")
    print(f"{'cars':>5} {'robots':>6} {'QP/step':>7} {'role s/s':>9} {'RT x':>6} {'idm s/s':>8} {'none s/s':>9}"
          f" {'ms/step':>8}")
    rows = {}
    for n in args.cars:
        spec = TrafficSpec(cars=n, lanes=3, robot_share=1 / 3, horizon_s=args.horizon, dt=0.01, seed=0, noise=True)
        role, s = per_second(spec, [harmonize], args.repeat)
        idm, _ = per_second(spec, [], args.repeat)
        none, _ = per_second(TrafficSpec(**{**spec.__dict__, "robot_share": 0.0}), [], args.repeat)
        rows[n] = role
        qp = s["robot_qp_steps"] / spec.steps
        print(f"{n:>5} {s['robots']:>6} {qp:>7.1f} {role:>9.4f} {1 / role:>6.1f} {idm:>8.4f} {none:>9.4f}"
              f" {1e3 * role * spec.dt:>8.3f}")
    if 100 in rows and 1000 in rows:
        print(f"1000 cars / 100 cars: {rows[1000] / rows[100]:.2f}x (target <= 12x)")
    if 300 in rows:
        print(f"300 cars: {1 / rows[300]:.1f}x real time (target >= 10x)")


if __name__ == "__main__":
    main()
