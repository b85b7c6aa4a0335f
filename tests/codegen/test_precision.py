"""Single precision (issue 24): ``cbfgen compile --precision single``, ``Scenario(precision=)``.

The single build is the whole controller in float: one macro <NAME>_REAL in the header for
every argument and array, f-suffixed literals, libm's float functions, FLT_EPSILON and
HUGE_VALF, the float solver's tolerances stated in the header; it compiles with
-Wdouble-promotion (no computation in double anywhere), from C++, and under ASan/UBSan. Its
Python module computes in numpy float32 and agrees with its C; the manifest and the module say
which precision they are. The double build stays the default and its C is today's but for the
macro (tests/codegen/test_golden.py holds generated/ to that). The single controller's u is
within 1e-3 m/s^2 of the double's on hard QPs and on the closed loop of M1, which it drives
to the same lane change. The slow comparisons (every scenario's loop, random states, the
status differences and why) are bench/bench_targets.py's.
"""
from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest

import cbfgen
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import C_FLAGS, CompiledObjective
from cbfgen.cli import main
from cbfgen.sim import RunOptions, simulate

from support.paths import GENERATED, REPO
from support.states import random_states

SANITIZED = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1")


def _scenario(name: str):
    (scenario,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
    return scenario


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One compile cache for the module's tests (each build is made once)."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def single_m1(tmp_path_factory):
    """``cbfgen compile objectives/m1.py --precision single``, through the command line."""
    out = tmp_path_factory.mktemp("single")
    assert main(["compile", str(REPO / "objectives" / "m1.py"), "-o", str(out), "--precision", "single"]) == 0
    return out / "m1"


def _code(text: str) -> str:
    """C without its comments, #include lines and string literals."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"^#include .*$", "", text, flags=re.M)  # <float.h> is no float
    return re.sub(r'"(?:[^"\\\n]|\\.)*"', '""', text)


def test_the_single_build_is_float_throughout(single_m1):
    header, source = (single_m1 / "m1.h").read_text(), (single_m1 / "m1.c").read_text()
    assert re.search(r"^#define M1_REAL float\b", header, re.M)
    for text in (header, source):
        code = _code(text)
        assert not re.search(r"\bdouble\b", code), "a double in the single build"
        # every floating literal is f-suffixed (hexadecimal and integer constants are not floats)
        literals = re.findall(r"(?<![\w.])(\d+\.\d*(?:e[-+]?\d+)?|\d+e[-+]?\d+)(f?)(?![\w.])", code)
        assert literals and all(suffix == "f" for _, suffix in literals), \
            [literal for literal, s in literals if not s][:5]
        assert not re.search(r"\b(sqrt|fabs|hypot|exp|log|pow)\(", code), "a double libm call"
        assert "DBL_EPSILON" not in code and not re.search(r"\bHUGE_VAL\b", code)
    assert "sqrtf(" in source and "FLT_EPSILON" in source and "HUGE_VALF" in source
    assert "hypot" not in _code(source).replace("m1_gi_hypot", ""), "libm's hypotf is not the same on every target"
    # the prototypes use the macro, and the header states the float solver's tolerances
    assert "int m1_control(const M1_REAL *x, const M1_REAL *theta, const M1_REAL *u_nom, M1_REAL *u, m1_info *info)" \
        in header.replace("\n    ", " ")
    assert "M1_QP_ROUNDING" in header and "QP_DEPENDENT" in header and "FLT_EPSILON" in header
    assert "M1_WORK_REALS" in header and "M1_WORK_DOUBLES" not in header


def test_the_double_build_says_double_and_keeps_its_names():
    header = (GENERATED / "m1" / "m1.h").read_text()
    assert re.search(r"^#define M1_REAL double\b", header, re.M)
    assert re.search(r"^#define M1_WORK_DOUBLES M1_WORK_REALS\b", header, re.M)  # the old name still works
    assert not re.search(r"\bfloat\b", _code(header + (GENERATED / "m1" / "m1.c").read_text()))
    assert json.loads((GENERATED / "m1" / "manifest.json").read_text())["precision"] == "double"


def test_manifest_and_python_module_say_single(single_m1):
    manifest = json.loads((single_m1 / "manifest.json").read_text())
    assert manifest["precision"] == "single"
    py = CompiledObjective(single_m1, "python")
    assert py._py.PRECISION == "single" and py._py.REAL is np.float32
    A, b = py.qp_setup(random_states(manifest, 1, np.random.default_rng(1))[0])
    assert A.dtype == b.dtype == np.float32


def test_float_compiles_without_a_double_promotion_and_from_cpp(single_m1, tmp_path):
    flags = [*C_FLAGS, "-O2", "-Wdouble-promotion", "-Wfloat-conversion", "-Wconversion"]
    result = subprocess.run(["gcc", *flags, "-c", str(single_m1 / "m1.c"), "-o", str(tmp_path / "m1.o")],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    (tmp_path / "host.cpp").write_text(
        '#include <cstdio>\n#include "m1.h"\nint main() {\n'
        "    M1_REAL x[M1_NX] = {0.0f, 30.0f, 0.0f, -74.3f, 30.0f, 0.0f, -5.0f, 30.0f, 0.0f, -79.3f, 30.0f, 0.0f};\n"
        "    M1_REAL u[M1_NU];\n    m1_info info;\n"
        "    const int status = m1_control(x, nullptr, nullptr, u, &info);\n"
        '    std::printf("%d %.6f %.6f\\n", status, (double)u[0], (double)u[1]);\n    return status < 0;\n}\n')
    subprocess.run(["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(single_m1),
                    str(tmp_path / "host.cpp"), str(tmp_path / "m1.o"), "-lm", "-o", str(tmp_path / "host")],
                   check=True, capture_output=True)
    status, u0, u1 = subprocess.run([str(tmp_path / "host")], capture_output=True, text=True,
                                    check=True).stdout.split()
    c = CompiledObjective(single_m1, "c")
    u, code, _ = c.control(np.array([0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0]))
    assert int(status) == code and float(u0) == pytest.approx(float(u[0]), abs=1e-6)


ADVERSARIAL = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "m1.h"
/* Random and adversarial float states through m1_control: every call returns a status code. */
int main(void) {
    M1_REAL x[M1_NX], u[M1_NU], nominal[M1_NU] = {0.5f, -1.0f};
    const M1_REAL bad[] = {NAN, INFINITY, -INFINITY, 3e38f, -3e38f, 1e-38f, 0.0f};
    m1_info info;
    int k, i, code, counts[8] = {0};
    srand(7);
    for (k = 0; k < 5000; ++k) {
        for (i = 0; i < M1_NX; ++i) {
            x[i] = (M1_REAL)((rand() / (double)RAND_MAX - 0.5) * 200.0);
        }
        if (k % 3 == 0) {
            x[rand() % M1_NX] = bad[rand() % 7];
        }
        code = m1_control(x, NULL, (k % 2) ? nominal : NULL, u, (k % 5) ? &info : NULL);
        if (code < -4 || code > 2 || (code >= 0 && (!isfinite(u[0]) || !isfinite(u[1])))) {
            printf("bad status %d\n", code);
            return 1;
        }
        counts[code + 4] += 1;
    }
    for (i = 0; i < 8; ++i) {
        printf("%d ", counts[i]);
    }
    printf("\n");
    return 0;
}
"""


def test_float_controller_under_sanitizers(single_m1, tmp_path):
    (tmp_path / "main.c").write_text(ADVERSARIAL)
    exe = tmp_path / "main"
    subprocess.run(["gcc", *C_FLAGS, *SANITIZED, "-I", str(single_m1), str(tmp_path / "main.c"),
                    str(single_m1 / "m1.c"), "-lm", "-o", str(exe)], check=True, capture_output=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0 and "runtime error" not in out.stderr, out.stdout + out.stderr
    counts = [int(c) for c in out.stdout.split()]
    assert counts[3] > 0 and counts[2] > 0 and counts[4] + counts[5] > 0


def test_python_float32_module_agrees_with_the_float_c(single_m1, rng):
    c, py = CompiledObjective(single_m1, "c"), CompiledObjective(single_m1, "python")
    X = random_states(c.manifest, 500, rng)
    A_c, b_c, s_c = c.qp_setup_batch(X, return_status=True)
    A_p, b_p, s_p = py.qp_setup_batch(X, return_status=True)
    assert (s_c == 0).all() and (s_p == 0).all() and A_p.dtype == np.float32
    # the same float operations in the same order; numpy's float32 sqrt and libm's sqrtf are
    # both correctly rounded, so what is left is a rare ulp where an expression's order differs
    np.testing.assert_allclose(A_p, A_c, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(b_p, b_c, rtol=1e-5, atol=1e-3)
    A, b = py.qp_setup(X[0])
    np.testing.assert_allclose(A, A_c[0], rtol=1e-5, atol=1e-4)


def test_single_control_is_within_1e_3_of_double_on_hard_qps(single_m1, cache, rng):
    single = CompiledObjective(single_m1, "c")
    double = cbfgen.compile(_scenario("m1"), backend="c", cache_dir=cache)
    X = random_states(double.manifest, 3000, rng)
    U_d, s_d = double.control_batch(X)
    U_s, s_s = single.control_batch(X)
    hard = (s_d == 0) & (s_s == 0)
    assert hard.sum() > 500
    assert np.abs(U_d[hard] - U_s[hard]).max() <= 1e-3
    assert U_s.dtype == np.float32


def test_bound_callables_take_float64_arrays_and_convert(single_m1, rng):
    """The allocation-free paths (bind_control, bind_control_batch, bind) of a single build take
    the caller's float64 arrays, as the simulator's are, and give what control_batch gives."""
    c = CompiledObjective(single_m1, "c")
    X = random_states(c.manifest, 8, rng)
    theta = np.tile(c.theta_default.astype(float), (8, 1))
    U, status = np.zeros((8, c.nu)), np.zeros(8, dtype=np.intc)
    c.bind_control_batch(X, theta, None, U, status)()
    U_ref, status_ref = c.control_batch(X)
    np.testing.assert_array_equal(U, U_ref.astype(float))
    np.testing.assert_array_equal(status, status_ref)
    x, u = X[0].copy(), np.zeros(c.nu)
    code, _ = c.bind_control(x, theta[0].copy(), u)()
    assert code == status_ref[0] and (u == U_ref[0]).all()
    A, b, psi = np.zeros(c.nc * c.nu), np.zeros(c.nc), np.zeros(c.nc)
    setup, values = c.bind(x, theta[0].copy(), A, b, psi)
    assert setup() == 0 and values() == 0
    A_ref, b_ref = c.qp_setup(x)
    np.testing.assert_array_equal(A.reshape(c.nc, c.nu), A_ref)
    with pytest.raises(ValueError, match="single-precision"):
        c.psi_address()


def test_scenario_precision_and_the_api(cache):
    from cbfgen import Scenario

    sc = _scenario("m1")
    assert sc.precision == "double"
    c = cbfgen.compile(sc, backend="python", cache_dir=cache, precision="single")
    assert c.precision == "single" and c.manifest["precision"] == "single"
    d = cbfgen.compile(sc, backend="python", cache_dir=cache)
    assert d.precision == "double" and d.folder != c.folder  # one cache entry each
    assert Scenario("x", precision="single").precision == "single"
    with pytest.raises(cbfgen.ObjectiveError, match="precision"):
        Scenario("x", precision="half")
    with pytest.raises(cbfgen.ObjectiveError, match="precision"):
        cbfgen.compile(sc, backend="python", cache_dir=cache, precision="half")
    # a Scenario that says single compiles single by default, and double when asked
    sc.precision = "single"
    try:
        assert cbfgen.compile(sc, backend="python", cache_dir=cache).precision == "single"
        assert cbfgen.compile(sc, backend="python", cache_dir=cache, precision="double").precision == "double"
    finally:
        sc.precision = "double"


def test_an_unknown_precision_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    for argv in (["compile", str(REPO / "objectives" / "m1.py"), "-o", str(out), "--precision", "half"],
                 ["simulate", str(REPO / "objectives" / "m1.py"), "--out", str(out), "--precision", "quad"]):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2
        captured = capsys.readouterr()
        assert len(captured.err.strip().splitlines()) == 1 and "--precision" in captured.err, captured.err
        assert captured.out == "" and not out.exists()


def test_closed_loop_with_the_float_controller_meets_m1_like_the_double(cache):
    sc = _scenario("m1")
    runs = {p: simulate(sc, RunOptions(qp="c", precision=p), cache_dir=cache, progress=False).summary
            for p in ("double", "single")}
    assert runs["single"]["precision"] == "single" and runs["double"]["precision"] == "double"
    assert runs["single"]["objective_met"] and runs["single"]["collisions"] == 0
    changes = {p: [(e["car"], e["from"], e["to"]) for e in r["lane_changes"]] for p, r in runs.items()}
    assert changes["single"] == changes["double"] and changes["single"]
    assert runs["single"]["objective_met_at_s"] == pytest.approx(runs["double"]["objective_met_at_s"], abs=0.021)
    assert abs(runs["single"]["infeasible_steps"] - runs["double"]["infeasible_steps"]) <= 3
