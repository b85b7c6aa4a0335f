"""The model of the situation (DESIGN §2): cars, kinds, lanes, leaders, behaviour models.

Everything here is symbolic (SymPy). The state of car ``k`` is ``p_k`` (m), ``v_k`` (m/s) and
``a_k`` (m/s², the *measured* acceleration applied in the last step). Robots have a control
``u_k``; humans have a model acceleration ``f_k`` and its time derivative, the jerk ``j_k``.
"""
from __future__ import annotations

import enum
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Callable

import sympy

from .errors import ObjectiveError, SourceLocation, caller_location

__all__ = [
    "Kind",
    "CarSymbols",
    "Car",
    "Limits",
    "IDM",
    "IDM_FORMS",
    "UserModel",
    "BehaviourModel",
    "leaders_of",
    "LaneChange",
    "SimulationSpec",
    "real_symbol",
    "CAR_LENGTH_M",
]

# The type name of a user model, as the manifest and derivation.md record it.
_MODEL_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")

#: The forms of :class:`IDM`: DESIGN §2's (the paper's) and IDM's standard form.
IDM_FORMS = ("paper", "standard")

#: Car length ℓ (m), DESIGN §2.
CAR_LENGTH_M = 5.0

#: ρ of the relaxed QP (DESIGN §4), the same in Clarabel and in the generated C solver: a unit
#: of CBF violation costs as much as 1000 m/s² of control.
SLACK_WEIGHT = 1.0e6


def real_symbol(name: str) -> sympy.Symbol:
    """The one way cbfgen makes a symbol, so that equal names are equal symbols."""
    return sympy.Symbol(name, real=True)


def _check_values(owner: object, what: str, rules: Mapping[str, str],
                  where: SourceLocation | None) -> None:
    """Check the named fields of ``owner``: each a finite number, and ``> 0`` or ``>= 0`` as
    ``rules`` says (``""``: any finite value), raising the user's one-line error at ``where``."""
    from .expressions import finite_number  # expressions imports this module

    for name, rule in rules.items():
        value = finite_number(getattr(owner, name), f"{what} {name}", where)
        if (rule == ">" and not value > 0) or (rule == ">=" and not value >= 0):
            raise ObjectiveError(f"{what} {name} must be {rule} 0, got {value!r}", where)


class Kind(enum.Enum):
    """What drives a car: a human (reacts to others), a robot (controlled), background (constant)."""

    HUMAN = "human"
    ROBOT = "robot"
    BACKGROUND = "background"


@dataclass(frozen=True)
class CarSymbols:
    """The SymPy symbols of one car's state, and its control or model acceleration."""

    name: str
    kind: Kind
    p: sympy.Symbol
    v: sympy.Symbol
    a: sympy.Symbol
    u: sympy.Symbol | None = None  # robots only
    f: sympy.Symbol | None = None  # humans only: the model acceleration f_k(x)
    j: sympy.Symbol | None = None  # humans only: its time derivative (jerk)

    @classmethod
    def of(cls, name: str, kind: Kind) -> "CarSymbols":
        """Symbols ``p_<name>``, ``v_<name>``, ``a_<name>`` and ``u_``/``f_``/``j_`` as the kind has."""
        robot, human = kind is Kind.ROBOT, kind is Kind.HUMAN
        return cls(
            name=name,
            kind=kind,
            p=real_symbol(f"p_{name}"),
            v=real_symbol(f"v_{name}"),
            a=real_symbol(f"a_{name}"),
            u=real_symbol(f"u_{name}") if robot else None,
            f=real_symbol(f"f_{name}") if human else None,
            j=real_symbol(f"j_{name}") if human else None,
        )


@dataclass(frozen=True)
class Limits:
    """Robot limits of DESIGN §4 (the defaults of every paper scenario)."""

    a_min: float = -4.0  # m/s²
    a_max: float = 2.0  # m/s²
    v_min: float = 0.0  # m/s
    v_max: float = 35.0  # m/s

    def __post_init__(self) -> None:
        self.validate(caller_location())

    def validate(self, where: SourceLocation | None) -> None:
        """Finite numbers with ``a_min < 0 < a_max`` and ``0 <= v_min < v_max``."""
        _check_values(self, "robot limit", {"a_min": "", "a_max": "", "v_min": ">=", "v_max": ""}, where)
        if not (self.a_min < 0.0 < self.a_max):
            raise ObjectiveError(
                f"robot acceleration limits need a_min < 0 < a_max, got [{self.a_min}, {self.a_max}]",
                where,
            )
        if not self.v_min < self.v_max:
            raise ObjectiveError(
                f"robot speed limits need v_min < v_max, got [{self.v_min}, {self.v_max}]", where
            )


