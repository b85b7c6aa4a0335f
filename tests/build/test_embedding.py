"""The generated C as an embedder meets it: only the folder and its header.

Every test builds the committed generated/<name>/ (a copy) with the real gcc or cmake and checks
what the header promises: the #error under -ffast-math, the topology macros and
<name>_topology_matches, the ABI (the ctypes bindings and the <name>_info layout equal the C
compiler's), the return conventions (batches with NULL pointers, max_slack on fallback,
parenthesised macros, THETA_DEFAULTS) and the caller's workspace of <name>_control_work.
"""
from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import CompiledObjective
from cbfgen.model import Limits
from cbfgen.sim.qp import CbfQp

from support.c_build import SANITIZED, WORKSPACE, check_ctypes_bindings, program, run
from support.paths import REPO
from support.states import random_states

# -- -ffast-math ---------------------------------------------------------------------------------

NAN_STATE = r"""
#include <math.h>
#include <stdio.h>
#include "m1.h"
int main(void) {
    double x[M1_NX] = {0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0};
    double A[M1_NC * M1_NU], b[M1_NC];
    x[M1_X_V_H1] = NAN;
    printf("%d\n", m1_qp_setup(x, NULL, A, b));
    return 0;
}
"""


@pytest.mark.parametrize("flag", ["-ffast-math", "-ffinite-math-only"])
def test_fast_math_stops_the_build_with_the_reason(flag, generated_copy, tmp_path):
    folder = generated_copy("m1")
    result = subprocess.run(["gcc", "-std=c99", flag, "-c", str(folder / "m1.c"), "-o", str(tmp_path / "m1.o")],
                            capture_output=True, text=True)
    assert result.returncode != 0
    assert "#error" in result.stderr and "must not be compiled with -ffast-math" in result.stderr
    assert "-ffast-math" in (folder / "m1.h").read_text()  # and the header says why


def test_without_fast_math_a_nan_state_is_refused(generated_copy, tmp_path):
    folder = generated_copy("m1")
    exe = program(tmp_path, folder, "m1", NAN_STATE, "-O2")
    assert run([str(exe)]).stdout.split() == ["-1"]


HOST_CMAKE = """cmake_minimum_required(VERSION 3.13)
project(host C)
add_subdirectory({folder} cbfgen_m1_build)
# The host's own target with the objective's bare name: must not clash with the generated one.
add_executable(m1 main.c)
target_link_libraries(m1 PRIVATE cbfgen::m1)
add_executable(old_name main.c)
target_link_libraries(old_name PRIVATE cbfgen_m1)
"""


def test_cmake_target_is_prefixed_and_survives_a_fast_math_host(generated_copy, tmp_path):
    """A host with its own target ``m1``, built with -ffast-math for everything: the generated
    target (cbfgen_m1, alias cbfgen::m1) builds, and its NaN guard still works."""
    folder = generated_copy("m1")
    host = tmp_path / "host"
    host.mkdir()
    (host / "CMakeLists.txt").write_text(HOST_CMAKE.format(folder=folder.as_posix()))
    (host / "main.c").write_text(NAN_STATE)
    build = tmp_path / "build"
    run(["cmake", "-S", str(host), "-B", str(build), "-DCMAKE_C_FLAGS=-ffast-math -Wall -Wextra -Werror"])
    run(["cmake", "--build", str(build)])
    assert run([str(build / "m1")]).stdout.split() == ["-1"]
    assert run([str(build / "old_name")]).stdout.split() == ["-1"]
    assert (build / "cbfgen_m1_build" / "libcbfgen_m1.a").exists()


def test_cmake_keeps_the_bare_alias_for_a_host_without_such_a_target(generated_copy, tmp_path):
    folder = generated_copy("m1")
    host = tmp_path / "host"
    host.mkdir()
    (host / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(host C)\n"
        f"add_subdirectory({folder.as_posix()} gen)\nadd_executable(prog main.c)\n"
        "target_link_libraries(prog PRIVATE m1)\n")
    (host / "main.c").write_text(NAN_STATE)
    build = tmp_path / "build"
    run(["cmake", "-S", str(host), "-B", str(build)])
    run(["cmake", "--build", str(build)])
    assert run([str(build / "prog")]).stdout.split() == ["-1"]


# -- the topology ----------------------------------------------------------------------------------

