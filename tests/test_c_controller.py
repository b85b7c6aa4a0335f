"""The generated C controller (<name>_control): its dual active-set QP against Clarabel.

On 10,000 random states of every compiled objective (half with a random nominal control), the
C solver's u must equal the product's Clarabel QP (cbfgen.qp.CbfQp) to 1e-6 whenever Clarabel's
answer is itself that accurate: every hard QP, and relaxed QPs whose slack is at most 50. Past
that the relaxed objective is dominated by ρ‖s‖² (≥ 2.5e9) and even the polished Clarabel answer
(cbfgen.qp: interior point, then the exact active set) carries rounding of order ρ·s·ε, about
1e-6 at s = 100; on those states the C solution is checked against a third solver, cvxopt at
1e-12 tolerances: it must cost no more than cvxopt's (the optimum is unique, so a solution that
costs no more is at least as good).
"""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.build import CompiledObjective, StateError
from cbfgen.model import SLACK_WEIGHT, Limits
from cbfgen.qp import CbfQp
from conftest import OBJECTIVES, random_states

STATES = 10_000
TOL = 1e-6
CLARABEL_ACCURATE_SLACK = 50.0


def _cvxopt_relaxed(A, b, lo, hi, u_nom):
    """The relaxed QP by cvxopt, in the slack σ = √ρ s (Hessian 2I); None if cvxopt fails."""
    from cvxopt import matrix, solvers

    solvers.options.update(show_progress=False, abstol=1e-12, reltol=1e-12, feastol=1e-12, maxiters=500)
    nc, nu = A.shape
    root = np.sqrt(SLACK_WEIGHT)
    P = 2.0 * np.eye(nu + nc)
    q = np.r_[-2.0 * u_nom, np.zeros(nc)]
    G = np.block([[-A, -np.eye(nc) / root], [np.zeros((nc, nu)), -np.eye(nc)],
                  [np.eye(nu), np.zeros((nu, nc))], [-np.eye(nu), np.zeros((nu, nc))]])
    h = np.r_[-b, np.zeros(nc), hi, -lo]
    try:
        solution = solvers.qp(matrix(P), matrix(q), matrix(G), matrix(h))
    except (ValueError, ArithmeticError):
        return None
    return np.array(solution["x"]).ravel()[:nu] if solution["status"] == "optimal" else None


def _relaxed_cost(u, A, b, u_nom):
    """‖u − u_nom‖² + ρ‖s‖² with the smallest slack s = max(0, b − A u) for this u."""
    return float((u - u_nom) @ (u - u_nom) + SLACK_WEIGHT * np.sum(np.maximum(b - A @ u, 0.0) ** 2))


@pytest.mark.parametrize("path", OBJECTIVES, ids=lambda p: p.stem)
def test_c_solver_equals_clarabel(path, generated_copy, rng):
    c = CompiledObjective(generated_copy(path.stem), "c")
    m = c.manifest
    qp = CbfQp(c.nu, c.nc, Limits(**m["limits"]), m["dt"])
    X = random_states(m, STATES, rng)
    speed = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    X[:, speed] = rng.uniform(0.0, 35.0, (STATES, len(speed)))  # also at the speed limits
    U_nom = np.where(rng.random((STATES, 1)) < 0.5, rng.uniform(-4.0, 2.0, (STATES, c.nu)), 0.0)
    U, status = c.control_batch(X, U_nom=U_nom)
    assert (status >= 0).all()
    seen = {"hard": 0, "relaxed": 0, "bound active": 0, "bound inactive": 0, "third solver": 0}
    for k in range(STATES):
        A, b = c.qp_setup(X[k])
        ref = qp.solve(A, b, X[k, speed], U_nom[k])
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
            if seen["third solver"] < 60:  # the large-slack relaxed QPs: against cvxopt
                other = _cvxopt_relaxed(A, b, lo, hi, U_nom[k])
                if other is not None:
                    seen["third solver"] += 1
                    # Within the box, the C solution's cost (with the best slack for its u) is
                    # no higher than cvxopt's: it is at least as close to the unique optimum.
                    assert (lo - 1e-12 <= U[k]).all() and (U[k] <= hi + 1e-12).all()
                    mine = _relaxed_cost(U[k], A, b, U_nom[k])
                    assert mine <= _relaxed_cost(np.clip(other, lo, hi), A, b, U_nom[k]) * (1 + 1e-9) + 1e-9
        else:  # one said hard, the other relaxed: only at the boundary of feasibility
            violation = np.maximum(b - A @ (U[k] if status[k] == 0 else ref.u), 0.0).max()
            assert violation <= 1e-6 * (1.0 + np.abs(b).max()), (k, status[k], ref.mode, violation)
    assert seen["hard"] >= 100 and seen["relaxed"] >= 20, seen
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
