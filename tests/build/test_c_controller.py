"""The generated C controller (<name>_control): its dual active-set QP against Clarabel.

On 10,000 random states of every compiled objective (half with a random nominal control), the
C solver's u must equal the product's Clarabel QP (cbfgen.sim.qp.CbfQp) to 1e-6 whenever Clarabel's
answer is itself that accurate: every hard QP, and relaxed QPs whose slack is at most 50. Past
that the relaxed objective is dominated by ρ‖s‖² (≥ 2.5e9) and even the polished Clarabel answer
(cbfgen.sim.qp: interior point, then the exact active set) carries rounding of order ρ·s·ε, about
1e-6 at s = 100; on those states the C solution is checked against a third solver, cvxopt at
1e-12 tolerances: it must cost no more than cvxopt's (the optimum is unique, so a solution that
costs no more is at least as good). Every objective must have THIRD_SOLVER_CASES such states
checked against cvxopt (a test dependency: without it the test fails). On many of them cvxopt
stops with status "unknown" (its 1e-12 feasibility tolerance is not reached on slacks of order
1e4); its point, clipped to the box, is still a feasible u whose cost bounds the optimum from
above, so the check holds either way and is tight where cvxopt reports "optimal" (at least
THIRD_SOLVER_OPTIMAL of them).

The same holds for objectives with cost terms (``sc.minimize``, tests/data/*_jerk.py), whose
Hessian 2(I + Σ w c cᵀ) is a general positive-definite matrix (dense for m1_jerk): C, Clarabel
and cvxopt are all given the cost with its terms, J = ‖u − u_nom‖² + Σ w (cᵀu + d)².
"""
from __future__ import annotations

import numpy as np
import pytest
from conftest import OBJECTIVES, REPO, random_states

import cbfgen
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import CompiledObjective, StateError
from cbfgen.model import SLACK_WEIGHT, Limits
from cbfgen.sim.qp import CbfQp

STATES = 10_000
TOL = 1e-6
CLARABEL_ACCURATE_SLACK = 50.0
THIRD_SOLVER_CASES = 60  # large-slack relaxed QPs checked against cvxopt, per objective
THIRD_SOLVER_OPTIMAL = 5  # of which cvxopt solved at least this many to "optimal" (9 to 38 do)
# With cost terms, the large-slack states reach J ~ 1e13 (a predicted jerk of 1e6 m/s³ squared),
# where cvxopt reaches "optimal" on only 1 or 2 of 60 (in u or in z = Lᵀu alike); its "unknown"
# iterates still bound the optimum from above, so the check stands, less tight.
THIRD_SOLVER_OPTIMAL_WITH_COST = 1
COST_OBJECTIVES = [REPO / "tests" / "data" / "aggressive_jerk.py", REPO / "tests" / "data" / "m1_jerk.py"]


def _cvxopt():
    try:
        import cvxopt.solvers
    except ImportError:
        pytest.fail("cvxopt is a test dependency (pyproject.toml [test]): pip install -e '.[test]'")
    return cvxopt


def _cvxopt_relaxed(A, b, lo, hi, u_nom, cost):
    """The relaxed QP by cvxopt, in the slack σ = √ρ s (Hessian 2I on σ; on u 2(I + cᵀWc) with
    the cost terms (c, d, w), J's own form, no change of variables): (u, status) when cvxopt
    ends "optimal" or "unknown" (its last iterate), None if it fails."""
    cvxopt = _cvxopt()
    matrix, solvers = cvxopt.matrix, cvxopt.solvers

    solvers.options.update(show_progress=False, abstol=1e-12, reltol=1e-12, feastol=1e-12, maxiters=500)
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
    if solution["status"] not in ("optimal", "unknown") or solution["x"] is None:
        return None
    return np.array(solution["x"]).ravel()[:nu], solution["status"]


def _relaxed_cost(u, A, b, u_nom, cost):
    """‖u − u_nom‖² + Σ w (cᵀu + d)² + ρ‖s‖² with the smallest slack s = max(0, b − A u) for u."""
    c, d, w = cost
    return float((u - u_nom) @ (u - u_nom) + np.sum(w * (c @ u + d) ** 2)
                 + SLACK_WEIGHT * np.sum(np.maximum(b - A @ u, 0.0) ** 2))


@pytest.mark.parametrize("path", OBJECTIVES, ids=lambda p: p.stem)
def test_c_solver_equals_clarabel(path, generated_copy, rng):
    _check_c_against_clarabel(CompiledObjective(generated_copy(path.stem), "c"), rng)


