#!/usr/bin/env python3
"""How long compiling an objective takes: the CLI end to end, the pipeline in process, and the
cached ``cbfgen.compile`` (cold, warm on-disk cache in a new process, in-memory cache).

Run from anywhere (paths are resolved from this file)::

    .venv/bin/python bench/bench_compile.py            # full run
    .venv/bin/python bench/bench_compile.py --quick    # smoke run, a few repetitions

Every measurement that must start from a clean interpreter runs in a fresh child process (this
script re-invoked with ``--worker``), so SymPy's and cbfgen's in-process caches never leak from
one measurement into another. All output goes to a temporary folder that is removed at the end
(``--keep`` keeps it). Figures are medians; the min and max are printed too.

Targets (from the issue): ``cbfgen compile objectives/m1.py`` well under a second; a cached
``cbfgen.compile`` in milliseconds.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
CBFGEN = str(Path(sys.executable).parent / "cbfgen")  # the console script of the same venv


# ---------------------------------------------------------------------------------------------
# Workers: each runs in its own fresh interpreter and prints one JSON object on stdout.
# ---------------------------------------------------------------------------------------------
def _scenario(path: Path):
    """Run the objective file and return its Scenario, as a user of the Python API holds it."""
    import runpy

    from cbfgen import Scenario

    found = [v for v in runpy.run_path(str(path)).values() if isinstance(v, Scenario)]
    if len(found) != 1:
        raise SystemExit(f"{path}: expected one Scenario, found {len(found)}")
    return found[0]


def _worker_pipeline(args) -> dict:
    """load + derive + generate (+ write) in process; imports are done before the clock starts."""
    t0 = time.perf_counter()
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.build import write_atomically
    from cbfgen.codegen import generate
    from cbfgen.derive import derive
    t_import = time.perf_counter() - t0

    runs = []
    for i in range(args.repeat):
        t0 = time.perf_counter()
        loaded = load_objective_file(args.objective)
        t1 = time.perf_counter()
        derivation = derive(loaded.objectives[0])
        t2 = time.perf_counter()
        files = generate(derivation, source=Path(args.objective).name, source_sha256=loaded.sha256)
        t3 = time.perf_counter()
        write_atomically(Path(args.out) / f"run{i}" / loaded.objectives[0].name, files)
        t4 = time.perf_counter()
        runs.append({"load": t1 - t0, "derive": t2 - t1, "generate": t3 - t2, "write": t4 - t3,
                     "total": t4 - t0})
    return {"import": t_import, "runs": runs}


def _snapshot(folder: Path) -> dict:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if "__pycache__" not in p.parts}


def _worker_cached(args) -> dict:
    """The first cbfgen.compile call in this process, then repeated calls (memory cache).

    With --lazy-imports the first call is made right after ``import cbfgen`` (as a user would),
    so it includes importing cbfgen.build and what it needs (numpy, jinja2, the code generator);
    the cache folder is then checked to be untouched. Otherwise cbfgen.build is imported first
    and derive/generate/subprocess.run are counted, to prove a warm call only loaded files.
    """
    import cbfgen

    counts = {"derive": 0, "generate": 0, "subprocess": 0}
    if not args.lazy_imports:
        import cbfgen.build as build
        import cbfgen.build.shared_library as shared_library  # where the compiler runs

        def counted(name, fn):
            def wrapper(*a, **k):
                counts[name] += 1
                return fn(*a, **k)
            return wrapper

        build.derive = counted("derive", build.derive)
        build.generate = counted("generate", build.generate)
        shared_library.subprocess.run = counted("subprocess", shared_library.subprocess.run)

    sc = _scenario(Path(args.objective))
    before = _snapshot(Path(args.cache_dir))
    t0 = time.perf_counter()
    compiled = cbfgen.compile(sc, backend=args.backend, cache_dir=args.cache_dir)
    first = time.perf_counter() - t0
    first_counts = dict(counts)
    if args.lazy_imports:
        first_counts["cache_folder_changed"] = int(bool(before) and _snapshot(Path(args.cache_dir)) != before)
    A, b = compiled.qp_setup(compiled_state(compiled))  # the result is usable
    def cached_compiles(what) -> list[float]:
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            same = cbfgen.compile(what, backend=args.backend, cache_dir=args.cache_dir)
            times.append(time.perf_counter() - t0)
            assert same is compiled
        return times

    again = cached_compiles(sc)
    again_obj = cached_compiles(sc.build())  # a prebuilt Objective skips Scenario.build() (but is still hashed)
    return {"first": first, "first_counts": first_counts, "again": again, "again_obj": again_obj,
            "again_counts": {k: counts[k] - first_counts[k] for k in counts},
            "A00": float(A[0, 0])}


def compiled_state(compiled):
    """A valid state for the objective: each human 20 m behind its leader, all at 30 m/s."""
    import numpy as np

    cars = compiled.manifest["cars"]
    p: dict[str, float] = {}
    while len(p) < len(cars):
        for car in cars:
            if car["name"] in p:
                continue
            lead = car.get("leader") if car["kind"] == "human" else None
            if lead is None:
                p[car["name"]] = 0.0
            elif lead in p:
                p[car["name"]] = p[lead] - 25.0
    x = []
    for car in cars:
        x += [p[car["name"]], 30.0, 0.0]
    return np.array(x)


# ---------------------------------------------------------------------------------------------
# The driver
# ---------------------------------------------------------------------------------------------
def run_worker(mode: str, **kw) -> dict:
    cmd = [PYTHON, str(Path(__file__).resolve()), "--worker", mode]
    for k, v in kw.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    if res.returncode != 0:
        raise SystemExit(f"worker {' '.join(cmd)} failed:\n{res.stdout}\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    return dt


def stats(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def ms(s: float) -> str:
    return f"{s * 1e3:9.2f}"


def us(s: float) -> str:
    return f"{s * 1e6:9.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: few repetitions")
    ap.add_argument("--objective", default="objectives/m1.py", help="objective file (default m1)")
    ap.add_argument("--runs", type=int, default=None, help="repetitions per figure (default 9, quick 2)")
    ap.add_argument("--json", metavar="FILE", help="also write the raw figures to FILE")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    # worker mode (internal)
    ap.add_argument("--worker", choices=["pipeline", "cached"], help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--repeat", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--backend", default="python", help=argparse.SUPPRESS)
    ap.add_argument("--cache-dir", help=argparse.SUPPRESS)
    ap.add_argument("--lazy-imports", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:
        args.objective = str((REPO / args.objective).resolve())
        fn = {"pipeline": _worker_pipeline, "cached": _worker_cached}[args.worker]
        print(json.dumps(fn(args)))
        return 0

    runs = args.runs or (2 if args.quick else 9)
    mem_repeat = 20 if args.quick else 500
    objective = args.objective
    tmp = Path(tempfile.mkdtemp(prefix="cbfgen-bench-compile-"))
    results: dict = {"objective": objective, "runs": runs}
    try:
        # (a) the CLI end to end -------------------------------------------------------------
        wall([CBFGEN, "compile", objective, "-o", str(tmp / "warmup")])  # page cache, .pyc
        cli = [wall([CBFGEN, "compile", objective, "-o", str(tmp / f"cli{i}")]) for i in range(runs)]
        py_bare = [wall([PYTHON, "-c", "pass"]) for _ in range(runs)]
        py_imports = [wall([PYTHON, "-c", "import cbfgen.cli, cbfgen.derive, cbfgen.codegen, "
                                          "cbfgen.authoring.loader, cbfgen.build"]) for _ in range(runs)]
        results["cli_wall"] = stats(cli)
        results["python_startup_wall"] = stats(py_bare)
        results["python_startup_and_imports_wall"] = stats(py_imports)

        # (a) in process: the first load+derive+generate in a fresh process, then again -------
        firsts, repeats, imports = [], [], []
        for i in range(runs):
            r = run_worker("pipeline", objective=objective, out=tmp / f"pipe{i}", repeat=3)
            imports.append(r["import"])
            firsts.append(r["runs"][0])
            repeats += r["runs"][1:]
        phases = ["load", "derive", "generate", "write", "total"]
        results["pipeline_first"] = {ph: stats([r[ph] for r in firsts]) for ph in phases}
        results["pipeline_repeat"] = {ph: stats([r[ph] for r in repeats]) for ph in phases}
        results["pipeline_imports"] = stats(imports)

        # (b) cbfgen.compile through the cache --------------------------------------------------
        cached = {}
        for backend in ("python", "c"):
            cold, cold_mem, mem_obj = [], [], []
            for i in range(runs):  # each cold call: a new process and an empty cache folder
                r = run_worker("cached", objective=objective, backend=backend,
                               cache_dir=tmp / f"cache-{backend}-{i}", repeat=mem_repeat)
                if r["first_counts"]["derive"] != 1 or r["first_counts"]["generate"] != 1:
                    raise SystemExit(f"cold call did not derive+generate: {r['first_counts']}")
                cold.append(r["first"])
                cold_mem += r["again"]
                mem_obj += r["again_obj"]
            warm, warm_mem = [], []
            for _ in range(runs):  # a new process on the cache folder filled above
                r = run_worker("cached", objective=objective, backend=backend,
                               cache_dir=tmp / f"cache-{backend}-0", repeat=mem_repeat)
                if any(r["first_counts"].values()):
                    raise SystemExit(f"warm call did more than load files: {r['first_counts']}")
                warm.append(r["first"])
                warm_mem += r["again"]
                mem_obj += r["again_obj"]
            warm_lazy = []
            for _ in range(runs):  # the same, right after `import cbfgen`: lazy imports included
                r = run_worker("cached", objective=objective, backend=backend,
                               cache_dir=tmp / f"cache-{backend}-0", repeat=1, lazy_imports=1)
                if any(r["first_counts"].values()):
                    raise SystemExit(f"warm call changed the cache folder: {r['first_counts']}")
                warm_lazy.append(r["first"])
            mem = cold_mem + warm_mem
            cached[backend] = {"cold": stats(cold), "warm_new_process": stats(warm),
                               "warm_new_process_with_lazy_imports": stats(warm_lazy), "memory": stats(mem),
                               "memory_objective": stats(mem_obj)}
        results["cached_compile"] = cached
    finally:
        if args.keep:
            print(f"temporary folder kept: {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)

    # -- report -----------------------------------------------------------------------------
    r = results
    print(f"\ncbfgen compile benchmark: {objective}   (medians of {runs} runs; min..max)")
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs\n")
    print(f"{'what':58s} {'median ms':>9s}   {'min..max ms':>19s}")

    def row(label, s, fmt=ms):
        print(f"{label:58s} {fmt(s['median'])}   {fmt(s['min']).strip():>9s}..{fmt(s['max']).strip():<9s}")

    row("`cbfgen compile OBJ -o TMP` wall, end to end", r["cli_wall"])
    row("  python start-up alone (`python -c pass`)", r["python_startup_wall"])
    row("  python start-up + importing cbfgen (sympy, jinja2, ...)", r["python_startup_and_imports_wall"])
    print("in process, first call in a fresh process (imports excluded):")
    for ph in ["load", "derive", "generate", "write", "total"]:
        row(f"  {ph}", r["pipeline_first"][ph])
    print("in process, 2nd/3rd call in the same process (SymPy caches warm):")
    row("  total", r["pipeline_repeat"]["total"])
    for backend in ("python", "c"):
        c = r["cached_compile"][backend]
        print(f"cbfgen.compile(scenario, backend={backend!r}, cache_dir=TMP):")
        row("  cold: new process, empty cache, imports done" + (" (+ gcc)" if backend == "c" else ""), c["cold"])
        row("  warm: new process, cache on disk (loads files only)", c["warm_new_process"])
        row("  warm, first call after `import cbfgen` (+ lazy imports)", c["warm_new_process_with_lazy_imports"])
        print(f"  {'memory: repeated call in the same process':56s} {us(c['memory']['median'])} us"
              f"  ({us(c['memory']['min']).strip()}..{us(c['memory']['max']).strip()} us, n={c['memory']['n']})")
        m = c["memory_objective"]
        print(f"  {'  same, passing the built Objective, not the Scenario':56s} {us(m['median'])} us"
              f"  ({us(m['min']).strip()}..{us(m['max']).strip()} us, n={m['n']})")

    cli_ok = r["cli_wall"]["median"] < 1.0
    warm_ok = all(r["cached_compile"][b]["warm_new_process"]["median"] < 0.1 for b in ("python", "c"))
    print("\ntargets:")
    print(f"  compile of {Path(objective).stem} well under 1 s (CLI wall): "
          f"{ms(r['cli_wall']['median']).strip()} ms -> {'met' if cli_ok else 'NOT met'}"
          f"{' (but not by a wide margin)' if cli_ok and r['cli_wall']['median'] > 0.5 else ''}")
    cc = r["cached_compile"]
    print(f"  cached compile in milliseconds (warm, new process, imports done): python "
          f"{ms(cc['python']['warm_new_process']['median']).strip()} ms, c "
          f"{ms(cc['c']['warm_new_process']['median']).strip()} ms; in memory "
          f"{us(cc['python']['memory']['median']).strip()} us -> {'met' if warm_ok else 'NOT met'}")
    print(f"    (the first call right after `import cbfgen` also imports numpy/jinja2/codegen: python "
          f"{ms(cc['python']['warm_new_process_with_lazy_imports']['median']).strip()} ms, c "
          f"{ms(cc['c']['warm_new_process_with_lazy_imports']['median']).strip()} ms)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
