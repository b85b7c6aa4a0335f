"""Wall time of ``cbfgen reproduce`` (all: the nine scenarios with figures, the flow study and the
aggressive study under both protocols at both Δt), this tree against the tree it replaced, in one
run of this script.

Three runs of the whole command, as a user would start it, each into a temporary folder:

* ``old, warm``: the tree at ``--baseline`` (default: the last commit before the simulator core),
  checked out into a temporary git worktree, with a compile cache it has already filled
  (``--baseline-cache``; without one, an untimed run fills it first);
* ``new, warm``: this tree, its compile cache filled by an untimed run;
* ``new, cold``: this tree with an empty compile cache (a fresh clone's first run).

Wall and CPU time (the command's and its worker processes') are printed per run, with the ratio
old / new. Usage: ``python bench/bench_reproduce.py [--what all|flow|aggressive|scenarios]
[--trials N] [--baseline REV] [--baseline-cache DIR] [--cache DIR] [--skip-old] [--skip-cold]
[--keep DIR]``; with ``--keep`` the timed runs' outputs are kept in DIR/old-warm, DIR/new-warm,
DIR/new-cold, for ``bench/compare_runs.py``. ``--what`` times one part of ``reproduce`` alone
(``reproduce flow``: the flow study). ``--cache DIR`` is one compile cache, already warm, for
both trees, and no untimed warm-up runs: valid when the two trees generate the same code (the
cache keys on the generated content, so where they do not, the run compiles and shows it).
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def timed(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    done = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def reproduce(tree: Path, cache: Path, out: Path, trials: int, what: str = "all") -> list[str]:
    code = "import sys; from cbfgen.cli import main; sys.exit(main(sys.argv[1:]))"
    # each option only where it applies (`reproduce` refuses the others): the scenarios have no
    # trials, the studies build their objectives in code
    return [sys.executable, "-c", code, "reproduce", what, *(["--trials", str(trials)] if what != "scenarios" else []),
            "--out", str(out), *(["--objectives", str(tree / "objectives")] if what in ("all", "scenarios") else [])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--what", choices=("all", "flow", "aggressive", "scenarios"), default="all")
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--baseline", default="a683314")
    parser.add_argument("--baseline-cache", type=Path)
    parser.add_argument("--cache", type=Path, help="one warm compile cache for both trees, no warm-up runs")
    parser.add_argument("--skip-old", action="store_true", help="time only this tree")
    parser.add_argument("--skip-cold", action="store_true", help="no run with an empty cache")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the timed runs' outputs in DIR")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="cbfgen-bench-reproduce-"))
    rows = []
    try:
        runs = []
        if not args.skip_old:
            tree = tmp / "old"
            subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), args.baseline],
                           check=True, capture_output=True)
            (tree / "cbfgen" / "templates").symlink_to(tree / "templates")
            cache = args.cache or args.baseline_cache or tmp / "old-cache"
            runs.append(("old, warm", tree, cache, args.cache is None and args.baseline_cache is None))
        runs.append(("new, warm", REPO, args.cache or tmp / "new-cache", args.cache is None))
        if not args.skip_cold:
            runs.append(("new, cold", REPO, tmp / "cold-cache", False))
        for label, tree, cache, warm_first in runs:
            env = {**os.environ, "PYTHONPATH": str(tree), "CBFGEN_CACHE": str(cache)}
            if warm_first:
                timed(reproduce(tree, cache, tmp / "warmup", args.trials, args.what), env, tree)
                shutil.rmtree(tmp / "warmup", ignore_errors=True)
            wall, cpu = timed(reproduce(tree, cache, tmp / label.replace(", ", "-"), args.trials, args.what), env, tree)
            rows.append((label, wall, cpu))
            if args.keep:
                args.keep.mkdir(parents=True, exist_ok=True)
                shutil.rmtree(args.keep / label.replace(", ", "-"), ignore_errors=True)
                shutil.move(str(tmp / label.replace(", ", "-")), args.keep / label.replace(", ", "-"))
            print(f"{label}: {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    finally:
        if not args.skip_old:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tmp / "old")],
                           capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
    by = {label: (wall, cpu) for label, wall, cpu in rows}
    if "old, warm" in by:
        (old_wall, old_cpu), (new_wall, new_cpu) = by["old, warm"], by["new, warm"]
        print(f"old / new (warm): {old_wall / new_wall:.2f}x wall, {old_cpu / new_cpu:.2f}x CPU")


if __name__ == "__main__":
    main()
