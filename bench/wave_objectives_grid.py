"""Choosing the settings of the two wave objectives (issue 20 item 5) on development seeds, over a grid
fixed before any run of this script; every candidate is printed (BENCHMARKS.md §14 records them).

The ring is bench/bench_waves.py's (22 cars, 230 m, ``--humans flow``, uniform start at rest,
``--accel-noise 0.2``, Δt = 0.1 s, 600 s with a 300 s warm-up), one robot whose nominal
controller is IDM (the flow set), the objective the CBF filter over it (``cost="nominal"``).

The grid, per objective (objectives/wave_brake.py, objectives/wave_chain.py):

- ``a_min`` ∈ {−0.5, −1.0, −1.5, −2.0} m/s² (how hard the human(s) behind may brake);
- ``s_own`` ∈ {2, 4} m (the robot's own bumper gap to the car ahead);

the poles are the files' (structural). Development seeds 100–104 (never the reported 0–19). The
rule, fixed with the grid: the candidate with the lowest mean ``waves.speed_std`` among those with
no collision on any development seed; it becomes the file's default.

Usage: ``python bench/wave_objectives_grid.py [--seeds 100-104]``.
"""
from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from cbfgen.authoring.loader import load_objective_file
from cbfgen.traffic import TrafficSpec, run_traffic

REPO = Path(__file__).resolve().parent.parent
OBJECTIVES = ("wave_brake", "wave_chain")
GRID = {"a_min": (-0.5, -1.0, -1.5, -2.0), "s_own": (2.0, 4.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="100-104")
    ap.add_argument("--json", metavar="FILE", help="also write every candidate's runs as JSON")
    args = ap.parse_args()
    lo, _, hi = args.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    record = []
    started = time.perf_counter()
    for name in OBJECTIVES:
        (sc,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
        for a_min, s_own in itertools.product(GRID["a_min"], GRID["s_own"]):
            runs = []
            for seed in seeds:
                spec = TrafficSpec(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2,
                                   dt=0.1, horizon_s=600.0, warmup_s=300.0, robot_share=1 / 22, seed=seed)
                s = run_traffic(spec, [sc], progress=False, params=[{"a_min": a_min, "s_own": s_own}]).summary
                runs.append({"seed": seed, **{k: s["waves"][k] for k in ("speed_std", "hard_brakes_per_vkm",
                                                                           "energy_per_vkm", "min_gap", "collisions")},
                             "relaxed_share": s["relaxed_robot_steps"] / max(1, s["robot_qp_steps"])})
            record.append({"objective": name, "a_min": a_min, "s_own": s_own, "runs": runs})
            print(f"| {name} | {a_min:g} | {s_own:g} | {np.mean([r['speed_std'] for r in runs]):.3f} | "
                  f"{np.mean([r['hard_brakes_per_vkm'] for r in runs]):.1f} | "
                  f"{np.mean([r['energy_per_vkm'] for r in runs]):.0f} | {min(r['min_gap'] for r in runs):.2f} | "
                  f"{sum(r['collisions'] for r in runs)} | {np.mean([r['relaxed_share'] for r in runs]):.2f} |",
                  flush=True)
    for name in OBJECTIVES:
        ok = [c for c in record if c["objective"] == name and not any(r["collisions"] for r in c["runs"])]
        best = min(ok, key=lambda c: np.mean([r["speed_std"] for r in c["runs"]])) if ok else None
        print(f"{name}: chosen " + ("nothing (every candidate collided)" if best is None else
                                    f"a_min = {best['a_min']:g}, s_own = {best['s_own']:g}"))
    print(f"{len(record)} candidates x {len(seeds)} seeds, {time.perf_counter() - started:.0f} s wall")
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
