"""The generated C on the processors where controllers run (issue 24): aarch64 and riscv64
Linux under qemu-user, and a bare-metal Cortex-M4F (arm-none-eabi-gcc + newlib) on QEMU's
mps2-an386 machine with semihosting.

Every objective of generated/ is compiled strictly (-std=c99 -Wall -Wextra -Werror -pedantic
-O2) for each target; the harness of templates/harness runs qp_setup and control on the sample
of each scenario's closed loop in tests/data/loop_states.json, on random states and on
adversarial ones (every robot at or just past a speed limit: the box's bounds active or
crossed), and aarch64 and riscv64 must give x86-64's results bit for bit: the same codes,
active-set changes and active sets, and the same bits of A, b, u and the slack (the Cortex-M4F
the same codes and active sets and values to 1e-12, for a rounding error of its software
doubles; the float build bit for bit there too). The generated C uses only
IEEE-754's correctly rounded operations (+ - * / sqrt, and fabs; its rotations have their own
hypot, since libm's differs between glibc and newlib), built with -std=c99, which turns off
GCC's contraction of a*b + c into a fused multiply-add. The bare-metal objects must need
nothing but libm's sqrt, GCC's runtime (libgcc: the software doubles of a core without a
double FPU) and memset/memcpy. M1's Cortex-M4F build must fit
16 KB of .text and 2 KB of stack, in double and in float.

A machine without the cross compilers or QEMU skips these tests with the reason (the Debian
packages to install; scripts/setup.sh installs them where it can). The slow measurements (the
worst case over many states, instruction counts) are bench/bench_targets.py's.
"""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import cbfgen
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import targets as tg

from support.paths import GENERATED, OBJECTIVES, REPO
from support.states import bound_states, random_states

NAMES = [p.stem for p in OBJECTIVES]
LOOP = json.loads((REPO / "tests" / "data" / "loop_states.json").read_text())["states"]
RANDOM = 12  # random states per objective, on top of the loop's sample (half with a nominal control)
BOUNDS = 12  # and states with every robot at or just past a speed limit (no nominal control)
RTOL = 1e-12  # the issue's target, for the Cortex-M4F's software doubles (see below)
CROSS = ("aarch64", "riscv64", "cortex-m4f")


def _skip_without(*targets: str) -> None:
    for name in ("x86-64", *targets):
        reason = tg.TARGETS[name].missing()
        if reason:
            pytest.skip(reason)


def _cases(name: str, manifest: dict) -> list[tg.Case]:
    rng = np.random.default_rng(24)
    X = random_states(manifest, RANDOM, rng)
    speeds = [manifest["state"].index(f"v_{u[2:]}") for u in manifest["controls"]]
    X[:, speeds] = rng.uniform(0.0, 35.0, (RANDOM, len(speeds)))
    nominal = [tuple(rng.uniform(-4.0, 2.0, len(speeds))) if k % 2 else None for k in range(RANDOM)]
    nominal_loop = manifest["cost"] == "nominal"
    X_bound = bound_states(manifest, BOUNDS, rng)
    return ([tg.Case(tuple(x), tuple(rng.uniform(-4.0, 2.0, len(speeds))) if nominal_loop else None)
             for x in LOOP[name]] + [tg.Case(tuple(x), u) for x, u in zip(X, nominal)]
            + [tg.Case(tuple(map(float, x)), None) for x in X_bound])


def _differences(mine: list[dict], reference: list[dict], rtol: float = 0.0) -> list[tuple[int, str]]:
    """(state, field) of every output that is not x86-64's: the set-up and solver codes, the
    active-set changes and the active set; A, b, u and the slack bit for bit, or with ``rtol``
    to that relative difference (absolute below 1, as tg.compare_outputs measures it)."""
    out = []
    for m, r in zip(mine, reference, strict=True):
        for key in ("setup", "code", "iterations", "active"):
            if m[key] != r[key]:
                out.append((m["k"], key))
        for key in ("A", "b", "u", "slack"):
            a, b = np.asarray(m[key], float), np.asarray(r[key], float)
            if rtol == 0.0:
                same = a.tobytes() == b.tobytes()
            else:
                near = np.abs(a - b) <= rtol * np.maximum(np.maximum(np.abs(a), np.abs(b)), 1.0)
                same = bool(np.all(near | (np.isnan(a) & np.isnan(b))))
            if not same:
                out.append((m["k"], key))
    return out


