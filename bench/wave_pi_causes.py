"""Why do the published controllers cut ring (a)'s speed sd by far less than Stern et al. 2018's
50–80 %? One factor at a time away from ring (a) of ``cbfgen reproduce waves``, on development
seeds only (never the reported 0–19), the grid fixed in this file before its first run:

- the reported ring: 22 cars, 230 m, the flow set, uniform start at rest, ``--accel-noise 0.2``,
  Δt = 0.1 s, 600 s with a 300 s warm-up;
- weaker acceleration noise, σ = 0.1 and 0.05 m/s² (0.2 a step of 0.1 s is a strong forcing: the
  waves may re-form as fast as one car can damp them);
- the experiment's track length, 260 m (Stern et al. ran 22 cars on a 260 m ring; 230 m is
  Sugiyama's and the open benchmark's), where the same humans are less unstable;
- a longer measurement, 1,200 s with the same 300 s warm-up (the transient after the robot engages
  weighs less).

For each: all human, FollowerStopper (U the ring's uniform equilibrium speed) and PI with
saturation, one robot, seeds 100–104, each controller's seeds one lockstep batch; the speed sd over
cars and samples after the warm-up, its mean over the seeds, and each controller's cut against all
human on the same seeds. Every candidate is printed; none is chosen.

Usage: ``python bench/wave_pi_causes.py [--seeds 100-104]``.
"""
from __future__ import annotations

import argparse

import numpy as np

from cbfgen.traffic import TrafficSpec, run_traffic_batch

RING = dict(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2, dt=0.1,
            horizon_s=600.0, warmup_s=300.0)
#: (label, what differs from RING)
FACTORS = (("reported ring (a)", {}), ("noise 0.1", {"accel_noise": 0.1}), ("noise 0.05", {"accel_noise": 0.05}),
           ("260 m track", {"length_m": 260.0}), ("1,200 s horizon", {"horizon_s": 1200.0}))
CONTROLLERS = (("all human", 0.0, "idm"), ("followerstopper", 1 / 22, "followerstopper"),
               ("pi-saturation", 1 / 22, "pi-saturation"))


def _seeds(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="100-104", help="development seeds, FIRST-LAST (default 100-104)")
    args = parser.parse_args()
    seeds = _seeds(args.seeds)
    if set(seeds) & set(range(20)):
        raise SystemExit("seeds 0-19 are the reported ones: develop on others")
    print(f"speed sd (m/s) after the warm-up, mean of seeds {seeds[0]}-{seeds[-1]}; cut = 1 - controller / all human")
    print(f"{'factor':20s} {'all human':>10s} {'FS':>7s} {'FS cut':>7s} {'PI':>7s} {'PI cut':>7s} {'collisions':>10s}")
    for label, change in FACTORS:
        sd, collisions = {}, 0
        for name, share, nominal in CONTROLLERS:
            specs = [TrafficSpec(**{**RING, **change}, robot_share=share, robot_controller=nominal, seed=s)
                     for s in seeds]
            results = run_traffic_batch(specs, progress=False)
            sd[name] = np.array([r.summary["waves"]["speed_std"] for r in results])
            collisions += sum(r.summary["waves"]["collisions"] for r in results)
        base = sd["all human"]
        fs, pi = (1.0 - sd[c] / base for c in ("followerstopper", "pi-saturation"))
        print(f"{label:20s} {base.mean():10.3f} {sd['followerstopper'].mean():7.3f} {fs.mean():7.1%} "
              f"{sd['pi-saturation'].mean():7.3f} {pi.mean():7.1%} {collisions:10d}")


if __name__ == "__main__":
    main()
