"""The QP of docs/design.md §4, solved with Clarabel on solvers created once and updated every step.

    u* = argmin ‖u − u_nom‖² + Σ_k w_k (c_kᵀu + d_k)²
         s.t.  A u ≥ b,  a_min ≤ u ≤ a_max,  v_min ≤ v_R + u Δt ≤ v_max

(u_nom = 0 for the paper's ‖u‖²; the cost terms are those of ``sc.minimize``, none by default).
As a QP in u, ½ uᵀPu + qᵀu, the cost has P = 2M with M = I + Σ w_k c_k c_kᵀ and
q = −2 u_nom + 2 Σ w_k d_k c_k (M = I without cost terms). Clarabel is given it in the variables
z = Lᵀu (M = LLᵀ), where J = ‖z − z0‖² + const with z0 = L⁻¹(u_nom − Σ w_k d_k c_k): its P stays
2I, as with the slack scaling below (M's entries reach 1e8 where a human's jerk is very
sensitive to u), so P is never updated and the polish step stays a plain projection; only q and
G's control columns (G L⁻ᵀ) change with the state.

Clarabel's form is G z + s = h, s ≥ 0, so the CBF rows are −A u ≤ −b and the two boxes merge into
lo ≤ u ≤ hi. The paper assumes feasibility; we do not: when the hard QP is infeasible, the
relaxed QP (one slack s_i ≥ 0 per CBF row, −A u − s ≤ −b, penalty ρ‖s‖²) is solved instead, and
if even that fails the controller falls back to the nominal control clipped to the box. Nothing
here raises because a solve failed.

Both solvers keep their sparsity pattern for their whole life (presolve off, explicit zeros
kept), so each step only copies numbers into preallocated arrays: no scipy matrix is built in
the loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import clarabel
import numpy as np
import scipy.linalg
from scipy import sparse

from cbfgen.model import SLACK_WEIGHT, Limits

__all__ = ["CbfQp", "QpResult", "SLACK_WEIGHT"]


#: Statuses whose x is used; every other one (infeasible, iteration or time limit, numerical
#: trouble, unsolved) counts as a failed solve.
_SOLVED = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}


@dataclass(frozen=True)
class QpResult:
    """One step's controls and how they were obtained."""

    u: np.ndarray
    mode: Literal["hard", "relaxed", "fallback"]
    max_slack: float  # largest CBF slack of the relaxed QP (0 when hard)
    iterations: int


def _settings(relaxed: bool = False) -> clarabel.DefaultSettings:
    settings = clarabel.DefaultSettings()
    # Tighter than Clarabel's defaults (1e-8): u then agrees with an exact active-set solution
    # to 1e-6 (tests/build/test_c_controller.py); the cost is a few more interior-point iterations.
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    if relaxed:
        # The relaxed QP is feasible by construction; with large slacks Clarabel otherwise
        # returns false infeasibility certificates, so its infeasibility test is switched off,
        # and its objective (dominated by ρ‖s‖²) needs still tighter tolerances.
        settings.tol_infeas_abs = settings.tol_infeas_rel = 1e-14
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-13
        settings.tol_ktratio = 1e-10
        settings.max_iter = 500
    settings.verbose = False
    settings.presolve_enable = False  # required for data updates
    settings.chordal_decomposition_enable = False
    settings.input_sparse_dropzeros = False  # keep the pattern even when an entry is 0
    return settings


