"""The flow planner's acting-robot QPs of one step, solved for every trial at once.

Each trial's :class:`~cbfgen.studies.flow_planner.InfluencePlanner` decides per step which robots
act and on which configuration shape; where that needs a QP it *defers* it here
(:meth:`PlannerQPs.add`). After every planner of the batch has run, :meth:`PlannerQPs.__call__`
(the ``settle`` of :meth:`~cbfgen.studies.flow_batch.FlowBatch.step`) gathers the rows of each
compiled shape — x (p, v, a of the configuration's cars in its state order), θ and the acting
robots' nominal u — with numpy from the batch's (B, N) arrays and solves them in one
``<name>_control_batch_theta`` call (the generated C QP, as :class:`cbfgen.sim.role_control.RoleControl`
does), or, with ``qp="clarabel"``, row by row with Clarabel on the generated A, b (DESIGN §4's
reference). ``<name>_control_batch_theta`` runs ``<name>_control`` on each row, so u is the
single-instance controller's, bit for bit; a planner's u does not depend on the other trials.

The compiled shapes are shared by every planner of the process (:func:`shared_shapes`): a shape's
objective is built and looked up in the compile cache once, not once per trial.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable

import numpy as np

from ..build import CompiledObjective, StateError, cache_root
from ..model import Limits
from ..qp import CbfQp
from ..sim.shapes import CompiledShapes

__all__ = ["Bound", "PlannerQPs", "shared_shapes", "QP_CHOICES"]

QP_CHOICES = ("c", "clarabel")
_SHARED: dict[tuple, CompiledShapes] = {}


def shared_shapes(build: Callable[[float, Hashable], object], dt: float, cache_dir=None) -> CompiledShapes:
    """The process's :class:`CompiledShapes` of ``build(dt, shape)`` for this cache and Δt."""
    key = (build, float(dt), str(cache_root(cache_dir)))
    if key not in _SHARED:
        _SHARED[key] = CompiledShapes(lambda shape: build(dt, shape), backend="c", cache_dir=cache_dir)
    return _SHARED[key]


@dataclass(frozen=True)
class Bound:
    """One configuration's QP as a planner bound it (fixed while its cars and shape are).

    Attributes
    ----------
    compiled : CompiledObjective
    members : (K,) int array
        The trial's car of each role, in the objective's state order (p, v, a per car).
    theta : (NP,) array
    controls : tuple of int
        The trial's car of each control, in the objective's control order.
    """

    compiled: CompiledObjective
    members: np.ndarray
    theta: np.ndarray
    controls: tuple[int, ...]


class PlannerQPs:
    """The deferred QPs of one step, batched per compiled shape.

    Parameters
    ----------
    qp : {"c", "clarabel"}
        The generated C controller (the study's default) or Clarabel on the generated A, b.
    dt : float
        The step (Clarabel's problem needs it for the robots' speed limits).
    """

    def __init__(self, qp: str, dt: float):
        if qp not in QP_CHOICES:
            raise ValueError(f"qp must be 'c' or 'clarabel', got {qp!r}")
        self.qp, self.dt = qp, dt
        self._pending: list[tuple] = []  # (planner, view, bound)
        self._clarabel: dict[tuple[int, int], CbfQp] = {}  # one solver per problem size

    def add(self, planner, view, bound: Bound) -> None:
        """Defer ``bound``'s QP at this step's state; its result goes to ``planner.settle``."""
        self._pending.append((planner, view, bound))

    def __call__(self, batch, u: np.ndarray) -> None:
        """Solve this step's deferred QPs and let each planner apply its u to ``u`` (B, N)."""
        if not self._pending:
            return
        traffic = batch.traffic
        width = traffic.p.shape[1]
        # The acceleration the controller is given: a robot's applied one; for a human its model
        # acceleration with the nominal parameters (normal set, drawn desired speed). The measured
        # acceleration of a human carries the N(0, 0.2) noise, and the discrete rule
        # D f = (f − a)/Δt divides it by Δt = 0.01 s: ±20 m/s³ of jerk that is not there, which
        # left the robots' u jittering around instead of acting.
        acc = np.where(batch.human, batch.nominal, traffic.a).ravel()
        p, v, nominal = traffic.p.ravel(), traffic.v.ravel(), u.ravel()
        groups: dict[int, list[tuple]] = {}
        for item in self._pending:
            groups.setdefault(id(item[2].compiled), []).append(item)
        self._pending = []
        for items in groups.values():
            compiled = items[0][2].compiled
            base = np.array([view.b * width for _, view, _ in items])[:, None]
            cars = base + np.array([bound.members for _, _, bound in items])
            controls = base + np.array([bound.controls for _, _, bound in items])
            X = np.stack([p[cars], v[cars], acc[cars]], axis=2).reshape(len(items), -1)
            theta = np.array([bound.theta for _, _, bound in items])
            U_nom = nominal[controls]
            if self.qp == "c":
                U, status = compiled.control_batch(X, theta, U_nom)
            else:
                U, status = self._clarabel_rows(compiled, X, theta, U_nom, v[controls])
            for (planner, view, bound), row, code in zip(items, U.tolist(), status.tolist()):
                if code >= 0:  # negative: a state the set-up cannot evaluate, the robots keep their IDM
                    planner.settle(view, bound, row, code, u[view.b])

    def _clarabel_rows(self, compiled: CompiledObjective, X, theta, U_nom, V) -> tuple[np.ndarray, np.ndarray]:
        """u and the status (0 hard, 1 relaxed, 2 fallback; negative: no set-up) of each row."""
        U, status = np.zeros((len(X), compiled.nu)), np.zeros(len(X), dtype=int)
        size = (compiled.nu, compiled.nc)
        if size not in self._clarabel:
            self._clarabel[size] = CbfQp(compiled.nu, compiled.nc, Limits(), self.dt)
        for k in range(len(X)):
            try:
                A, b = compiled.qp_setup(X[k], theta[k])
            except StateError as exc:
                status[k] = exc.code
                continue
            result = self._clarabel[size].solve(A, b, V[k], U_nom[k], finite=True)
            U[k], status[k] = result.u, ("hard", "relaxed", "fallback").index(result.mode)
        return U, status
