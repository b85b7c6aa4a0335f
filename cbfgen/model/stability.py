"""The linear string stability of a uniform flow (docs/design.md §7.5), from a human model's expression.

A car-following model is written as a = f(s, Δv, v): s the bumper gap to the leader, Δv =
v_lead − v (the opposite sign of IDM's own Δv, docs/design.md §2.4) and v the car's speed. On a ring of
N such cars and length M every car can drive the same speed v* at the same gap s* = M/N − ℓ,
where f(s*, 0, v*) = 0. Linearised there, with the partial derivatives f_s, f_Δv and f_v, a
small disturbance grows as it travels back through the cars — the ring is linearly
string-unstable, and stop-and-go waves form — if and only if

    f_s > f_v²/2 − f_Δv · f_v

(Wilson & Ward 2011, *Car-following models: fifty years of linear stability analysis — a
mathematical perspective*, the criterion for f(h, Δv, v); h = s + ℓ, so f_h = f_s). For the
optimal-velocity model f = k (V(s) − v) it is Bando et al.'s V'(s*) > k/2.

:func:`string_stability` takes the partials symbolically from the very expression that the
derivation and the simulator use (:class:`~cbfgen.model.behaviour.IDM` in either form, or any
:class:`~cbfgen.model.behaviour.UserModel` of its car and its leader), evaluates them at the
equilibrium — v* solved numerically from f(s*, 0, v) = 0 — and returns the criterion
f_v²/2 − f_Δv f_v − f_s with its sign. :func:`car_following_form` gives f(s, Δv, v) itself.
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import sympy

from cbfgen.errors import ObjectiveError
from cbfgen.model.behaviour import IDM, BehaviourModel, UserModel
from cbfgen.model.situation import CAR_LENGTH_M
from cbfgen.model.symbols import CarSymbols, Kind, real_symbol

__all__ = ["CarFollowing", "car_following_form", "string_stability"]

#: The variables of f(s, Δv, v).
GAP, SPEED_DIFFERENCE, SPEED = real_symbol("s"), real_symbol("dv"), real_symbol("v")
#: How far the equilibrium search looks (m/s for v*, m for s*) before it gives up.
_SEARCH_LIMIT = 1.0e4
#: |f| (m/s²) below which a given (s*, v*) counts as an equilibrium.
_EQUILIBRIUM_TOLERANCE = 1.0e-6


@dataclass(frozen=True)
class CarFollowing:
    """A model written as f(s, Δv, v) with its parameters' values.

    Attributes
    ----------
    expr : sympy.Expr
        f in the symbols :data:`GAP` (``s``), :data:`SPEED_DIFFERENCE` (``dv``, Δv = v_lead − v)
        and :data:`SPEED` (``v``), its parameters already replaced by ``values``.
    values : dict of str to float
        The model's parameters (their defaults, overridden where asked).
    """

    expr: sympy.Expr
    values: dict[str, float]

    def at(self, s: float, dv: float, v: float) -> float:
        """f(s, Δv, v) as a float."""
        return _evaluate(self.expr, s, dv, v)


def car_following_form(model: BehaviourModel, ell: float = CAR_LENGTH_M,
                       params: Mapping[str, float] | None = None) -> CarFollowing:
    """The model of a car behind a leader as f(s, Δv, v).

    Parameters
    ----------
    model : IDM or UserModel
        IDM in either form, or a user model (SymPy spelling) that reads its own car's ``p`` and
        ``v`` and its leader's (``me.leader.p``, ``me.leader.v``) and its parameters ``P.<name>``.
    ell : float
        The car length ℓ (m) in the model's gap (IDM: s = p_lead − p − ℓ; a user model uses its
        own, so give the same).
    params : mapping of str to float, optional
        Values that replace the model's defaults, by parameter name (``{"T": 1.2}``).

    Returns
    -------
    CarFollowing

    Raises
    ------
    ObjectiveError
        For a parameter the model does not have, a value that is not a finite number, a user
        model that fails on a car and its leader or reads any other car.
    """
    values = dict(model.parameter_defaults())
    for name, value in (params or {}).items():
        if name not in values:
            known = ", ".join(values) or "none"
            raise ObjectiveError(f"the model {model.type_name} has no parameter {name!r} (it has: {known})")
        values[name] = _finite(value, f"parameter {name!r}")
    ell = _finite(ell, "car length")
    symbols = {name: real_symbol(name) for name in values}
    me, leader = CarSymbols.of("F", Kind.HUMAN), CarSymbols.of("L", Kind.HUMAN)
    if isinstance(model, IDM):
        expr = model.acceleration(me, leader, symbols, ell)
    elif isinstance(model, UserModel):
        expr = _user_expression(model, me, leader, symbols)
    else:
        raise ObjectiveError(f"string stability takes IDM(...) or UserModel(...), got {model!r}")
    # The leader ℓ + s ahead, Δv faster; the follower at the origin.
    expr = expr.xreplace({me.p: sympy.Integer(0), leader.p: GAP + sympy.Float(ell), me.v: SPEED,
                          leader.v: SPEED + SPEED_DIFFERENCE})
    expr = expr.xreplace({symbols[n]: sympy.Float(v) for n, v in values.items()})
    stray = sorted(s.name for s in expr.free_symbols - {GAP, SPEED_DIFFERENCE, SPEED})
    if stray:
        raise ObjectiveError(f"the model {model.type_name} reads {', '.join(stray)}: string stability takes a "
                             "model of its own car and its leader only")
    return CarFollowing(expr, values)


def string_stability(model: BehaviourModel, *, cars: int | None = None, ring_length: float | None = None,
                     gap: float | None = None, speed: float | None = None, ell: float = CAR_LENGTH_M,
                     params: Mapping[str, float] | None = None) -> dict:
    """Is the uniform flow of identical ``model`` drivers linearly string-stable?

    Give the equilibrium as a ring (``cars`` and ``ring_length``: s* = ring_length/cars − ℓ),
    as its gap (``gap``: v* solved), as its speed (``speed``: s* solved), or as both (checked
    to be one). A solved value is the lowest root: v* of f(s*, 0, v) = 0 for v ≥ 0, s* of
    f(s, 0, v*) = 0 for s > 0.

    Parameters
    ----------
    model : IDM or UserModel
        See :func:`car_following_form`.
    cars : int, optional
        N, the number of cars on the ring (one lane).
    ring_length : float, optional
        M (m), the ring's length.
    gap, speed : float, optional
        s* (m, bumper gap) and v* (m/s), instead of the ring.
    ell : float
        Car length ℓ (m).
    params : mapping of str to float, optional
        Values that replace the model's defaults (``{"T": 1.2}``).

    Returns
    -------
    dict
        ``criterion`` f_v²/2 − f_Δv f_v − f_s (1/s²); ``stable``: criterion ≥ 0 (the ring is
        unstable iff f_s > f_v²/2 − f_Δv f_v, Wilson & Ward 2011); ``equilibrium_speed`` v*
        (m/s) and ``equilibrium_gap`` s* (m); and the partials ``f_s`` (1/s²), ``f_dv`` and
        ``f_v`` (1/s) at the equilibrium. Plain floats and a bool, ready for JSON.

    Raises
    ------
    ObjectiveError
        For a missing or over-determined equilibrium (a ring and a gap; a ring without both
        ``cars`` and ``ring_length``), cars that do not fit the ring, values that are not
        finite and positive, a (gap, speed) that is not an equilibrium, a flow with no
        equilibrium (the model brakes even at rest at that gap, or accelerates at any speed),
        or the errors of :func:`car_following_form`.

    Examples
    --------
    >>> from cbfgen.model import IDM
    >>> r = string_stability(IDM.flow(), cars=22, ring_length=230.0)  # the benchmark ring
    >>> r["stable"], round(r["equilibrium_speed"], 2)
    (False, 3.45)
    """
    form = car_following_form(model, ell, params)
    ell = _finite(ell, "car length")
    if (cars is None) != (ring_length is None):
        raise ObjectiveError("a ring needs both cars= and ring_length=")
    if cars is not None:
        if gap is not None:
            raise ObjectiveError("give the equilibrium as a ring (cars=, ring_length=) or as gap=, not both")
        if isinstance(cars, bool) or not isinstance(cars, numbers.Integral) or cars < 1:
            raise ObjectiveError(f"cars must be a positive integer, got {cars!r}")
        length = _positive(ring_length, "ring_length")
        gap = length / int(cars) - ell
        if gap <= 0:
            raise ObjectiveError(f"{cars} cars of {ell} m do not fit a ring of {length} m")
    if gap is None and speed is None:
        raise ObjectiveError("give the equilibrium: cars= and ring_length=, gap= or speed=")
    if gap is not None:
        gap = _positive(gap, "gap")
    if speed is not None:
        speed = _finite(speed, "speed")
        if speed < 0:
            raise ObjectiveError(f"speed must be >= 0, got {speed}")
    if gap is not None and speed is not None:
        residual = form.at(gap, 0.0, speed)
        if abs(residual) > _EQUILIBRIUM_TOLERANCE:
            raise ObjectiveError(f"gap {gap} m and speed {speed} m/s are not an equilibrium of the model "
                                 f"(f = {residual:.3g} m/s²)")
    elif speed is None:  # f > 0 at rest, falling with v through v*
        speed = _lowest_root(lambda v: form.at(gap, 0.0, v), 0.0,
                             f"no uniform equilibrium at a gap of {gap:.6g} m: the model brakes even at rest",
                             f"no uniform equilibrium at a gap of {gap:.6g} m: the model accelerates at every speed")
    else:  # f < 0 at a tiny gap, rising with s through s*
        gap = _lowest_root(lambda s: -form.at(s, 0.0, speed), 1.0e-6,
                           f"no uniform equilibrium at {speed:.6g} m/s: the model accelerates at any gap",
                           f"no uniform equilibrium at {speed:.6g} m/s: the model brakes at every gap")
    f_s, f_dv, f_v = (_evaluate(sympy.diff(form.expr, x), gap, 0.0, speed)
                      for x in (GAP, SPEED_DIFFERENCE, SPEED))
    criterion = f_v ** 2 / 2 - f_dv * f_v - f_s
    return {"criterion": criterion, "stable": bool(criterion >= 0), "equilibrium_speed": speed,
            "equilibrium_gap": gap, "f_s": f_s, "f_dv": f_dv, "f_v": f_v}


# -- internals -----------------------------------------------------------------------------------
class _Car:
    """What a user model reads of a car on the ring: its position, speed and leader."""

    def __init__(self, symbols: CarSymbols, leader: "_Car | None"):
        self.name, self.p, self.v, self.leader, self.lane = symbols.name, symbols.p, symbols.v, leader, 1


class _Params:
    """``P.<name>``: the model's parameter symbols."""

    def __init__(self, model: UserModel, symbols: Mapping[str, sympy.Symbol]):
        self._model, self._symbols = model, symbols

    def __getattr__(self, name: str) -> sympy.Symbol:
        if name.startswith("_") or name not in self._symbols:
            raise AttributeError(f"the model {self._model.type_name} has no parameter {name!r}")
        return self._symbols[name]


