"""The flow planner's acting-robot QPs of one step, solved for every trial at once.

Each trial's :class:`~cbfgen.studies.flow.planner.InfluencePlanner` decides per step which robots
act and on which configuration shape; where that needs a QP it *defers* it here
(:meth:`PlannerQPs.add`). After every planner of the batch has run, :meth:`PlannerQPs.__call__`
(the ``settle`` of :meth:`~cbfgen.studies.flow.batch.FlowBatch.step`) gathers the rows of each
compiled shape — x (p, v, a of the configuration's cars in its state order), θ and the acting
robots' nominal u — with numpy from the batch's (B, N) arrays and solves them in one
``<name>_control_batch_theta`` call (the generated C QP, as :class:`cbfgen.roles.control.RoleControl`
does), or, with ``qp="clarabel"``, row by row with Clarabel on the generated A, b (docs/design.md §4's
reference), each trial on its own solvers. ``<name>_control_batch_theta`` runs ``<name>_control`` on each
row, so u is the
single-instance controller's, bit for bit; a planner's u does not depend on the other trials.

The compiled shapes are shared by every planner of the process (:func:`shared_shapes`): a shape's
objective is built and looked up in the compile cache once, not once per trial.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable

import numpy as np

from cbfgen.build import CompiledObjective, StateError, cache_root
from cbfgen.model import Limits
from cbfgen.roles.shapes import CompiledShapes
from cbfgen.sim.qp import CbfQp

__all__ = ["Bound", "PlannerQPs", "shared_shapes", "QP_CHOICES"]

QP_CHOICES = ("c", "clarabel")
_SHARED: dict[tuple, CompiledShapes] = {}


def shared_shapes(build: Callable[[float, Hashable], object], dt: float, cache_dir=None) -> CompiledShapes:
    """The process's :class:`CompiledShapes` of ``build(dt, shape)`` for this cache and Δt."""
    key = (build, float(dt), str(cache_root(cache_dir)))
    if key not in _SHARED:
        _SHARED[key] = CompiledShapes(lambda shape: build(dt, shape), backend="c", cache_dir=cache_dir)
    return _SHARED[key]


@dataclass(frozen=True, eq=False)  # compared by identity: a group's cache keys on its bounds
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
    state : (NX,) int array
        Where x is in the step's stacked state (p, v, a of the batch's B·N slots, see
        :meth:`PlannerQPs.__call__`): x = stacked[state].
    nominal : (NU,) int array
        Where each control's u_nom is in the batch's u (B·N, flat).
    """

    compiled: CompiledObjective
    members: np.ndarray
    theta: np.ndarray
    controls: tuple[int, ...]
    state: np.ndarray
    nominal: np.ndarray

    @classmethod
    def at(cls, compiled: CompiledObjective, members, theta: np.ndarray, controls, trial: int,
           shape: tuple[int, int]) -> "Bound":
        """The bound of trial ``trial``'s cars ``members`` in a batch of (B, N) = ``shape`` slots."""
        members = np.asarray(members, dtype=np.intp)
        slots = trial * shape[1] + members
        size = shape[0] * shape[1]
        state = (np.arange(3)[None, :] * size + slots[:, None]).ravel()  # p, v, a per member
        return cls(compiled, members, theta, tuple(controls), state,
                   trial * shape[1] + np.array(controls, dtype=np.intp))