class _Problem:
    """One Clarabel solver and the index maps that fill its P, q, G and h in place."""

    def __init__(self, nu: int, nc: int, relaxed: bool, weights: np.ndarray | None = None):
        self.nu, self.nc, self.relaxed = nu, nc, relaxed
        self.weights = np.zeros(0) if weights is None else np.asarray(weights, dtype=float)
        ns = nc if relaxed else 0
        # Rows: [CBF (nc); −σ ≤ 0 (relaxed only); u ≤ hi (nu); −u ≤ −lo (nu)]; columns [u, σ].
        # The slack is s = σ / √ρ, so that the cost ‖u − u_nom‖² + ρ‖s‖² = ‖u − u_nom‖² + ‖σ‖²
        # has a Hessian of 2I (2M on u with cost terms, still 2I on σ): with ρ itself in P the
        # problem is badly scaled and Clarabel fails on states with large b.
        self.base = nc + ns
        self.root = float(np.sqrt(SLACK_WEIGHT))
        rows = self.base + 2 * nu
        constant = np.zeros((rows, nu + ns))
        if relaxed:
            constant[:nc, nu:] = -np.eye(ns) / self.root  # −A u − σ/√ρ ≤ −b
            constant[nc:nc + ns, nu:] = -np.eye(ns)  # −σ ≤ 0
        constant[self.base:self.base + nu, :nu] = np.eye(nu)
        constant[self.base + nu:, :nu] = -np.eye(nu)
        mask = constant != 0
        mask[:nc, :nu] = True  # the A block: dense, whatever its values
        if self.weights.size:
            mask[:, :nu] = True  # u = L⁻ᵀz mixes the controls in every row, the box rows too
        cols, rws = np.nonzero(mask.T)  # column-major order = CSC order
        indptr = np.r_[0, np.cumsum(np.bincount(cols, minlength=nu + ns))]
        self.g_data = constant[rws, cols].copy()
        self.G = sparse.csc_matrix((self.g_data.copy(), rws, indptr), shape=constant.shape)
        position = {(r, c): k for k, (r, c) in enumerate(zip(rws, cols))}
        self.a_index = np.array([[position[r, c] for c in range(nu)] for r in range(nc)],
                                dtype=np.intp).reshape(nc, nu)
        self.u_index = np.array([[position[r, c] for c in range(nu)] for r in range(rows)],
                                dtype=np.intp).reshape(rows, nu) if self.weights.size else None
        self.h = np.zeros(rows)
        self.dense = constant.copy()  # G as a dense array, for polish()
        self.dense_a = (slice(0, nc), slice(0, nu))
        self.q = np.zeros(nu + ns)
        P = np.full(nu + ns, 2.0)
        self.P = sparse.csc_matrix((P, np.arange(nu + ns), np.arange(nu + ns + 1)),
                                   shape=(nu + ns, nu + ns))
        self.T = np.eye(nu)  # u = T z: L⁻ᵀ with cost terms (at the last solve), else I
        self.z0 = np.zeros(nu)  # the unconstrained minimum in Clarabel's variables
        self._cones = [clarabel.NonnegativeConeT(rows)]
        # Created on the first solve, from real data: Clarabel equilibrates the problem when
        # it is created and keeps that scaling through updates, so a solver made from
        # placeholder zeros scales every later problem badly (false infeasibility).
        self.solver = None
        self._q_set = False  # whether q holds a nominal control (else it is all zeros)

    def rebuild(self) -> None:
        """A new solver from the current data (its scaling fitted to this problem)."""
        self.G.data[:] = self.g_data
        self.solver = clarabel.DefaultSolver(self.P, self.q, self.G, self.h, self._cones,
                                             _settings(self.relaxed))

    def solve(self, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              u_nom: np.ndarray | None, cost: tuple[np.ndarray, np.ndarray] | None = None):
        if self.weights.size:
            return self._solve_with_cost(A, b, lo, hi, u_nom, *cost)
        self.z0 = np.zeros(self.nu) if u_nom is None else np.asarray(u_nom, dtype=float)
        self._fill(A, b, lo, hi)
        data, h, nu = self.g_data, self.h, self.nu
        if self.solver is None:
            self.q[:nu] = 0.0 if u_nom is None else -2.0 * u_nom
            self._q_set = u_nom is not None
            self.rebuild()
        elif u_nom is None and not self._q_set:
            self.solver.update(A=data, b=h)  # q stays 0: J = ‖u‖²
        else:
            q = self.q
            q[:nu] = 0.0 if u_nom is None else -2.0 * u_nom
            self._q_set = u_nom is not None
            self.solver.update(q=q, A=data, b=h)
        return self.solver.solve()

    def _fill(self, A, b, lo, hi) -> None:
        """G's A block and h, in place."""
        self.g_data[self.a_index] = -A
        self._A = A
        nc, nu, base = self.nc, self.nu, self.base
        self.h[:nc] = -b
        self.h[base:base + nu] = hi
        self.h[base + nu:base + 2 * nu] = -lo

    def _solve_with_cost(self, A, b, lo, hi, u_nom, c: np.ndarray, d: np.ndarray):
        """The QP with cost terms, in z = Lᵀu (see the module's docstring): q and G's control
        columns change every step, P stays 2I."""
        self._fill(A, b, lo, hi)
        nu = self.nu
        wc = self.weights[:, None] * c  # (NK, NU): w_k c_k
        # NU is small (≤ 3 or so): an explicit inverse of the Cholesky factor (M = L Lᵀ ⪰ I, so
        # ‖L⁻¹‖ ≤ 1) costs microseconds; scipy's triangular solves took milliseconds per call in a
        # profiled m1_jerk run.
        inverse = np.linalg.inv(np.linalg.cholesky(np.eye(nu) + c.T @ wc))  # L⁻¹
        self.T = inverse.T  # L⁻ᵀ
        linear = (np.zeros(nu) if u_nom is None else np.asarray(u_nom, dtype=float)) - wc.T @ d
        self.z0 = inverse @ linear
        G = self.dense.copy()
        G[self.dense_a] = -A
        self.g_data[self.u_index] = G[:, :nu] @ self.T
        self.q[:nu] = -2.0 * self.z0
        if self.solver is None:
            self.rebuild()
        else:
            self.solver.update(q=self.q, A=self.g_data, b=self.h)
        return self.solver.solve()

    def controls(self, y: np.ndarray) -> np.ndarray:
        """u from a solution y = (z, σ) in Clarabel's variables."""
        return self.T @ y[:self.nu] if self.weights.size else y[:self.nu]

    @staticmethod
    def _snap(y: np.ndarray, G: np.ndarray, h: np.ndarray, rows) -> np.ndarray:
        """y with every variable that an active one-variable row (a bound, σ ≥ 0) pins set
        exactly to it: in y0 − Gaᵀλ the huge multipliers of the slack rows leave rounding of
        order λ·ε, which would move u off its bound."""
        snapped = y.copy()
        for row in rows:
            nonzero = np.flatnonzero(G[row])
            if nonzero.size == 1:
                snapped[nonzero[0]] = h[row] / G[row, nonzero[0]]
        return snapped

    def polish(self, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Find the exact active set of an interior-point solution and put the variables it
        pins exactly on their bounds.

        An interior point stops short of its bounds by a margin that its relative tolerance
        allows, and the relaxed QP's objective, dominated by ρ‖s‖², allows a lot: u can sit
        1e-6…1e-4 off a bound it should be on. With the Hessian 2I the solution for an active
        set a is the projection y = y0 − G_aᵀλ onto G_a y = h_a (y0 the unconstrained minimum);
        with cost terms this holds in Clarabel's variables y = (z, σ), z = Lᵀu, whose Hessian is
        2I too (G there is G·diag(L⁻ᵀ, I)): in u it is the projection in the metric of M, as
        the Hessian 2·diag(M, I) asks. Starting from the rows that
        Clarabel's solution and duals mark, rows with λ < 0 are dropped and violated rows added
        until the KKT conditions hold, and the projection is returned with the variables of
        the active bounds snapped (see :meth:`_snap`); if no active set is found, Clarabel's
        answer stands. The projection itself still carries rounding of order ρ·s·ε, about 1e-6
        at a slack of 100. With cost terms Clarabel's answers are rougher (an "almost solved"
        with duals of 1e-4 on inactive rows, the equilibration it keeps from its first data
        suiting data whose scale the cost terms change by orders of magnitude), so when the
        marked rows lead nowhere the search starts again from the rows Clarabel's solution
        meets, and then from none.
        """
        G = self.dense
        G[self.dense_a] = -self._A  # the current A block in the dense copy
        if self.weights.size:
            G = G.copy()
            G[:, :self.nu] = G[:, :self.nu] @ self.T  # in the variables z = Lᵀu
        h = self.h
        residual = h - G @ y
        scale = 1.0 + np.abs(h)
        met = residual <= 1e-7 * scale
        starts = [set(np.flatnonzero(met | (z > 1e-7 * (1.0 + z.max(initial=0.0)))))]
        if self.weights.size:
            starts += [set(np.flatnonzero(met)), set()]
        y0 = np.zeros(G.shape[1])
        y0[:self.nu] = self.z0  # u_nom (or 0) without cost terms
        for active in starts:
            found = self._active_set(G, h, y0, active)
            if found is not None:
                return found
        return y

    def _active_set(self, G: np.ndarray, h: np.ndarray, y0: np.ndarray, active: set) -> np.ndarray | None:
        """The KKT point from the rows ``active`` (see :meth:`polish`), or None if not found."""
        for _ in range(2 * G.shape[0]):
            rows = sorted(active)
            Ga, ha = G[rows], h[rows]
            refined, lam = _project(y0, Ga, ha)
            size = 1.0 + np.abs(h) + np.abs(G) @ np.abs(refined)
            violation = (G @ refined - h) / size
            worst = int(np.argmax(violation))
            if lam.size and lam.min() < -1e-9 * (1.0 + np.abs(lam).max()):
                active.discard(rows[int(np.argmin(lam))])
            elif violation[worst] > 1e-9 and worst not in active:
                active.add(worst)
            elif violation[worst] <= 1e-6:  # (a dependent active row is met to rounding only)
                return self._snap(refined, G, h, rows)
            else:
                break
        return None


def _project(y0: np.ndarray, Ga: np.ndarray, ha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The projection of y0 onto {Ga y = ha}: y = y0 − Gaᵀλ with (Ga Gaᵀ)λ = Ga y0 − ha.

    λ comes from a QR factorisation of Gaᵀ (Ga Gaᵀ = RᵀR, no squared condition number), with
    two rounds of iterative refinement; y is then formed as y0 − Gaᵀλ, so that a variable no
    active row involves keeps y0 exactly (a least-squares solve for y itself would smear the
    rounding of the large slack entries over every variable).
    """
    if Ga.shape[0] == 0:
        return y0.copy(), np.zeros(0)
    R = np.linalg.qr(Ga.T, mode="r") if Ga.shape[0] <= Ga.shape[1] else None
    diagonal = None if R is None else np.abs(np.diag(R))
    if R is None or diagonal.min() <= 1e-12 * diagonal.max():  # dependent rows: least squares
        lam = np.linalg.lstsq(Ga @ Ga.T, Ga @ y0 - ha, rcond=None)[0]
        return y0 - Ga.T @ lam, lam

    def solve(rhs: np.ndarray) -> np.ndarray:
        return scipy.linalg.solve_triangular(R, scipy.linalg.solve_triangular(R.T, rhs, lower=True))

    lam = solve(Ga @ y0 - ha)
    for _ in range(2):
        lam -= solve(ha - Ga @ (y0 - Ga.T @ lam))
    return y0 - Ga.T @ lam, lam


