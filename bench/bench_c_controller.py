"""ns per call of the generated C controller ``m1_control`` (set-up + QP solve), against the
generated set-up alone and against a Clarabel solve of the same QP from Python, in one run.

Two sets of states: the 3000 states of the M1 closed loop (``cbfgen simulate``'s own
trajectory, the distribution the controller meets in use), and 3000 random valid states (gaps
0.5–60 m, speeds 0–35 m/s, accelerations −4…3 m/s², where the relaxed QP is the rule).

Usage: ``python bench/bench_c_controller.py [--rounds R] [--quick]``.
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from cbfgen.authoring.loader import load_objective_file  # noqa: E402
from cbfgen.build import C_FLAGS, CompiledObjective  # noqa: E402
from cbfgen.model import Limits  # noqa: E402
from cbfgen.sim import RunOptions, simulate  # noqa: E402
from cbfgen.sim.qp import CbfQp  # noqa: E402

from support.states import random_states  # noqa: E402

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "m1.h"
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
int main(int argc, char **argv) {
    int n, reps, k, r;
    double *x, A[M1_NC * M1_NU], b[M1_NC], u[M1_NU], sink = 0.0, t0;
    FILE *f;
    if (argc != 4) return 2;
    n = atoi(argv[2]);
    reps = atoi(argv[3]);
    x = malloc(sizeof(double) * M1_NX * n);
    f = fopen(argv[1], "rb");
    if (!f || fread(x, sizeof(double), (size_t)M1_NX * n, f) != (size_t)M1_NX * n) return 1;
    fclose(f);
    t0 = now();
    for (r = 0; r < reps; ++r) for (k = 0; k < n; ++k) { m1_qp_setup(x + M1_NX * k, NULL, A, b); sink += b[0]; }
    printf("setup %.3f\n", (now() - t0) / ((double)reps * n) * 1e9);
    t0 = now();
    for (r = 0; r < reps; ++r) for (k = 0; k < n; ++k) { m1_control(x + M1_NX * k, NULL, NULL, u, NULL); sink += u[0]; }
    printf("control %.3f\n", (now() - t0) / ((double)reps * n) * 1e9);
    fprintf(stderr, "%g\n", sink);
    free(x);
    return 0;
}
"""


def trajectory_states() -> np.ndarray:
    (sc,) = load_objective_file(str(REPO / "objectives" / "m1.py")).scenarios
    r = simulate(sc, RunOptions(horizon_s=30.0), progress=False)
    return np.stack([r.p, r.v, r.a], axis=2).reshape(len(r.t), -1)[:-1]


def clarabel_ns(c: CompiledObjective, X: np.ndarray) -> tuple[float, float]:
    """ns per QP (hard, relaxed where needed) with the persistent Clarabel QP from Python."""
    m = c.manifest
    qp = CbfQp(c.nu, c.nc, Limits(**m["limits"]), m["dt"])
    speed = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    data = [(*c.qp_setup(x), x[speed]) for x in X]
    qp.solve(*data[0])
    started = time.perf_counter()
    relaxed = sum(qp.solve(A, b, v, finite=True).mode != "hard" for A, b, v in data)
    return (time.perf_counter() - started) / len(data) * 1e9, relaxed / len(data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    rounds, reps = (2, 20) if args.quick else (args.rounds, 300)
    work = Path(tempfile.mkdtemp(prefix="bench-c-controller-"))
    try:
        folder = Path(shutil.copytree(REPO / "generated" / "m1", work / "m1"))
        (work / "harness.c").write_text(HARNESS)
        exe = work / "harness"
        subprocess.run(["gcc", *C_FLAGS, "-O2", "-I", str(folder), str(work / "harness.c"), str(folder / "m1.c"),
                        "-lm", "-o", str(exe)], check=True)
        c = CompiledObjective(folder, "c")
        sets = {"M1 closed-loop states": trajectory_states(),
                "random valid states": random_states(c.manifest, 3000, np.random.default_rng(5))}
        print(f"m1: ns per call, gcc -O2, median of {rounds} rounds")
        for label, X in sets.items():
            path = work / "states.bin"
            np.ascontiguousarray(X, dtype=np.float64).tofile(path)
            setup, control, clarabel = [], [], []
            for _ in range(rounds):
                out = subprocess.run([str(exe), str(path), str(len(X)), str(reps)], capture_output=True,
                                     text=True, check=True).stdout.split("\n")
                setup.append(float(out[0].split()[1]))
                control.append(float(out[1].split()[1]))
                ns, share = clarabel_ns(c, X[:1000])
                clarabel.append(ns)
            _, status = c.control_batch(X)
            med = {k: statistics.median(v) for k, v in (("setup", setup), ("control", control), ("clarabel", clarabel))}
            print(f"  {label} ({len(X)} states; relaxed QP in {np.mean(status == 1):.0%} of them)")
            print(f"    m1_qp_setup alone                       {med['setup']:9.1f}")
            print(f"    m1_control (set-up + dual active-set QP) {med['control']:9.1f}   "
                  f"x{med['control'] / med['setup']:.1f} the set-up")
            print(f"    Clarabel QP from Python (no set-up)      {med['clarabel']:9.1f}   "
                  f"m1_control is {med['clarabel'] / med['control']:.0f}x faster")
            print(f"    target m1_control <= 1000 ns: {'met' if med['control'] <= 1000 else 'NOT met'}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