class BehaviourModel:
    """Base of the human longitudinal models: named parameters with defaults, and a type name."""

    type_name: str = "model"

    def parameter_defaults(self) -> dict[str, float]:
        raise NotImplementedError


@dataclass(frozen=True)
class IDM(BehaviourModel):
    """The Intelligent Driver Model, DESIGN §2, in the paper's form or IDM's standard form.

    ``f = a_max (1 - (v/v0)^δ - (s*/s)²)``, ``s = p_leader - p - ℓ``, ``Δv = v - v_leader``, and
    with ``z = v T + v Δv / (2 sqrt(a_max b_max))``:

    * ``form="paper"`` (the default, DESIGN §2): ``s* = s0 + z``, not clipped, so behind a leader
      more than about T·2√(a_max b_max) (5 m/s for the normal driver) faster s* is negative and
      its square makes the follower brake hard;
    * ``form="standard"`` (Treiber's definition, and SUMO's IDM): ``s* = s0 + max(0, z)``.

    The standard form has a kink at z = 0. Its expression is the two smooth pieces, the paper's
    where z ≥ 0 and ``s* = s0`` where z < 0 (a :class:`sympy.Piecewise`), so the derivation
    differentiates each piece and the generated code evaluates the piece that is active at the
    current state; exactly at the kink that is the paper's piece (docs/compiling.md).

    Without a leader only the free-road term is left (both forms). δ is a structural constant
    (an integer exponent keeps the code cheap); the other five values are parameters
    ``<name>_<car>`` of the compiled objective, these being their defaults. Every value must be
    a finite number, and v0, T, a_max, b_max and δ positive and s0 ≥ 0, and ``form`` one of
    :data:`IDM_FORMS`: a model declared otherwise is the user's error, at the line that declares
    it.
    """

    v0: float = 35.0  # desired speed, m/s
    T: float = 1.5  # time headway, s
    s0: float = 2.0  # jam distance, m
    a_max: float = 1.4  # maximum acceleration, m/s²
    b_max: float = 2.0  # comfortable deceleration, m/s²
    delta: int = 4  # acceleration exponent
    form: str = "paper"  # "paper" (DESIGN §2) or "standard" (s* = s0 + max(0, z))

    def __post_init__(self) -> None:
        where = caller_location()
        _check_values(self, "IDM", {"v0": ">", "T": ">", "s0": ">=", "a_max": ">", "b_max": ">",
                                    "delta": ">"}, where)
        if not isinstance(self.form, str) or self.form not in IDM_FORMS:
            raise ObjectiveError(f"IDM form must be one of {', '.join(map(repr, IDM_FORMS))}, "
                                 f"got {self.form!r}", where)

    @property
    def type_name(self) -> str:  # type: ignore[override]
        """``IDM`` (the paper's form) or ``IDM-standard``, as manifest.json records it."""
        return "IDM" if self.form == "paper" else f"IDM-{self.form}"

    @classmethod
    def normal(cls, v0: float = 35.0, form: str = "paper") -> "IDM":
        """The normal driver of DESIGN §6 (Sunberg, Ho & Kochenderfer 2017)."""
        return cls(v0=v0, T=1.5, s0=2.0, a_max=1.4, b_max=2.0, form=form)

    @classmethod
    def aggressive(cls, v0: float = 38.9, form: str = "paper") -> "IDM":
        """The aggressive driver of DESIGN §6."""
        return cls(v0=v0, T=1.0, s0=1.0, a_max=2.0, b_max=3.0, form=form)

    def parameter_defaults(self) -> dict[str, float]:
        return {"v0": self.v0, "T": self.T, "s0": self.s0, "a_max": self.a_max, "b_max": self.b_max}

    def acceleration(
        self,
        me: CarSymbols,
        leader: CarSymbols | None,
        params: Mapping[str, sympy.Symbol],
        ell: float,
    ) -> sympy.Expr:
        """The model acceleration of ``me`` as a SymPy expression."""
        P = params
        free_road = P["a_max"] * (1 - (me.v / P["v0"]) ** self.delta)
        if leader is None:
            return free_road
        gap = leader.p - me.p - sympy.Float(ell)
        s_star = P["s0"] + me.v * P["T"] + me.v * (me.v - leader.v) / (
            2 * sympy.sqrt(P["a_max"] * P["b_max"])
        )
        paper = free_road - P["a_max"] * (s_star / gap) ** 2
        if self.form == "paper":
            return paper
        # The standard form's two smooth pieces: the paper's where z = s* − s0 ≥ 0 (the kink
        # itself included, so that both forms agree wherever the paper's s* ≥ s0), s* = s0 below.
        z = s_star - P["s0"]
        return sympy.Piecewise((paper, z >= 0), (free_road - P["a_max"] * (P["s0"] / gap) ** 2, True))

    def gap(self, me: CarSymbols, leader: CarSymbols | None, ell: float) -> sympy.Expr | None:
        """The bumper gap the model divides by (must stay positive), or None without a leader."""
        return None if leader is None else leader.p - me.p - sympy.Float(ell)