class Builds:
    """Objects and harness outputs, made once per module and in parallel (2 jobs)."""

    def __init__(self, root: Path):
        self.root = root
        self.objects: dict[tuple[str, str], Path] = {}
        self.stderr: dict[tuple[str, str], str] = {}
        self.outputs: dict[tuple[str, str], list[dict]] = {}

    def compile(self, keys) -> None:
        def one(key):
            target, name = key
            folder = self.folder(name)
            obj = self.root / f"{target}-{name}.o"
            extra = ("-fstack-usage", "-fcallgraph-info=su") if target == "cortex-m4f" else ()
            return key, obj, tg.compile_object(tg.TARGETS[target], folder / f"{Path(name).name.split('@')[0]}.c",
                                               obj, *extra)
        todo = [k for k in keys if k not in self.objects]
        with ThreadPoolExecutor(2) as pool:
            for key, obj, err in pool.map(one, todo):
                self.objects[key], self.stderr[key] = obj, err

    def folder(self, name: str) -> Path:
        """generated/<name>, or for '<name>@single' the single-precision build of it."""
        if "@" not in name:
            return GENERATED / name
        base = name.split("@")[0]
        (scenario,) = load_objective_file(str(REPO / "objectives" / f"{base}.py")).scenarios
        return cbfgen.compile(scenario, backend="python", precision="single", cache_dir=self.root / "cache").folder

    def run(self, keys, cases_of) -> None:
        self.compile(keys)

        def one(key):
            target, name = key
            folder = self.folder(name)
            m = json.loads((folder / "manifest.json").read_text())
            exe = tg.build_harness(tg.TARGETS[target], folder, cases_of(name, m), self.root / f"h-{target}-{name}",
                                   objective=self.objects[key])
            rows = tg.read_outputs(tg.run_harness(tg.TARGETS[target], exe, timeout=300),
                                   m.get("precision", "double"), len(m["constraints"]), len(m["controls"]))
            return key, rows
        todo = [k for k in keys if k not in self.outputs]
        with ThreadPoolExecutor(2) as pool:
            for key, rows in pool.map(one, todo):
                self.outputs[key] = rows


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> Builds:
    return Builds(tmp_path_factory.mktemp("cross"))


@pytest.mark.parametrize("target", ["aarch64", "riscv64"])
def test_every_objective_cross_compiles_warning_free(target, builds):
    _skip_without(target)
    builds.compile([(target, n) for n in NAMES])
    for name in NAMES:
        assert builds.stderr[target, name] == "", (name, builds.stderr[target, name])


@pytest.mark.parametrize("target", CROSS)
def test_qp_setup_and_control_equal_the_x86_build(target, builds):
    """On the loops' states, random states and bounds states of every objective (double): bit
    for bit on aarch64 and riscv64 (hardware IEEE doubles). The Cortex-M4F has no double FPU, and
    its software doubles (libgcc's __aeabi_dadd/dsub, arm-none-eabi-gcc 12.2, under QEMU 7.2) are
    not correctly rounded in one case, a - b with |a| a power of two and |b| about 2^-33 |a|: one
    ulp off, so there the same codes and active sets, and the values to the issue's 1e-12."""
    _skip_without(target)
    keys = [(t, n) for t in ("x86-64", target) for n in NAMES]
    builds.run(keys, lambda name, m: _cases(name, m))
    differ = {}
    for name in NAMES:
        mine, reference = builds.outputs[target, name], builds.outputs["x86-64", name]
        assert len(mine) == len(reference) == len(LOOP[name]) + RANDOM + BOUNDS
        assert {r["code"] for r in reference[-BOUNDS:]} - {0}, (name, "no bounds state reached the relaxed QP")
        found = _differences(mine, reference, rtol=RTOL if target == "cortex-m4f" else 0.0)
        if found:
            differ[name] = found[:5]
    assert differ == {}, differ


def test_the_software_double_subtraction_the_cortex_m4f_tolerance_is_for(tmp_path):
    """Why the Cortex-M4F's double results get 1e-12 and not 0: the one subtraction found not
    correctly rounded there (in m2's solver, on a random state). When this passes no more (a
    fixed libgcc or QEMU), the Cortex-M4F can be held to bit for bit as well."""
    _skip_without("cortex-m4f")
    target = tg.TARGETS["cortex-m4f"]
    source = tmp_path / "dsub.c"
    source.write_text(
        "#include <stdint.h>\n#include <string.h>\nvoid harness_write(const char *text);\n"
        "int main(void) {\n"
        "    const uint64_t pb = 0x3dec9475cfb6ee3eull; /* 2.0794630588406026e-10 */\n"
        "    volatile double p, one = 1.0;\n    double r;\n    uint64_t bits;\n    char line[18];\n    int i;\n"
        "    memcpy((void *)&p, &pb, 8);\n    r = p - one;\n    memcpy(&bits, &r, 8);\n"
        "    for (i = 15; i >= 0; --i) {\n        line[i] = \"0123456789abcdef\"[bits & 15u];\n"
        "        bits >>= 4;\n    }\n"
        "    line[16] = '\\n';\n    line[17] = 0;\n    harness_write(line);\n    return 0;\n}\n")
    exe = tg.build_bare_metal(target, [source], tmp_path)
    exact = 2.0794630588406026e-10 - 1.0  # x86-64's SSE2, correctly rounded: 0xbfefffffffe36b8a
    assert np.float64(exact).view(np.uint64) == 0xBFEFFFFFFFE36B8A
    assert tg.run_harness(target, exe).split() == ["bfefffffffe36b8b"]


