"""The resolved objective: what the derivation consumes, all SymPy, all validated.

The DSL (:mod:`cbfgen.dsl`) builds an :class:`Objective` from what a user declares; the
derivation (:mod:`cbfgen.derive`) and code generation never see the DSL. Its
:meth:`Objective.digest` keys the on-disk cache.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Literal

import sympy

from .errors import SourceLocation
from .model import Car, CarSymbols, Kind, Limits

__all__ = ["Objective", "Constraint", "Param", "HumanModel", "Cost"]

#: ``effort``: J = ‖u‖² (the paper); ``nominal``: J = ‖u − u_nom‖² for a caller's nominal u.
Cost = Literal["effort", "nominal"]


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

    # -- vectors of the generated ABI ------------------------------------------------------
    def car_symbols(self) -> dict[str, CarSymbols]:
        return {c.name: c.symbols for c in self.cars}

    def state_symbols(self) -> list[sympy.Symbol]:
        """x = (p, v, a) of every car, in declaration order."""
        return [s for c in self.cars for s in (c.symbols.p, c.symbols.v, c.symbols.a)]

    def param_symbols(self) -> list[sympy.Symbol]:
        from .model import real_symbol

        return [real_symbol(p.name) for p in self.params]

    def control_symbols(self) -> list[sympy.Symbol]:
        return [c.symbols.u for c in self.cars if c.kind is Kind.ROBOT]

    def robots(self) -> list[Car]:
        return [c for c in self.cars if c.kind is Kind.ROBOT]

    def humans(self) -> list[Car]:
        return [c for c in self.cars if c.kind is Kind.HUMAN]

    def car(self, name: str) -> Car:
        return next(c for c in self.cars if c.name == name)

    # -- identity --------------------------------------------------------------------------
    def describe(self) -> dict:
        """Everything the generated code depends on, as plain data (initial positions are not)."""
        return {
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

    def digest(self, salt: str = "") -> str:
        """SHA-256 of :meth:`describe` (and ``salt``: the generator's version and templates)."""
        cache = self.__dict__.setdefault("_digests", {})  # frozen, so memoised by hand
        if salt not in cache:
            text = json.dumps(self.describe(), sort_keys=True) + salt
            cache[salt] = hashlib.sha256(text.encode()).hexdigest()
        return cache[salt]
