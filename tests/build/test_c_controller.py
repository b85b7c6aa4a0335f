"""The generated C controller (<name>_control): its dual active-set QP against Clarabel.

On 10,000 random states of every compiled objective (half with a random nominal control), the
C solver's answer is judged by what it costs and whether it is feasible, evaluated here
(tests/support/qp.py), never by a solver's status word or the last digits of u:

* on every state, C's u is in the box; on the hard QP it meets every CBF row to Clarabel's
  documented feasibility tolerance (1e-8 relative to the data);
* C costs at most what the product's Clarabel QP (cbfgen.sim.qp.CbfQp) costs, plus Clarabel's
  documented duality-gap tolerance (1e-8 relative): on the hard QP, J = ‖u − u_nom‖² + Σ w (cᵀu + d)²,
  and on the relaxed one F = J + ρ‖s‖² with the smallest slack s = max(0, b − A u) for each u;
* wherever C relaxes, its answer is certified on its own: F(u) − F(u*) is bounded from above
  by the gradient of F at u (strong convexity over the box), to the same 1e-8 relative;
* on the states where Clarabel is least accurate (relaxed QPs with slacks over 50, whose
  objective is dominated by ρ‖s‖² ≥ 2.5e9, and those where it fails), C also costs no more than a
  third solver, cvxopt at 1e-12 tolerances (at most 100 iterations, its default), whose last iterate
  is judged by its cost whatever its status ("optimal" or "unknown": on some machines it reaches
  "optimal" on none of them). Every
  objective must have THIRD_SOLVER_CASES such states checked against cvxopt (a test dependency:
  without it the test fails).

The optimum is unique (the Hessian is ⪰ 2I), so an answer that is feasible and costs no more than
another is at least as close to it. The same holds for objectives with cost terms
(``sc.minimize``, tests/data/*_jerk.py), whose Hessian 2(I + Σ w c cᵀ) is a general
positive-definite matrix (dense for m1_jerk): C, Clarabel and cvxopt are all given the cost with
its terms.
"""
from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

import cbfgen
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import C_FLAGS, CompiledObjective, StateError
from cbfgen.model import SLACK_WEIGHT, Limits
from cbfgen.sim.qp import CbfQp

from support.c_build import ADVERSARIAL_HARNESS, SANITIZED, run
from support.paths import DATA, GENERATED, OBJECTIVES, REPO
from support.qp import COST_RTOL, QpBatch
from support.states import random_states

STATES = 10_000
CLARABEL_ACCURATE_SLACK = 50.0
THIRD_SOLVER_CASES = 60  # large-slack relaxed QPs checked against cvxopt, per objective
COST_OBJECTIVES = [DATA / "aggressive_jerk.py", DATA / "m1_jerk.py"]


def _cvxopt():
    try:
        import cvxopt.solvers
    except ImportError:
        pytest.fail("cvxopt is a test dependency (pyproject.toml [test]): pip install -e '.[test]'")
    return cvxopt


def _cvxopt_relaxed(A, b, lo, hi, u_nom, cost):
    """The relaxed QP by cvxopt, in the slack σ = √ρ s (Hessian 2I on σ; on u 2(I + cᵀWc) with
    the cost terms (c, d, w), J's own form, no change of variables): its last iterate's u, whatever
    its status, or None if it raises or returns no point."""
    cvxopt = _cvxopt()
    matrix, solvers = cvxopt.matrix, cvxopt.solvers

    # Tolerances it cannot reach on slacks of order 1e4: it stops "unknown" after maxiters (its default, 100)
    # with its last iterate, which is judged by its cost like any answer.
    solvers.options.update(show_progress=False, abstol=1e-12, reltol=1e-12, feastol=1e-12, maxiters=100)
    nc, nu = A.shape
    root = np.sqrt(SLACK_WEIGHT)
    c, d, w = cost
    P = 2.0 * np.eye(nu + nc)
    P[:nu, :nu] += 2.0 * c.T @ (w[:, None] * c)
    q = np.r_[-2.0 * u_nom + 2.0 * c.T @ (w * d), np.zeros(nc)]
    G = np.block([[-A, -np.eye(nc) / root], [np.zeros((nc, nu)), -np.eye(nc)],
                  [np.eye(nu), np.zeros((nu, nc))], [-np.eye(nu), np.zeros((nu, nc))]])
    h = np.r_[-b, np.zeros(nc), hi, -lo]
    try:
        solution = solvers.qp(matrix(P), matrix(q), matrix(G), matrix(h))
    except (ValueError, ArithmeticError):
        return None
    if solution["x"] is None:
        return None
    u = np.array(solution["x"]).ravel()[:nu]
    return u if np.isfinite(u).all() else None


@pytest.mark.parametrize("path", OBJECTIVES, ids=lambda p: p.stem)
def test_c_solver_equals_clarabel(path, generated_copy, rng):
    _check_c_against_clarabel(CompiledObjective(generated_copy(path.stem), "c"), rng)


