"""The committed generated code, compiled and run: strict C99, C++, and C against Python."""
from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest
import sympy

from cbfgen.build import C_FLAGS, CompiledObjective, StateError
from cbfgen.build.targets import LIBM_FUNCTIONS
from cbfgen.model import real_symbol

from support.paths import GENERATED, OBJECTIVES
from support.states import random_states, random_theta

NAMES = [p.stem for p in OBJECTIVES]


def test_every_objective_has_committed_output():
    assert NAMES and sorted(p.name for p in GENERATED.iterdir() if p.is_dir()) == sorted(NAMES)


def test_the_generated_c_calls_only_correctly_rounded_libm_functions():
    """sqrt (IEEE-754 rounds it correctly) and fabs (exact) only, so that every IEEE target
    computes the same bits (tests/build/test_cross_targets.py): no hypot (the solver's rotations
    have their own), and none of exp, log, pow, ... (not correctly rounded, and different in
    glibc and newlib), which an objective's expressions would bring in."""
    calls = re.compile(r"\b(" + "|".join(sorted(LIBM_FUNCTIONS, key=len, reverse=True)) + r")\s*\(")
    for name in NAMES:
        code = re.sub(r"/\*.*?\*/", " ", (GENERATED / name / f"{name}.c").read_text(), flags=re.S)
        assert set(calls.findall(code)) == {"sqrt", "fabs"}, name


