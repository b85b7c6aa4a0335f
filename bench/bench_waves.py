"""The wave ring's targets of issue 20 (benchmarks, not timed tests): does the all-human ``flow`` ring
form waves, and how much does one robot on FollowerStopper or PI with saturation cut the speed sd?

The ring (fixed before any run of this script): 22 cars on 230 m, one lane, ``--humans flow``,
``--start uniform`` (at rest), ``--accel-noise 0.2``, Δt = 0.1 s, 600 s with a 300 s warm-up (the
robot drives the humans' IDM until then and its controller engages at 300 s; every statistic is
over 300–600 s). Controllers: all human (``--robot-share 0``), FollowerStopper (U: the ring's
uniform equilibrium speed, 3.45 m/s) and PI with saturation, one robot each (``--robot-share
0.0455``), the two wave objectives (objectives/wave_brake.py, wave_chain.py, settings chosen by
bench/wave_objectives_grid.py) over IDM, and wave_brake (the lower development speed sd of the
two) over FollowerStopper (the better published law here), paired by seed. Each run is what

    cbfgen traffic --cars 22 --lanes 1 --length 230 --humans flow --start uniform --accel-noise 0.2 \\
        --dt 0.1 --horizon 600 --warmup 300 --robot-share R --robot-controller C --seed S

writes into ``summary.json``.

Usage: ``python bench/bench_waves.py [--seeds 0-19] [--horizon 600] [--warmup 300]``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cbfgen.authoring.loader import load_objective_file
from cbfgen.traffic import TrafficSpec, run_traffic

REPO = Path(__file__).resolve().parent.parent

CONTROLLERS = (("all human", 0.0, "idm", None), ("followerstopper", 1 / 22, "followerstopper", None),
               ("pi-saturation", 1 / 22, "pi-saturation", None), ("wave_brake over idm", 1 / 22, "idm", "wave_brake"),
               ("wave_chain over idm", 1 / 22, "idm", "wave_chain"),
               ("wave_brake over followerstopper", 1 / 22, "followerstopper", "wave_brake"))
METRICS = ("speed_std", "speed_std_across_cars", "mean_speed", "min_speed", "stopped_share", "hard_brakes_per_vkm",
           "energy_per_vkm", "human_jerk", "min_gap", "collisions")


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--horizon", type=float, default=600.0)
    ap.add_argument("--warmup", type=float, default=300.0)
    args = ap.parse_args()
    seeds = seeds_of(args.seeds)
    rows: dict[str, list[dict]] = {}
    started = time.perf_counter()
    for label, share, controller, objective in CONTROLLERS:
        objectives = [] if objective is None else \
            load_objective_file(str(REPO / "objectives" / f"{objective}.py")).scenarios
        for seed in seeds:
            spec = TrafficSpec(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2,
                               dt=0.1, horizon_s=args.horizon, warmup_s=args.warmup, robot_share=share,
                               robot_controller=controller, seed=seed)
            s = run_traffic(spec, objectives, progress=False).summary
            rows.setdefault(label, []).append({**s["waves"], "stable": s["string_stability"]["stable"]})
    wall = time.perf_counter() - started
    print(f"seeds {seeds[0]}-{seeds[-1]}, {len(seeds) * len(CONTROLLERS)} runs, {wall:.1f} s wall")
    print("| controller | " + " | ".join(METRICS) + " | dissipated | string-stable |")
    print("|---" * (len(METRICS) + 3) + "|")
    for label, runs in rows.items():
        cells = [f"{np.mean([r[m] for r in runs]):.3g}" for m in METRICS]
        dissipated = sum(r["dissipation_s"] is not None for r in runs)
        print(f"| {label} | " + " | ".join(cells) + f" | {dissipated}/{len(runs)} | "
              f"{sum(r['stable'] for r in runs)}/{len(runs)} |")
    base = np.array([r["speed_std"] for r in rows["all human"]])
    for label in [c[0] for c in CONTROLLERS[1:]]:
        cut = 1.0 - np.array([r["speed_std"] for r in rows[label]]) / base
        print(f"{label}: speed_std cut by {100 * cut.mean():.1f} % on average (paired by seed; min "
              f"{100 * cut.min():.1f} %, max {100 * cut.max():.1f} %; >= 50 % in {int((cut >= 0.5).sum())} of "
              f"{cut.size} seeds)")


if __name__ == "__main__":
    main()