@pytest.mark.parametrize("path", COST_OBJECTIVES, ids=lambda p: p.stem)
def test_c_solver_equals_clarabel_with_cost_terms(path, cache_dir, rng):
    """A general positive-definite Hessian: the jerk cost terms of sc.minimize."""
    (scenario,) = load_objective_file(str(path)).scenarios
    c = cbfgen.compile(scenario, backend="c", cache_dir=cache_dir)
    assert c.nk >= 1 and (c.cost_weights > 0).all()
    _check_c_against_clarabel(c, rng)


def _check_c_against_clarabel(c: CompiledObjective, rng) -> None:
    _cvxopt()  # before the long loop: its branch must be able to run
    m = c.manifest
    qp = CbfQp(c.nu, c.nc, Limits(**m["limits"]), m["dt"], weights=c.cost_weights if c.nk else None)
    X = random_states(m, STATES, rng)
    speed = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    X[:, speed] = rng.uniform(0.0, 35.0, (STATES, len(speed)))  # also at the speed limits
    U_nom = np.where(rng.random((STATES, 1)) < 0.5, rng.uniform(-4.0, 2.0, (STATES, c.nu)), 0.0)
    U, status = c.control_batch(X, U_nom=U_nom)
    assert (status >= 0).all()
    A, b = c.qp_setup_batch(X)
    lo, hi = qp.box(X[:, speed])  # (STATES, NU) each: the box is elementwise
    terms = [c.cost_terms(x) for x in X]
    qps = QpBatch.of(A, b, lo, hi, U_nom, np.array([t[0] for t in terms]), np.array([t[1] for t in terms]),
                     c.cost_weights)
    # The product's Clarabel QP on every state (hard, else relaxed, else the clipped nominal u)
    refs = [qp.solve(A[k], b[k], X[k, speed], U_nom[k], cost=terms[k] if c.nk else None) for k in range(STATES)]
    ref_u = np.array([r.u for r in refs])
    mode = np.array([r.mode for r in refs])
    slack = np.array([r.max_slack for r in refs])
    at_bound = (np.isclose(U, lo, atol=1e-9) | np.isclose(U, hi, atol=1e-9)).any(axis=1)
    hard = (status == 0) & (mode == "hard")
    accurate = (status == 1) & (mode == "relaxed") & (slack <= CLARABEL_ACCURATE_SLACK)
    rough = (status != 0) & (mode != "hard") & ~accurate  # large slacks, or Clarabel failed
    mixed = ~(hard | accurate | rough)  # one said hard, the other relaxed
    seen = {"hard": int(hard.sum()), "relaxed": int(accurate.sum()), "bound active": int(at_bound.sum()),
            "bound inactive": int((~at_bound).sum()), "third solver": 0, "third solver failed": 0,
            "certified": int((status == 1).sum())}

    def first(where) -> int:
        return int(np.flatnonzero(where)[0])

    inside = qps.in_box(U)
    assert inside.all(), (first(~inside), U[first(~inside)])
    # C relaxed: its answer certified by F's own gradient, no solver involved
    gap, F = qps.certified_gap(U), qps.cost(U, relaxed=True)
    loose = (status == 1) & ~(gap <= COST_RTOL * (1.0 + F))
    assert not loose.any(), (first(loose), U[first(loose)], gap[first(loose)], F[first(loose)])
    # C at least as good as Clarabel wherever Clarabel solved the same QP: every hard QP, and every
    # relaxed one (however rough Clarabel's answer, it is still a bound on the optimum)
    relaxed = mode == "relaxed"
    worse = (hard | ((status != 0) & relaxed)) & qps.worse(U, ref_u, relaxed)
    assert not worse.any(), qps.explain(first(worse), U, ref_u, relaxed)
    # The large-slack relaxed QPs against cvxopt too
    for k in np.flatnonzero(rough):
        if seen["third solver"] == THIRD_SOLVER_CASES:
            break
        other = _cvxopt_relaxed(A[k], b[k], lo[k], hi[k], U_nom[k], (qps.c[k], qps.d[k], qps.w))
        seen["third solver failed"] += other is None
        if other is not None:
            seen["third solver"] += 1
            # Within the box, the C solution's cost (with the best slack for its u) is no higher
            # than cvxopt's point's: it is at least as close to the unique optimum.
            problem = qps.state(k).check_no_worse(U[k], np.clip(other, lo[k], hi[k]), relaxed=True)
            assert problem is None, (k, problem)
    for k in np.flatnonzero(mixed):  # one said hard, the other relaxed: only at the boundary of feasibility
        violation = np.maximum(b[k] - A[k] @ (U[k] if status[k] == 0 else ref_u[k]), 0.0).max()
        assert violation <= 1e-6 * (1.0 + np.abs(b[k]).max()), (k, status[k], mode[k], violation)
    assert seen["hard"] >= 100 and seen["relaxed"] >= 20, seen
    # cvxopt's own failures (a singular KKT system, ...) are skipped and counted in the message
    assert seen["third solver"] == THIRD_SOLVER_CASES, str(seen)
    assert seen["bound active"] >= 100 and seen["bound inactive"] >= 100, seen