@pytest.mark.parametrize("name", NAMES)
def test_c_and_python_agree_on_random_states(name, generated_copy, rng):
    folder = generated_copy(name)
    c, py = CompiledObjective(folder, "c"), CompiledObjective(folder, "python")
    X = random_states(c.manifest, 2000, rng)
    theta = random_theta(c.manifest, rng)
    A_c, b_c, status = c.qp_setup_batch(X, theta, return_status=True)
    A_p, b_p, status_p = py.qp_setup_batch(X, theta, return_status=True)
    assert (status == 0).all() and (status_p == 0).all()
    np.testing.assert_allclose(A_c, A_p, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(b_c, b_p, rtol=1e-11, atol=1e-7)
    for k in range(0, 2000, 199):  # scalar entry points equal the batched ones
        A, b = c.qp_setup(X[k], theta)
        np.testing.assert_array_equal(A, A_c[k])
        np.testing.assert_array_equal(b, b_c[k])
        A, b = py.qp_setup(X[k], theta)
        np.testing.assert_allclose(A, A_p[k], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(c.psi(X[k], theta), py.psi(X[k], theta), rtol=1e-12, atol=1e-12)


def _exact_outputs_overflow(name, manifest, x) -> bool:
    """Whether some entry of A(x) or b(x) at the default θ, evaluated from the derivation in
    60-digit arithmetic (no double rounding, no intermediate overflow), is beyond DBL_MAX."""
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.derive import derive

    (objective,) = load_objective_file(str(OBJECTIVES[NAMES.index(name)])).objectives
    derivation = derive(objective)
    point = {real_symbol(n): sympy.Float(float(v), 60) for n, v in zip(manifest["state"], x)}
    point |= {real_symbol(q["name"]): sympy.Float(float(q["default"]), 60) for q in manifest["params"]}
    entries = [e for row in derivation.A_matrix() for e in row] + derivation.b_vector()
    values = [sympy.N(e.xreplace(point), 60) for e in entries]
    assert all(v.is_real for v in values), values
    return max(abs(v) for v in values) > sympy.Float(np.finfo(float).max, 60)


def _first_follower(manifest):
    return next(c for c in manifest["cars"] if c["kind"] == "human" and c["leader"] is not None)


@pytest.mark.parametrize("name", NAMES)
def test_adversarial_states_give_status_codes(name, generated_copy, rng):
    folder = generated_copy(name)
    c, py = CompiledObjective(folder, "c"), CompiledObjective(folder, "python")
    m = c.manifest
    x = random_states(m, 1, rng)[0]
    for bad in (np.nan, np.inf, -np.inf):
        y = x.copy()
        y[len(y) // 2] = bad
        for backend in (c, py):
            with pytest.raises(StateError) as err:
                backend.qp_setup(y)
            assert err.value.code == -1
    y = x.copy()
    y[0], y[1] = np.inf, -np.inf  # their sum is NaN, each is caught
    for backend in (c, py):
        with pytest.raises(StateError) as err:
            backend.qp_setup(y)
        assert err.value.code == -1
    y = x.copy()
    y[1], y[2] = 1.7e308, 1.7e308  # finite entries whose sum overflows: not "non-finite"
    assert _exact_outputs_overflow(name, m, y)  # so the finite state must give ERR_RESULT
    for backend in (c, py):
        with pytest.raises(StateError) as err:
            backend.qp_setup(y)
        assert err.value.code == -3
    human = _first_follower(m)
    y = x.copy()
    i, j = m["state"].index(f"p_{human['name']}"), m["state"].index(f"p_{human['leader']}")
    y[i] = y[j] - m["ell"]  # bumper gap exactly 0
    for backend in (c, py):
        with pytest.raises(StateError) as err:
            backend.qp_setup(y)
        assert err.value.code == -2
    _, _, status = c.qp_setup_batch(np.stack([x, y, np.full_like(x, np.nan)]), return_status=True)
    assert list(status) == [0, -2, -1]
    huge = random_states(m, 1, rng)[0] * 1e200
    for backend in (c, py):
        try:
            A, b = backend.qp_setup(huge)
            assert np.isfinite(A).all() and np.isfinite(b).all()
        except StateError as exc:
            assert exc.code in (-2, -3)


def test_null_pointers_and_default_theta(generated_copy, rng):
    folder = generated_copy("m1")
    c = CompiledObjective(folder, "c")
    lib = c._lib
    x = random_states(c.manifest, 1, rng)[0]
    A, b = np.empty(4), np.empty(2)
    ptr = c._ptr
    assert lib.m1_qp_setup(None, None, ptr(A), ptr(b)) == -4
    assert lib.m1_qp_setup(ptr(x), None, None, ptr(b)) == -4
    assert lib.m1_qp_setup(ptr(x), None, ptr(A), ptr(b)) == 0  # NULL theta: the defaults
    A_def, b_def = c.qp_setup(x, c.theta_default)
    np.testing.assert_array_equal(A.reshape(2, 2), A_def)
    np.testing.assert_array_equal(b, b_def)
    assert lib.m1_psi(ptr(x), None, None) == -4


HARNESS = r"""
#include <stdio.h>
#include "NAME.h"
int main(void) {
    double x[PFX_NX], A[PFX_NC * PFX_NU + 1], b[PFX_NC], psi[PFX_NC];
    int i, rc;
    for (i = 0; i < PFX_NX; ++i) {
        if (scanf("%lf", &x[i]) != 1) return 10;
    }
    rc = NAME_qp_setup(x, NULL, A, b);
    if (rc != PFX_OK) return 20;
    rc = NAME_psi(x, NULL, psi);
    if (rc != PFX_OK) return 30;
    for (i = 0; i < PFX_NC * PFX_NU; ++i) printf("%.17g\n", A[i]);
    for (i = 0; i < PFX_NC; ++i) printf("%.17g\n", b[i]);
    for (i = 0; i < PFX_NC; ++i) printf("%.17g\n", psi[i]);
    return 0;
}
"""


@pytest.mark.parametrize("compiler, extra", [("gcc", list(C_FLAGS)),
                                             ("g++", ["-x", "c++", "-Wall", "-Wextra", "-Werror"])])
@pytest.mark.parametrize("name", ["m1", "aggressive"])
def test_golden_builds_strictly_and_runs_as_a_program(compiler, extra, name, generated_copy, tmp_path, rng):
    folder = generated_copy(name)
    main = tmp_path / "main.c"
    main.write_text(HARNESS.replace("NAME", name).replace("PFX", name.upper()))
    exe = tmp_path / f"prog_{compiler}"
    sources = [str(main), str(folder / f"{name}.c")]
    if compiler == "g++":  # the header from C++: extern "C" guards, the source stays C
        subprocess.run(["gcc", *C_FLAGS, "-O2", "-c", sources[1], "-o", str(tmp_path / "obj.o")], check=True)
        cmd = ["g++", *extra, "-I", str(folder), str(main), "-x", "none", str(tmp_path / "obj.o"), "-o", str(exe),
               "-lm"]
    else:
        cmd = [compiler, *extra, "-O2", "-I", str(folder), *sources, "-o", str(exe), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    manifest = json.loads((folder / "manifest.json").read_text())
    x = random_states(manifest, 1, rng)[0]
    out = subprocess.run([str(exe)], input=" ".join(repr(float(v)) for v in x), capture_output=True, text=True,
                         check=True)
    values = np.array([float(v) for v in out.stdout.split()])
    py = CompiledObjective(folder, "python")
    A, b = py.qp_setup(x)
    expected = np.concatenate([A.ravel(), b, py.psi(x)])
    np.testing.assert_allclose(values, expected, rtol=1e-12, atol=1e-9)
