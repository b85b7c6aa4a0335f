"""The QP of DESIGN §4, solved with Clarabel on solvers created once and updated every step.

    u* = argmin ‖u − u_nom‖²  s.t.  A u ≥ b,  a_min ≤ u ≤ a_max,  v_min ≤ v_R + u Δt ≤ v_max

(u_nom = 0 for the paper's ‖u‖²). Clarabel's form is G z + s = h, s ≥ 0, so the CBF rows are
−A u ≤ −b and the two boxes merge into lo ≤ u ≤ hi. The paper assumes feasibility; we do not:
when the hard QP is infeasible, the relaxed QP (one slack s_i ≥ 0 per CBF row, −A u − s ≤ −b,
penalty ρ‖s‖²) is solved instead, and if even that fails the controller falls back to the
nominal control clipped to the box. Nothing here raises because a solve failed.

Both solvers keep their sparsity pattern for their whole life (presolve off, explicit zeros
kept), so each step only copies numbers into preallocated arrays: no scipy matrix is built in
the loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import clarabel
import numpy as np
from scipy import sparse

from .model import Limits

__all__ = ["CbfQp", "QpResult", "SLACK_WEIGHT"]

#: ρ of the relaxed QP: a unit of CBF violation costs as much as 1000 m/s² of control.
SLACK_WEIGHT = 1.0e6

_FAILED = {
    clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.DualInfeasible,
    clarabel.SolverStatus.AlmostPrimalInfeasible, clarabel.SolverStatus.AlmostDualInfeasible,
    clarabel.SolverStatus.MaxIterations, clarabel.SolverStatus.MaxTime,
    clarabel.SolverStatus.NumericalError, clarabel.SolverStatus.InsufficientProgress,
}


@dataclass(frozen=True)
class QpResult:
    """One step's controls and how they were obtained."""

    u: np.ndarray
    mode: Literal["hard", "relaxed", "fallback"]
    max_slack: float  # largest CBF slack of the relaxed QP (0 when hard)
    iterations: int


def _settings() -> clarabel.DefaultSettings:
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False  # required for data updates
    settings.chordal_decomposition_enable = False
    settings.input_sparse_dropzeros = False  # keep the pattern even when an entry is 0
    return settings


class _Problem:
    """One Clarabel solver and the index maps that fill its G and h in place."""

    def __init__(self, nu: int, nc: int, relaxed: bool):
        self.nu, self.nc, self.relaxed = nu, nc, relaxed
        ns = nc if relaxed else 0
        # Rows: [CBF (nc); −s ≤ 0 (relaxed only); u ≤ hi (nu); −u ≤ −lo (nu)]; columns [u, s].
        self.base = nc + ns
        rows = self.base + 2 * nu
        constant = np.zeros((rows, nu + ns))
        if relaxed:
            constant[:nc, nu:] = -np.eye(ns)  # −A u − s ≤ −b
            constant[nc:nc + ns, nu:] = -np.eye(ns)  # −s ≤ 0
        constant[self.base:self.base + nu, :nu] = np.eye(nu)
        constant[self.base + nu:, :nu] = -np.eye(nu)
        mask = constant != 0
        mask[:nc, :nu] = True  # the A block: dense, whatever its values
        cols, rws = np.nonzero(mask.T)  # column-major order = CSC order
        indptr = np.r_[0, np.cumsum(np.bincount(cols, minlength=nu + ns))]
        self.g_data = constant[rws, cols].copy()
        self.G = sparse.csc_matrix((self.g_data.copy(), rws, indptr), shape=constant.shape)
        position = {(r, c): k for k, (r, c) in enumerate(zip(rws, cols))}
        self.a_index = np.array([[position[r, c] for c in range(nu)] for r in range(nc)],
                                dtype=np.intp).reshape(nc, nu)
        self.h = np.zeros(rows)
        self.q = np.zeros(nu + ns)
        P = np.r_[np.full(nu, 2.0), np.full(ns, 2.0 * SLACK_WEIGHT)]
        self.P = sparse.csc_matrix((P, np.arange(nu + ns), np.arange(nu + ns + 1)),
                                   shape=(nu + ns, nu + ns))
        cones = [clarabel.NonnegativeConeT(rows)]
        self.solver = clarabel.DefaultSolver(self.P, self.q, self.G, self.h, cones, _settings())
        self._q_set = False  # whether q holds a nominal control (else it is all zeros)

    def solve(self, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              u_nom: np.ndarray | None):
        data = self.g_data
        data[self.a_index] = -A
        nc, nu, base = self.nc, self.nu, self.base
        h = self.h
        h[:nc] = -b
        h[base:base + nu] = hi
        h[base + nu:base + 2 * nu] = -lo
        if u_nom is None and not self._q_set:
            self.solver.update(A=data, b=h)  # q stays 0: J = ‖u‖²
        else:
            q = self.q
            q[:nu] = 0.0 if u_nom is None else -2.0 * u_nom
            self._q_set = u_nom is not None
            self.solver.update(q=q, A=data, b=h)
        return self.solver.solve()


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

    def __init__(self, nu: int, nc: int, limits: Limits, dt: float):
        self.nu, self.nc, self.limits, self.dt = nu, nc, limits, dt
        self._hard = _Problem(nu, nc, relaxed=False)
        self._relaxed = _Problem(nu, nc, relaxed=True)

    def box(self, v_robots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """lo ≤ u ≤ hi from the acceleration limits and v_min ≤ v + u Δt ≤ v_max."""
        L = self.limits
        step = v_robots / self.dt
        lo = np.maximum(L.a_min, L.v_min / self.dt - step)
        hi = np.minimum(L.a_max, L.v_max / self.dt - step)
        if np.less(hi, lo).any():
            # A robot already outside its speed range: the acceleration limit that returns it wins.
            lo = np.where(lo > hi, np.where(v_robots > L.v_max, L.a_min, L.a_max), lo)
            hi = np.maximum(hi, lo)
        return lo, hi

    def solve(self, A: np.ndarray, b: np.ndarray, v_robots: np.ndarray,
              u_nom: np.ndarray | None = None, finite: bool = False) -> QpResult:
        """Solve the hard QP, else the relaxed one, else fall back to the clipped nominal u.

        ``finite=True`` says A and b are known to be finite (the generated code checks them),
        which skips the check here.
        """
        lo, hi = self.box(v_robots)
        if finite or (np.isfinite(A).all() and np.isfinite(b).all()):
            sol = self._hard.solve(A, b, lo, hi, u_nom)
            if sol.status not in _FAILED:
                return QpResult(np.clip(np.asarray(sol.x), lo, hi), "hard", 0.0, sol.iterations)
            sol = self._relaxed.solve(A, b, lo, hi, u_nom)
            if sol.status not in _FAILED:
                x = np.asarray(sol.x)
                return QpResult(np.clip(x[:self.nu], lo, hi), "relaxed",
                                float(max(x[self.nu:].max(initial=0.0), 0.0)), sol.iterations)
        nominal = np.zeros(self.nu) if u_nom is None else np.asarray(u_nom, dtype=float)
        return QpResult(np.clip(nominal, lo, hi), "fallback", float("nan"), 0)
