"""The human longitudinal models (docs/design.md §2): IDM in the paper's and the standard form, and
models the user writes (:class:`UserModel`), each with named parameters and defaults.
"""
from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import sympy

from cbfgen.errors import ObjectiveError, SourceLocation, caller_location
from cbfgen.model.expressions import check_values
from cbfgen.model.symbols import CarSymbols

__all__ = ["BehaviourModel", "IDM", "IDM_FORMS", "IDM_PARAMS", "IDM_SETS", "UserModel", "equilibrium_gap",
           "EQUILIBRIUM_RATIO_CAP"]

# The type name of a user model, as the manifest and derivation.md record it.
_MODEL_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")

#: The forms of :class:`IDM`: docs/design.md §2's (the paper's) and IDM's standard form.
IDM_FORMS = ("paper", "standard")

#: The parameters of :class:`IDM`, in this order wherever they are listed: the compiled objective's
#: ``<name>_<car>`` parameters (δ is structural) and the keys of :meth:`IDM.parameter_defaults`.
IDM_PARAMS = ("v0", "T", "s0", "a_max", "b_max")

#: The speed ratio v/v0 at which :func:`equilibrium_gap` is capped. The gap grows without bound as
#: v approaches v0 (a car at its own desired speed follows no one); at 0.95 it is 2.3 (s0 + v T).
EQUILIBRIUM_RATIO_CAP = 0.95


def equilibrium_gap(v, v0, T, s0, delta=4.0):
    """The bumper gap at which an IDM driver keeps speed v behind a leader at the same speed.

    With Δv = 0 both forms of :class:`IDM` give ``f = 0`` at ``s = (s0 + v T) / sqrt(1 − (v/v0)^δ)``,
    here with v/v0 capped at :data:`EQUILIBRIUM_RATIO_CAP`. The studies start their lanes at it
    (docs/design.md §7: "spaced at their IDM equilibrium gaps").

    Parameters
    ----------
    v : float or ndarray
        The speed (m/s).
    v0, T, s0 : float or ndarray
        The drivers' parameters (broadcast against ``v``).
    delta : float
        The acceleration exponent δ.

    Returns
    -------
    float or ndarray
        The gap (m); a NumPy scalar for scalar arguments.
    """
    ratio = v / v0
    # Capped elementwise; a Python float stays one, so that ``**`` is Python's (the C library's
    # pow), which rounds differently from NumPy's array power in the last bit: the flow draws
    # (scalars) and the traffic draws (arrays) keep the numbers they always had.
    if isinstance(ratio, np.ndarray):
        ratio = np.minimum(ratio, EQUILIBRIUM_RATIO_CAP)
    else:
        ratio = min(ratio, EQUILIBRIUM_RATIO_CAP)
    return (s0 + v * T) / np.sqrt(1.0 - ratio**delta)


class BehaviourModel:
    """Base of the human longitudinal models: named parameters with defaults, and a type name."""

    type_name: str = "model"

    def parameter_defaults(self) -> dict[str, float]:
        raise NotImplementedError


@dataclass(frozen=True)
class IDM(BehaviourModel):
    """The Intelligent Driver Model, docs/design.md §2, in the paper's form or IDM's standard form.

    ``f = a_max (1 - (v/v0)^δ - (s*/s)²)``, ``s = p_leader - p - ℓ``, ``Δv = v - v_leader``, and
    with ``z = v T + v Δv / (2 sqrt(a_max b_max))``:

    * ``form="paper"`` (the default, docs/design.md §2): ``s* = s0 + z``, not clipped, so behind a leader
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
    form: str = "paper"  # "paper" (docs/design.md §2) or "standard" (s* = s0 + max(0, z))

    def __post_init__(self) -> None:
        where = caller_location()
        check_values(self, "IDM", {"v0": ">", "T": ">", "s0": ">=", "a_max": ">", "b_max": ">",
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
        """The normal driver of docs/design.md §6 (Sunberg, Ho & Kochenderfer 2017)."""
        return cls(v0=v0, T=1.5, s0=2.0, a_max=1.4, b_max=2.0, form=form)

    @classmethod
    def aggressive(cls, v0: float = 38.9, form: str = "paper") -> "IDM":
        """The aggressive driver of docs/design.md §6."""
        return cls(v0=v0, T=1.0, s0=1.0, a_max=2.0, b_max=3.0, form=form)

    @classmethod
    def flow(cls, v0: float = 30.0, form: str = "paper") -> "IDM":
        """The driver of the open benchmark rings (docs/design.md §7.5): a_max = 1 m/s², b_max = 1.5 m/s²,
        T = 1 s, δ = 4, s0 = 2 m, v0 = 30 m/s, with 5 m cars.

        These are the defaults of the IDM controller of Flow (Wu et al. 2017, *Flow: a modular
        learning framework for mixed autonomy traffic*), whose ring of 22 cars on 230 m is the
        learned controllers' benchmark, built on the experiments of Sugiyama et al. 2008 (waves
        from uniform flow on a 230 m circuit) and Stern et al. 2018 (one automated car dissipates
        them). Flow's IDM is the standard form (``form="standard"``); both forms agree wherever
        z ≥ 0, the uniform equilibrium included. Unlike the normal set it is linearly
        string-unstable on that ring (:func:`cbfgen.model.stability.string_stability`).
        """
        return cls(v0=v0, T=1.0, s0=2.0, a_max=1.0, b_max=1.5, form=form)

    def parameter_defaults(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in IDM_PARAMS}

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

    def equilibrium_gap(self, v: float) -> float:
        """This driver's bumper gap at speed v behind a leader at the same speed
        (:func:`equilibrium_gap`, capped at :data:`EQUILIBRIUM_RATIO_CAP`)."""
        return equilibrium_gap(v, self.v0, self.T, self.s0, self.delta)

    def gap(self, me: CarSymbols, leader: CarSymbols | None, ell: float) -> sympy.Expr | None:
        """The bumper gap the model divides by (must stay positive), or None without a leader."""
        return None if leader is None else leader.p - me.p - sympy.Float(ell)


#: The named IDM parameter sets (``cbfgen traffic --humans SET``), name -> the :class:`IDM`
#: constructor of the set (``v0=``, ``form=`` keyword arguments): the normal and aggressive drivers
#: of docs/design.md §6 and the open benchmark rings' ``flow`` driver of §7.5.
IDM_SETS = {"normal": IDM.normal, "aggressive": IDM.aggressive, "flow": IDM.flow}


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
        The noise of the humans' true parameters under ``--noise`` (docs/design.md §7): for some of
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
        from cbfgen.model.expressions import finite_number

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
        from cbfgen.model.expressions import finite_number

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
