"""The generated controller on the processors where controllers run (issue 24): aarch64 and
riscv64 Linux under qemu-user, a bare-metal Cortex-M4F under qemu-system-arm; single against
double precision; and the cost of a call in instructions, on the worst state found.

For every objective in objectives/ (default) it

1. runs its scenario's closed loop (``cbfgen simulate`` with the double C controller, ``--qp c``)
   and keeps every state of it (the loop's states), and runs it again with the single-precision
   controller (``--precision single``) to compare the outcomes (objective, lane changes,
   collisions) for the nine scenarios;
2. builds a state set for the generated controller of the declared topology: the loop's states
   while that topology holds, ``--random`` random valid states (half with a random nominal
   control; robot speeds U(0, 35)), 500 states with every robot at or just past a speed limit
   (every bound of the box active or crossed) and 400 near-infeasible ones (200 pairs of states
   bisected to within 1e-9 of where the hard QP stops being feasible);
3. runs the harness of templates/harness on that set on x86-64, aarch64, riscv64 and the
   Cortex-M4F (mps2-an386), and compares every target's qp_setup and control with x86-64's;
4. compares the single build with the double on the loop's states (all topologies, each with
   its own derivation) and on the random ones: max |Δu|, and why the status differs;
5. counts the instructions of every ``<name>_control`` call: on x86-64 with callgrind (one dump
   per call), on the Cortex-M4F with QEMU's icount (``-icount shift=0``: one instruction per
   nanosecond of virtual time, read through the SysTick, 40 instructions per tick; the worst 16
   states again with 64 calls each, so the count is exact to an instruction), for the double and
   the single build; and the largest number of active-set changes;
6. measures the Cortex-M4F objects: .text, .rodata, the symbols they need, every function's
   stack frame and deepest chain (-fstack-usage, -fcallgraph-info), and the deepest stack the
   harness saw (the stack painted before the first call).

Usage::

    python bench/bench_targets.py                       # everything, ~20 minutes on 2 cores
    python bench/bench_targets.py --quick               # m1 and s1, 300 random states
    python bench/bench_targets.py --objectives m1 --random 2000
    python bench/bench_targets.py --write generated     # also generated/<name>/targets.json
    python bench/bench_targets.py --loop-sample tests/data/loop_states.json   # the tests' sample
    python bench/bench_targets.py --json out.json       # every figure
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

import cbfgen  # noqa: E402
from cbfgen.authoring.loader import load_objective_file  # noqa: E402
from cbfgen.build import CompiledObjective  # noqa: E402
from cbfgen.build import targets as tg  # noqa: E402
from cbfgen.errors import ObjectiveError  # noqa: E402
from cbfgen.sim import RunOptions, simulate  # noqa: E402
from cbfgen.studies.scenarios import SCENARIOS  # noqa: E402

from support.states import bound_states, random_states  # noqa: E402

ALL = tuple(p.stem for p in sorted((REPO / "objectives").glob("*.py")))  # every objective of objectives/
EXACT_TOP = 16  # states counted again with EXACT_REPEAT calls each on the Cortex-M4F
EXACT_REPEAT = 64
CHUNK = 3000  # states per harness program


def log(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


# -- the state sets ---------------------------------------------------------------------------------

def closed_loop(scenario, cache: Path, precision: str = "double"):
    """One closed loop with the C controller: its result."""
    return simulate(scenario, RunOptions(qp="c", precision=precision), cache_dir=cache, progress=False)


def loop_states(result) -> tuple[np.ndarray, np.ndarray]:
    """Every state of a run at which the robots decided (x in the manifest's order), and each
    one's lanes."""
    X = np.stack([result.p, result.v, result.a], axis=2).reshape(len(result.t), -1)[:-1]
    return X, result.lane[:-1]


def near_infeasible(c: CompiledObjective, X: np.ndarray, pairs: int, rng) -> np.ndarray:
    """States on both sides of where the hard QP stops being feasible: ``pairs`` segments from a
    state whose hard QP is feasible to one whose is not (gaps are affine in x, so every point of
    a segment is a valid state), bisected to 1e-9 of the segment."""
    _, status = c.control_batch(X)
    hard, relaxed = X[status == 0], X[status == 1]
    if not len(hard) or not len(relaxed):
        return np.zeros((0, X.shape[1]))
    a = hard[rng.integers(len(hard), size=pairs)]
    b = relaxed[rng.integers(len(relaxed), size=pairs)]
    lo, hi = np.zeros(pairs), np.ones(pairs)
    for _ in range(30):
        mid = (lo + hi) / 2
        _, s = c.control_batch(a + mid[:, None] * (b - a))
        feasible = s == 0
        lo, hi = np.where(feasible, mid, lo), np.where(feasible, hi, mid)
    return np.concatenate([a + lo[:, None] * (b - a), a + hi[:, None] * (b - a)])


def cases_of(X: np.ndarray, U_nom: np.ndarray | None) -> list[tg.Case]:
    return [tg.Case(tuple(map(float, x)), None if U_nom is None or np.isnan(U_nom[k]).any() else
                    tuple(map(float, U_nom[k]))) for k, x in enumerate(X)]


# -- running the harness ------------------------------------------------------------------------------

def outputs(target: tg.Target, folder: Path, obj: Path, cases: list[tg.Case], work: Path) -> list[dict]:
    m = json.loads((folder / "manifest.json").read_text())
    rows = []
    for start in range(0, len(cases), CHUNK):
        exe = tg.build_harness(target, folder, cases[start:start + CHUNK], work / f"out{start}", objective=obj)
        chunk = tg.read_outputs(tg.run_harness(target, exe, timeout=3600), m.get("precision", "double"),
                                len(m["constraints"]), len(m["controls"]))
        rows += [dict(r, k=r["k"] + start) for r in chunk]
    return rows


def callgrind(folder: Path, obj: Path, cases: list[tg.Case], work: Path) -> list[int]:
    counts = []
    for start in range(0, len(cases), CHUNK):
        run = work / f"cg{start}"
        exe = tg.build_harness(tg.TARGETS["x86-64"], folder, cases[start:start + CHUNK], run, mode="cost",
                               counter="callgrind", objective=obj)
        subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no", "--dump-instr=no",
                        f"--callgrind-out-file={run / 'callgrind.out.%p'}", str(exe)],
                       check=True, capture_output=True, cwd=run)
        got = tg.callgrind_counts(run)
        assert len(got) == len(cases[start:start + CHUNK]), (len(got), run)
        counts += got
        shutil.rmtree(run)
    return counts


