#!/usr/bin/env python3
"""ns per call of cbfgen's generated ``<name>_qp_setup`` against CasADi's generated C for the
same A(x, θ) and b(x, θ).

For each objective (default: m1, aggressive, m2), in one run and in a temporary folder:

1. cbfgen derives the objective and generates ``<name>.c`` exactly as ``cbfgen compile`` does;
2. the same SymPy A and b (``derive(obj).A_matrix()``, ``.b_vector()``) are converted to CasADi
   SX, wrapped in ``casadi.Function("<name>_casadi", [x, theta], [A_flat_row_major, b])`` and
   emitted with ``casadi.CodeGenerator`` (with_header, no main, no mex). The baseline uses the
   small sharing converter below (``sympy_to_sx``); also timed are the same with the Function
   option ``cse=True``, and the ``sympy.lambdify`` route (no sharing), with and without cse;
3. a C harness (``gcc -O2``, every file its own translation unit, no LTO, so nothing is inlined
   into the timing loop) first checks that all implementations agree on every test state to
   1e-9 relative (exit status 3 and a message if not), then times each one on the same fixed
   set of random valid states, interleaved round by round, with ``clock_gettime(CLOCK_MONOTONIC)``.

Reported: the median (and min) over rounds of ns per call, and the ratio cbfgen / CasADi
(baseline: sharing converter, default options).
A diagnostic row, "cbfgen without isfinite checks", times a copy of cbfgen's .c with the
finiteness checks removed, to show what they cost; it is not something cbfgen emits.

    .venv/bin/python bench/bench_qp_setup.py             # full run
    .venv/bin/python bench/bench_qp_setup.py --quick     # smoke run
    .venv/bin/python bench/bench_qp_setup.py --objectives m1 --rounds 21

Target (from the issue): cbfgen's m1_qp_setup as fast as or faster than CasADi's (~60 ns).
"""
from __future__ import annotations

import argparse
import functools
import json
import operator
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
TOL = 1e-9  # relative agreement required before anything is timed


# ---------------------------------------------------------------------------------------------
# SymPy -> CasADi SX
# ---------------------------------------------------------------------------------------------
def sympy_to_sx(expr, symbols: dict, memo: dict):
    """Convert a SymPy expression built from +, *, /, integer powers and sqrt into CasADi SX.

    Written as a CasADi user would write it: a product with negative powers becomes a division,
    x**(1/2) is sqrt(x), x**(-1/2) is 1/sqrt(x), and an integer power is ``x**n`` (which CasADi
    itself expands into products: x**3 -> x*sq(x)). Equal subexpressions are converted once
    (memoised), so the SX graph shares them as the SymPy tree does.
    """
    import casadi as ca
    import sympy

    hit = memo.get(expr)
    if hit is not None:
        return hit
    if expr.is_Symbol:
        out = symbols[expr.name]
    elif expr.is_Number:
        out = ca.SX(float(expr))
    elif expr.is_Add:
        out = functools.reduce(operator.add, (sympy_to_sx(a, symbols, memo) for a in expr.args))
    elif expr.is_Mul:
        num, den = [], []
        for a in expr.args:
            if a.is_Pow and a.exp.is_Rational and a.exp.is_negative:
                den.append(sympy.Pow(a.base, -a.exp))
            else:
                num.append(a)
        top = functools.reduce(operator.mul, (sympy_to_sx(a, symbols, memo) for a in num)) if num else ca.SX(1.0)
        out = top / functools.reduce(operator.mul, (sympy_to_sx(a, symbols, memo) for a in den)) if den else top
    elif expr.is_Pow:
        base, e = sympy_to_sx(expr.base, symbols, memo), expr.exp
        if e == sympy.Rational(1, 2):
            out = ca.sqrt(base)
        elif e == -sympy.Rational(1, 2):
            out = 1.0 / ca.sqrt(base)
        elif e.is_Integer and int(e) < 0:
            out = 1.0 / base ** (-int(e))
        elif e.is_Integer:
            out = base ** int(e)
        else:
            raise TypeError(f"unsupported power {expr}")
    else:
        raise TypeError(f"unsupported SymPy node {type(expr).__name__}: {expr}")
    memo[expr] = out
    return out


