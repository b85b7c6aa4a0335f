"""An expression in any spelling an objective file may use, into canonical SymPy.

ψ, a cost term's e and a user model's acceleration may be written in SymPy, in CasADi SX, as a
string over the state and parameter names (parsed as data, never run: :mod:`cbfgen.authoring.psi_parser`)
or as a plain number. :func:`to_sympy` turns each into one canonical SymPy expression (the same
symbols and numbers whatever the spelling, so that the spellings generate identical code), and
:func:`check_names` refuses a name that is not a declared car state or parameter with a hint
about what the user probably meant.
"""
from __future__ import annotations

import re
from typing import Any, Collection

import sympy

from cbfgen.authoring.casadi_bridge import UnsupportedCasadiOp, is_casadi, sx_to_sympy
from cbfgen.authoring.psi_parser import PsiStringError, parse_psi
from cbfgen.errors import ObjectiveError, SourceLocation
from cbfgen.model import real_symbol
from cbfgen.model.expressions import OnDemandSymbols, canonical_numbers, check_smooth

__all__ = ["to_sympy", "check_names"]


def to_sympy(value: Any, known: dict[str, sympy.Symbol], what: str, where: SourceLocation | None,
             car_names: Collection[str], comparison: bool = True) -> sympy.Expr:
    """Any spelling of an expression, into SymPy, with unknown names reported.

    Parameters
    ----------
    value : SymPy or CasADi expression, relational, str or number
        What the user wrote; ``lhs >= rhs`` means lhs − rhs (and ``lhs <= rhs`` rhs − lhs).
    known : dict of str to sympy.Symbol
        The names the expression may use.
    what : str
        What it is, for messages ("constraint 'gap'").
    where : SourceLocation or None
        Where it was declared.
    car_names : collection of str
        The scenario's cars, in declaration order, for the hints of :func:`check_names`.
    comparison : bool
        Whether a comparison is allowed (a constraint's ψ, not a cost term's e).

    Raises
    ------
    ObjectiveError
        For an expression that is not smooth, not scalar, of an unsupported kind, or that uses
        an unknown name.
    """
    if isinstance(value, str):  # data, never run: see cbfgen.authoring.psi_parser
        def unknown(name: str) -> sympy.Symbol:  # refused with the scenario's hints
            check_names(real_symbol(name), known, what, where, car_names)
            return real_symbol(name)  # pragma: no cover - check_names raised

        try:
            expr = parse_psi(value, known, unknown)
        except PsiStringError as exc:
            raise ObjectiveError(f"{what}: {exc}", where) from None
    elif is_casadi(value):
        table = OnDemandSymbols()
        try:
            expr = sx_to_sympy(value, table)
        except UnsupportedCasadiOp as exc:
            raise ObjectiveError(f"{what}: {exc}", where) from None
        except TypeError as exc:  # e.g. a comparison nested inside arithmetic
            raise ObjectiveError(f"{what}: cannot use this CasADi expression ({exc})", where) from None
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        expr = sympy.sympify(value)
    elif isinstance(value, (sympy.Basic,)):
        expr = value
    else:
        raise ObjectiveError(f"{what}: expected a SymPy or CasADi expression, got {value!r}", where)
    if isinstance(expr, sympy.core.relational.Relational) and not comparison:
        raise ObjectiveError(f"{what}: minimize an expression, not a comparison", where)
    if isinstance(expr, sympy.core.relational.Relational):
        if isinstance(expr, (sympy.GreaterThan, sympy.StrictGreaterThan)):
            expr = expr.lhs - expr.rhs
        elif isinstance(expr, (sympy.LessThan, sympy.StrictLessThan)):
            expr = expr.rhs - expr.lhs
        else:
            raise ObjectiveError(f"{what}: only >= and <= comparisons can express ψ ≥ 0", where)
    if not isinstance(expr, sympy.Expr):
        raise ObjectiveError(f"{what}: {expr!r} is not a scalar expression", where)
    check_smooth(expr, what, where)
    # Canonical symbols: a user's own sympy.Symbol("p_R1") is the same as R1.p.
    expr = canonical_numbers(expr.xreplace({s: real_symbol(s.name) for s in expr.free_symbols}))
    check_names(expr, known, what, where, car_names)
    return expr


def check_names(expr: sympy.Expr, known: dict[str, sympy.Symbol], what: str, where: SourceLocation | None,
                car_names: Collection[str]) -> None:
    """Refuse the first free symbol of ``expr`` (by name) that is not in ``known``.

    Raises
    ------
    ObjectiveError
        Naming the symbol, with a hint: a measured acceleration, a control or a human's symbol
        of a car that is not a human, or else the declared cars and parameters.
    """
    for sym in sorted(expr.free_symbols, key=lambda s: s.name):
        if sym.name in known:
            continue
        head, _, car = sym.name.partition("_")
        if head == "a" and car in car_names:
            hint = f"measured accelerations cannot appear here: use {car}.f for a human's"
        elif head == "u" and car in car_names:
            hint = "robot controls cannot appear in ψ: constrain the robot's state instead"
        elif head in ("f", "j") and car in car_names:
            hint = f"{car} is not a human, so it has no {head}_{car}"
        else:
            cars = ", ".join(car_names) or "none"
            prm = ", ".join(p for p in known if not re.match(r"^[pvfj]_", p)) or "none"
            hint = f"declare it first (cars: {cars}; parameters: {prm})"
        raise ObjectiveError(f"{what}: unknown car or parameter {sym.name!r}; {hint}", where)
