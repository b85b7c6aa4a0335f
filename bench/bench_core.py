"""The simulator core against the simulator it replaced, and how it scales (issue 10).

Three measurements, each against a same-run reference:

1. *Per step outside the controller*, one trial: ``cbfgen.sim.simulate`` on S1 (2 cars), M1 (4)
   and SM3 (6) with the generated C controller, wall time per step minus the controller's
   time per step (``summary.json``'s ``wall_s`` and ``controller_s``). The same runs of the
   tree at ``--baseline`` (default: the last commit before the core), checked out into a
   temporary git worktree and run in a child process with its own cache, give the old figure.
2. *Trials*: the aggressive scenario (3 cars, Δt = 0.1 s, 60 s, noise, C QP) as one lockstep
   batch of B = 1, 10, 100, 1000 trials: CPU time per trial per simulated second.
3. *Cars*: the core alone (humans on IDM with the lane-change rule, no controller) with
   N = 10 … 3000 cars on 3 lanes: time per car per step.

Usage: ``python bench/bench_core.py [--rounds R] [--quick] [--baseline REV ...] [--json FILE]``.
"""
from __future__ import annotations

import argparse
import json
import os
import runpy
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = ("s1", "m1", "sm3")


def per_step_outside_controller(rounds: int, qp: str = "c") -> dict:
    """µs per step: the whole run, the controller, and the rest — wall time (median over rounds)
    and CPU time of the whole ``simulate`` call (its set-up included; the lowest over rounds,
    what a loaded machine disturbs least)."""
    from cbfgen.sim import RunOptions, simulate

    out = {}
    for name in SCENARIOS:
        sc = runpy.run_path(str(REPO / "objectives" / f"{name}.py"))["sc"]
        # the generated C QP where this tree has it, so the controller is the smallest part
        options = RunOptions(qp=qp) if qp else RunOptions()
        simulate(sc, options, progress=False)  # compile and warm up
        totals, controllers, cpu_rest = [], [], []
        for _ in range(rounds):
            tic = time.process_time()
            s = simulate(sc, options, progress=False).summary
            cpu = time.process_time() - tic
            totals.append(s["wall_s"] / s["steps"] * 1e6)
            controllers.append(s["controller_s"] / s["steps"] * 1e6)
            cpu_rest.append((cpu - s["controller_s"]) / s["steps"] * 1e6)
        total, controller = statistics.median(totals), statistics.median(controllers)
        cars = len(sc.build().cars)
        out[name] = {"cars": cars, "total_us": total, "controller_us": controller, "rest_us": total - controller,
                     "cpu_rest_us": min(cpu_rest)}
    return out