@pytest.mark.parametrize("path", COST_OBJECTIVES, ids=lambda p: p.stem)
def test_c_solver_equals_clarabel_with_cost_terms(path, cache_dir, rng):
    """A general positive-definite Hessian: the jerk cost terms of sc.minimize."""
    (scenario,) = load_objective_file(str(path)).scenarios
    c = cbfgen.compile(scenario, backend="c", cache_dir=cache_dir)
    assert c.nk >= 1 and (c.cost_weights > 0).all()
    _check_c_against_clarabel(c, rng, THIRD_SOLVER_OPTIMAL_WITH_COST)


def _check_c_against_clarabel(c: CompiledObjective, rng, optimal: int = THIRD_SOLVER_OPTIMAL) -> None:
    _cvxopt()  # before the long loop: its branch must be able to run
    m = c.manifest
    qp = CbfQp(c.nu, c.nc, Limits(**m["limits"]), m["dt"], weights=c.cost_weights if c.nk else None)
    X = random_states(m, STATES, rng)
    speed = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    X[:, speed] = rng.uniform(0.0, 35.0, (STATES, len(speed)))  # also at the speed limits
    U_nom = np.where(rng.random((STATES, 1)) < 0.5, rng.uniform(-4.0, 2.0, (STATES, c.nu)), 0.0)
    U, status = c.control_batch(X, U_nom=U_nom)
    assert (status >= 0).all()
    seen = {"hard": 0, "relaxed": 0, "bound active": 0, "bound inactive": 0, "third solver": 0,
            "third solver optimal": 0, "third solver failed": 0}
    for k in range(STATES):
        A, b = c.qp_setup(X[k])
        terms = c.cost_terms(X[k])
        ref = qp.solve(A, b, X[k, speed], U_nom[k], cost=terms if c.nk else None)
        cost = (*terms, c.cost_weights)
        lo, hi = qp.box(X[k, speed])
        at_bound = np.isclose(U[k], lo, atol=1e-9) | np.isclose(U[k], hi, atol=1e-9)
        seen["bound active" if at_bound.any() else "bound inactive"] += 1
        if status[k] == 0 and ref.mode == "hard":
            seen["hard"] += 1
            assert np.abs(U[k] - ref.u).max() <= TOL, (k, U[k], ref.u)
        elif status[k] == 1 and ref.mode == "relaxed" and ref.max_slack <= CLARABEL_ACCURATE_SLACK:
            seen["relaxed"] += 1
            assert np.abs(U[k] - ref.u).max() <= TOL, (k, U[k], ref.u, ref.max_slack)
        elif status[k] != 0 and ref.mode != "hard":
            if seen["third solver"] < THIRD_SOLVER_CASES:  # the large-slack relaxed QPs: against cvxopt
                other = _cvxopt_relaxed(A, b, lo, hi, U_nom[k], cost)
                seen["third solver failed"] += other is None
                if other is not None:
                    other, how = other
                    seen["third solver"] += 1
                    seen["third solver optimal"] += how == "optimal"
                    # Within the box, the C solution's cost (with the best slack for its u) is
                    # no higher than cvxopt's: it is at least as close to the unique optimum.
                    assert (lo - 1e-12 <= U[k]).all() and (U[k] <= hi + 1e-12).all()
                    mine = _relaxed_cost(U[k], A, b, U_nom[k], cost)
                    assert mine <= _relaxed_cost(np.clip(other, lo, hi), A, b, U_nom[k], cost) * (1 + 1e-9) + 1e-9
        else:  # one said hard, the other relaxed: only at the boundary of feasibility
            violation = np.maximum(b - A @ (U[k] if status[k] == 0 else ref.u), 0.0).max()
            assert violation <= 1e-6 * (1.0 + np.abs(b).max()), (k, status[k], ref.mode, violation)
    assert seen["hard"] >= 100 and seen["relaxed"] >= 20, seen
    # cvxopt's own failures (a singular KKT system, ...) are skipped and counted in the message
    assert seen["third solver"] == THIRD_SOLVER_CASES, str(seen)
    assert seen["third solver optimal"] >= optimal, str(seen)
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
import json  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402

from conftest import GENERATED, REPO  # noqa: E402

from cbfgen.build import C_FLAGS  # noqa: E402

SANITIZED = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]

HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "m1.h"
/* Random and adversarial states through m1_control: every call must return a status code. */
int main(void) {
    double x[M1_NX], u[M1_NU], nominal[M1_NU] = {0.5, -1.0};
    const double bad[] = {NAN, INFINITY, -INFINITY, 1e300, -1e300, 1e-300, 0.0};
    m1_info info;
    int k, i, code, counts[8] = {0};
    srand(7);
    for (k = 0; k < 20000; ++k) {
        for (i = 0; i < M1_NX; ++i) {
            x[i] = (rand() / (double)RAND_MAX - 0.5) * 200.0;
        }
        if (k % 3 == 0) {
            x[rand() % M1_NX] = bad[rand() % 7];
        }
        code = m1_control(x, NULL, (k % 2) ? nominal : NULL, u, (k % 5) ? &info : NULL);
        if (code < -4 || code > 2) {
            printf("unexpected status %d\n", code);
            return 1;
        }
        counts[code + 4] += 1;
        if (code >= 0 && (!isfinite(u[0]) || !isfinite(u[1]))) {
            printf("non-finite u with status %d\n", code);
            return 1;
        }
    }
    if (m1_control(NULL, NULL, NULL, u, &info) != M1_ERR_NULL || m1_control(x, NULL, NULL, NULL, &info) != M1_ERR_NULL) {
        return 1;
    }
    for (i = 0; i < 8; ++i) {
        printf("%d ", counts[i]);
    }
    printf("\n");
    return 0;
}
"""


def _run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, check=True, **kw)


def test_controller_under_sanitizers_with_adversarial_states(tmp_path):
    folder = shutil.copytree(GENERATED / "m1", tmp_path / "m1")
    (tmp_path / "harness.c").write_text(HARNESS)
    exe = tmp_path / "harness"
    _run(["gcc", *C_FLAGS, *SANITIZED, "-I", str(folder), str(tmp_path / "harness.c"),
          str(folder / "m1.c"), "-lm", "-o", str(exe)])
    out = _run([str(exe)], env=dict(os.environ, ASAN_OPTIONS="detect_leaks=1"))
    counts = [int(c) for c in out.stdout.split()]
    assert counts[4 - 1] > 0 and counts[4 - 2] > 0  # ERR_NONFINITE and ERR_GAP both seen
    assert counts[4] + counts[5] > 0  # and solved or relaxed ones
    assert "runtime error" not in out.stderr


def test_example_builds_with_cmake_and_agrees_with_the_simulator(tmp_path):
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.sim import RunOptions, simulate

    build = tmp_path / "build"
    flags = "-Wall -Wextra -Werror -pedantic"
    _run(["cmake", "-S", str(REPO / "examples" / "c_controller"), "-B", str(build),
          f"-DCMAKE_C_FLAGS={flags}", f"-DCBFGEN_OBJECTIVE_DIR={shutil.copytree(GENERATED / 'm1', tmp_path / 'm1')}"])
    _run(["cmake", "--build", str(build)])
    line = _run([str(build / "m1_merge")]).stdout
    t_c = float(line.split("t = ")[1].split()[0])
    (scenario,) = load_objective_file(str(REPO / "objectives" / "m1.py")).scenarios
    summary = simulate(scenario, RunOptions(horizon_s=6.0, qp="c")).summary
    assert t_c == pytest.approx(summary["met_at_s"], abs=0.011)
    assert f"relaxed QP in {summary['infeasible_steps']} of" in line


def test_example_under_sanitizers_and_from_cpp(tmp_path):
    folder = shutil.copytree(GENERATED / "m1", tmp_path / "m1")
    exe = tmp_path / "m1_merge"
    _run(["gcc", *C_FLAGS, *SANITIZED, "-I", str(folder), str(REPO / "examples" / "c_controller" / "main.c"),
          str(folder / "m1.c"), "-lm", "-o", str(exe)])
    assert "merge possible at t = " in _run([str(exe)]).stdout
    # The header from C++: the controller compiled as C, called from a C++ program.
    _run(["gcc", *C_FLAGS, "-O2", "-c", str(folder / "m1.c"), "-o", str(tmp_path / "m1.o")])
    (tmp_path / "host.cpp").write_text(
        '#include <cstdio>\n#include "m1.h"\n'
        "int main() {\n"
        "    double x[M1_NX] = {0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0};\n"
        "    double u[M1_NU];\n    m1_info info;\n"
        "    const int status = m1_control(x, nullptr, nullptr, u, &info);\n"
        '    std::printf("%d %.6f %.6f %d\\n", status, u[0], u[1], info.iterations);\n'
        "    return status < 0;\n}\n")
    _run(["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(folder),
          str(tmp_path / "host.cpp"), str(tmp_path / "m1.o"), "-lm", "-o", str(tmp_path / "host")])
    status, u0, u1, _ = _run([str(tmp_path / "host")]).stdout.split()
    c = CompiledObjective(folder, "c")
    x = np.array([0.0, 30.0, 0.0, -74.3, 30.0, 0.0, -5.0, 30.0, 0.0, -79.3, 30.0, 0.0])
    u, code, _ = c.control(x)
    assert int(status) == code and float(u0) == pytest.approx(u[0], abs=1e-6) and float(u1) == pytest.approx(u[1], abs=1e-6)


def test_generated_folder_builds_with_plain_cc(tmp_path):
    folder = shutil.copytree(GENERATED / "aggressive", tmp_path / "aggressive")
    _run(["cc", *C_FLAGS, "-c", str(folder / "aggressive.c"), "-o", str(tmp_path / "a.o")])
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["name"] == "aggressive" and (folder / "CMakeLists.txt").exists()