class CbfQp:
    """The controller's QP for ``nu`` robots and ``nc`` CBF rows.

    Parameters
    ----------
    nu, nc : int
        Number of controls and of CBF constraints.
    limits : Limits
        Robot acceleration and speed limits.
    dt : float
        Time step (s) of the speed limits v_R + u Δt.
    """

    def __init__(self, nu: int, nc: int, limits: Limits, dt: float, weights=None):
        self.nu, self.nc, self.limits, self.dt = nu, nc, limits, dt
        self.weights = np.zeros(0) if weights is None else np.asarray(weights, dtype=float)
        if not (np.isfinite(self.weights).all() and (self.weights > 0).all()):
            raise ValueError(f"cost weights must be finite and > 0, got {self.weights}")
        self._hard = _Problem(nu, nc, relaxed=False, weights=self.weights)
        self._relaxed = _Problem(nu, nc, relaxed=True, weights=self.weights)

    @staticmethod
    def _solve(problem: "_Problem", A, b, lo, hi, u_nom, cost=None):
        """Solve. The relaxed QP is always feasible, so before accepting its failure the solve
        is tried once more on a solver fitted to this data (the scaling Clarabel keeps from
        earlier data may suit it badly). For the hard QP this never changed an outcome over the
        nine scenarios (0 of 1218 infeasible steps) and would double the cost of every one; with
        cost terms, whose c and d change the data's scale by orders of magnitude from state to
        state, it does (Clarabel failed both QPs of mild states otherwise), so there it is tried
        for both."""
        sol = problem.solve(A, b, lo, hi, u_nom, cost)
        if (problem.relaxed or problem.weights.size) and sol.status not in _SOLVED:
            problem.rebuild()
            sol = problem.solver.solve()
        return sol

    def box(self, v_robots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """lo ≤ u ≤ hi from the acceleration limits and v_min ≤ v + u Δt ≤ v_max: the limits'
        :meth:`~cbfgen.model.Limits.acceleration_bounds`, bit for bit the generated C's."""
        return self.limits.acceleration_bounds(v_robots, self.dt)

    def solve(self, A: np.ndarray, b: np.ndarray, v_robots: np.ndarray,
              u_nom: np.ndarray | None = None, finite: bool = False,
              cost: tuple[np.ndarray, np.ndarray] | None = None) -> QpResult:
        """Solve the hard QP, else the relaxed one, else fall back to the clipped nominal u.

        ``finite=True`` says A, b (and the cost terms) are known to be finite (the generated
        code checks them), which skips the check here. ``cost`` is (c (NK, NU), d (NK)) of the
        cost terms, required exactly when the QP was made with ``weights``.
        """
        if bool(self.weights.size) != (cost is not None):
            raise ValueError(f"this QP has {self.weights.size} cost terms: pass cost=(c, d) exactly "
                             "when it has some")
        if cost is not None:
            cost = (np.asarray(cost[0], dtype=float).reshape(self.weights.size, self.nu),
                    np.asarray(cost[1], dtype=float).reshape(self.weights.size))
        lo, hi = self.box(v_robots)
        if finite or (np.isfinite(A).all() and np.isfinite(b).all()
                      and (cost is None or (np.isfinite(cost[0]).all() and np.isfinite(cost[1]).all()))):
            sol = self._solve(self._hard, A, b, lo, hi, u_nom, cost)
            if sol.status in _SOLVED:
                x = np.asarray(sol.x)
                if self.weights.size:  # its curvature varies by orders of magnitude: see polish()
                    x = self._hard.polish(x, np.asarray(sol.z))
                return QpResult(np.clip(self._hard.controls(x), lo, hi), "hard", 0.0, sol.iterations)
            sol = self._solve(self._relaxed, A, b, lo, hi, u_nom, cost)
            if sol.status in _SOLVED:
                x = self._relaxed.polish(np.asarray(sol.x), np.asarray(sol.z))
                slack = x[self.nu:] / self._relaxed.root
                return QpResult(np.clip(self._relaxed.controls(x), lo, hi), "relaxed",
                                float(max(slack.max(initial=0.0), 0.0)), sol.iterations)
        nominal = np.zeros(self.nu) if u_nom is None else np.asarray(u_nom, dtype=float)
        return QpResult(np.clip(nominal, lo, hi), "fallback", float("nan"), 0)