def baseline(rev: str, rounds: int) -> dict:
    """The same measurement on the tree at ``rev`` (a temporary worktree, its own cache)."""
    tmp = Path(tempfile.mkdtemp(prefix="cbfgen-baseline-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), rev], check=True,
                   capture_output=True)
    try:
        (tree / "cbfgen" / "templates").symlink_to(tree / "templates")  # what the editable install maps
        env = {**os.environ, "PYTHONPATH": str(tree), "CBFGEN_CACHE": str(tmp / "cache")}
        code = ("import json, sys; sys.path.insert(0, %r); import bench_core as b; "
                "print(json.dumps(b.per_step_outside_controller(%d, qp='c')))" % (str(REPO / "bench"), rounds))
        done = subprocess.run([sys.executable, "-c", code], env=env, cwd=tree, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(done.stderr)
        return json.loads(done.stdout.strip().splitlines()[-1])
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def trials_scaling(sizes, horizon_s: float) -> list[dict]:
    from cbfgen.sim import NoiseConfig, RunOptions
    from cbfgen.sim.run import simulate_batch
    from cbfgen.studies.aggressive.designs import aggressive_scenario

    sc = aggressive_scenario()
    options = RunOptions(noise=NoiseConfig(background=True), horizon_s=horizon_s, qp="c")
    simulate_batch(sc, options, [0])  # warm
    rows = []
    for size in sizes:
        tic = time.process_time()
        simulate_batch(sc, options, list(range(size)))
        cpu = time.process_time() - tic
        rows.append({"trials": size, "cpu_s": cpu, "us_per_trial_per_sim_s": cpu / size / horizon_s * 1e6})
    return rows


def cars_scaling(sizes, steps: int) -> list[dict]:
    from cbfgen.sim.core import HUMAN, Traffic

    rows = []
    for n in sizes:
        rng = np.random.default_rng(0)
        lane = rng.integers(1, 4, (1, n))
        p = np.zeros((1, n))
        for ln in (1, 2, 3):  # 40 m apart in each lane
            members = np.flatnonzero(lane[0] == ln)
            p[0, members] = -40.0 * np.arange(members.size)
        v = rng.uniform(25.0, 30.0, (1, n))
        params = {"v0": rng.uniform(28.0, 38.0, (1, n)), "T": 1.5, "s0": 2.0, "a_max": 1.4, "b_max": 2.0,
                  "delta": 4.0, "s_min": 10.0, "dv_th": 3.0, "idm": True}
        traffic = Traffic(np.full((1, n), HUMAN), lane, p, v, 3, 5.0, 0.1, params)
        tic = time.perf_counter()
        for k in range(steps):
            traffic.acc[:] = traffic.human_idm()
            if traffic.decide(k * 0.1):
                traffic.apply((k + 1) * 0.1)
            traffic.integrate()
            traffic.observe()
        wall = time.perf_counter() - tic
        rows.append({"cars": n, "us_per_step": wall / steps * 1e6, "ns_per_car_step": wall / steps / n * 1e9})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--baseline", nargs="+", default=["a683314"], metavar="REV",
                        help="git revisions to compare with (default: a683314, the simulator before the core)")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    rounds = 2 if args.quick else args.rounds
    new = per_step_outside_controller(rounds)
    olds = {rev: baseline(rev, rounds) for rev in args.baseline}
    print("1. one trial, µs per step (wall: median of %d runs; CPU: lowest): total / controller / rest (wall), "
          "rest (CPU)" % rounds)
    for name in SCENARIOS:
        n = new[name]
        print(f"   {name} ({n['cars']} cars): this tree {n['total_us']:.1f} / {n['controller_us']:.1f} / "
              f"{n['rest_us']:.1f}, CPU {n['cpu_rest_us']:.1f}")
        for rev, old in olds.items():
            o = old[name]
            cpu = (f", CPU {o['cpu_rest_us']:.1f} ({o['cpu_rest_us'] / n['cpu_rest_us']:.1f}x)"
                   if "cpu_rest_us" in o else "")
            print(f"      {rev}: {o['total_us']:.1f} / {o['controller_us']:.1f} / {o['rest_us']:.1f}"
                  f"   rest {rev}/this {o['rest_us'] / n['rest_us']:.1f}x{cpu}")
    trials = trials_scaling((1, 10, 100) if args.quick else (1, 10, 100, 1000), 20.0 if args.quick else 60.0)
    print("2. aggressive scenario in lockstep, CPU µs per trial per simulated second")
    for r in trials:
        print(f"   B = {r['trials']:5d}: {r['us_per_trial_per_sim_s']:.0f} ({r['cpu_s']:.2f} s)")
    cars = cars_scaling((10, 100, 1000) if args.quick else (10, 30, 100, 300, 1000, 3000), 200 if args.quick else 1000)
    print("3. core alone, IDM humans with lane changes on 3 lanes")
    for r in cars:
        print(f"   N = {r['cars']:5d}: {r['us_per_step']:.1f} µs per step, {r['ns_per_car_step']:.0f} ns per car-step")
    if args.json:
        Path(args.json).write_text(json.dumps({"one_trial": new, "baselines": olds, "trials": trials, "cars": cars},
                                              indent=2))


if __name__ == "__main__":
    main()
