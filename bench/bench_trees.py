"""This tree against another commit of cbfgen on the same workloads, in one run (issue 21: "bench/
shows no regression over 5 % in the same run").

The other tree (``--baseline``, default the last commit before the layered layout) is checked out
into a temporary git worktree and imported from there (``PYTHONPATH``), with a compile cache of
its own. Every workload runs in a fresh child process of the tree it measures, the two trees
alternating round by round so that a change of the machine's load hits both alike, and each
figure is the median over ``--rounds`` of the time the run itself reports (``summary.json``'s
``wall_s`` where a command writes one, else a ``perf_counter`` around the call): process start and
imports are not in it. The compile caches are filled by an untimed first round.

The workloads use only what both trees offer (the command line, ``cbfgen.sim``, the gym
environment, the studies' batch functions):

* ``simulate m1``, ``simulate m1 --qp c``, ``simulate sm3 --noise``: one scenario run on the
  built-in engine, per step;
* ``simulate s1 --engine sumo``, ``simulate s1 --engine highway-env``: the external engines;
* ``traffic 300`` and ``traffic 100 --engine sumo``: ``cbfgen traffic objectives/harmonize.py``
  with docs/design.md §7's noise, per simulated second;
* ``batch aggressive 100``: 100 lockstep trials of the aggressive study's pairs (C QP);
* ``flow 10``: 10 trials of the flow study, 30 s;
* ``gym vector 16``: 16 sub-environments of ``cbfgen/Influence-v0`` on M1, per vector step.

Usage: ``python bench/bench_trees.py [--baseline REV] [--rounds R] [--only NAME ...] [--quick]``.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The last commit before the package was laid out by layers (issue 21).
BASELINE = "b6f4752"


def _cli(args: list[str]) -> float:
    """Run ``cbfgen ARGS --out TMP`` in this process; the run's own ``wall_s``."""
    from cbfgen.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        code = main([*args, "--no-plots", "--out", str(out)])
        if code:
            raise SystemExit(f"cbfgen {' '.join(args)} exited {code}")
        summaries = sorted(out.rglob("summary.json"))
        return sum(json.loads(p.read_text())["wall_s"] for p in summaries)


def _aggressive(trials: int) -> float:
    from cbfgen.studies.aggressive import AggressiveConfig, run_trials

    config = AggressiveConfig(trials=trials, seed=7, qp="c")
    tic = time.perf_counter()
    run_trials((config, list(range(trials))))
    return time.perf_counter() - tic


def _flow(trials: int) -> float:
    from cbfgen.studies.flow import run_flow_trials

    tic = time.perf_counter()
    run_flow_trials((3, list(range(trials)), 30.0, None, "c"))
    return time.perf_counter() - tic


def _gym(envs: int, steps: int) -> float:
    import gymnasium
    import numpy as np

    import cbfgen.gym  # noqa: F401 (registers the environment)

    vec = gymnasium.make_vec("cbfgen/Influence-v0", num_envs=envs, vectorization_mode="vector_entry_point",
                             objective=str(REPO / "objectives" / "m1.py"), horizon_s=30.0, qp="c")
    vec.reset(seed=5)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-2.0, 1.0, (steps, *vec.action_space.shape))
    tic = time.perf_counter()
    for a in actions:
        vec.step(a)
    wall = time.perf_counter() - tic
    vec.close()
    return wall


#: name -> (what is timed, the unit it is reported per, how many units one run has)
WORKLOADS = {
    "simulate m1": (lambda: _cli(["simulate", "objectives/m1.py"]), "step", 3000),
    "simulate m1 --qp c": (lambda: _cli(["simulate", "objectives/m1.py", "--qp", "c"]), "step", 3000),
    "simulate sm3 --noise": (lambda: _cli(["simulate", "objectives/sm3.py", "--noise"]), "step", None),
    "simulate s1 --engine sumo": (lambda: _cli(["simulate", "objectives/s1.py", "--engine", "sumo"]), "step", None),
    "simulate s1 --engine highway-env": (lambda: _cli(["simulate", "objectives/s1.py", "--engine", "highway-env"]),
                                         "step", None),
    "traffic 300": (lambda: _cli(["traffic", "objectives/harmonize.py", "--cars", "300", "--horizon", "20",
                                  "--noise"]), "simulated s", 20),
    "traffic 100 --engine sumo": (lambda: _cli(["traffic", "objectives/harmonize.py", "--cars", "100", "--horizon",
                                                "20", "--noise", "--engine", "sumo"]), "simulated s", 20),
    "batch aggressive 100": (lambda: _aggressive(100), "trial", 100),
    "flow 10": (lambda: _flow(10), "trial", 10),
    "gym vector 16": (lambda: _gym(16, 300), "vector step", 300),
}


def _worker(name: str) -> None:
    print(json.dumps({"seconds": WORKLOADS[name][0]()}))


def _measure(tree: Path, cache: Path, name: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree), "CBFGEN_CACHE": str(cache), "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", name], cwd=tree, env=env,
                          capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{name} in {tree}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])["seconds"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default=BASELINE, help=f"the other tree's commit (default {BASELINE})")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--only", nargs="*", default=None, help="workload names (default all)")
    parser.add_argument("--quick", action="store_true", help="two rounds")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        _worker(args.worker)
        return
    names = args.only or list(WORKLOADS)
    rounds = 2 if args.quick else args.rounds
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = tmp / "old"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(old), args.baseline], check=True,
                       capture_output=True)
        try:
            for tree in (old,):  # what the editable install maps for this tree
                (tree / "cbfgen" / "templates").symlink_to(tree / "templates")
                (tree / "cbfgen" / "objectives").symlink_to(tree / "objectives")
            trees = {"old": (old, tmp / "cache-old"), "new": (REPO, tmp / "cache-new")}
            for name in names:  # untimed: fills both caches
                for tree, cache in trees.values():
                    _measure(tree, cache, name)
            times: dict[str, dict[str, list[float]]] = {n: {"old": [], "new": []} for n in names}
            for r in range(rounds):
                for name in names:
                    order = ("old", "new") if r % 2 == 0 else ("new", "old")
                    for which in order:
                        times[name][which].append(_measure(*trees[which], name))
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old)], capture_output=True)
    print(f"baseline {args.baseline} vs this tree, median of {rounds} rounds (per unit; ratio new/old)")
    print(f"{'workload':34s} {'unit':12s} {'old':>12s} {'new':>12s} {'new/old':>8s}  spread new/old")
    for name in names:
        _, unit, per = WORKLOADS[name]
        o, n = statistics.median(times[name]["old"]), statistics.median(times[name]["new"])
        scale = 1.0 if per is None else 1.0 / per
        ratios = sorted(b / a for a, b in zip(times[name]["old"], times[name]["new"]))
        print(f"{name:34s} {('run' if per is None else unit):12s} {o * scale * 1e3:10.3f}ms {n * scale * 1e3:10.3f}ms "
              f"{n / o:8.3f}  {ratios[0]:.3f}-{ratios[-1]:.3f}")


if __name__ == "__main__":
    main()
