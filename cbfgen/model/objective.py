"""The resolved objective: what the derivation consumes, all SymPy, all validated.

The DSL (:mod:`cbfgen.authoring.dsl`) builds an :class:`Objective` from what a user declares; the
derivation (:mod:`cbfgen.derive`) and code generation never see the DSL. Its
:meth:`Objective.digest` keys the on-disk cache.

An objective also knows how to re-resolve itself for another topology (other lanes and
positions, hence other leaders): :meth:`Objective.for_topology`. The leaders are recomputed here;
turning each human's model into an expression for its new leader is the job of the
:data:`ModelResolver` the DSL attaches, because a user model is a Python function of the DSL's
car handles.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
from dataclasses import dataclass, field
from typing import Callable, Literal, Mapping

import sympy

from cbfgen.errors import ObjectiveError, SourceLocation
from cbfgen.model.situation import Car, Limits, leaders_of
from cbfgen.model.symbols import CarSymbols, Kind

__all__ = ["Objective", "Constraint", "CostTerm", "Param", "HumanModel", "Cost", "Influence", "INFLUENCES",
           "ModelResolver", "MODELS_SUFFIX"]

#: ``effort``: J = ‖u‖² (the paper); ``nominal``: J = ‖u − u_nom‖² for a caller's nominal u.
Cost = Literal["effort", "nominal"]

#: How far a robot's influence is derived (docs/design.md §3.3): ``direct``, the paper's rules (a human
#: behind a human gets the discrete rule), or ``chain``, through chains of modelled humans.
Influence = Literal["direct", "chain"]
#: The values of :data:`Influence`, the default first.
INFLUENCES: tuple[str, ...] = ("direct", "chain")

#: Appended to an objective's name for its models-only variant (:meth:`Objective.models_only`).
MODELS_SUFFIX = "_models"


@dataclass(frozen=True)
class Param:
    """A parameter of θ with its default; ``owner`` is the car of a model parameter."""

    name: str
    default: float
    where: SourceLocation | None = None
    owner: str | None = None
    base: str | None = None  # e.g. "T" for T_H1


@dataclass(frozen=True)
class HumanModel:
    """A human's longitudinal model, resolved to an expression of states and parameters."""

    car: str
    type_name: str
    params: tuple[str, ...]  # names in θ, e.g. ("v0_H1", "T_H1", ...)
    expr: sympy.Expr  # f_car(x, θ)
    gap: sympy.Expr | None  # a bumper gap the model divides by, checked > 0 at run time


#: ``resolver(cars, leaders)`` -> every human's :class:`HumanModel` for that topology (cars with
#: their lanes and positions, ``leaders`` from :func:`cbfgen.model.leaders_of`).
ModelResolver = Callable[[tuple[Car, ...], Mapping[str, "str | None"]], dict[str, HumanModel]]


@dataclass(frozen=True)
class Constraint:
    """One influence objective ψ ≥ 0 with its CBF design.

    ``psi`` may contain positions, velocities, humans' ``f_`` and ``j_`` and parameters.
    ``order`` is the number of derivatives b (None: 3 − c). ``alpha`` is [α0 … α_{b−1}].
    """

    name: str
    psi: sympy.Expr
    alpha: tuple[float, ...] | None
    poles: tuple[float, ...] | None
    order: int | None
    where: SourceLocation | None


@dataclass(frozen=True)
class CostTerm:
    """One term w·e² of the QP's cost (``sc.minimize(e, weight=w)``).

    ``term`` carries e exactly as a constraint carries ψ (its ``psi`` is e, with the same
    ``alpha``, ``poles`` and ``order``), because e is derived and ruled like a constraint's g
    (docs/design.md §4): after the rules e = c(x)ᵀu + d(x), affine in u.
    """

    term: Constraint
    weight: float  # w > 0, finite

    @property
    def name(self) -> str:
        return self.term.name

    @property
    def where(self) -> SourceLocation | None:
        return self.term.where


