"""What an objective file calls: :class:`Scenario` and its ``robot``, ``human``, ``background``,
``param``, ``require`` and ``minimize``.

An objective file is a Python module that builds one or more :class:`Scenario` objects. ψ is
written over the cars' handles (``R1.p``, ``H1.v``, ``H1.f``, ``H1.jerk``) and parameters, in
SymPy (the default) or CasADi (``Scenario(..., symbols="casadi")``); both spellings meet in SymPy
here, so they produce identical code. Every declaration remembers its file and line, so that
errors point at what the user wrote.

The scenario's own cars are never changed after they are declared: a model is resolved for a
topology (the declared one, or another from :meth:`Objective.for_topology`) with that topology
bound to the resolving context (:func:`cbfgen.authoring.handles.resolving`), which is where the handles'
``leader`` and ``lane`` look first. The handles are :mod:`cbfgen.authoring.handles`; turning any spelling
of an expression into SymPy is :mod:`cbfgen.authoring.spelling`.
"""
from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import sympy

from cbfgen.authoring.handles import CarHandle, ParamView, resolving
from cbfgen.authoring.spelling import to_sympy
from cbfgen.errors import ModelError, ObjectiveError, SourceLocation, caller_location
from cbfgen.model import (
    CAR_LENGTH_M,
    IDM,
    BehaviourModel,
    Car,
    Kind,
    LaneChange,
    Limits,
    SimulationSpec,
    UserModel,
    leaders_of,
    real_symbol,
)
from cbfgen.model.expressions import canonical_numbers, check_identifier, finite_number, unique_ignoring_case
from cbfgen.model.objective import INFLUENCES, Constraint, Cost, CostTerm, HumanModel, Influence, Objective, Param

__all__ = ["Scenario", "CarHandle", "IDM", "UserModel", "Limits", "LaneChange", "SimulationSpec"]


@dataclass
class _Requirement:
    """A constraint or cost term as declared, resolved by :meth:`Scenario.build`."""

    name: str
    psi: Any
    poles: Sequence[float] | None
    alpha: Sequence[float] | None
    order: int | None
    where: SourceLocation | None
    weight: float | None = None  # a cost term's w (sc.minimize); None for a constraint