def icount(folder: Path, obj: Path, cases: list[tg.Case], work: Path, repeat: int = 1,
           stack_probe: bool = False) -> tuple[list[int], int | None, list[int]]:
    """Instructions per call on the Cortex-M4F (ticks × 40 / repeat: exact to 40 / repeat), the
    deepest stack (with the probe) and every call's code."""
    target = tg.TARGETS["cortex-m4f"]
    counts, stack, codes = [], 0, []
    for start in range(0, len(cases), CHUNK):
        exe = tg.build_harness(target, folder, cases[start:start + CHUNK], work / f"m4c{start}-{repeat}",
                               mode="cost", counter="systick", repeat=repeat, stack_probe=stack_probe, objective=obj)
        rows, depth = tg.read_costs(tg.run_harness(target, exe, timeout=3600))
        counts += [round(r["count"] * tg.ICOUNT_INSTRUCTIONS_PER_TICK / repeat) for r in rows]
        codes += [r["code"] for r in rows]
        stack = max(stack, depth or 0)
    return counts, (stack if stack_probe else None), codes


def check_icount_scale(work: Path) -> float:
    """Instructions per SysTick tick under -icount shift=0, from a loop of known length (the
    harness's own assumption, checked)."""
    target = tg.TARGETS["cortex-m4f"]
    src = work / "spin.c"
    src.write_text(
        "#include <stdint.h>\n"
        "void harness_write(const char *text);\n"
        "#define CVR (*(volatile uint32_t *)0xE000E018u)\n"
        "__attribute__((noinline)) static void spin(uint32_t n) {\n"
        "    __asm volatile(\"1: subs %0, %0, #1\\n\\tbne 1b\" : \"+r\"(n));\n}\n"
        "int main(void) {\n"
        "    static char text[16]; uint32_t t0, t1, d; int i;\n"
        "    *(volatile uint32_t *)0xE000E014u = 0xFFFFFFu; CVR = 0u; *(volatile uint32_t *)0xE000E010u = 5u;\n"
        "    t0 = CVR; spin(400000u); t1 = CVR; d = (t0 - t1) & 0xFFFFFFu;\n"
        "    for (i = 7; i >= 0; --i) { text[i] = (char)('0' + d % 10u); d /= 10u; }\n"
        "    text[8] = '\\n'; text[9] = 0; harness_write(text); return 0;\n}\n")
    context = {"machine": tg.MPS2, "stack_bytes": 4096}
    (work / "startup.c").write_text(tg.render_template("harness/cortex_m_startup.c.j2", **context))
    (work / "spin.ld").write_text(tg.render_template("harness/cortex_m.ld.j2", **context))
    exe = work / "spin.elf"
    subprocess.run([target.cc, *target.flags, "-O2", str(src), str(work / "startup.c"), "-nostartfiles", "-T",
                    str(work / "spin.ld"), "-o", str(exe)], check=True)
    ticks = int(tg.run_harness(target, exe).split()[0])
    return 2 * 400000 / ticks  # subs + bne per turn


# -- a cycle estimate on the Cortex-M4F ---------------------------------------------------------------

