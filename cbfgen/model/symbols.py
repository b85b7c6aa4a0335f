"""The symbols of the model (docs/design.md §2): a car's kind and the SymPy symbols of its state, its
control (robots) and its model acceleration and jerk (humans).

The state of car ``k`` is ``p_k`` (m), ``v_k`` (m/s) and ``a_k`` (m/s², the *measured*
acceleration applied in the last step). Every symbol is made by :func:`real_symbol`, so equal
names are equal symbols.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import sympy

__all__ = ["Kind", "CarSymbols", "real_symbol"]


def real_symbol(name: str) -> sympy.Symbol:
    """The one way cbfgen makes a symbol, so that equal names are equal symbols."""
    return sympy.Symbol(name, real=True)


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