class Scenario:
    """A situation of cars on a highway and the influence objectives on it.

    Parameters
    ----------
    name : str
        The objective's name: a C identifier, used for the output folder and every C symbol.
    lanes : int
        Number of lanes; lane 1 is the leftmost.
    dt : float
        Time step Δt (s) of the discrete rules.
    ell : float
        Car length ℓ (m).
    limits : Limits
        Robot acceleration and speed limits.
    cost : {"effort", "nominal"}
        ``effort``: J = ‖u‖²; ``nominal``: J = ‖u − u_nom‖².
    symbols : {"sympy", "casadi"}
        Which library the car and parameter symbols belong to.
    precision : {"double", "single"}
        Of the generated code's reals: C ``double`` (the default) or ``float`` (a controller for
        a core with a single-precision FPU, such as a Cortex-M4F); ``cbfgen compile
        --precision`` and ``cbfgen.compile(..., precision=)`` override it.
    influence : {"direct", "chain"}
        How a robot's influence on the humans is derived (docs/design.md §3.3). ``"direct"`` (the
        default) is the paper's: a human whose model depends on a robot gets the direct rule,
        every other human the discrete rule. ``"chain"`` also reaches a human through a chain
        of modelled humans to a robot (the second human behind a robot and beyond), and
        differentiates ψ until a robot's control appears, which can be more than 3 − c times.
    """

    def __init__(
        self,
        name: str,
        lanes: int = 1,
        dt: float = 0.01,
        ell: float = CAR_LENGTH_M,
        limits: Limits | None = None,
        cost: Cost = "effort",
        symbols: Literal["sympy", "casadi"] = "sympy",
        precision: Literal["double", "single"] = "double",
        influence: Influence = "direct",
    ):
        self.where = caller_location()
        self.name = check_identifier(name, "scenario", self.where)
        if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
            raise ObjectiveError(f"lanes must be a positive integer, got {lanes!r}", self.where)
        self.lanes = lanes
        self.dt = finite_number(dt, "dt", self.where)
        self.ell = finite_number(ell, "ell", self.where)
        if self.dt <= 0 or self.ell <= 0:
            raise ObjectiveError("dt and ell must be positive", self.where)
        self.limits = limits if limits is not None else Limits()
        self.limits.validate(self.where)
        if cost not in ("effort", "nominal"):
            raise ObjectiveError(f"cost must be 'effort' or 'nominal', got {cost!r}", self.where)
        self.cost = cost
        if symbols not in ("sympy", "casadi"):
            raise ObjectiveError(f"symbols must be 'sympy' or 'casadi', got {symbols!r}", self.where)
        self.spelling = symbols
        if precision not in ("double", "single"):
            raise ObjectiveError(f"precision must be 'double' or 'single', got {precision!r}", self.where)
        self.precision = precision
        if not isinstance(influence, str) or influence not in INFLUENCES:
            raise ObjectiveError(f"influence must be {' or '.join(map(repr, INFLUENCES))}, got {influence!r}",
                                 self.where)
        self.influence = influence
        self._cars: list[Car] = []
        self._handles: dict[str, CarHandle] = {}
        self._params: list[Param] = []
        self._requirements: list[_Requirement] = []
        self._costs: list[_Requirement] = []
        self._sx_cache: dict[str, Any] = {}
        self.simulation: SimulationSpec | None = None

    # -- declarations ----------------------------------------------------------------------
    def robot(self, name: str, lane: int, p: float | None = None, v: float | None = None,
              order: int | None = None) -> CarHandle:
        """Declare a robot car (controlled by the objective's QP)."""
        return self._add_car(name, Kind.ROBOT, lane, p, v, order, None)

    def human(self, name: str, lane: int, p: float | None = None, v: float | None = None,
              order: int | None = None, model: BehaviourModel | None = None,
              lane_change: LaneChange | None = None) -> CarHandle:
        """Declare a human-driven car; ``model`` defaults to :meth:`IDM.normal` and
        ``lane_change`` to ``LaneChange()`` (s_min = 10 m, Δv_th = 3 m/s)."""
        handle = self._add_car(name, Kind.HUMAN, lane, p, v, order, model or IDM.normal())
        handle._car.lane_change = lane_change if lane_change is not None else LaneChange()
        return handle

    def background(self, name: str, lane: int, p: float | None = None, v: float | None = None,
                   order: int | None = None) -> CarHandle:
        """Declare a background car (constant speed, reacts to no one)."""
        return self._add_car(name, Kind.BACKGROUND, lane, p, v, order, None)

    def param(self, name: str, default: float):
        """Declare a parameter of θ with its default value; returns its symbol."""
        where = caller_location()
        check_identifier(name, "parameter", where, bare=True, prefix=self.name)
        if any(p.name == name for p in self._params):
            raise ObjectiveError(f"parameter {name!r} is declared twice", where)
        if re.match(r"^[pvafuj]_", name) and name[2:] in self._handles:
            raise ObjectiveError(f"parameter {name!r} clashes with a state or control name", where)
        self._params.append(Param(name, finite_number(default, f"default of {name}", where), where))
        return self._symbol(name)

    def require(self, name: str, psi: Any, poles: Sequence[float] | None = None,
                alpha: Sequence[float] | None = None, order: int | None = None) -> None:
        """Require ψ ≥ 0.

        Parameters
        ----------
        name : str
            The constraint's name (a C identifier).
        psi : expression, relational or str
            ψ in SymPy or CasADi, ``lhs >= rhs`` (meaning lhs − rhs ≥ 0), or a string over the
            state and parameter names (``"p_R1 - p_H2 - s_min"``).
        poles : sequence of float, optional
            b positive poles p_i; α are the coefficients of (s + p_1)…(s + p_b).
        alpha : sequence of float, optional
            [α0 … α_{b−1}] directly, instead of poles.
        order : int, optional
            The number of derivatives b; default 3 − c (the jerk level).
        """
        where = caller_location()
        check_identifier(name, "constraint", where)
        if any(r.name == name for r in self._requirements):
            raise ObjectiveError(f"constraint {name!r} is declared twice", where)
        self._check_design("constraint", name, poles, alpha, order, where)
        self._requirements.append(_Requirement(name, psi, poles, alpha, order, where))

    def minimize(self, expr: Any, weight: float = 1.0, name: str | None = None,
                 poles: Sequence[float] | None = None, alpha: Sequence[float] | None = None,
                 order: int | None = None) -> None:
        """Add w·e² to the QP's cost: J = ‖u − u_nom‖² + Σ w_k e_k² (docs/design.md §4).

        e is derived and ruled exactly like a constraint's ψ, into g (so ``H1.jerk`` is used as
        it is and its ḟ replaced by the direct-influence rule), which must be affine in u:
        e = c(x)ᵀu + d(x).

        Parameters
        ----------
        expr : expression or str
            e, a scalar over the same names as a constraint's ψ (not a comparison).
        weight : float
            w, finite and > 0.
        name : str, optional
            A C identifier; default ``cost1``, ``cost2``, … in declaration order.
        poles, alpha, order
            As in :meth:`require`, for an e below the jerk level (default b = 3 − c).
        """
        where = caller_location()
        name = f"cost{len(self._costs) + 1}" if name is None else name
        check_identifier(name, "cost term", where)
        if any(k.name == name for k in self._costs):
            raise ObjectiveError(f"cost term {name!r} is declared twice", where)
        if isinstance(weight, bool) or not isinstance(weight, (int, float)):
            raise ObjectiveError(f"the weight of cost term {name!r} must be a number, got {weight!r}", where)
        weight = finite_number(weight, f"weight of cost term {name!r}", where)
        if weight <= 0:
            raise ObjectiveError(f"the weight of cost term {name!r} must be > 0, got {weight}", where)
        self._check_design("cost term", name, poles, alpha, order, where)
        self._costs.append(_Requirement(name, expr, poles, alpha, order, where, weight))

    @staticmethod
    def _check_design(what: str, name: str, poles, alpha, order, where) -> None:
        """poles= / alpha= / order= of a constraint or a cost term, checked as given."""
        if poles is not None and alpha is not None:
            raise ObjectiveError("give poles= or alpha=, not both", where)
        if order is not None and (isinstance(order, bool) or not isinstance(order, int) or order < 0):
            raise ObjectiveError(f"order must be a non-negative integer, got {order!r}", where)
        for label, values in (("pole", poles), ("alpha", alpha)):
            for value in values or ():
                finite_number(value, label, where)
        if poles is not None and any(float(p) <= 0 for p in poles):
            bad = next(p for p in poles if float(p) <= 0)
            raise ObjectiveError(
                f"pole {bad} of {what} {name!r} is not positive: CBF poles must be > 0", where
            )

    def simulate(self, horizon: float, targets: dict | None = None, incentive: bool = True,
                 after: str = "hold") -> None:
        """How ``cbfgen simulate`` runs this scenario; see :class:`SimulationSpec`.

        ``targets`` maps humans (handles or names) to the lane the objective moves them to.
        """
        where = caller_location()
        horizon = finite_number(horizon, "horizon", where)
        if horizon <= 0:
            raise ObjectiveError(f"horizon must be positive, got {horizon}", where)
        if after not in ("hold", "idm", "continue"):
            raise ObjectiveError(f"after must be 'hold', 'idm' or 'continue', got {after!r}", where)
        resolved = {}
        for who, lane in (targets or {}).items():
            name = who.name if isinstance(who, CarHandle) else who
            if name not in self._handles or self._handles[name].kind is not Kind.HUMAN:
                raise ObjectiveError(f"target {name!r} is not a declared human", where)
            if isinstance(lane, bool) or not isinstance(lane, int) or not 1 <= lane <= self.lanes:
                raise ObjectiveError(f"target lane {lane!r} of {name} does not exist", where)
            resolved[name] = lane
        self.simulation = SimulationSpec(horizon, resolved, bool(incentive), after, where=where)

    def variant(self, dt: float | None = None, positions: dict[str, float] | None = None,
                speeds: dict[str, float] | None = None) -> "Scenario":
        """A copy with another Δt and/or other initial positions and speeds (by car name):
        the case studies draw initial states for one objective."""
        where = caller_location()
        other = copy.deepcopy(self)
        if dt is not None:
            other.dt = finite_number(dt, "dt", where)
            if other.dt <= 0:
                raise ObjectiveError("dt must be positive", where)
        for what, values in (("p", positions or {}), ("v", speeds or {})):
            for name, value in values.items():
                if name not in other._handles:
                    raise ObjectiveError(f"no car named {name!r}", where)
                setattr(other._handles[name]._car, what, finite_number(value, f"{what} of {name}", where))
        other._cars = [h._car for h in other._handles.values()]
        return other

    # -- resolution ------------------------------------------------------------------------
    def build(self, lanes: dict[str, int] | None = None,
              positions: dict[str, float] | None = None) -> Objective:
        """Validate everything declared and resolve it into an :class:`Objective`.

        ``lanes`` and ``positions`` override the declared ones; this is
        ``build().for_topology(lanes, positions)`` (see :meth:`Objective.for_topology`), kept
        for compatibility.
        """
        if lanes or positions:
            return self.build().for_topology(lanes=lanes, positions=positions)
        if not self._cars:
            raise ObjectiveError(f"scenario {self.name!r} declares no cars", self.where)
        if not any(c.kind is Kind.ROBOT for c in self._cars):
            raise ObjectiveError(f"scenario {self.name!r} has no robot to control", self.where)
        if not self._requirements:
            raise ObjectiveError(
                f"scenario {self.name!r} has no constraint: add sc.require(name, psi, poles=...)",
                self.where,
            )
        leaders = self._leaders()
        params = list(self._params)
        for car in self._cars:
            if car.kind is Kind.HUMAN:
                params.extend(self._model_params(car))
        cars = tuple(self._cars)
        models = self._resolve_models(cars, leaders)
        taken = {f"{k}_{c.name}" for c in self._cars for k in "pvaufj"}
        seen_params: dict[str, Param] = {}
        for prm in params:  # user parameters and the models' <param>_<car> share θ
            if prm.name in seen_params:
                user = seen_params[prm.name] if seen_params[prm.name].owner is None else prm
                raise ObjectiveError(f"parameter {prm.name!r} is declared twice: the model of "
                                     f"{prm.owner} has one of that name; rename yours", user.where)
            if prm.name in taken:
                raise ObjectiveError(f"parameter {prm.name!r} has the name of a car's state: rename it",
                                     prm.where)
            seen_params[prm.name] = prm
        unique_ignoring_case("car", [(c.name, c.where) for c in self._cars])
        unique_ignoring_case("parameter", [(p.name, p.where) for p in params])
        unique_ignoring_case("constraint", [(r.name, r.where) for r in self._requirements])
        unique_ignoring_case("cost term", [(k.name, k.where) for k in self._costs])
        known = self._known_symbols(params)
        constraints = tuple(self._resolve_requirement(r, known) for r in self._requirements)
        costs = tuple(CostTerm(self._resolve_requirement(k, known, "cost term"), k.weight) for k in self._costs)
        return Objective(
            name=self.name, lanes=self.lanes, dt=self.dt, ell=self.ell, limits=self.limits,
            cost=self.cost, cars=cars, leaders=leaders, params=tuple(params),
            models=models, constraints=constraints, where=self.where, costs=costs,
            resolver=self._resolve_models, precision=self.precision, influence=self.influence,
        )

    # -- internals -------------------------------------------------------------------------
    def _add_car(self, name, kind, lane, p, v, order, model) -> CarHandle:
        where = caller_location()
        check_identifier(name, "car", where)
        if name in self._handles:
            raise ObjectiveError(f"car {name!r} is declared twice", where)
        if any(prm.name == name for prm in self._params):
            raise ObjectiveError(f"car {name!r} has the name of a parameter", where)
        if isinstance(lane, bool) or not isinstance(lane, int) or not 1 <= lane <= self.lanes:
            raise ObjectiveError(
                f"car {name}: lane {lane!r} does not exist (the scenario has lanes 1..{self.lanes})",
                where,
            )
        if p is None and order is None:
            raise ObjectiveError(f"car {name}: give its position p= or its order= in the lane", where)
        p = None if p is None else finite_number(p, f"p of {name}", where)
        v = None if v is None else finite_number(v, f"v of {name}", where)
        if order is not None and (isinstance(order, bool) or not isinstance(order, int) or order < 1):
            raise ObjectiveError(f"car {name}: order must be a positive integer (1 = front)", where)
        if model is not None and not isinstance(model, BehaviourModel):
            raise ObjectiveError(f"car {name}: model must be IDM(...) or UserModel(...)", where)
        car = Car(name, kind, lane, p, v, order, model, where)
        self._cars.append(car)
        self._handles[name] = CarHandle(self, car)
        return self._handles[name]

    def _leaders(self) -> dict[str, str | None]:
        return leaders_of(self._cars, self.ell)

    def _symbol(self, name: str):
        if self.spelling == "sympy":
            return real_symbol(name)
        if name not in self._sx_cache:
            import casadi as ca

            self._sx_cache[name] = ca.SX.sym(name)
        return self._sx_cache[name]

    def _known_symbols(self, params: list[Param]) -> dict[str, sympy.Symbol]:
        names = [p.name for p in params]
        for car in self._cars:
            names += [f"p_{car.name}", f"v_{car.name}"]
            if car.kind is Kind.HUMAN:
                names += [f"f_{car.name}", f"j_{car.name}"]
        return {n: real_symbol(n) for n in names}

    def _to_sympy(self, value: Any, known: dict[str, sympy.Symbol], what: str,
                  where: SourceLocation | None, comparison: bool = True) -> sympy.Expr:
        """:func:`cbfgen.authoring.spelling.to_sympy`, with this scenario's cars for the hints."""
        return to_sympy(value, known, what, where, self._handles, comparison)

    def _model_params(self, car: Car) -> list[Param]:
        """The entries of θ a human's model adds: ``<param>_<car>`` with the model's defaults."""
        params = []
        for base, default in car.model.parameter_defaults().items():
            check_identifier(f"{base}_{car.name}", f"model parameter of {car.name}", car.where, bare=True,
                             prefix=self.name)
            params.append(Param(f"{base}_{car.name}", float(default), car.where, car.name, base))
        return params

    def _resolve_models(self, cars: tuple[Car, ...], leaders: Mapping[str, str | None]) -> dict[str, HumanModel]:
        """Every human's model as an expression, for the topology of ``cars`` and ``leaders``:
        the :data:`~cbfgen.model.objective.ModelResolver` every built :class:`Objective` carries."""
        with resolving(cars, leaders):
            models = {}
            for car in cars:
                if car.kind is not Kind.HUMAN:
                    continue
                try:
                    models[car.name] = self._resolve_model(car, leaders)
                except ModelError:
                    raise
                except ObjectiveError as exc:  # the same error, now naming whose model it is
                    raise ModelError(exc.message, exc.where, car.name, car.model.type_name) from None
            return models

    def _resolve_model(self, car: Car, leaders) -> HumanModel:
        model = car.model
        defaults = model.parameter_defaults()
        names = tuple(f"{base}_{car.name}" for base in defaults)
        leader = leaders[car.name]
        leader_symbols = None if leader is None else self._handles[leader]._car.symbols
        if isinstance(model, IDM):
            psyms = {base: real_symbol(f"{base}_{car.name}") for base in defaults}
            expr = canonical_numbers(model.acceleration(car.symbols, leader_symbols, psyms, self.ell))
            gap = model.gap(car.symbols, leader_symbols, self.ell)
            gap = None if gap is None else canonical_numbers(gap)
        elif isinstance(model, UserModel):
            view = ParamView(self, car.name, list(defaults))
            try:
                raw = model.fn(self._handles[car.name], view)
            except ObjectiveError:
                raise
            except Exception as exc:
                raise ObjectiveError(f"the model of {car.name} failed: {exc}", car.where) from None
            states = {f"{k}_{c.name}": real_symbol(f"{k}_{c.name}") for c in self._cars for k in "pv"}
            allowed = {**states, **{n: real_symbol(n) for n in names},
                       **{p.name: real_symbol(p.name) for p in self._params}}
            expr = self._to_sympy(raw, allowed, f"model of {car.name}", car.where)
            gap = None
        else:  # pragma: no cover - BehaviourModel subclasses are ours
            raise ObjectiveError(f"unsupported model for {car.name}", car.where)
        return HumanModel(car.name, model.type_name, names, expr, gap)

    def _resolve_requirement(self, req: _Requirement, known, what: str = "constraint") -> Constraint:
        psi = self._to_sympy(req.psi, known, f"{what} {req.name!r}", req.where, comparison=what == "constraint")
        return Constraint(
            name=req.name,
            psi=psi,
            alpha=None if req.alpha is None else tuple(float(a) for a in req.alpha),
            poles=None if req.poles is None else tuple(float(p) for p in req.poles),
            order=req.order,
            where=req.where,
        )
