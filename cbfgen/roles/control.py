"""Every matched robot's u for one step: one batched generated-C call per shape.

:class:`RoleControl` keeps the match of its role objectives (:mod:`.matching`, redone when the
leaders change), compiles each shape once through the cache (:class:`.shapes.CompiledShapes`), and
for each (objective, shape) builds the state rows X — p, v, a of the instance's cars in the
objective's state order — and the θ rows — the objective's parameters, with every human role's
model parameters taken from the matched human's *nominal* values — and solves them all in one
``<name>_control_batch_theta`` call (the generated C QP, docs/design.md §4; relaxed where infeasible).
Nothing per car runs in Python: the rows are numpy gathers over the (B, N) arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from cbfgen.errors import ObjectiveError, UninfluencedError
from cbfgen.model import IDM_PARAMS as MODEL_PARAMS  # θ takes them from the match (<base>_<role>)
from cbfgen.roles.matching import Instances, Match, RoleMatcher
from cbfgen.roles.shapes import CompiledShapes, theta_rows

__all__ = ["RoleControl", "RoleStep", "NOT_CONTROLLED", "MODEL_PARAMS"]

#: The status of a car no instance controls.
NOT_CONTROLLED = -100


@dataclass
class RoleStep:
    """One step of :meth:`RoleControl.step`.

    Attributes
    ----------
    u : (B, N) array
        The controlled robots' accelerations (NaN elsewhere).
    status : (B, N) int array
        0 solved, 1 relaxed, 2 fallback (the generated controller's codes), a negative
        ``ERR_*`` code where the state could not be evaluated (a bumper gap ≤ 0: u undefined),
        :data:`NOT_CONTROLLED` where no instance controls the car.
    match : Match
    calls : int
        Batched controller calls made (one per shape with instances and compiled code).
    uncompiled : int
        Instances whose shape has no compiled objective (no robot can influence one of its
        constraints there: :attr:`RoleControl.uncompiled` says why).
    per_shape, uncompiled_shapes : dict
        (objective, shape) -> instances, of the shapes with and without compiled code.
    """

    u: np.ndarray
    status: np.ndarray
    match: Match
    calls: int = 0
    uncompiled: int = 0
    per_shape: dict = field(default_factory=dict)
    uncompiled_shapes: dict = field(default_factory=dict)

    @property
    def controlled(self) -> np.ndarray:
        """(B, N) bool: the robots whose u this step is the QP's."""
        return self.status >= 0


class _Layout:
    """How a shape's rows are gathered: state columns (role, quantity), θ columns of the human
    roles' model parameters, the sides for unwrapping a ring."""

    def __init__(self, compiled, shape: tuple[str, ...], roles: Sequence, params: Mapping[str, float]):
        self.compiled = compiled
        self.theta = theta_rows(compiled, params)[0]  # the defaults with the caller's values
        position = {name: j for j, name in enumerate(shape)}
        quantity = {"p": 0, "v": 1, "a": 2}
        state = [name.split("_", 1) for name in compiled.manifest["state"]]
        self.role_col = np.array([position[car] for _, car in state])
        self.quantity = np.array([quantity[q] for q, _ in state])
        side = {r.name: r.side for r in roles}
        self.side = np.array([side[name] for name in shape], dtype=float)
        (control,) = compiled.manifest["controls"]  # a role objective controls its anchor only
        assert control == f"u_{shape[0]}"
        params = {p["name"]: k for k, p in enumerate(compiled.manifest["params"])}
        humans = [r.name for r in roles if r.kind == "human" and r.name in position]
        self.model = [(params[f"{base}_{h}"], base, position[h]) for h in humans for base in MODEL_PARAMS
                      if f"{base}_{h}" in params]


class RoleControl:
    """Role objectives applied wherever they match, solved batched per shape.

    Parameters
    ----------
    objectives : sequence of RoleScenario
        In priority order (a robot matched by several is controlled by the first).
    cache_dir : path, optional
        cbfgen's compile cache.
    ring_length : float, optional
        The road is a ring of this length (m): positions in a row are unwrapped around the
        anchor, so that roles ahead are ahead and roles behind are behind across the seam.
    params : sequence of mapping, optional
        Per objective, θ values by name that replace the file's defaults (scalars).

    Raises
    ------
    ObjectiveError
        Every shape of every objective is compiled here, as ``cbfgen compile`` compiles an
        objective (through the cache): a user error in any shape (poles, names, a ψ that is not
        smooth, …) is raised as it is, with its file and line; so is an objective none of whose
        shapes compiles (the reason of its first shape). A shape in which no robot can influence
        a constraint is not an error: it has no code (its instances drive IDM) and
        :attr:`uncompiled` says why.
    """

    def __init__(self, objectives: Sequence, cache_dir=None, ring_length: float | None = None,
                 params: Sequence[Mapping[str, float]] | None = None):
        self.objectives = list(objectives)
        self.matcher = RoleMatcher(self.objectives)
        self.ring_length = None if ring_length is None else float(ring_length)
        self.params = [dict(p) for p in (params or [{}] * len(self.objectives))]
        self.shapes = CompiledShapes(lambda key: self.objectives[key[0]].shape_objective(key[1]), "c", cache_dir,
                                     keep=UninfluencedError)
        self._layouts: dict[tuple, _Layout | None] = {}
        # Per group of the current match: its flat car indices and θ rows, which do not change
        # until the next re-match (θ is the nominal parameters of the matched humans).
        self._gathers: dict[int, tuple] = {}
        self._solvers: dict[int, tuple] = {}  # per group: its buffers and bound batched controller
        for j, sc in enumerate(self.objectives):  # compiled (or loaded) now: errors before anything runs
            shapes = sc.shapes()
            for shape in shapes:
                self.layout(j, shape)
            if all(self._layouts[(j, shape)] is None for shape in shapes):
                error = self.shapes.errors[(j, shapes[0])]
                every = "its one shape" if len(shapes) == 1 else f"each of its {len(shapes)} shapes"
                raise ObjectiveError(f"{error.message} (in {every}: role objective {sc.name!r} would control "
                                     "no robot)", error.where)

    @property
    def uncompiled(self) -> dict[tuple[int, tuple[str, ...]], str]:
        """(objective, shape) -> why that shape has no code (no robot can influence a constraint)."""
        return dict(self.shapes.failures)

    def shape_name(self, key: tuple[int, tuple[str, ...]]) -> str:
        """The objective name of an (objective, shape) key: ``harmonize_no_L``."""
        return self.objectives[key[0]].shape_name(key[1])

    def _check_dt(self, traffic) -> None:
        """The discrete rules use the objective's Δt: it must be the simulation's."""
        dt = getattr(traffic, "dt", None)
        for sc in self.objectives:
            if dt is not None and abs(sc.dt - dt) > 1e-12 * dt:
                raise ValueError(f"role objective {sc.name} has dt = {sc.dt} s and the traffic steps "
                                 f"{dt} s: use sc.variant(dt={dt})")

    def _rematch(self, traffic) -> None:
        if self.matcher.update(traffic.leader, traffic.kind):
            self._gathers.clear()
            self._solvers.clear()

    def layout(self, objective: int, shape: tuple[str, ...]) -> _Layout | None:
        """The compiled objective of a shape and how its rows are gathered (None: no code)."""
        key = (objective, shape)
        if key not in self._layouts:
            compiled = self.shapes.get(key)
            self._layouts[key] = None if compiled is None else _Layout(
                compiled, shape, self.objectives[objective].roles, self.params[objective])
        return self._layouts[key]

    def rows(self, group: Instances, traffic, accel: np.ndarray | None = None,
             nominal: Mapping[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """X (M, NX) and θ (M, NP) of a group's instances (see :meth:`step` for the arguments)."""
        lay = self.layout(group.objective, group.shape)
        nominal = traffic.params if nominal is None else nominal
        cached, n = self._gathers.get(id(group)), traffic.p.shape[1]
        if cached is None or cached[0] is not group or cached[1] is not nominal or cached[2] != n:
            theta = np.repeat(lay.theta[None, :], len(group), axis=0)
            for column, base, j in lay.model:
                theta[:, column] = nominal[base][group.trial, group.cars[:, j]]
            theta.setflags(write=False)
            cached = (group, nominal, n, group.trial[:, None] * n + group.cars, theta)
            self._gathers[id(group)] = cached
        flat, theta = cached[3], cached[4]  # θ is read, never written, by the callers
        # ravel()[flat], not np.take: the same gather, several times faster on small arrays
        P = traffic.p.ravel()[flat]
        if self.ring_length is not None:  # each role on its side of the anchor, across the seam
            # (side 0 is the anchor alone, whose offset is 0, so it keeps its position exactly)
            anchor = P[:, :1]
            P = anchor + lay.side * np.mod(lay.side * (P - anchor), self.ring_length)
        a = traffic.a if accel is None else accel
        S = np.stack([P, traffic.v.ravel()[flat], a.ravel()[flat]], axis=2)  # (M, roles, p v a)
        X = np.ascontiguousarray(S[:, lay.role_col, lay.quantity])
        return X, theta

    def _solver(self, group: Instances, lay: _Layout, theta: np.ndarray, nominal: bool, n: int) -> tuple:
        """The group's buffers X, U_nom (None without), U, status and its bound batched controller
        (:meth:`CompiledObjective.bind_control_batch`), made once per match."""
        cached = self._solvers.get(id(group))
        if cached is None or cached[5] is not group or cached[7] is not theta or (cached[1] is not None) != nominal:
            m, compiled = len(group), lay.compiled
            X, U = np.zeros((m, compiled.nx)), np.zeros((m, compiled.nu))
            U_nom, status = (np.zeros((m, compiled.nu)) if nominal else None), np.zeros(m, dtype=np.intc)
            fn = compiled.bind_control_batch(X, theta, U_nom, U, status)
            cached = (X, U_nom, U, status, fn, group, group.trial * n + group.cars[:, 0], theta)
            self._solvers[id(group)] = cached
        return cached[:5]

    def values(self, traffic, accel: np.ndarray | None = None,
               nominal: Mapping[str, np.ndarray] | None = None) -> list[tuple[Instances, list[str], np.ndarray]]:
        """ψ of every instance at the current state (re-matching first if leaders changed): per
        group with compiled code, (group, constraint names, ψ (M, NC)); ψ ≥ 0 where an objective
        holds, NaN where the state cannot be evaluated. The arguments are :meth:`step`'s."""
        self._check_dt(traffic)
        self._rematch(traffic)
        out = []
        for group in self.matcher.match.groups:
            lay = self.layout(group.objective, group.shape)
            if lay is not None:
                X, theta = self.rows(group, traffic, accel, nominal)
                names = [c["name"] for c in lay.compiled.manifest["constraints"]]
                out.append((group, names, lay.compiled.psi_batch(X, theta)))
        return out

    def step(self, traffic, u_nom: np.ndarray | None = None, accel: np.ndarray | None = None,
             nominal: Mapping[str, np.ndarray] | None = None) -> RoleStep:
        """Every matched robot's u at the current state (re-matching first if leaders changed).

        Parameters
        ----------
        traffic : Traffic
            Or any object with (B, N) arrays ``p``, ``v``, ``a``, ``leader``, ``kind`` (and
            ``params`` when ``nominal`` is not given).
        u_nom : (B, N) array, optional
            Each car's nominal control (J = ‖u − u_nom‖² for the robots; an objective with
            ``cost="nominal"`` needs it); None: J = ‖u‖².
        accel : (B, N) array, optional
            The accelerations the controller is given (default ``traffic.a``, the measured ones;
            pass the humans' noise-free model accelerations to keep their noise out of the
            discrete rule, as the flow study does).
        nominal : mapping of (B, N) arrays, optional
            The humans' nominal model parameters by name (``v0``, ``T``, ``s0``, ``a_max``,
            ``b_max``); default ``traffic.params`` (the true ones).
        """
        self._check_dt(traffic)
        self._rematch(traffic)
        match = self.matcher.match
        u = np.full(traffic.kind.shape, np.nan)
        status = np.full(traffic.kind.shape, NOT_CONTROLLED, dtype=int)
        out = RoleStep(u, status, match)
        for group in match.groups:
            lay = self.layout(group.objective, group.shape)
            if lay is None:
                out.uncompiled += len(group)
                key = (group.objective, group.shape)
                out.uncompiled_shapes[key] = out.uncompiled_shapes.get(key, 0) + len(group)
                continue
            X, theta = self.rows(group, traffic, accel, nominal)
            anchors = group.cars[:, 0]
            Xb, Ub_nom, U, codes, solve = self._solver(group, lay, theta, u_nom is not None, traffic.p.shape[1])
            np.copyto(Xb, X)
            if Ub_nom is not None:
                Ub_nom[:, 0] = u_nom.ravel()[self._solvers[id(group)][6]]
            solve()  # <name>_control_batch_theta, as CompiledObjective.control_batch
            u[group.trial, anchors] = np.where(codes >= 0, U[:, 0], np.nan)
            status[group.trial, anchors] = codes
            out.calls += 1
            out.per_shape[(group.objective, group.shape)] = len(group)
        return out