@dataclass(frozen=True)
class Objective:
    """A compiled-to-be objective: the situation, its parameters, models and constraints."""

    name: str
    lanes: int
    dt: float
    ell: float
    limits: Limits
    cost: Cost
    cars: tuple[Car, ...]
    leaders: dict[str, str | None]
    params: tuple[Param, ...]
    models: dict[str, HumanModel]
    constraints: tuple[Constraint, ...]
    where: SourceLocation | None = None
    #: Terms Σ w e² added to the QP's cost (docs/design.md §4); empty for the plain ‖u − u_nom‖².
    costs: tuple[CostTerm, ...] = ()
    #: Which rules of docs/design.md §3.3 replace a human's jerk: the paper's (``direct``) or ``chain``.
    influence: Influence = "direct"
    # How the models are re-resolved for another topology; not part of the identity (it is
    # how the models were made, not what they are), so excluded from ==, repr and the digest.
    resolver: ModelResolver | None = field(default=None, compare=False, repr=False)
    #: The precision of the generated code's reals: "double" (C double, the default) or "single"
    #: (C float, numpy float32). Part of the digest only when single, so that a double
    #: objective's digest (and cache entry) is what it was before there was a choice.
    precision: str = "double"

    # -- vectors of the generated ABI ------------------------------------------------------
    def car_symbols(self) -> dict[str, CarSymbols]:
        return {c.name: c.symbols for c in self.cars}

    def state_symbols(self) -> list[sympy.Symbol]:
        """x = (p, v, a) of every car, in declaration order."""
        return [s for c in self.cars for s in (c.symbols.p, c.symbols.v, c.symbols.a)]

    def param_symbols(self) -> list[sympy.Symbol]:
        from cbfgen.model.symbols import real_symbol

        return [real_symbol(p.name) for p in self.params]

    def control_symbols(self) -> list[sympy.Symbol]:
        return [c.symbols.u for c in self.cars if c.kind is Kind.ROBOT]

    def robots(self) -> list[Car]:
        return [c for c in self.cars if c.kind is Kind.ROBOT]

    def humans(self) -> list[Car]:
        return [c for c in self.cars if c.kind is Kind.HUMAN]

    def car(self, name: str) -> Car:
        return next(c for c in self.cars if c.name == name)

    # -- variants --------------------------------------------------------------------------
    def for_topology(self, lanes: Mapping[str, int] | None = None,
                     positions: Mapping[str, float] | None = None) -> "Objective":
        """The same objective in another topology: cars moved, leaders and models re-resolved.

        Parameters
        ----------
        lanes : mapping of str to int, optional
            New lanes by car name (the others keep theirs).
        positions : mapping of str to float, optional
            New positions by car name. Given positions replace the declared ``order=`` of every
            car, so a lane must then be all positions (as in the DSL).

        Returns
        -------
        Objective
            Constraints, parameters (θ keeps its layout) and name unchanged; cars, leaders and
            models for the new topology. Its digest differs exactly when its leaders or models do.

        Raises
        ------
        ObjectiveError
            For an unknown car, a lane that does not exist, a non-finite position, cars
            overlapping in a lane, a model that fails in the new topology, or an objective built
            without a model resolver.
        """
        lanes, positions = dict(lanes or {}), dict(positions or {})
        names = {c.name for c in self.cars}
        for name in [*lanes, *positions]:
            if name not in names:
                raise ObjectiveError(f"objective {self.name!r} has no car named {name!r}", self.where)
        for name, lane in lanes.items():
            if isinstance(lane, bool) or not isinstance(lane, numbers.Integral) or not 1 <= lane <= self.lanes:
                raise ObjectiveError(f"car {name}: lane {lane!r} does not exist (the objective has "
                                     f"lanes 1..{self.lanes})", self.where)
        for name, p in positions.items():
            if isinstance(p, bool) or not isinstance(p, numbers.Real) or not math.isfinite(p):
                raise ObjectiveError(f"car {name}: position {p!r} is not a finite number", self.where)
        if self.resolver is None:
            raise ObjectiveError(f"objective {self.name!r} was not built by a Scenario, so its "
                                 "models cannot be re-resolved for another topology", self.where)
        cars = tuple(dataclasses.replace(
            c, lane=int(lanes.get(c.name, c.lane)), p=float(positions[c.name]) if c.name in positions else c.p,
            order=None if positions else c.order) for c in self.cars)
        leaders = leaders_of(list(cars), self.ell)  # ObjectiveError for overlapping cars
        return dataclasses.replace(self, cars=cars, leaders=leaders, models=self.resolver(cars, leaders))

    def with_precision(self, precision: str) -> "Objective":
        """The same objective with its code generated in ``precision`` ("double" or "single")."""
        if precision not in ("double", "single"):
            raise ObjectiveError(f"precision must be 'double' or 'single', got {precision!r}", self.where)
        return self if precision == self.precision else dataclasses.replace(self, precision=precision)

    def models_only(self) -> "Objective":
        """This objective without its constraints, named ``<name>_models``: the code generated
        from it holds only ``<name>_models_human_accel`` (and needs no derivation to succeed).
        θ keeps its layout, so the same x and θ serve both. Idempotent."""
        if not self.constraints:
            return self
        # Without constraints nothing is derived, so the influence rule is moot: the default
        # keeps one cache entry for the models whatever the rule.
        return dataclasses.replace(self, name=self.name + MODELS_SUFFIX, constraints=(), costs=(),
                                   influence=INFLUENCES[0])

    # -- identity --------------------------------------------------------------------------
    def describe(self) -> dict:
        """Everything the generated code depends on, as plain data (initial positions are not).

        Cost terms appear only when there are some, and the influence rule only when it is not
        the default, so that the digest (and the generated code) of an objective without them
        is what it was before they existed."""
        described = {
            "name": self.name,
            "dt": self.dt,
            "ell": self.ell,
            "limits": vars(self.limits),
            "cost": self.cost,
            "cars": [
                {"name": c.name, "kind": c.kind.value, "lane": c.lane, "leader": self.leaders[c.name]}
                for c in self.cars
            ],
            "params": [[p.name, p.default] for p in self.params],
            "models": {
                k: [m.type_name, list(m.params), sympy.srepr(m.expr)] for k, m in self.models.items()
            },
            "constraints": [
                [c.name, sympy.srepr(c.psi), c.alpha, c.poles, c.order] for c in self.constraints
            ],
        }
        if self.costs:
            described["costs"] = [[k.name, sympy.srepr(k.term.psi), k.term.alpha, k.term.poles, k.term.order,
                                   k.weight] for k in self.costs]
        if self.precision != "double":
            described["precision"] = self.precision
        if self.influence != INFLUENCES[0]:
            described["influence"] = self.influence
        return described

    def digest(self, salt: str = "") -> str:
        """SHA-256 of :meth:`describe` (and ``salt``: the generator's version and templates)."""
        cache = self.__dict__.setdefault("_digests", {})  # frozen, so memoised by hand
        if salt not in cache:
            text = json.dumps(self.describe(), sort_keys=True) + salt
            cache[salt] = hashlib.sha256(text.encode()).hexdigest()
        return cache[salt]