TOPOLOGY = r"""
#include <stdio.h>
#include "m3.h"
int main(void) {
    int leaders[M3_NCARS], i;
    const int assumed[M3_NCARS] = M3_LEADERS;
    while (1) {
        for (i = 0; i < M3_NCARS; ++i) {
            if (scanf("%d", &leaders[i]) != 1) {
                printf("%d %d %s\n", m3_topology_matches(NULL), m3_topology_matches(assumed), M3_OBJECTIVE_HASH);
                return 0;
            }
        }
        printf("%d\n", m3_topology_matches(leaders));
    }
}
"""


def _leader_indices(objective) -> list[int]:
    names = [c.name for c in objective.cars]
    return [-1 if objective.leaders[n] is None else names.index(objective.leaders[n]) for n in names]


def test_topology_macros_and_matches_for_m3(generated_copy, tmp_path):
    folder = generated_copy("m3")
    manifest = json.loads((folder / "manifest.json").read_text())
    (scenario,) = load_objective_file(str(REPO / "objectives" / "m3.py")).scenarios
    declared = scenario.build()
    # H1 moves to lane 2 between R2 and R3: H2 now follows R1, H1 follows R2, R3 follows H1.
    moved = declared.for_topology(lanes={"H1": 2}, positions={c.name: c.p for c in declared.cars} | {"H1": -110.0})
    expected_moved = {"R1": None, "H1": "R2", "H2": "R1", "R2": None, "R3": "H1"}
    assert moved.leaders == expected_moved
    names = [c["name"] for c in manifest["cars"]]
    declared_leaders = [-1 if c["leader"] is None else names.index(c["leader"]) for c in manifest["cars"]]
    assert declared_leaders == _leader_indices(declared) == [-1, 0, 1, -1, 3]
    one_off = [list(declared_leaders) for _ in names]
    for i, row in enumerate(one_off):  # every car's entry alone wrong
        row[i] = (row[i] + 2) % len(names) if row[i] != -1 else 2
    cases = [declared_leaders, _leader_indices(moved), *one_off]
    exe = program(tmp_path, folder, "m3", TOPOLOGY, "-O2")
    out = run([str(exe)], input="\n".join(" ".join(map(str, c)) for c in cases)).stdout.split()
    assert out[:len(cases)] == ["1", "0", *["0"] * len(one_off)]
    assert out[len(cases):] == ["-4", "1", manifest["hash"]["objective"]]
    header = (folder / "m3.h").read_text()
    for name, index in zip(names, declared_leaders):
        value = "(-1)" if index < 0 else str(index)
        assert re.search(rf"^#define M3_LEADER_{name} {re.escape(value)} ", header, re.M)
        assert re.search(rf"^#define M3_CAR_{name} {names.index(name)}$", header, re.M)


# -- one ABI ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["m1", "m3", "aggressive"])
def test_ctypes_bindings_equal_the_c_layout_and_the_header(name, generated_copy, tmp_path):
    check_ctypes_bindings(name, generated_copy(name), tmp_path)


# -- return conventions ----------------------------------------------------------------------------

NULL_BATCHES = r"""
#include <stdio.h>
#include "m1.h"
static void show(int rc, const int *status) {
    printf("%d %d %d %d\n", rc, status[0], status[1], status[2]);
}
int main(void) {
    double x[3 * M1_NX] = {0}, A[3 * M1_NC * M1_NU], b[3 * M1_NC], f[3 * M1_NH], u[3 * M1_NU];
    int status[3] = {99, 99, 99};
    show(m1_qp_setup_batch(3, NULL, NULL, A, b, status), status);
    status[0] = status[1] = status[2] = 99;
    show(m1_qp_setup_batch(3, x, NULL, NULL, b, status), status);
    status[0] = status[1] = status[2] = 99;
    show(m1_human_accel_batch(3, NULL, NULL, f, status), status);
    status[0] = status[1] = status[2] = 99;
    show(m1_control_batch(3, x, NULL, NULL, NULL, status), status);
    status[0] = status[1] = status[2] = 99;
    show(m1_qp_setup_batch(0, NULL, NULL, NULL, NULL, status), status);
    show(m1_control_batch(-2, NULL, NULL, NULL, u, status), status);
    printf("%d\n", m1_qp_setup_batch(3, NULL, NULL, NULL, NULL, NULL));
    return 0;
}
"""


def test_a_batch_with_null_pointers_writes_err_null_for_every_state(generated_copy, tmp_path):
    folder = generated_copy("m1")
    exe = program(tmp_path, folder, "m1", NULL_BATCHES, *SANITIZED)
    out = run([str(exe)]).stdout.splitlines()
    assert out == ["3 -4 -4 -4"] * 4 + ["0 99 99 99"] * 2 + ["3"]


