"""Wall time of ``cbfgen reproduce all`` and where it goes, against a same-run reference.

Runs, as a user would, ``cbfgen reproduce scenarios``, ``flow``, ``aggressive`` and
``aggressive --protocol paper`` (together: ``reproduce all``) as separate processes with
``--trials N`` into a temporary folder, and records each one's wall and CPU time (its own and
its workers'). The same-run reference is the cheapest loop each study could have: every study
trial is timed next to its simplest run — the flow trial's counterfactual (robots on IDM, no
controller) and the aggressive pair's control run (R1 on IDM, no QP) — in one process, so the
ratio says what the influence (planner, generated code, QP) costs on top of the simulation.

Usage: ``python bench/bench_reproduce.py [--trials N] [--jobs J] [--per-trial K]``.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cbfgen.loader import load_objective_file
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from cbfgen.studies.aggressive import OBJECTIVE, AggressiveConfig, draw_initial_state, run_trial
from cbfgen.studies.flow import draw_trial, run_counterfactual, run_influence

REPO = Path(__file__).resolve().parent.parent
STAGES = (("scenarios", ["scenarios"]), ("flow", ["flow"]), ("aggressive, safe", ["aggressive"]),
          ("aggressive, paper", ["aggressive", "--protocol", "paper"]))


def stage_times(trials: int, jobs: int, out: Path) -> list[tuple[str, float, float]]:
    rows = []
    for label, args in STAGES:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "cbfgen.cli", "reproduce", *args, "--trials", str(trials),
                        "--jobs", str(jobs), "--out", str(out), "--objectives", str(REPO / "objectives")],
                       check=True, stdout=subprocess.DEVNULL, cwd=REPO)
        wall = time.perf_counter() - started
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        rows.append((label, wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)))
    return rows


def cpu(fn) -> float:
    started = time.process_time()
    fn()
    return time.process_time() - started


def per_trial(k: int) -> list[tuple[str, float, float]]:
    flow_full, flow_ref = [], []
    for trial in range(k):
        draw_seed, noise_seed = np.random.SeedSequence([0, trial]).generate_state(2)
        drawn = draw_trial(np.random.default_rng(draw_seed))
        run_influence(drawn, int(noise_seed))  # compile its configuration shapes first
        flow_full.append(cpu(lambda: (run_influence(drawn, int(noise_seed)), run_counterfactual(drawn, int(noise_seed)))))
        flow_ref.append(cpu(lambda: run_counterfactual(drawn, int(noise_seed))))
    rows = [("flow trial (influenced + counterfactual) vs counterfactual", float(np.median(flow_full)),
             float(np.median(flow_ref)))]
    (base,) = load_objective_file(str(OBJECTIVE)).scenarios
    for dt in (0.1, 0.01):
        config = AggressiveConfig(dt=dt)
        run_trial(config, 0)  # compile
        pair, control = [], []
        for trial in range(k):
            pair.append(cpu(lambda: run_trial(config, trial)))
            seeds = np.random.SeedSequence([0, trial]).generate_state(2)
            positions, speeds, _ = draw_initial_state("safe", np.random.default_rng(seeds[0]))
            scenario = base.variant(dt=dt, positions=positions, speeds=speeds)
            options = RunOptions(seed=int(seeds[1]), noise=NoiseConfig(background=True), horizon_s=60.0,
                                 influence=False, baseline="idm")
            control.append(cpu(lambda: simulate(scenario, options, progress=False)))
        rows.append((f"aggressive pair at dt = {dt} s vs its control run", float(np.median(pair)),
                     float(np.median(control))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--per-trial", type=int, default=5, help="trials timed one by one (default 5)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="cbfgen-bench-") as folder:
        rows = stage_times(args.trials, args.jobs, Path(folder))
    total_wall, total_cpu = sum(r[1] for r in rows), sum(r[2] for r in rows)
    print(f"cbfgen reproduce all, {args.trials} trials, {args.jobs} jobs (stage by stage):")
    for label, wall, used in rows:
        print(f"  {label:18} {wall:7.1f} s wall {used:7.1f} s CPU  {used / total_cpu:5.0%} of the CPU")
    print(f"  {'total':18} {total_wall:7.1f} s wall {total_cpu:7.1f} s CPU  (target <= 300 s wall)")
    print(f"CPU s per trial, median of {args.per_trial}, one process, cache warm:")
    for label, full, reference in per_trial(args.per_trial):
        print(f"  {label}: {full:.3f} vs {reference:.3f} ({full / reference:.1f}x)")


if __name__ == "__main__":
    main()