# ---------------------------------------------------------------------------------------------
# Building one objective
# ---------------------------------------------------------------------------------------------
def valid_states(manifest: dict, n: int, rng: np.random.Generator) -> np.ndarray:
    """n states: speeds 20-35 m/s, accelerations in [-2, 2] m/s², cars without a (human's) leader
    anywhere in [-50, 50] m, and each human 5 m (a car length) + a gap in [1, 60] m behind its
    leader, so every bumper gap p_leader - p - 5 is > 0."""
    cars = manifest["cars"]
    ell = float(manifest.get("ell", 5.0))
    X = np.empty((n, 3 * len(cars)))
    col = {c["name"]: i for i, c in enumerate(cars)}
    for k in range(n):
        p: dict[str, float] = {}
        while len(p) < len(cars):
            progressed = False
            for c in cars:
                if c["name"] in p:
                    continue
                lead = c.get("leader") if c["kind"] == "human" else None
                if lead is None:
                    p[c["name"]] = rng.uniform(-50.0, 50.0)
                elif lead in p:
                    p[c["name"]] = p[lead] - ell - rng.uniform(1.0, 60.0)
                else:
                    continue
                progressed = True
            if not progressed:
                raise SystemExit("cycle in the leaders of the manifest")
        for name, i in col.items():
            X[k, 3 * i] = p[name]
            X[k, 3 * i + 1] = rng.uniform(20.0, 35.0)
            X[k, 3 * i + 2] = rng.uniform(-2.0, 2.0)
    return X


def strip_isfinite_checks(source: str, name: str) -> tuple[str, int]:
    """A diagnostic copy of cbfgen's .c without the isfinite loops, under other symbol names."""
    # Each check is a block "{ const double sum = ...; if (... _all_finite ...) { return ...; } }".
    pattern = re.compile(r"\n\s*\{\n\s*const double sum = [^\n]*\n\s*if \([^\n]*%s_all_finite\([^\n]*\{\n"
                         r"[^\n]*\n\s*\}\n\s*\}" % re.escape(name))
    stripped, count = pattern.subn("", source)
    stripped = stripped.replace(f"{name}_qp_setup", f"{name}_nochecks_qp_setup")
    stripped = stripped.replace(f"{name}_psi", f"{name}_nochecks_psi")
    return stripped, count


# The C harness. @...@ are filled in by harness_source(); the variants are listed in VARIANTS.
HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "@name@.h"
@includes@

#define NX @P@_NX
#define NP @P@_NP
#define NA (@P@_NC * @P@_NU)
#define NOUT (NA + @P@_NC)

@cbf_decls@

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

typedef int (*casadi_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);
typedef int (*casadi_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

/* One CasADi function with its work vectors, called as a user of the generated code would. */
typedef struct {
    casadi_fn f;
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
} casadi_call;

static void casadi_setup(casadi_call *c, casadi_fn f, casadi_work_fn work) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    c->f = f;
    c->arg = calloc((size_t)(sz_arg > 2 ? sz_arg : 2), sizeof *c->arg);
    c->res = calloc((size_t)(sz_res > 2 ? sz_res : 2), sizeof *c->res);
    c->iw = calloc((size_t)(sz_iw > 1 ? sz_iw : 1), sizeof *c->iw);
    c->w = calloc((size_t)(sz_w > 1 ? sz_w : 1), sizeof *c->w);
}

static int casadi_eval(casadi_call *c, const double *x, const double *theta, double *A, double *b) {
    c->arg[0] = x;
    c->arg[1] = theta;
    c->res[0] = A;
    c->res[1] = b;
    return c->f(c->arg, c->res, c->iw, c->w, 0);
}

#define NVAR @nvar@
static const char *variant_name[NVAR] = {@names@};
static casadi_call cas[NVAR];

static int eval(int v, const double *x, const double *theta, double *out) {
    switch (v) {
@eval_cases@
    }
    return -100;
}