def _user_expression(model: UserModel, me: CarSymbols, leader: CarSymbols,
                     symbols: Mapping[str, sympy.Symbol]) -> sympy.Expr:
    try:
        raw = model.fn(_Car(me, _Car(leader, None)), _Params(model, symbols))
        return sympy.sympify(raw)
    except Exception as exc:  # the user's function: any failure is theirs, named with the model
        raise ObjectiveError(f"the model {model.type_name} failed on a car behind a leader (a SymPy model of "
                             f"p, v, leader.p, leader.v and its parameters is needed): {exc}") from None


def _evaluate(expr: sympy.Expr, s: float, dv: float, v: float) -> float:
    value = expr.xreplace({GAP: sympy.Float(s), SPEED_DIFFERENCE: sympy.Float(dv), SPEED: sympy.Float(v)})
    return float(value.evalf())


def _lowest_root(fn: Callable[[float], float], start: float, negative: str, positive: str) -> float:
    """The lowest x ≥ ``start`` where fn falls through zero: marched outward in growing steps to
    bracket the first sign change, then bisected to the last bit. ``negative`` is the error if
    fn(start) < 0, ``positive`` if fn stays positive up to the search limit."""
    lo, f_lo = start, fn(start)
    if f_lo == 0.0:
        return lo
    if f_lo < 0:
        raise ObjectiveError(negative)
    step = 0.5
    while True:
        hi = lo + step
        if hi > _SEARCH_LIMIT:
            raise ObjectiveError(positive)
        f_hi = fn(hi)
        if f_hi <= 0:
            break
        lo, step = hi, step * 1.5
    if f_hi == 0.0:
        return hi
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return mid
        lo, hi = (mid, hi) if fn(mid) > 0 else (lo, mid)


def _finite(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ObjectiveError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _positive(value, what: str) -> float:
    value = _finite(value, what)
    if value <= 0:
        raise ObjectiveError(f"{what} must be positive, got {value}")
    return value
