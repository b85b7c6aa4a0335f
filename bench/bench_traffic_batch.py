"""A lockstep batch of seeds against the same seeds run one by one (issue 20's "the seeds are one
lockstep batch"): the wave ring (a) of ``cbfgen reproduce waves`` — 22 cars on 230 m, the flow set,
uniform start, ``--accel-noise 0.2``, Δt = 0.1 s, 600 s with a 300 s warm-up, one robot — for each
controller, N seeds by :func:`cbfgen.traffic.run_traffic` one at a time and by one
:func:`cbfgen.traffic.run_traffic_batch`, in the same process, alternating, so the ratio is
measured on the same machine minute. It also checks that both give the same wave metrics.

Usage: ``python bench/bench_traffic_batch.py [--seeds 20] [--rounds 3] [--horizon 600]``.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from cbfgen.authoring.loader import load_objective_file
from cbfgen.traffic import TrafficSpec, run_traffic, run_traffic_batch

REPO = Path(__file__).resolve().parent.parent
#: (label, robot share, nominal controller, objective stem or None), as study (a)
CONTROLLERS = (("all human", 0.0, "idm", None), ("followerstopper", 1 / 22, "followerstopper", None),
               ("pi-saturation", 1 / 22, "pi-saturation", None), ("wave_brake over idm", 1 / 22, "idm", "wave_brake"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--horizon", type=float, default=600.0)
    args = parser.parse_args()
    print(f"ring (a), {args.seeds} seeds, {args.horizon:g} s; median of {args.rounds} rounds (wall s)")
    print(f"{'controller':24s} {'one by one':>11s} {'one batch':>10s} {'batch/alone':>12s}")
    for label, share, nominal, objective in CONTROLLERS:
        objectives = [] if objective is None else load_objective_file(
            str(REPO / "objectives" / f"{objective}.py")).scenarios
        specs = [TrafficSpec(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2,
                             dt=0.1, horizon_s=args.horizon, warmup_s=args.horizon / 2, robot_share=share,
                             robot_controller=nominal, seed=s) for s in range(args.seeds)]
        run_traffic(specs[0], objectives, progress=False)  # compiled and warm before any timing
        alone, batch = [], []
        for _ in range(args.rounds):
            tic = time.perf_counter()
            singles = [run_traffic(s, objectives, progress=False) for s in specs]
            alone.append(time.perf_counter() - tic)
            tic = time.perf_counter()
            batched = run_traffic_batch(specs, objectives, progress=False)
            batch.append(time.perf_counter() - tic)
            if [r.summary["waves"] for r in singles] != [r.summary["waves"] for r in batched]:
                raise SystemExit(f"{label}: the batch's wave metrics differ from the runs alone")
        a, b = statistics.median(alone), statistics.median(batch)
        print(f"{label:24s} {a:11.2f} {b:10.2f} {b / a:12.3f}")


if __name__ == "__main__":
    main()