def test_bare_metal_objects_need_libm_only(builds):
    """Every objective, double (generated/) and m1 in float: no malloc, no stdio, no symbol of
    the C library beyond memset/memcpy and of libm beyond sqrt; the float build calls no double
    routine at all."""
    _skip_without("cortex-m4f")
    keys = [("cortex-m4f", n) for n in NAMES] + [("cortex-m4f", "m1@single")]
    builds.compile(keys)
    target = tg.TARGETS["cortex-m4f"]
    for key in keys:
        assert builds.stderr[key] == "", key
        needs = tg.foreign_symbols(tg.undefined_symbols(target, builds.objects[key]))
        assert needs["other"] == [], (key, needs)
        assert set(needs["memory"]) <= {"memset", "memcpy"}, (key, needs)
        # correctly rounded only: newlib's hypot, exp, ... are not glibc's (fabs is an instruction)
        assert set(needs["libm"]) == ({"sqrtf"} if key[1].endswith("@single") else {"sqrt"}), (key, needs)
    single = tg.foreign_symbols(tg.undefined_symbols(target, builds.objects["cortex-m4f", "m1@single"]))
    assert single["libgcc"] == [] and all(s.endswith("f") for s in single["libm"]), single
    assert not any(s.startswith("__aeabi_d") for s in tg.undefined_symbols(target, builds.objects["cortex-m4f", "m1"])
                   if s.startswith("__aeabi_f"))


@pytest.mark.parametrize("name", ["m1", "m1@single"])
def test_cortex_m4f_m1_fits_16_kb_of_text_and_2_kb_of_stack(name, builds):
    _skip_without("cortex-m4f")
    builds.compile([("cortex-m4f", name)])
    obj = builds.objects["cortex-m4f", name]
    target = tg.TARGETS["cortex-m4f"]
    assert tg.section_sizes(target, obj)[".text"] <= 16 * 1024
    depths = tg.stack_depths(obj.with_suffix(".ci"))
    assert depths["m1_control"]["depth"] <= 2048, depths["m1_control"]
    # measured: the stack painted, then m1_control on the loop's sample (libm and libgcc included)
    folder = builds.folder(name)
    m = json.loads((folder / "manifest.json").read_text())
    exe = tg.build_harness(target, folder, _cases("m1", m), builds.root / f"stack-{name}", mode="cost",
                           counter="systick", stack_probe=True, objective=obj)
    rows, stack = tg.read_costs(tg.run_harness(target, exe))
    assert len(rows) == len(LOOP["m1"]) + RANDOM + BOUNDS and all(r["code"] >= 0 for r in rows)
    assert 0 < stack <= 2048, stack


def test_cortex_m4f_float_build_equals_the_x86_float_build_bit_for_bit(builds):
    """The same float code on two IEEE single-precision units (x86-64's SSE and the Cortex-M4F's
    FPv4) gives the same bits: sqrtf is correctly rounded on both, and no other libm call is left."""
    _skip_without("cortex-m4f")
    keys = [(t, "m1@single") for t in ("x86-64", "cortex-m4f")]
    builds.run(keys, lambda name, m: _cases("m1", m))
    mine, reference = builds.outputs["cortex-m4f", "m1@single"], builds.outputs["x86-64", "m1@single"]
    assert len(mine) == len(reference) == len(LOOP["m1"]) + RANDOM + BOUNDS
    assert _differences(mine, reference) == []


def test_a_missing_tool_is_a_skip_that_names_the_packages():
    absent = tg.Target("nowhere", "no-such-cc-for-cbfgen", run=("no-such-emulator",), packages=("gcc-nowhere",))
    reason = absent.missing()
    assert ("no-such-cc-for-cbfgen" in reason and "no-such-emulator" in reason
            and "apt-get install gcc-nowhere" in reason)
    assert tg.TARGETS["x86-64"].missing() is None


def test_compile_keeps_the_measured_side_file_while_the_c_is_the_same(tmp_path, capsys):
    """generated/<name>/targets.json is measured, not generated: cbfgen compile keeps it while
    it describes the same C, drops it (one note on stderr) when the C changed, and --check
    does not compare it."""
    from cbfgen.cli import main

    source = str(REPO / "objectives" / "s2.py")
    assert main(["compile", source, "-o", str(tmp_path)]) == 0
    folder = tmp_path / "s2"
    files = {n: (folder / n).read_text() for n in ("s2.c", "s2.h")}
    measured = {"measured_code": tg.measured_code_digest(files, "s2"), "cortex-m4f": {"text": 1}}
    (folder / tg.MEASURED_FILE).write_text(json.dumps(measured))
    assert main(["compile", source, "-o", str(tmp_path)]) == 0
    assert json.loads((folder / tg.MEASURED_FILE).read_text()) == measured
    assert main(["compile", source, "-o", str(tmp_path), "--check"]) == 0
    measured["measured_code"]["s2.c"] = "0" * 64  # it measured another s2.c
    (folder / tg.MEASURED_FILE).write_text(json.dumps(measured))
    capsys.readouterr()
    assert main(["compile", source, "-o", str(tmp_path)]) == 0
    assert not (folder / tg.MEASURED_FILE).exists()
    err = capsys.readouterr().err
    assert "targets.json: measured another s2.c, removed" in err and len(err.strip().splitlines()) == 1