@dataclass(frozen=True)
class UserModel(BehaviourModel):
    """A user-written longitudinal model.

    Parameters
    ----------
    fn : callable
        ``fn(me, P)`` returns the acceleration as a SymPy or CasADi expression (the scenario's
        spelling). ``me`` is the car's handle (``me.p``, ``me.v``, ``me.leader``, which may be
        None); ``P`` gives the model's parameters by attribute (``P.k``). Any other car's state
        may be used through its handle, so models of several cars work.
    params : mapping of str to float
        Parameter names and defaults; they become ``<name>_<car>`` in the compiled objective.
    name : str
        The model type recorded in the manifest: letters, digits, ``_`` and ``-``.
    noise : mapping of str to float or (float, float), optional
        The noise of the humans' true parameters under ``--noise`` (DESIGN §7): for some of
        ``params``, the standard deviation σ of a normal draw (the parameter's units), or
        ``(σ, floor)``. Each such human's true value is ``max(default + N(0, σ), floor)``
        (no floor: unclipped), drawn once per trial (:func:`cbfgen.sim.noise.draw_model_params`);
        the controller keeps the default. Parameters not named here are not drawn.

    Raises
    ------
    ObjectiveError
        At the line that declares it, if ``fn`` is not callable, a default is not a finite
        number, ``name`` is not a plain name, or ``noise`` names a parameter the model does not
        declare, gives a σ that is not a finite number ``>= 0`` or a floor that is not a finite
        number at most the default.
    """

    fn: Callable = field(compare=False)
    params: Mapping[str, float] = field(default_factory=dict)
    name: str = "user"
    noise: Mapping[str, "float | tuple[float, float]"] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from .expressions import finite_number  # expressions imports this module

        where = caller_location()
        if not callable(self.fn):
            raise ObjectiveError(f"UserModel needs a function fn(me, P) returning the acceleration, "
                                 f"got {self.fn!r}", where)
        if not isinstance(self.params, Mapping):
            raise ObjectiveError(f"UserModel params must map parameter names to default values, "
                                 f"got {self.params!r}", where)
        for base, default in self.params.items():
            finite_number(default, f"default of UserModel parameter {base!r}", where)
        if not isinstance(self.name, str) or not _MODEL_NAME.match(self.name):
            raise ObjectiveError(f"UserModel name {self.name!r} must be letters, digits, _ and - "
                                 "(starting with a letter)", where)
        self._check_noise(where)

    def _check_noise(self, where: SourceLocation | None) -> None:
        from .expressions import finite_number  # expressions imports this module

        if not isinstance(self.noise, Mapping):
            raise ObjectiveError(f"UserModel noise must map parameter names to standard deviations, "
                                 f"got {self.noise!r}", where)
        for base, entry in self.noise.items():
            if base not in self.params:
                declared = ", ".join(map(repr, self.params)) or "none"
                raise ObjectiveError(f"UserModel noise names {base!r}, which is not one of its parameters "
                                     f"(declared: {declared})", where)
            pair = isinstance(entry, (tuple, list))
            if pair and len(entry) != 2:
                raise ObjectiveError(f"UserModel noise of {base!r} must be a standard deviation or "
                                     f"(standard deviation, floor), got {entry!r}", where)
            sd = finite_number(entry[0] if pair else entry, f"noise standard deviation of UserModel parameter "
                                                             f"{base!r}", where)
            if not sd >= 0:
                raise ObjectiveError(f"noise standard deviation of UserModel parameter {base!r} must be >= 0, "
                                     f"got {sd!r}", where)
            if pair:
                floor = finite_number(entry[1], f"noise floor of UserModel parameter {base!r}", where)
                if floor > float(self.params[base]):
                    raise ObjectiveError(f"noise floor of UserModel parameter {base!r} must be at most its "
                                         f"default {float(self.params[base])!r}, got {floor!r}", where)

    @property
    def type_name(self) -> str:  # type: ignore[override]
        return self.name

    def parameter_defaults(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.params.items()}

    def parameter_noise(self) -> dict[str, tuple[float, float]]:
        """``{parameter: (σ, floor)}`` of the noisy parameters, in the order of ``params``
        (floor ``-inf`` where none is given)."""
        out = {}
        for base in self.params:
            if base in self.noise:
                entry = self.noise[base]
                pair = isinstance(entry, (tuple, list))
                out[base] = (float(entry[0]), float(entry[1])) if pair else (float(entry), -float("inf"))
        return out