FALLBACK = r"""
#include <math.h>
#include <stdio.h>
#include "m1.h"
int main(void) {
    /* H1 right behind R1: u = 0 violates a CBF row, so the capped solver cannot finish. */
    double x[M1_NX] = {0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0};
    double u[M1_NU];
    m1_info info;
    const int code = m1_control(x, NULL, NULL, u, &info);
    printf("%d %d\n", code, isnan(info.max_slack) ? 1 : 0);
    return 0;
}
"""


def test_max_slack_is_nan_on_fallback_in_c_and_in_python(generated_copy, tmp_path):
    folder = generated_copy("m1")
    exe = program(tmp_path, folder, "m1", FALLBACK, "-DM1_QP_MAX_ITER=1")
    assert run([str(exe)]).stdout.split() == ["2", "1"]  # FALLBACK, NaN
    exe = program(tmp_path, folder, "m1", FALLBACK)  # the default cap: solved, a number
    code, nan = run([str(exe)]).stdout.split()
    assert code in ("0", "1") and nan == "0"
    qp = CbfQp(2, 2, Limits(), 0.01)
    result = qp.solve(np.full((2, 2), np.nan), np.zeros(2), np.array([30.0, 30.0]))
    assert result.mode == "fallback" and np.isnan(result.max_slack)


_NUMBER = r"-?\d+(?:\.\d*)?(?:e[-+]?\d+)?"


@pytest.mark.parametrize("name", ["m1", "sm3"])
def test_every_numeric_macro_is_one_token_or_parenthesised(name, generated_copy, tmp_path):
    """``0-MACRO`` must compile and negate the value (``0--4.0`` would not even parse)."""
    folder = generated_copy(name)
    header = (folder / f"{name}.h").read_text()
    macros = re.findall(rf"^#define (\w+) (\({_NUMBER}\)|{_NUMBER})(?: |$)", header, re.M)
    assert len(macros) > 20
    for macro, value in macros:
        assert not value.startswith("-"), macro  # a negative value is parenthesised
    source = (f'#include <stdio.h>\n#include "{name}.h"\nint main(void) {{\n'
              + "".join(f'printf("%.17g\\n", (double)(0-{m}));\n' for m, _ in macros) + "return 0;\n}\n")
    exe = program(tmp_path, folder, name, source)
    values = [float(v) for v in run([str(exe)]).stdout.split()]
    assert values == [-float(v.strip("()")) for _, v in macros]
    manifest = json.loads((folder / "manifest.json").read_text())
    by_name = dict(zip((m for m, _ in macros), values))
    P = name.upper()
    for key in ("a_min", "a_max", "v_min", "v_max"):
        assert -by_name[f"{P}_{key.upper()}"] == manifest["limits"][key]
    assert -by_name[f"{P}_DT"] == manifest["dt"]


def test_theta_defaults_has_one_name_in_c_and_python(generated_copy, tmp_path):
    folder = generated_copy("m1")
    exe = program(tmp_path, folder, "m1", '#include <stdio.h>\n#include "m1.h"\nint main(void) {\n'
                   "const double t[M1_NP] = M1_THETA_DEFAULTS; int i;\n"
                   'for (i = 0; i < M1_NP; ++i) printf("%.17g\\n", t[i]);\nreturn 0;\n}\n')
    c_values = [float(v) for v in run([str(exe)]).stdout.split()]
    module = CompiledObjective(folder, "python")._py
    manifest = json.loads((folder / "manifest.json").read_text())
    assert c_values == list(module.THETA_DEFAULTS) == [p["default"] for p in manifest["params"]]
    assert not hasattr(module, "THETA_DEFAULT")
    assert (module.OK, module.ERR_NONFINITE, module.ERR_GAP, module.ERR_RESULT, module.ERR_NULL) == (0, -1, -2, -3, -4)


# -- the workspace ---------------------------------------------------------------------------------

def test_control_work_in_an_exact_workspace_equals_control(generated_copy, tmp_path, rng):
    """Under ASan/UBSan, with heap buffers of exactly WORK_DOUBLES and WORK_INTS entries filled
    with garbage: the same u, status and info as <name>_control, bit for bit."""
    folder = generated_copy("m3")
    exe = program(tmp_path, folder, "m3", WORKSPACE, *SANITIZED)
    manifest = json.loads((folder / "manifest.json").read_text())
    X = random_states(manifest, 400, rng)
    out = run([str(exe)], input="\n".join(" ".join(repr(float(v)) for v in x) for x in X))
    count, same, solved, relaxed, _ = (int(v) for v in out.stdout.split())
    assert count == 400 and same == 400
    assert solved > 0 and relaxed > 0  # both QPs ran
    assert "runtime error" not in out.stderr