/* The timed loops: one per variant, each a plain loop of direct calls. */
#define TIMED(label, CALL)                                                                  \
    static double label(const double *X, int n, int reps, const double *theta, double *out, \
                        double *sink, int *rc) {                                             \
        int r, k;                                                                            \
        double t0 = now_ns(), t1;                                                            \
        for (r = 0; r < reps; ++r) {                                                         \
            for (k = 0; k < n; ++k) {                                                        \
                const double *x = X + (size_t)k * NX;                                        \
                *rc |= CALL;                                                                 \
            }                                                                                \
            *sink += out[0];                                                                 \
        }                                                                                    \
        t1 = now_ns();                                                                       \
        return (t1 - t0) / ((double)n * reps);                                               \
    }
@timed@

typedef double (*timed_fn)(const double *, int, int, const double *, double *, double *, int *);
static const timed_fn timed[NVAR] = {@timed_names@};

int main(int argc, char **argv) {
    int n, reps, rounds, k, i, v, r, rc = 0;
    double *X, theta[NP > 0 ? NP : 1], out[NOUT], ref[NOUT], sink = 0.0, worst = 0.0;
    int worst_k = -1, worst_i = -1, worst_v = -1;
    FILE *fp;
    if (argc != 5) {
        fprintf(stderr, "usage: %s STATES.bin N REPS ROUNDS\n", argv[0]);
        return 2;
    }
    n = atoi(argv[2]);
    reps = atoi(argv[3]);
    rounds = atoi(argv[4]);
    X = malloc(sizeof(double) * (size_t)n * NX);
    fp = fopen(argv[1], "rb");
    if (!fp || fread(theta, sizeof(double), NP, fp) != NP
        || fread(X, sizeof(double), (size_t)n * NX, fp) != (size_t)n * NX) {
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 2;
    }
    fclose(fp);
@setup@

    /* 1. Agreement with cbfgen (variant 0) on every state, before any timing. */
    for (k = 0; k < n; ++k) {
        const double *x = X + (size_t)k * NX;
        int code = eval(0, x, theta, ref);
        if (code != 0) {
            fprintf(stderr, "FAIL: %s returned %d at state %d\n", variant_name[0], code, k);
            return 3;
        }
        for (v = 1; v < NVAR; ++v) {
            code = eval(v, x, theta, out);
            if (code != 0) {
                fprintf(stderr, "FAIL: %s returned %d at state %d\n", variant_name[v], code, k);
                return 3;
            }
            for (i = 0; i < NOUT; ++i) {
                double scale = fmax(fabs(ref[i]), fabs(out[i]));
                double err = scale > 0.0 ? fabs(ref[i] - out[i]) / scale : 0.0;
                if (!(err <= worst)) { /* also catches NaN */
                    worst = isnan(err) ? INFINITY : err;
                    worst_k = k; worst_i = i; worst_v = v;
                }
            }
        }
    }
    printf("check states=%d max_rel_err=%.3e\n", n, worst);
    if (!(worst <= @TOL@)) {
        eval(0, X + (size_t)worst_k * NX, theta, ref);
        eval(worst_v, X + (size_t)worst_k * NX, theta, out);
        fprintf(stderr, "FAIL: %s disagrees with %s at state %d, output %d: %.17g vs %.17g "
                "(relative %.3e > @TOL@)\n", variant_name[worst_v], variant_name[0], worst_k,
                worst_i, out[worst_i], ref[worst_i], worst);
        return 3;
    }

    /* 2. Warm-up, then the rounds: every variant once per round, the first one rotating. */
    for (v = 0; v < NVAR; ++v) {
        timed[v](X, n, 1 + reps / 10, theta, out, &sink, &rc);
    }
    for (r = 0; r < rounds; ++r) {
        for (i = 0; i < NVAR; ++i) {
            v = (r + i) % NVAR;
            printf("time %s %d %.4f\n", variant_name[v], r, timed[v](X, n, reps, theta, out, &sink, &rc));
        }
    }
    if (rc != 0) {
        fprintf(stderr, "FAIL: a timed call returned nonzero\n");
        return 3;
    }
    printf("sink %.6e\n", sink);
    return 0;
}
"""


def harness_source(name: str, variants: list[tuple[str, str, str]]) -> str:
    """variants: (label, "cbfgen" | "casadi", C function name); the first is the reference."""
    includes, decls, cases, timed, setup = [], [], [], [], []
    for v, (label, kind, fn) in enumerate(variants):
        if kind == "cbfgen":
            if fn != f"{name}_qp_setup":
                decls.append(f"int {fn}(const double *x, const double *theta, double *A, double *b);")
            call = f"{fn}(x, theta, out, out + NA)"
        else:
            includes.append(f'#include "{fn}.h"')
            setup.append(f"    casadi_setup(&cas[{v}], {fn}, {fn}_work);")
            call = f"casadi_eval(&cas[{v}], x, theta, out, out + NA)"
        cases.append(f"    case {v}: return {call};")
        timed.append(f"TIMED(time_{label}, {call})")
    return (HARNESS.replace("@includes@", "\n".join(includes)).replace("@cbf_decls@", "\n".join(decls))
            .replace("@eval_cases@", "\n".join(cases)).replace("@timed@", "\n".join(timed))
            .replace("@setup@", "\n".join(setup)).replace("@nvar@", str(len(variants)))
            .replace("@names@", ", ".join(f'"{label}"' for label, _, _ in variants))
            .replace("@timed_names@", ", ".join(f"time_{label}" for label, _, _ in variants))
            .replace("@name@", name).replace("@P@", name.upper()).replace("@TOL@", repr(TOL)))


def run(cmd, cwd=None) -> str:
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if res.returncode != 0:
        raise SystemExit(f"FAILED ({res.returncode}): {' '.join(map(str, cmd))}\n{res.stdout}\n{res.stderr}")
    return res.stdout


def lambdify_to_sx(A, b, state_syms, param_syms, x, theta):
    """The other route the issue suggests: ``sympy.lambdify`` with CasADi's sqrt, called on SX
    symbols. The printed expression is a tree, so nothing is shared: every repeated
    subexpression becomes separate SX nodes (unless the Function's cse option merges them)."""
    import casadi as ca
    import sympy

    exprs = [e for row in A for e in row] + list(b)
    f = sympy.lambdify([state_syms, param_syms], exprs, modules=[{"sqrt": ca.sqrt}, "math"])
    out = f([x[i] for i in range(x.numel())], [theta[i] for i in range(theta.numel())])
    out = [ca.SX(v) for v in out]
    na = len(exprs) - len(b)
    return ca.densify(ca.vertcat(*out[:na])), ca.densify(ca.vertcat(*out[na:]))


#: (label, description) of the timed variants, in harness order; cbfgen is the reference.
VARIANTS = [
    ("cbfgen", "cbfgen's generated <name>_qp_setup (the product)"),
    ("casadi", "CasADi codegen, SX from the sharing converter, default Function options [BASELINE]"),
    ("casadi_cse", "the same with Function option cse=True"),
    ("casadi_lambdify", "CasADi codegen, SX from sympy.lambdify (no sharing), default options"),
    ("casadi_lambdify_cse", "the lambdify SX with cse=True"),
    ("cbfgen_nochecks", "diagnostic: cbfgen's .c with its isfinite checks deleted (not emitted by cbfgen)"),
]


def bench_objective(stem: str, work: Path, args) -> dict:
    import casadi as ca

    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.codegen import generate
    from cbfgen.derive import derive

    src = REPO / "objectives" / f"{stem}.py"
    loaded = load_objective_file(str(src))
    obj = loaded.objectives[0]
    name = obj.name
    folder = work / name
    folder.mkdir(parents=True)

    # 1. cbfgen's code, as `cbfgen compile` writes it.
    d = derive(obj)
    files = generate(d, source=src.name, source_sha256=loaded.sha256)
    for fname, text in files.items():
        (folder / fname).write_text(text)
    manifest = json.loads(files["manifest.json"])
    checked_in = REPO / "generated" / name / f"{name}.c"
    same_as_repo = checked_in.exists() and checked_in.read_text() == files[f"{name}.c"]

    # 2. CasADi's code for the same A and b.
    state_syms, param_syms = obj.state_symbols(), obj.param_symbols()
    states, params = [s.name for s in state_syms], [s.name for s in param_syms]
    x, theta = ca.SX.sym("x", len(states)), ca.SX.sym("theta", len(params))
    symbols = {n: x[i] for i, n in enumerate(states)}
    symbols.update({n: theta[i] for i, n in enumerate(params)})
    memo: dict = {}
    A, b = d.A_matrix(), d.b_vector()
    shared = (ca.densify(ca.vertcat(*[sympy_to_sx(e, symbols, memo) for row in A for e in row])),
              ca.densify(ca.vertcat(*[sympy_to_sx(e, symbols, memo) for e in b])))
    lamb = lambdify_to_sx(A, b, state_syms, param_syms, x, theta)
    casadi_info = {}
    builds = {"casadi": (shared, {}), "casadi_cse": (shared, {"cse": True}),
              "casadi_lambdify": (lamb, {}), "casadi_lambdify_cse": (lamb, {"cse": True})}
    for label, ((A_flat, b_vec), fopts) in builds.items():
        fname = f"{name}_{label}"
        f = ca.Function(fname, [x, theta], [A_flat, b_vec], ["x", "theta"], ["A", "b"], fopts)
        assert all(f.sparsity_out(i).is_dense() for i in range(2))
        gen = ca.CodeGenerator(f"{fname}.c", {"with_header": True, "main": False, "mex": False})
        gen.add(f)
        gen.generate(str(folder) + os.sep)
        text = (folder / f"{fname}.c").read_text()
        if re.search(r"\bint\s+main\s*\(", text) or "mexFunction" in text:
            raise SystemExit(f"{fname}.c contains a main() or mexFunction: codegen options not honoured")
        casadi_info[label] = {"n_instructions": int(f.n_instructions()), "n_nodes": int(f.n_nodes()),
                              "lines": text.count("\n"), "pow_calls": len(re.findall(r"\bpow\(", text)),
                              "function_options": fopts}

    # 3. The diagnostic copy without isfinite checks.
    stripped, removed = strip_isfinite_checks(files[f"{name}.c"], name)
    if removed == 0 or stripped.count(f"{name}_all_finite(") != 1:  # only its definition is left
        raise SystemExit(f"could not strip the isfinite checks from {name}.c ({removed} removed)")
    (folder / f"{name}_nochecks.c").write_text(stripped)

    # 4. The harness and the states.
    variants = []
    for label, _ in VARIANTS:
        if label == "cbfgen":
            variants.append((label, "cbfgen", f"{name}_qp_setup"))
        elif label == "cbfgen_nochecks":
            variants.append((label, "cbfgen", f"{name}_nochecks_qp_setup"))
        else:
            variants.append((label, "casadi", f"{name}_{label}"))
    (folder / "harness.c").write_text(harness_source(name, variants))
    rng = np.random.default_rng(args.seed)
    X = valid_states(manifest, args.states, rng)
    theta0 = np.array([p["default"] for p in manifest["params"]], dtype=float)
    (folder / "states.bin").write_bytes(theta0.tobytes() + np.ascontiguousarray(X).tobytes())

    cc, cflags = args.cc, args.cflags.split()
    units = ["harness", name, f"{name}_nochecks", *(f"{name}_{label}" for label in builds)]
    for c in units:
        run([cc, *cflags, "-c", f"{c}.c", "-o", f"{c}.o"], cwd=folder)
    run([cc, *cflags, *(f"{c}.o" for c in units), "-o", "harness", "-lm"], cwd=folder)
    out = run([str(folder / "harness"), "states.bin", str(args.states), str(args.reps), str(args.rounds)],
              cwd=folder)

    times: dict[str, list[float]] = {}
    max_rel = None
    for line in out.splitlines():
        parts = line.split()
        if parts[0] == "check":
            max_rel = float(parts[2].split("=")[1])
        elif parts[0] == "time":
            times.setdefault(parts[1], []).append(float(parts[3]))
    med = {k: statistics.median(v) for k, v in times.items()}
    per_round = [a / c for a, c in zip(times["cbfgen"], times["casadi"])]  # rounds are paired
    return {
        "name": name, "nx": len(states), "np": len(params), "nu": len(obj.control_symbols()),
        "nc": len(obj.constraints),
        "cbfgen_total_ops": int(re.search(r"Total ops: (\d+)", files[f"{name}.c"]).group(1)),
        "generated_matches_repo": same_as_repo, "casadi": casadi_info, "max_rel_err": max_rel,
        "times_ns": times, "median_ns": med, "min_ns": {k: min(v) for k, v in times.items()},
        "ratio_cbfgen_over": {k: med["cbfgen"] / med[k] for k in med if k != "cbfgen"},
        "ratio_cbfgen_over_casadi_per_round_median": statistics.median(per_round),
    }


def machine(cc: str) -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    ccv = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()
    import casadi
    return {"nproc": os.cpu_count(), "cpu": model, "cc": ccv[0] if ccv else cc,
            "python": platform.python_version(), "casadi": casadi.__version__}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: few repetitions")
    ap.add_argument("--objectives", nargs="+", default=["m1", "aggressive", "m2"],
                    help="stems of objectives/*.py (default: m1 aggressive m2)")
    ap.add_argument("--states", type=int, default=1000, help="test states (default 1000)")
    ap.add_argument("--reps", type=int, default=None,
                    help="passes over the states per timing (default 1000, quick 20)")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 15, quick 3)")
    ap.add_argument("--seed", type=int, default=20240601)
    ap.add_argument("--cc", default=os.environ.get("CC", "gcc"))
    ap.add_argument("--cflags", default="-O2", help="for every translation unit (default -O2)")
    ap.add_argument("--json", metavar="FILE", help="also write the raw figures to FILE")
    ap.add_argument("--keep", action="store_true", help="keep the temporary build folder")
    args = ap.parse_args()
    args.reps = args.reps or (20 if args.quick else 1000)
    args.rounds = args.rounds or (3 if args.quick else 15)

    info = machine(args.cc)
    work = Path(tempfile.mkdtemp(prefix="cbfgen-bench-qp-"))
    results = []
    try:
        for stem in args.objectives:
            results.append(bench_objective(stem, work, args))
    finally:
        if args.keep:
            print(f"build folder kept: {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)

    print(f"\nqp_setup: ns per call, {args.cc} {args.cflags}; {args.states} states x {args.reps} passes "
          f"per timing, {args.rounds} interleaved rounds; median (min) over rounds")
    print(f"{info['cpu']}, {info['nproc']} CPUs; {info['cc']}; casadi {info['casadi']}\n")
    labels = [label for label, _ in VARIANTS]
    width = max(len(label) for label in labels)
    hdr = f"{'variant':{width}s}  " + "  ".join(
        f"{r['name'] + ' ' + str(r['nx']) + '/' + str(r['np']) + '/' + str(r['nu']) + '/' + str(r['nc']):>22s}"
        for r in results)
    print(hdr + "     (NX/NP/NU/NC)")
    print("-" * len(hdr))
    for label in labels:
        cells = []
        for r in results:
            med, mn = r["median_ns"][label], r["min_ns"][label]
            ratio = "" if label == "cbfgen" else f" x{r['median_ns']['cbfgen'] / med:4.2f}"
            cells.append(f"{med:6.1f} ({mn:5.1f}){ratio:>6s}")
        print(f"{label:{width}s}  " + "  ".join(f"{c:>22s}" for c in cells))
    print("\nxN = median cbfgen / median of that variant (> 1: cbfgen is slower by that factor).")
    for label, text in VARIANTS:
        print(f"  {label:{width}s}  {text}")
    print("\nagreement and target (cbfgen's qp_setup as fast as or faster than CasADi's):")
    for r in results:
        ratio = r["ratio_cbfgen_over"]["casadi"]
        verdict = "met" if ratio <= 1.0 else f"NOT met: cbfgen {(ratio - 1) * 100:.0f}% slower"
        inst = ", ".join(f"{k} {v['n_instructions']}" for k, v in r["casadi"].items())
        print(f"  {r['name']:11s} ratio vs baseline {ratio:.2f} (per-round median "
              f"{r['ratio_cbfgen_over_casadi_per_round_median']:.2f}) -> {verdict}; max rel err "
              f"{r['max_rel_err']:.1e}")
        print(f"  {'':11s} cbfgen {r['cbfgen_total_ops']} ops (SymPy count); CasADi instructions: {inst}; "
              f"generated .c identical to generated/{r['name']}/: {r['generated_matches_repo']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": info, "args": vars(args), "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
