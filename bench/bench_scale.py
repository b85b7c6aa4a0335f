"""Wall time per simulated second of ``cbfgen traffic`` on the built-in engine and in SUMO (issue 13's targets).

N cars on 3 lanes of the default ring (25 cars per km per lane), a third of them robots running
``objectives/harmonize.py`` wherever it matches, docs/design.md §7's noise, Δt = 0.01 s, the standard
IDM. Same-run baselines at each N: the same traffic with IDM robots (no QP: the core's share) and
with no robots. The targets: linear in N (the 1000-car figure at most 12× the 100-car one) and
300 cars at ≥ 10× real time with the robots' QP solved every step (the QP runs for every robot
an instance matches — a robot with no human directly behind it has nothing to keep within
bounds and drives IDM; the table says how many robots that is).

The shapes are compiled (or loaded from the cache) before the clock starts. Each figure is the
median of ``--repeat`` runs of ``--horizon`` simulated seconds.

With ``--engine sumo`` the same traffic (the same draws and role controller) also runs in SUMO
through libsumo (``cbfgen traffic --engine sumo``) and the table gives SUMO's wall time per
simulated second, the part of it inside SUMO's own ``simulationStep``, and the factor SUMO /
built-in with the role objective, both measured in the same run at each N, one after the other
(so that the machine's load is about the same for both). ``--large-horizon`` gives the cars from
1000 on a shorter horizon.

Usage: ``python bench/bench_scale.py [--cars 30 100 300 1000] [--horizon 3] [--repeat 3]
[--engine builtin|sumo] [--large-horizon S]``.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from cbfgen.authoring.loader import load_objective_file
from cbfgen.traffic import TrafficSpec, run_traffic

REPO = Path(__file__).resolve().parent.parent


def per_second(spec: TrafficSpec, objectives, repeat: int, run=run_traffic) -> tuple[float, dict]:
    """Median wall seconds per simulated second (of ``run``: the built-in engine or SUMO), and
    the summary of the median run."""
    runs = sorted((run(spec, objectives, progress=False).summary for _ in range(repeat)), key=lambda s: s["wall_s"])
    summary = runs[len(runs) // 2]
    return summary["wall_s"] / spec.horizon_s, summary


def sumo_table(args, harmonize) -> None:
    """Built-in and SUMO, the same traffic, at each N."""
    from cbfgen.traffic import run_traffic_sumo

    print(f"{'cars':>5} {'horizon':>7} {'builtin s/s':>11} {'sumo s/s':>9} {'in SUMO':>8} {'factor':>7} "
          f"{'SUMO RT x':>9} {'sumo ms/step':>12} {'lane chg b/s':>12}")
    for n in args.cars:
        horizon = args.large_horizon if n >= 1000 and args.large_horizon else args.horizon
        spec = TrafficSpec(cars=n, lanes=3, robot_share=1 / 3, horizon_s=horizon, dt=0.01, seed=0, noise=True)
        builtin, b = per_second(spec, [harmonize], args.repeat)
        sumo, s = per_second(spec, [harmonize], args.repeat, run_traffic_sumo)
        inside = s["sumo_step_wall_s"] / horizon
        print(f"{n:>5} {horizon:>6g}s {builtin:>11.4f} {sumo:>9.4f} {inside:>8.4f} {sumo / builtin:>6.1f}x "
              f"{1 / sumo:>9.1f} {1e3 * sumo * spec.dt:>12.3f} {b['lane_changes']:>5}/{s['lane_changes']:<6}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, nargs="+", default=[30, 100, 300, 1000])
    parser.add_argument("--horizon", type=float, default=3.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--engine", choices=("builtin", "sumo"), default="builtin",
                        help="sumo: also SUMO on the same traffic, and the factor against the built-in engine")
    parser.add_argument("--large-horizon", type=float, metavar="S",
                        help="the horizon for 1000 cars and more (default: --horizon)")
    args = parser.parse_args()
    (harmonize,) = load_objective_file(str(REPO / "objectives" / "harmonize.py")).scenarios
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; horizon {args.horizon:g} s, "
          f"median of {args.repeat}")
    if args.engine == "sumo":
        sumo_table(args, harmonize)
        print(f"load average {os.getloadavg()[0]:.1f} at the end")
        return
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