@dataclass(frozen=True)
class LaneChange:
    """A human's lane-change rule of DESIGN §2 (centre-to-centre distances); both thresholds are
    finite and non-negative."""

    s_min: float = 10.0  # space needed to the nearest cars ahead and behind in the new lane, m
    dv_th: float = 3.0  # speed gain the new lane must offer, m/s

    def __post_init__(self) -> None:
        _check_values(self, "LaneChange", {"s_min": ">=", "dv_th": ">="}, caller_location())


@dataclass(frozen=True)
class SimulationSpec:
    """How a scenario is run in closed loop (DESIGN §6).

    Attributes
    ----------
    horizon_s : float
        Simulated time (s).
    targets : dict of str to int
        Humans the scenario wants in another lane, and that lane. Objective met means every
        constraint holds and every target human is in its target lane.
    incentive : bool
        Whether humans need the speed incentive z^I to change lanes. Without it (M1–M3), the
        target humans move toward their target lane as soon as it is safe and the others keep
        their lanes.
    after : {"hold", "idm", "continue"}
        What the robots do once the objective is met: hold their speed, follow IDM, or keep
        enforcing the constraints (for objectives that must keep holding, such as a speed cap).
    lane_change_interval_s : float
        A human changes lanes at most once per this interval.
    """

    horizon_s: float
    targets: dict[str, int] = field(default_factory=dict)
    incentive: bool = True
    after: str = "hold"
    lane_change_interval_s: float = 2.0
    where: SourceLocation | None = None


@dataclass
class Car:
    """A declared car: who drives it, where it is, and (for humans) its model."""

    name: str
    kind: Kind
    lane: int
    p: float | None  # initial position, m
    v: float | None  # initial speed, m/s
    order: int | None  # 1 = front of its lane, when no position is given
    model: BehaviourModel | None
    where: SourceLocation | None
    lane_change: LaneChange | None = None  # humans only
    symbols: CarSymbols = field(init=False)

    def __post_init__(self) -> None:
        self.symbols = CarSymbols.of(self.name, self.kind)


def leaders_of(cars: list[Car], ell: float = CAR_LENGTH_M) -> dict[str, str | None]:
    """Who follows whom: the nearest car ahead in the same lane (DESIGN §2).

    Cars are ordered in a lane by position, or by ``order`` (1 = front) in lanes declared without
    positions. Two cars of one lane closer than a car length are an error.
    """
    by_lane: dict[int, list[Car]] = {}
    for car in cars:
        by_lane.setdefault(car.lane, []).append(car)
    leaders: dict[str, str | None] = {}
    for lane, members in sorted(by_lane.items()):
        with_p = [c for c in members if c.p is not None]
        if with_p and len(with_p) != len(members):
            bad = next(c for c in members if c.p is None)
            raise ObjectiveError(
                f"lane {lane} mixes positions and order: give car {bad.name} a position p=",
                bad.where,
            )
        if with_p:
            ranked = sorted(members, key=lambda c: -float(c.p))  # front first
            for ahead, behind in zip(ranked, ranked[1:]):
                if float(ahead.p) - float(behind.p) < ell:
                    raise ObjectiveError(
                        f"cars {ahead.name} and {behind.name} overlap in lane {lane} "
                        f"(positions {ahead.p} and {behind.p} are less than a car length "
                        f"{ell} m apart)",
                        behind.where,
                    )
        else:
            ranked = sorted(members, key=lambda c: c.order)
            for ahead, behind in zip(ranked, ranked[1:]):
                if ahead.order == behind.order:
                    raise ObjectiveError(
                        f"cars {ahead.name} and {behind.name} are in the same place in lane "
                        f"{lane} (both order={ahead.order})",
                        behind.where,
                    )
        leaders[ranked[0].name] = None
        for ahead, behind in zip(ranked, ranked[1:]):
            leaders[behind.name] = ahead.name
    return {car.name: leaders[car.name] for car in cars}