_CONDITIONS = ("eq", "ne", "cs", "cc", "hs", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")
_ONE = {"mov", "movs", "mvn", "mvns", "add", "adds", "adc", "adcs", "sub", "subs", "sbc", "sbcs", "rsb", "rsbs",
        "and", "ands", "orr", "orrs", "eor", "eors", "bic", "bics", "orn", "lsl", "lsls", "lsr", "lsrs", "asr",
        "asrs", "ror", "rors", "cmp", "cmn", "tst", "teq", "neg", "negs", "movw", "movt", "adr", "it", "ite", "itt",
        "itte", "ittt", "itet", "itee", "ittee", "iteee", "itett", "itete", "itttt", "nop", "ubfx", "sbfx", "bfi",
        "bfc", "uxtb", "uxth", "sxtb", "sxth", "clz", "rev", "mul", "muls", "mla", "mls", "smull", "umull",
        "smlal", "umlal", "addw", "subw", "vadd", "vsub", "vmul", "vnmul", "vneg", "vabs", "vcmp", "vcmpe", "vcvt",
        "vmrs", "vmsr", "vmov", "dsb", "isb", "dmb", "bkpt", "sev", "wfi"}
_FP3 = {"vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms"}


def _registers(operands: str) -> int:
    inside = operands[operands.find("{") + 1:operands.find("}")]
    count = 0
    for reg in filter(None, (r.strip() for r in inside.split(","))):
        count += 2 if reg.startswith("d") else 1
    return count


def m4_cycles(mnemonic: str, operands: str, taken: bool, high: bool) -> int:
    """Cycles of one instruction by the Cortex-M4 TRM's timing tables (r0p1, table 3-1 and the
    FPU's table 7-1), zero-wait-state memory: ``high`` takes the upper end of every range (a load
    2 cycles, a branch refill 3, a divide 12), the low end a pipelined load 1, a refill 1, a
    divide 2."""
    base = mnemonic.split(".")[0]
    if base not in _ONE and base[:-2] in _ONE | _FP3 | {"b", "bl", "bx", "ldr", "str"} and base[-2:] in _CONDITIONS:
        base = base[:-2]  # a conditional instruction (IT block): as its unconditional form
    refill = 3 if high else 1
    if base in ("b", "bl", "bx", "blx", "cbz", "cbnz") or base.startswith("b") and base[1:] in _CONDITIONS:
        return 1 + (refill if taken else 0)
    if base in ("push", "stm", "stmia", "stmdb", "vpush", "vstm", "vstmia", "vstmdb"):
        return 1 + _registers(operands)
    if base in ("pop", "ldm", "ldmia", "ldmdb", "vpop", "vldm", "vldmia", "vldmdb"):
        return 1 + _registers(operands) + (refill if "pc" in operands else 0)
    if base in ("ldrd", "strd"):
        return 3
    if base.startswith(("ldr", "str", "vldr", "vstr")):
        return 2 if high else 1
    if base in ("sdiv", "udiv"):
        return 12 if high else 2
    if base in ("vdiv", "vsqrt"):
        return 14
    if base in _FP3:
        return 3
    return 1  # every other data-processing instruction (and anything unlisted) is one cycle


def trace_cycles(folder: Path, obj: Path, case: tg.Case, work: Path, name: str) -> dict:
    """One ``<name>_control`` call on the Cortex-M4F under QEMU with ``-d in_asm,exec,nochain``:
    every translated block's instructions and every block executed, so the exact instruction
    stream of the call; its instruction count (a check of the icount figure) and a cycle
    estimate from :func:`m4_cycles` (low and high)."""
    target = tg.TARGETS["cortex-m4f"]
    exe = tg.build_harness(target, folder, [case], work, mode="cost", counter="systick", objective=obj)
    trace = work / "trace.log"
    subprocess.run([*target.run[:-1], "-d", "in_asm,exec,nochain", "-D", str(trace), "-kernel", str(exe)],
                   check=True, capture_output=True, timeout=600)
    blocks, current, start = {}, None, None
    counting, instructions, low, high, previous = False, 0, 0, 0, None
    mix: dict[str, int] = {}

    def account(block, next_pc):
        nonlocal instructions, low, high
        for i, (addr, size, mnemonic, operands) in enumerate(block):
            taken = i == len(block) - 1 and next_pc is not None and next_pc != addr + size
            instructions += 1
            low += m4_cycles(mnemonic, operands, taken, False)
            high += m4_cycles(mnemonic, operands, taken, True)
            mix[mnemonic.split(".")[0]] = mix.get(mnemonic.split(".")[0], 0) + 1

    with trace.open() as log_file:
        for line in log_file:
            if line.startswith("IN:"):
                current = []
            elif current is not None and line.startswith("0x"):
                head, _, rest = line.partition(":")
                parts = rest.split()
                hexes = [p for p in parts[:2] if all(ch in "0123456789abcdef" for ch in p) and len(p) == 4]
                words = parts[len(hexes):]
                addr = int(head, 16)
                current.append((addr, 2 * len(hexes), words[0] if words else "?", " ".join(words[1:])))
                if start is None or addr < start:
                    pass
            elif current is not None and not line.strip():
                if current:
                    blocks[current[0][0]] = current
                current = None
            elif line.startswith("Trace"):
                pc = int(line.split("[")[1].split("/")[1], 16)
                symbol = line.rsplit("]", 1)[1].strip()
                if counting and previous is not None:
                    account(blocks[previous], pc)
                    previous = None
                if not counting and symbol == f"{name}_control":
                    counting = True
                elif counting and symbol == "main":
                    break
                if counting:
                    previous = pc
    trace.unlink()
    return {"instructions": instructions, "cycles_low": low, "cycles_high": high,
            "mix": dict(sorted(mix.items(), key=lambda kv: -kv[1])[:12])}


# -- one objective -------------------------------------------------------------------------------------

def measure(name: str, args, work: Path, cache: Path, available: dict) -> dict:
    started = time.time()
    (scenario,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
    folder = Path(shutil.copytree(REPO / "generated" / name, work / name / "double",
                                  ignore=shutil.ignore_patterns("*.so", "targets.json")))
    double = CompiledObjective(folder, "c")
    single = cbfgen.compile(scenario, backend="c", cache_dir=cache, precision="single")
    sfolder = single.folder
    m = double.manifest
    rng = np.random.default_rng(20261224)
    out: dict = {"name": name}

    # 1. the closed loops
    loop = closed_loop(scenario, cache)
    X_loop, lanes = loop_states(loop)
    declared = (lanes == lanes[0]).all(axis=1)
    out["loop"] = {"states": len(X_loop), "declared_topology": int(declared.sum()),
                   "relaxed_steps": int(loop.summary["infeasible_steps"])}
    if name in SCENARIOS:
        floop = closed_loop(scenario, cache, "single")
        out["closed_loop"] = {p: {k: r.summary[k] for k in ("objective_met", "objective_met_at_s", "met_at_s",
                                                             "lane_changes", "collisions", "infeasible_steps",
                                                             "fallback_steps")}
                              for p, r in (("double", loop), ("single", floop))}
    log(f"{name}: loops done ({time.time() - started:.0f} s)")

    # 2. the state set of the declared topology
    n = args.random
    X_rand = random_states(m, n, rng)
    speeds = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    X_rand[:, speeds] = rng.uniform(0.0, 35.0, (n, len(speeds)))
    U_rand = np.where(rng.random((n, 1)) < 0.5, rng.uniform(-4.0, 2.0, (n, double.nu)), np.nan)
    if m["cost"] == "nominal":  # the loop's nominal controls are not logged: a random one there too
        U_loop = rng.uniform(-4.0, 2.0, (int(declared.sum()), double.nu))
    else:
        U_loop = np.full((int(declared.sum()), double.nu), np.nan)
    X_bound = bound_states(m, 500 if not args.quick else 50, rng)
    X_edge = near_infeasible(double, X_rand, 200 if not args.quick else 20, rng)
    groups = {"loop": (X_loop[declared], U_loop), "random": (X_rand, U_rand),
              "bounds": (X_bound, np.full((len(X_bound), double.nu), np.nan)),
              "near-infeasible": (X_edge, np.full((len(X_edge), double.nu), np.nan))}
    X = np.concatenate([g[0] for g in groups.values()])
    U = np.concatenate([g[1] for g in groups.values()])
    group_of = np.concatenate([[k] * len(g[0]) for k, g in groups.items()])
    cases = cases_of(X, U)
    out["states"] = {k: len(g[0]) for k, g in groups.items()}

    # objects for every target
    objects = {}

    def build(key):
        target, precision = key
        src = (folder if precision == "double" else sfolder) / f"{name}.c"
        obj = work / name / f"{target}-{precision}.o"
        extra = ("-fstack-usage", "-fcallgraph-info=su") if target == "cortex-m4f" else ()
        tg.compile_object(tg.TARGETS[target], src, obj, *extra)
        return key, obj

    keys = [(t, p) for t in ("x86-64", "aarch64", "riscv64", "cortex-m4f") if available[t]
            for p in ("double", "single")]
    with ThreadPoolExecutor(2) as pool:
        objects = dict(pool.map(build, keys))

    # 3. agreement with x86-64
    ref = {p: outputs(tg.TARGETS["x86-64"], f, objects["x86-64", p], cases, work / name / f"x86-{p}")
           for p, f in (("double", folder), ("single", sfolder))}
    out["agreement"] = {}
    for target in ("aarch64", "riscv64", "cortex-m4f"):
        if not available[target]:
            continue
        for p, f in (("double", folder), ("single", sfolder)):
            rows = outputs(tg.TARGETS[target], f, objects[target, p], cases, work / name / f"{target}-{p}")
            cmp = tg.compare_outputs(rows, ref[p])
            by_group = {}
            for g in groups:
                idx = [i for i, gg in enumerate(group_of) if gg == g]
                if idx:
                    part = tg.compare_outputs([rows[i] for i in idx], [ref[p][i] for i in idx])
                    by_group[g] = {"max_relative": max(part["max_relative"].values()),
                                   "different_code": len(part["different_code"])}
            out["agreement"][f"{target} {p}"] = {
                "max_relative": cmp["max_relative"], "by_group": by_group, "different_path": len(cmp["different_path"]),
                "different_code": [{"group": group_of[k], "x86-64": [ref[p][k]["code"], ref[p][k]["iterations"]],
                                    target: [rows[k]["code"], rows[k]["iterations"]],
                                    "state": [float(v) for v in X[k]]} for k in cmp["different_code"]]}
    log(f"{name}: agreement done ({time.time() - started:.0f} s)")

    # iterations, against the cap
    cap = 10 * (3 * double.nu + 3 * double.nc)
    out["iterations"] = {p: {"max": max(r["iterations"] for r in ref[p]), "qp_max_iter": cap,
                             "fallback": sum(r["code"] == 2 for r in ref[p]),
                             "fallback_by_group": {g: sum(r["code"] == 2 for r, gg in zip(ref[p], group_of) if gg == g)
                                                   for g in groups},
                             "max_by_group": {g: max((r["iterations"] for r, gg in zip(ref[p], group_of) if gg == g),
                                                     default=0) for g in groups}}
                         for p in ref}

    # 4. single against double: this set, and the loop's states in every topology
    out["single_vs_double"] = {"set": single_vs_double(ref["double"], ref["single"], group_of),
                               "loop_all_topologies": loop_all_topologies(scenario, X_loop, lanes, cache, m)}
    log(f"{name}: single vs double done ({time.time() - started:.0f} s)")

    # 5. instructions per call
    out["instructions"] = {}
    for p, f in (("double", folder), ("single", sfolder)):
        entry = {}
        if shutil.which("valgrind"):
            x86 = np.array(callgrind(f, objects["x86-64", p], cases, work / name / f"cg-{p}"))
            k = int(x86.argmax())
            answered = np.array([r["code"] in (0, 1) for r in ref[p]])
            entry["x86-64"] = {"worst": int(x86.max()), "worst_group": group_of[k], "worst_iterations":
                               ref[p][k]["iterations"], "worst_code": ref[p][k]["code"],
                               "worst_solved_or_relaxed": int(x86[answered].max()),
                               "fallbacks": int((~answered).sum()), "median": int(np.median(x86)),
                               "median_loop": int(np.median(x86[group_of == "loop"])) if (group_of == "loop").any()
                               else None, "max_loop": int(x86[group_of == "loop"].max()) if (group_of == "loop").any()
                               else None}
        if available["cortex-m4f"]:
            coarse, stack, codes = icount(f, objects["cortex-m4f", p], cases, work / name / f"m4-{p}",
                                          stack_probe=True)
            coarse, codes = np.array(coarse), np.array(codes)
            top = list(np.argsort(-coarse, kind="stable")[:EXACT_TOP])
            answered = np.flatnonzero(np.isin(codes, (0, 1)))
            top_answered = [int(i) for i in answered[np.argsort(-coarse[answered], kind="stable")[:EXACT_TOP]]]
            exact, _, _ = icount(f, objects["cortex-m4f", p], [cases[i] for i in top], work / name / f"m4x-{p}",
                                 repeat=EXACT_REPEAT)
            exact_answered, _, _ = icount(f, objects["cortex-m4f", p], [cases[i] for i in top_answered],
                                          work / name / f"m4y-{p}", repeat=EXACT_REPEAT)
            best = int(np.argmax(exact))
            k = top[best]
            # sound: a state outside the top has a coarse count at most the 16th's, so its exact
            # count is at most that + 40 (one tick)
            margin = int(coarse[top[-1]]) + tg.ICOUNT_INSTRUCTIONS_PER_TICK
            cycles = trace_cycles(f, objects["cortex-m4f", p], cases[k], work / name / f"trace-{p}", name)
            entry["cortex-m4f"] = {"worst": int(exact[best]), "worst_group": group_of[k], "worst_state_trace": cycles,
                                   "worst_code": int(codes[k]), "fallbacks": int((~np.isin(codes, (0, 1))).sum()),
                                   "worst_solved_or_relaxed": int(max(exact_answered)) if exact_answered else None,
                                   "worst_solved_or_relaxed_trace": trace_cycles(
                                       f, objects["cortex-m4f", p], cases[top_answered[int(np.argmax(exact_answered))]],
                                       work / name / f"trace2-{p}", name) if exact_answered else None,
                                   "worst_iterations": ref[p][k]["iterations"],
                                   "median": int(np.median(coarse)), "worst_is_global": bool(exact[best] >= margin),
                                   "median_loop": int(np.median(coarse[group_of == "loop"]))
                                   if (group_of == "loop").any() else None,
                                   "max_loop": int(coarse[group_of == "loop"].max()) if (group_of == "loop").any()
                                   else None,
                                   "stack_measured": stack}
        out["instructions"][p] = entry
    log(f"{name}: instructions done ({time.time() - started:.0f} s)")

    # 6. the Cortex-M4F objects
    if available["cortex-m4f"]:
        out["cortex-m4f"] = {}
        target = tg.TARGETS["cortex-m4f"]
        for p in ("double", "single"):
            obj = objects["cortex-m4f", p]
            sizes = tg.section_sizes(target, obj)
            symbols = tg.foreign_symbols(tg.undefined_symbols(target, obj))
            stacks = tg.stack_depths(obj.with_suffix(".ci"))
            exported = {k: v for k, v in stacks.items() if not k.startswith(f"{name}_gi_") and k in
                        {f"{name}_{f.short}" for f in double.abi.functions}}
            out["cortex-m4f"][p] = {"text": sizes.get(".text", 0), "rodata": sizes.get(".rodata", 0),
                                    "data": sizes.get(".data", 0), "bss": sizes.get(".bss", 0),
                                    "undefined": symbols,
                                    "stack": {k: {"self": v["self"], "depth": v["depth"]} for k, v in exported.items()},
                                    "stack_all": {k: v["self"] for k, v in stacks.items()}}
            out["cortex-m4f"][p]["linked"] = linked_sizes(
                work / name / f"m4x-{p}" / f"m4c0-{EXACT_REPEAT}" / "harness.map", obj)
    out["seconds"] = round(time.time() - started, 1)
    log(f"{name}: done in {out['seconds']} s")
    return out


def linked_sizes(map_file: Path, objective: Path) -> dict:
    """.text and .rodata that the controller brings into a program: its own object and every
    library member linked (the harness's cost mode calls nothing of a library itself)."""
    sizes = {".text": 0, ".rodata": 0}
    members = set()
    for line in map_file.read_text().splitlines():
        words = line.split()
        if len(words) == 4 and words[0].startswith((".text", ".rodata")) and words[2].startswith("0x"):
            where = words[3]
            if where != str(objective) and ".a(" not in where:
                continue
            sizes[".text" if words[0].startswith(".text") else ".rodata"] += int(words[2], 16)
            if ".a(" in where:
                members.add(where.split("(")[-1].rstrip(")"))
    return {"text": sizes[".text"], "rodata": sizes[".rodata"], "library_members": sorted(members)}


def single_vs_double(double: list[dict], single: list[dict], group_of) -> dict:
    """max |Δu| by group and mode; the states whose status differs, by reason."""
    by_group = {}
    for g in dict.fromkeys(group_of):
        idx = [i for i, gg in enumerate(group_of) if gg == g]
        du = {"hard": 0.0, "relaxed": 0.0}
        reasons = {"hard in double, relaxed in float (boundary)": 0, "relaxed in double, hard in float (boundary)": 0,
                   "float reached QP_MAX_ITER (FALLBACK)": 0, "other": 0}
        slack_of_fallback = []
        relaxed_big = 0.0
        for i in idx:
            d, s = double[i], single[i]
            if d["code"] < 0 or s["code"] < 0:
                continue
            if d["code"] == s["code"] and d["code"] in (0, 1):
                mode = "hard" if d["code"] == 0 else "relaxed"
                delta = float(np.abs(d["u"] - s["u"]).max())
                if mode == "relaxed" and d["slack"] > 1.0:
                    relaxed_big = max(relaxed_big, delta)
                else:
                    du[mode] = max(du[mode], delta)
            elif s["code"] == 2:
                reasons["float reached QP_MAX_ITER (FALLBACK)"] += 1
                slack_of_fallback.append(d["slack"])
            elif d["code"] == 0 and s["code"] == 1:
                reasons["hard in double, relaxed in float (boundary)"] += 1
            elif d["code"] == 1 and s["code"] == 0:
                reasons["relaxed in double, hard in float (boundary)"] += 1
            else:
                reasons["other"] += 1
        by_group[g] = {"states": len(idx), "max_du_hard": du["hard"], "max_du_relaxed_slack_le_1": du["relaxed"],
                       "max_du_relaxed_slack_gt_1": relaxed_big, "status_differs": reasons,
                       "fallback_min_double_slack": min(slack_of_fallback) if slack_of_fallback else None}
    return by_group


def loop_all_topologies(scenario, X: np.ndarray, lanes: np.ndarray, cache: Path, m: dict) -> dict:
    """Single against double on every state of the loop, each with the derivation of the
    topology it was in (compiled through the cache, as the simulator does)."""
    objective = scenario.build()
    names = [c["name"] for c in m["cars"]]
    worst, states, differ, relaxed = 0.0, 0, 0, 0
    for key in {tuple(r) for r in lanes.tolist()}:
        rows = np.flatnonzero((lanes == np.array(key)).all(axis=1))
        first = X[rows[0]]
        try:
            obj = objective.for_topology(lanes=dict(zip(names, map(int, key))),
                                         positions={n: float(first[3 * i]) for i, n in enumerate(names)})
            d = cbfgen.compile(obj, backend="c", cache_dir=cache)
            s = cbfgen.compile(obj, backend="c", cache_dir=cache, precision="single")
        except (ObjectiveError, ValueError):
            continue
        if "qp_setup" not in d.functions:
            continue
        Ud, sd = d.control_batch(X[rows])
        Us, ss = s.control_batch(X[rows])
        ok = (sd >= 0) & (ss >= 0) & (sd == ss)
        states += int(((sd >= 0) & (ss >= 0)).sum())
        differ += int(((sd != ss) & (sd >= 0) & (ss >= 0)).sum())
        relaxed += int((sd == 1).sum())
        if ok.any():
            worst = max(worst, float(np.abs(Ud[ok] - Us[ok].astype(float)).max()))
    return {"states": states, "relaxed": relaxed, "status_differs": differ, "max_du": worst}


# -- the tests' sample of the loops ---------------------------------------------------------------------

def loop_sample(path: Path, names, cache: Path, per: int = 16) -> None:
    """Write ``per`` states of every objective's closed loop (declared topology: the first
    four steps, then evenly spaced) for tests/build/test_cross_targets.py."""
    sample = {}
    for name in names:
        (scenario,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
        X, lanes = loop_states(closed_loop(scenario, cache))
        X = X[(lanes == lanes[0]).all(axis=1)]
        pick = sorted(set(range(min(4, len(X)))) | set(np.linspace(0, len(X) - 1, per - 4).astype(int).tolist()))
        sample[name] = [[float(v) for v in X[k]] for k in pick]
        log(f"{name}: {len(pick)} of {len(X)} loop states")
    text = json.dumps({"generated_by": "python bench/bench_targets.py --loop-sample " + str(path.relative_to(REPO)),
                       "what": "states of each objective's closed loop (cbfgen simulate --qp c) while its declared "
                               "topology holds: the first 4 steps, then evenly spaced; x in the manifest's order",
                       "states": sample}, indent=1)
    path.write_text(text + "\n")


# -- the side files and the tables ----------------------------------------------------------------------

def code_digest(folder: Path, name: str) -> dict:
    return tg.measured_code_digest({f"{name}.c": (folder / f"{name}.c").read_text(),
                                    f"{name}.h": (folder / f"{name}.h").read_text()}, name)


def side_file(result: dict, versions: dict, folder: Path, ticks: float) -> dict:
    name = result["name"]
    return {
        "generated_by": "measured, not generated: python bench/bench_targets.py --write generated "
                        "(cbfgen compile keeps this file while the C it describes is unchanged)",
        "measured_code": code_digest(folder, name),
        "toolchains": versions,
        "flags": {"strict": list(tg.STRICT), "cortex-m4f": list(tg.CORTEX_M4F_FLAGS)},
        "instructions_per_call": {
            "what": "instructions of one <name>_control call (the call included) on the worst state found "
                    "among the states listed under 'states'; x86-64: callgrind (Ir), cortex-m4f: QEMU "
                    f"mps2-an386 -icount shift=0 ({ticks:g} instructions per SysTick tick)",
            **result["instructions"]},
        "iterations": result["iterations"],
        "solver_guarantee": "Goldfarb-Idnani ends after finitely many active-set changes in exact arithmetic (each "
                            "full step strictly raises the dual objective, so no active set repeats) but with no "
                            "bound better than the number of active sets, and in floating point with none: "
                            "<NAME>_QP_MAX_ITER (default 10 (3 NU + 3 NC)) caps the changes of each of the call's "
                            "at most two QPs, after which the call returns FALLBACK; so a call makes at most "
                            "2 QP_MAX_ITER changes. 'iterations' gives the most seen (both QPs together).",
        "cortex-m4f": result.get("cortex-m4f"),
        "agreement_with_x86-64": result["agreement"],
        "single_vs_double": result["single_vs_double"],
        "states": result["states"],
    }


def tables(results: list[dict]) -> str:
    lines = []
    lines.append("| objective | states (loop / random / bounds / near-infeasible) | aarch64 | riscv64 | "
                 "Cortex-M4F | paths differ (codes differ): a64 / rv / M4 |")
    lines.append("|---|---|---:|---:|---:|---|")
    for r in results:
        a = r["agreement"]
        worst = {t: max(a[f"{t} double"]["max_relative"].values()) if f"{t} double" in a else None
                 for t in ("aarch64", "riscv64", "cortex-m4f")}
        paths = " / ".join(f"{a[f'{t} double']['different_path']} ({len(a[f'{t} double']['different_code'])})"
                           if f"{t} double" in a else "-" for t in ("aarch64", "riscv64", "cortex-m4f"))
        s = r["states"]
        lines.append(f"| {r['name']} | {s['loop']} / {s['random']} / {s['bounds']} / {s['near-infeasible']} | "
                     + " | ".join("-" if v is None else f"{v:.1e}" for v in worst.values()) + f" | {paths} |")
    lines.append("")
    lines.append("| objective | loop: max \\|Δu\\| (all topologies) | loop: status differs | random hard | "
                 "random relaxed, slack ≤ 1 | random relaxed, slack > 1 | "
                 "random: status differs (boundary / FALLBACK) |")
    lines.append("|---|---:|---:|---:|---:|---:|---|")
    for r in results:
        sv = r["single_vs_double"]
        la, rnd = sv["loop_all_topologies"], sv["set"]["random"]
        st = rnd["status_differs"]
        boundary = st["hard in double, relaxed in float (boundary)"] + st["relaxed in double, hard in float (boundary)"]
        lines.append(f"| {r['name']} | {la['max_du']:.1e} ({la['states']} states) | {la['status_differs']} | "
                     f"{rnd['max_du_hard']:.1e} | {rnd['max_du_relaxed_slack_le_1']:.1e} | "
                     f"{rnd['max_du_relaxed_slack_gt_1']:.1e} | {boundary} / "
                     f"{st['float reached QP_MAX_ITER (FALLBACK)']} of {rnd['states']} |")
    lines.append("")
    lines.append("| objective | x86-64 double | x86-64 float | Cortex-M4F double | Cortex-M4F float | "
                 "M4F float, SOLVED/RELAXED only (cycles, estimated) | worst state (M4F float) | "
                 "active-set changes, max (double / float) / QP_MAX_ITER | FALLBACK states (double / float) |")
    lines.append("|---|---:|---:|---:|---:|---|---|---|---|")
    for r in results:
        ins = r["instructions"]

        def cell(p, t):
            e = ins.get(p, {}).get(t)
            return "-" if e is None else f"{e['worst']:,}"
        m4 = ins.get("single", {}).get("cortex-m4f", {})
        tr = m4.get("worst_solved_or_relaxed_trace") or {}
        answered = (f"{m4['worst_solved_or_relaxed']:,} ({tr.get('cycles_low', 0):,}–{tr.get('cycles_high', 0):,})"
                    if m4.get("worst_solved_or_relaxed") else "-")
        it = r["iterations"]
        lines.append(f"| {r['name']} | {cell('double', 'x86-64')} | {cell('single', 'x86-64')} | "
                     f"{cell('double', 'cortex-m4f')} | {cell('single', 'cortex-m4f')} | {answered} | "
                     f"{m4.get('worst_group', '-')}, {m4.get('worst_iterations', '-')} changes, code "
                     f"{m4.get('worst_code', '-')} | {it['double']['max']} / {it['single']['max']} / "
                     f"{it['double']['qp_max_iter']} | {it['double']['fallback']} / {it['single']['fallback']} |")
    lines.append("")
    lines.append("| objective | .text double | .text float | .rodata d / f | linked .text d / f | "
                 "stack of control (static, d / f) | stack measured (d / f) | needs (double) | needs (float) |")
    lines.append("|---|---:|---:|---|---|---|---|---|---|")
    for r in results:
        c = r.get("cortex-m4f")
        if not c:
            continue
        d, f = c["double"], c["single"]
        ctl = f"{r['name']}_control"
        sm = [r["instructions"][p].get("cortex-m4f", {}).get("stack_measured") for p in ("double", "single")]

        def needs(x):
            u = x["undefined"]
            return ", ".join(filter(None, [" ".join(u["libm"]), f"{len(u['libgcc'])} libgcc" if u["libgcc"] else "",
                                           " ".join(u["memory"]), ("OTHER: " + " ".join(u["other"])) if u["other"]
                                           else ""]))
        lines.append(f"| {r['name']} | {d['text']:,} | {f['text']:,} | {d['rodata']} / {f['rodata']} | "
                     f"{d['linked']['text']:,} / {f['linked']['text']:,} | {d['stack'][ctl]['depth']:,} / "
                     f"{f['stack'][ctl]['depth']:,} | {sm[0]:,} / {sm[1]:,} | {needs(d)} | {needs(f)} |")
    lines.append("")
    closed = [r for r in results if "closed_loop" in r]
    if closed:
        lines.append("| scenario | double: objective met at / lane changes / collisions / relaxed steps | "
                     "float: the same | same outcome |")
        lines.append("|---|---|---|---|")
        for r in closed:
            cl = r["closed_loop"]

            def text(s):
                lc = "; ".join(f"{e['car']} {e['from']}→{e['to']} at {e['t']:.2f} s"
                               for e in s["lane_changes"]) or "none"
                met = f"{s['objective_met_at_s']:.2f} s" if s["objective_met"] else "NOT met"
                return f"{met} / {lc} / {s['collisions']} / {s['infeasible_steps']}"
            same = (cl["double"]["objective_met"] == cl["single"]["objective_met"]
                    and [(e["car"], e["from"], e["to"]) for e in cl["double"]["lane_changes"]]
                    == [(e["car"], e["from"], e["to"]) for e in cl["single"]["lane_changes"]]
                    and cl["double"]["collisions"] == cl["single"]["collisions"] == 0)
            lines.append(f"| {r['name']} | {text(cl['double'])} | {text(cl['single'])} | {'yes' if same else 'NO'} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objectives", default=",".join(ALL))
    parser.add_argument("--random", type=int, default=4000, help="random states per objective")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", metavar="FILE")
    parser.add_argument("--write", metavar="GENERATED", help="write GENERATED/<name>/targets.json")
    parser.add_argument("--loop-sample", metavar="FILE", help="only write the tests' sample of the loops' states")
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--from-json", metavar="FILE", help="measure nothing: the tables (and --write) of an earlier "
                                                            "run's --json")
    args = parser.parse_args()
    if args.from_json:
        data = json.loads(Path(args.from_json).read_text())
        print(tables(data["results"]))
        for r in data["results"] if args.write else ():
            folder = Path(args.write) / r["name"]
            (folder / "targets.json").write_text(
                json.dumps(side_file(r, data["toolchains"], folder, data["ticks"]), indent=1, default=str) + "\n")
        return
    names = args.objectives.split(",")
    if args.quick:
        names, args.random = [n for n in names if n in ("m1", "s1")] or names[:2], 300
    work = Path(tempfile.mkdtemp(prefix="bench-targets-"))
    cache = work / "cache"
    try:
        if args.loop_sample:
            loop_sample(Path(args.loop_sample).resolve(), names, cache)
            return
        available = {t: tg.TARGETS[t].missing() is None for t in tg.TARGETS}
        for t, ok in available.items():
            if not ok:
                log("skipped:", tg.TARGETS[t].missing())
        ticks = check_icount_scale(work) if available["cortex-m4f"] else None
        log(f"icount: {ticks} instructions per SysTick tick")
        if ticks is not None:
            assert abs(ticks - tg.ICOUNT_INSTRUCTIONS_PER_TICK) < 0.01, ticks
        versions = tg.toolchain_versions([tg.TARGETS[t] for t, ok in available.items() if ok])
        if shutil.which("valgrind"):
            versions["valgrind"] = subprocess.run(["valgrind", "--version"], capture_output=True,
                                                  text=True).stdout.strip()
        results = [measure(name, args, work, cache, available) for name in names]
        print(tables(results))
        if args.json:
            Path(args.json).write_text(json.dumps({"toolchains": versions, "ticks": ticks, "results": results},
                                                  indent=1, default=str) + "\n")
        if args.write:
            for r in results:
                folder = Path(args.write) / r["name"]
                (folder / "targets.json").write_text(
                    json.dumps(side_file(r, versions, folder, ticks), indent=1, default=str) + "\n")
    finally:
        if args.keep:
            log(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