class _Group:
    """The buffers and bound ``<name>_control_batch_theta`` of one set of bounds of one shape:
    kept while the same planners act on the same configurations (usually for many steps)."""

    def __init__(self, bounds: tuple[Bound, ...]):
        compiled, m = bounds[0].compiled, len(bounds)
        self.state = np.array([b.state for b in bounds])
        self.nominal_index = np.array([b.nominal for b in bounds])
        self.theta = np.array([b.theta for b in bounds])
        self.X, self.U_nom = np.zeros((m, compiled.nx)), np.zeros((m, compiled.nu))
        self.U, self.status = np.zeros((m, compiled.nu)), np.zeros(m, dtype=np.intc)
        self.solve = compiled.bind_control_batch(self.X, self.theta, self.U_nom, self.U, self.status)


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
        self._pending: dict[int, list[tuple]] = {}  # per compiled shape: (planner, view, bound), in order
        # Clarabel: one solver per trial (its planner) and problem size. A solver's result depends
        # slightly on the problems it solved before (the data are updated into it), so a solver
        # shared by the batch's trials would make a trial's numbers depend on the other trials.
        self._clarabel: dict[tuple[int, tuple[int, int]], CbfQp] = {}
        self._groups: dict[int, tuple[tuple, _Group]] = {}  # per shape: the last step's bounds, group

    def add(self, planner, view, bound: Bound) -> None:
        """Defer ``bound``'s QP at this step's state; its result goes to ``planner.settle``."""
        self._pending.setdefault(id(bound.compiled), []).append((planner, view, bound))

    def __call__(self, batch, u: np.ndarray) -> None:
        """Solve this step's deferred QPs and let each planner apply its u to ``u`` (B, N)."""
        if not self._pending:
            return
        traffic = batch.traffic
        # The acceleration the controller is given: a robot's applied one; for a human its model
        # acceleration with the nominal parameters (normal set, drawn desired speed). The measured
        # acceleration of a human carries the N(0, 0.2) noise, and the discrete rule
        # D f = (f − a)/Δt divides it by Δt = 0.01 s: ±20 m/s³ of jerk that is not there, which
        # left the robots' u jittering around instead of acting.
        acc = np.where(batch.human, batch.nominal, traffic.a)
        stacked = np.concatenate([traffic.p.ravel(), traffic.v.ravel(), acc.ravel()])
        nominal = u.ravel()
        groups, self._pending = self._pending, {}
        for key, items in groups.items():
            bounds = tuple(bound for _, _, bound in items)
            last = self._groups.get(key)
            if last is None or last[0] != bounds:  # tuples of identity-compared bounds
                last = self._groups[key] = (bounds, _Group(bounds))
            group = last[1]
            stacked.take(group.state, out=group.X)  # the method: np.take's dispatch costs as much
            nominal.take(group.nominal_index, out=group.U_nom)
            if self.qp == "c":
                group.solve()  # <name>_control_batch_theta on every row
                U, status = group.U, group.status
            else:
                U, status = self._clarabel_rows([planner for planner, _, _ in items], bounds[0].compiled, group.X,
                                                group.theta, group.U_nom, traffic.v.ravel()[group.nominal_index])
            for (planner, view, bound), row, code in zip(items, U.tolist(), status.tolist()):
                if code >= 0:  # negative: a state the set-up cannot evaluate, the robots keep their IDM
                    planner.settle(view, bound, row, code, u[view.b])

    def _clarabel_rows(self, planners: list, compiled: CompiledObjective, X, theta, U_nom,
                       V) -> tuple[np.ndarray, np.ndarray]:
        """u and the status (0 hard, 1 relaxed, 2 fallback; negative: no set-up) of each row, row
        k solved by ``planners[k]``'s own solver of this size."""
        U, status = np.zeros((len(X), compiled.nu)), np.zeros(len(X), dtype=int)
        size = (compiled.nu, compiled.nc)
        for k in range(len(X)):
            key = (id(planners[k]), size)
            if key not in self._clarabel:
                self._clarabel[key] = CbfQp(compiled.nu, compiled.nc, Limits(), self.dt)
            try:
                A, b = compiled.qp_setup(X[k], theta[k])
            except StateError as exc:
                status[k] = exc.code
                continue
            result = self._clarabel[key].solve(A, b, V[k], U_nom[k], finite=True)
            U[k], status[k] = result.u, ("hard", "relaxed", "fallback").index(result.mode)
        return U, status
