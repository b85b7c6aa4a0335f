"""Judging an answer to the controller's QP by its cost and its feasibility, evaluated here.

The QP of docs/design.md §4 (cbfgen/sim/qp.py) for one state, with the box lo ≤ u ≤ hi:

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

The relaxed QP is also certified without any solver (:meth:`QpBatch.certified_gap`): F is convex
with F − ‖u − U‖² convex too, so for any U in the box F(u) ≥ F(U) + ∇F(U)ᵀ(u − U) + ‖u − U‖², whose
minimum over the box, in closed form per control, bounds F(U) − F(u*) from above.

:class:`QpBatch` holds the QPs of many states (every array with a leading state axis) and
evaluates them at once; :class:`QpCase` is one state's.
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
class QpBatch:
    """The QPs of n states: A (n, NC, NU), b (n, NC), lo and hi (n, NU), u_nom (n, NU), the cost
    terms c (n, NK, NU), d (n, NK) and their weights w (NK,) (NK = 0 without ``sc.minimize``)."""

    A: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    u_nom: np.ndarray
    c: np.ndarray
    d: np.ndarray
    w: np.ndarray

    @classmethod
    def of(cls, A, b, lo, hi, u_nom=None, c=None, d=None, w=None) -> "QpBatch":
        """``u_nom`` None is 0; ``c``, ``d``, ``w`` None: no cost terms."""
        A = np.asarray(A, dtype=float)
        n, _, nu = A.shape
        u_nom = np.zeros((n, nu)) if u_nom is None else np.asarray(u_nom, dtype=float).reshape(n, nu)
        if c is None:
            c, d, w = np.zeros((n, 0, nu)), np.zeros((n, 0)), np.zeros(0)
        return cls(A, np.asarray(b, dtype=float).reshape(n, -1), np.asarray(lo, dtype=float).reshape(n, nu),
                   np.asarray(hi, dtype=float).reshape(n, nu), u_nom,
                   np.asarray(c, dtype=float).reshape(n, -1, nu), np.asarray(d, dtype=float).reshape(n, -1),
                   np.asarray(w, dtype=float).reshape(-1))

    def slack(self, U) -> np.ndarray:
        """The smallest slack that makes each u feasible for the relaxed QP: max(0, b − A u)."""
        return np.maximum(self.b - np.einsum("kij,kj->ki", self.A, U), 0.0)

    def cost(self, U, relaxed) -> np.ndarray:
        """J(u) of each state, or F(u) = J(u) + ρ‖s(u)‖² where ``relaxed`` (a bool or one per state)."""
        U = np.asarray(U, dtype=float)
        terms = np.einsum("kij,kj->ki", self.c, U) + self.d
        value = np.sum((U - self.u_nom) ** 2, axis=1) + np.sum(self.w * terms ** 2, axis=1)
        return value + np.where(relaxed, SLACK_WEIGHT * np.sum(self.slack(U) ** 2, axis=1), 0.0)

    def violation(self, U) -> np.ndarray:
        """Each state's largest CBF-row violation, relative to 1 + ‖b‖∞ (as Clarabel scales its residual)."""
        return self.slack(np.asarray(U, dtype=float)).max(axis=1, initial=0.0) / (
            1.0 + np.abs(self.b).max(axis=1, initial=0.0))

    def in_box(self, U) -> np.ndarray:
        U = np.asarray(U, dtype=float)
        return np.all((self.lo - BOX_ATOL <= U) & (U <= self.hi + BOX_ATOL), axis=1)

    def certified_gap(self, U) -> np.ndarray:
        """Upper bounds on F(u) − min F over the box, for each u in its box (see the module)."""
        U = np.asarray(U, dtype=float)
        terms = np.einsum("kij,kj->ki", self.c, U) + self.d
        gradient = (2.0 * (U - self.u_nom) + 2.0 * np.einsum("kij,ki->kj", self.c, self.w * terms)
                    - 2.0 * SLACK_WEIGHT * np.einsum("kij,ki->kj", self.A, self.slack(U)))
        step = np.clip(-gradient / 2.0, self.lo - U, self.hi - U)  # argmin of g δ + δ² on the box
        return np.maximum(0.0, -np.sum(gradient * step + step * step, axis=1))

    def worse(self, U, reference, relaxed) -> np.ndarray:
        """Where ``U`` is not as good an answer as ``reference`` (a third-party solver's, in the box):
        u outside its box, a CBF row of the hard QP violated by more than FEAS_RTOL, or a cost above
        the reference's by more than COST_RTOL·(1 + |cost|)."""
        mine, theirs = self.cost(U, relaxed), self.cost(reference, relaxed)
        infeasible = ~np.asarray(relaxed) & (self.violation(U) > FEAS_RTOL)
        return ~self.in_box(U) | infeasible | ~(mine <= theirs + COST_RTOL * (1.0 + np.abs(theirs)))

    def explain(self, k: int, U, reference, relaxed) -> str:
        """Why state k's answer is worse (:meth:`worse`), in words."""
        relaxed_k = bool(np.broadcast_to(relaxed, (len(self.b),))[k])
        one = self.state(k)
        u, ref = np.asarray(U, dtype=float)[k], np.asarray(reference, dtype=float)[k]
        mine, theirs = one.cost(u, relaxed_k), one.cost(ref, relaxed_k)
        return (f"state {k} ({'relaxed' if relaxed_k else 'hard'} QP): u = {u} costs {mine!r}, the reference "
                f"{ref} {theirs!r} ({(mine - theirs) / (1.0 + abs(theirs)):.3g} relative); in the box: "
                f"{one.in_box(u)}; CBF violation {one.violation(u):.3g} (relative)")

    def state(self, k: int) -> "QpCase":
        return QpCase(QpBatch(*(getattr(self, f)[k:k + 1] for f in ("A", "b", "lo", "hi", "u_nom", "c", "d")),
                              self.w))


@dataclass(frozen=True)
class QpCase:
    """One state's QP (a batch of one), with scalar answers."""

    batch: QpBatch

    @classmethod
    def of(cls, A, b, lo, hi, u_nom=None, cost=None) -> "QpCase":
        """``cost`` is (c (NK, NU), d (NK), w (NK)) or None (no cost terms); ``u_nom`` None is 0."""
        c, d, w = cost if cost is not None else (None, None, None)
        def one(v):
            return None if v is None else np.asarray(v, dtype=float)[None]

        return cls(QpBatch.of(one(A), one(b), one(lo), one(hi), one(u_nom), one(c), one(d), w))

    def cost(self, u, relaxed: bool) -> float:
        return float(self.batch.cost(np.asarray(u, dtype=float)[None], relaxed)[0])

    def violation(self, u) -> float:
        return float(self.batch.violation(np.asarray(u, dtype=float)[None])[0])

    def in_box(self, u) -> bool:
        return bool(self.batch.in_box(np.asarray(u, dtype=float)[None])[0])

    def certified_gap(self, u) -> float:
        return float(self.batch.certified_gap(np.asarray(u, dtype=float)[None])[0])

    def check_no_worse(self, u, reference, relaxed: bool) -> str | None:
        """Why ``u`` is not as good an answer as ``reference``, or None (see :meth:`QpBatch.worse`)."""
        U, R = np.asarray(u, dtype=float)[None], np.asarray(reference, dtype=float)[None]
        return self.batch.explain(0, U, R, relaxed) if self.batch.worse(U, R, relaxed)[0] else None