def test_control_reports_status_and_info(generated_copy, rng):
    c = CompiledObjective(generated_copy("m1"), "c")
    x = random_states(c.manifest, 1, rng)[0]
    u, status, info = c.control(x)
    assert status in (0, 1) and info["iterations"] >= 1
    assert all(0 <= i < c.nc + 2 * c.nu for i in info["active"])
    assert (info["max_slack"] == 0.0) == (status == 0)
    bad = x.copy()
    bad[0] = np.nan
    with pytest.raises(StateError) as err:
        c.control(bad)
    assert err.value.code == -1
    with pytest.raises(StateError) as err:
        c.control(x, u_nom=[np.inf, 0.0])
    assert err.value.code == -1


# -- the C controller as a user embeds it ---------------------------------------------------


def test_controller_under_sanitizers_with_adversarial_states(tmp_path):
    folder = shutil.copytree(GENERATED / "m1", tmp_path / "m1")
    (tmp_path / "harness.c").write_text(ADVERSARIAL_HARNESS)
    exe = tmp_path / "harness"
    run(["gcc", *C_FLAGS, *SANITIZED, "-I", str(folder), str(tmp_path / "harness.c"),
          str(folder / "m1.c"), "-lm", "-o", str(exe)])
    out = run([str(exe)], env=dict(os.environ, ASAN_OPTIONS="detect_leaks=1"))
    counts = [int(c) for c in out.stdout.split()]
    assert counts[4 - 1] > 0 and counts[4 - 2] > 0  # ERR_NONFINITE and ERR_GAP both seen
    assert counts[4] + counts[5] > 0  # and solved or relaxed ones
    assert "runtime error" not in out.stderr


def test_example_builds_with_cmake_and_agrees_with_the_simulator(tmp_path):
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.sim import RunOptions, simulate

    build = tmp_path / "build"
    flags = "-Wall -Wextra -Werror -pedantic"
    run(["cmake", "-S", str(REPO / "examples" / "c_controller"), "-B", str(build),
          f"-DCMAKE_C_FLAGS={flags}", f"-DCBFGEN_OBJECTIVE_DIR={shutil.copytree(GENERATED / 'm1', tmp_path / 'm1')}"])
    run(["cmake", "--build", str(build)])
    line = run([str(build / "m1_merge")]).stdout
    t_c = float(line.split("t = ")[1].split()[0])
    (scenario,) = load_objective_file(str(REPO / "objectives" / "m1.py")).scenarios
    summary = simulate(scenario, RunOptions(horizon_s=6.0, qp="c")).summary
    assert t_c == pytest.approx(summary["met_at_s"], abs=0.011)
    assert f"relaxed QP in {summary['infeasible_steps']} of" in line


def test_example_under_sanitizers_and_from_cpp(tmp_path):
    folder = shutil.copytree(GENERATED / "m1", tmp_path / "m1")
    exe = tmp_path / "m1_merge"
    run(["gcc", *C_FLAGS, *SANITIZED, "-I", str(folder), str(REPO / "examples" / "c_controller" / "main.c"),
          str(folder / "m1.c"), "-lm", "-o", str(exe)])
    assert "merge possible at t = " in run([str(exe)]).stdout
    # The header from C++: the controller compiled as C, called from a C++ program.
    run(["gcc", *C_FLAGS, "-O2", "-c", str(folder / "m1.c"), "-o", str(tmp_path / "m1.o")])
    (tmp_path / "host.cpp").write_text(
        '#include <cstdio>\n#include "m1.h"\n'
        "int main() {\n"
        "    double x[M1_NX] = {0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0};\n"
        "    double u[M1_NU];\n    m1_info info;\n"
        "    const int status = m1_control(x, nullptr, nullptr, u, &info);\n"
        '    std::printf("%d %.6f %.6f %d\\n", status, u[0], u[1], info.iterations);\n'
        "    return status < 0;\n}\n")
    run(["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(folder),
          str(tmp_path / "host.cpp"), str(tmp_path / "m1.o"), "-lm", "-o", str(tmp_path / "host")])
    status, u0, u1, _ = run([str(tmp_path / "host")]).stdout.split()
    c = CompiledObjective(folder, "c")
    x = np.array([0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0])
    u, code, _ = c.control(x)
    assert int(status) == code
    assert float(u0) == pytest.approx(u[0], abs=1e-6) and float(u1) == pytest.approx(u[1], abs=1e-6)


def test_generated_folder_builds_with_plain_cc(tmp_path):
    folder = shutil.copytree(GENERATED / "aggressive", tmp_path / "aggressive")
    run(["cc", *C_FLAGS, "-c", str(folder / "aggressive.c"), "-o", str(tmp_path / "a.o")])
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["name"] == "aggressive" and (folder / "CMakeLists.txt").exists()
