"""Judging an answer to the controller's QP by its cost and its feasibility, evaluated here.

The QP of DESIGN §4 (cbfgen/sim/qp.py) for one state, with the box lo ≤ u ≤ hi:

    hard:     min J(u) = ‖u − u_nom‖² + Σ_k w_k (c_kᵀu + d_k)²   s.t.  A u ≥ b
    relaxed:  min F(u) = J(u) + ρ ‖max(0, b − A u)‖²   (the slack s ≥ 0 of A u + s ≥ b eliminated)

Two solvers' answers are compared by what they cost, never by a solver's status word or by the
last digits of u, which depend on the machine (the CPU's rounding, the solver's iteration count).
The optimum is unique (J's Hessian is 2M ⪰ 2I), so an answer that is feasible and costs no more
than another is at least as close to it: J(u) − J(u*) ≥ ‖u − u*‖² for every feasible u.

The tolerances are Clarabel's documented defaults (``clarabel.DefaultSettings``): it stops when
its duality gap is below ``tol_gap_abs + tol_gap_rel·|cost|`` and its primal residual below
``tol_feas`` relative to the data's size, all 1e-8 (cbfgen.sim.qp runs it at 1e-10 and tighter).
So an answer may cost more than Clarabel's by at most ``COST_RTOL·(1 + |cost|)`` and violate a CBF
row by at most ``FEAS_RTOL·(1 + ‖b‖∞)``.

The relaxed QP is also certified without any solver (:meth:`QpCase.certified_gap`): F is convex
with F − ‖u − U‖² convex too, so for any U in the box F(u) ≥ F(U) + ∇F(U)ᵀ(u − U) + ‖u − U‖², whose
minimum over the box, in closed form per control, bounds F(U) − F(u*) from above.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbfgen.model import SLACK_WEIGHT

#: Clarabel's default tol_gap_abs = tol_gap_rel: how far its cost may be from the optimum.
COST_RTOL = 1e-8
#: Clarabel's default tol_feas: how far its point may be outside a constraint, relative to the data.
FEAS_RTOL = 1e-8
#: How far outside the box an answer may be: none (every solver's u is clipped), up to rounding.
BOX_ATOL = 1e-12


@dataclass(frozen=True)
class QpCase:
    """One state's QP: the CBF rows A u ≥ b, the box, the nominal control and the cost terms
    (c (NK, NU), d (NK), w (NK); NK = 0 without ``sc.minimize``)."""

    A: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    u_nom: np.ndarray
    c: np.ndarray
    d: np.ndarray
    w: np.ndarray

    @classmethod
    def of(cls, A, b, lo, hi, u_nom=None, cost=None) -> "QpCase":
        """``cost`` is (c, d, w) or None (no cost terms); ``u_nom`` None is 0."""
        A, b = np.asarray(A, dtype=float), np.asarray(b, dtype=float).reshape(-1)
        nu = A.shape[1]
        u_nom = np.zeros(nu) if u_nom is None else np.asarray(u_nom, dtype=float).reshape(nu)
        c, d, w = cost if cost is not None else (np.zeros((0, nu)), np.zeros(0), np.zeros(0))
        c = np.asarray(c, dtype=float).reshape(-1, nu)
        return cls(A, b, np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), u_nom, c,
                   np.asarray(d, dtype=float).reshape(-1), np.asarray(w, dtype=float).reshape(-1))

    def slack(self, u) -> np.ndarray:
        """The smallest slack that makes u feasible for the relaxed QP: max(0, b − A u)."""
        return np.maximum(self.b - self.A @ u, 0.0)

    def cost(self, u, relaxed: bool) -> float:
        """J(u), or F(u) = J(u) + ρ‖s(u)‖² for the relaxed QP."""
        u = np.asarray(u, dtype=float)
        value = (u - self.u_nom) @ (u - self.u_nom) + np.sum(self.w * (self.c @ u + self.d) ** 2)
        if relaxed:
            value += SLACK_WEIGHT * np.sum(self.slack(u) ** 2)
        return float(value)

    def violation(self, u) -> float:
        """The largest violation of a CBF row, relative to 1 + ‖b‖∞ (as Clarabel scales its residual)."""
        return float(self.slack(np.asarray(u, dtype=float)).max(initial=0.0) / (1.0 + np.abs(self.b).max(initial=0.0)))

    def in_box(self, u) -> bool:
        u = np.asarray(u, dtype=float)
        return bool(np.all(self.lo - BOX_ATOL <= u) and np.all(u <= self.hi + BOX_ATOL))

    def certified_gap(self, u) -> float:
        """An upper bound on F(u) − min F over the box, for u in the box (see the module's docstring)."""
        u = np.asarray(u, dtype=float)
        gradient = (2.0 * (u - self.u_nom) + 2.0 * self.c.T @ (self.w * (self.c @ u + self.d))
                    - 2.0 * SLACK_WEIGHT * self.A.T @ self.slack(u))
        step = np.clip(-gradient / 2.0, self.lo - u, self.hi - u)  # argmin of g δ + δ² on the box
        return float(max(0.0, -np.sum(gradient * step + step * step)))

    def check_no_worse(self, u, reference, relaxed: bool) -> str | None:
        """Why ``u`` is not as good an answer as ``reference`` (a third-party solver's, in the box),
        or None: u must be in the box, meet every CBF row to FEAS_RTOL (the hard QP), and cost at
        most the reference's cost plus COST_RTOL·(1 + |cost|)."""
        if not self.in_box(u):
            return f"u = {u} is outside the box [{self.lo}, {self.hi}]"
        if not relaxed and self.violation(u) > FEAS_RTOL:
            return f"u = {u} violates a CBF row by {self.violation(u):.3g} (relative)"
        mine, theirs = self.cost(u, relaxed), self.cost(reference, relaxed)
        if not mine <= theirs + COST_RTOL * (1.0 + abs(theirs)):
            return (f"u = {u} costs {mine!r}, more than the reference {reference} ({theirs!r}) by "
                    f"{(mine - theirs) / (1.0 + abs(theirs)):.3g} (relative)")
        return None
