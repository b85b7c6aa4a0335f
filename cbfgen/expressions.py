"""Names and expressions, whatever the spelling: identifiers valid in C99 and Python, numbers
in one canonical form, and only smooth functions in ψ and in user models.

The DSL (:mod:`cbfgen.dsl`) validates everything a user declares with these, so that both the
SymPy and the CasADi spelling of an objective reach the derivation as the same SymPy expression.
"""
from __future__ import annotations

import keyword
import math
import re
from typing import Any

import sympy

from .errors import ObjectiveError, SourceLocation
from .model import real_symbol

__all__ = ["check_identifier", "unique_ignoring_case", "canonical_numbers", "check_smooth",
           "non_smooth_hint", "unsupported_hint", "finite_number", "SMOOTH_FUNCTIONS",
           "OnDemandSymbols"]

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary".split()
)
# Names the generated functions use for their own arguments and locals.
_RESERVED = frozenset({"x", "theta", "A", "b", "psi", "u", "n", "i", "k", "status", "np", "math"})


def check_identifier(name: Any, what: str, where: SourceLocation | None, bare: bool = False) -> str:
    """A name that is a valid identifier in C99 and Python; ``bare`` names (parameters, which
    appear as they are in the generated code) must also not be one cbfgen uses itself."""
    if not isinstance(name, str) or not _IDENT.match(name):
        raise ObjectiveError(
            f"{what} name {name!r} is not a valid C identifier: use letters, digits and _ "
            "(starting with a letter)",
            where,
        )
    if name in _C_KEYWORDS or keyword.iskeyword(name) or (bare and name in _RESERVED):
        raise ObjectiveError(f"{what} name {name!r} is reserved: choose another name", where)
    return name


def canonical_numbers(expr: sympy.Expr) -> sympy.Expr:
    """Integer-valued floats as integers: ``x - 5.0`` (SymPy) and ``x - 5`` (either, or a
    CasADi constant) must be one expression, so that both spellings generate one code."""
    floats = {f: sympy.Integer(int(f)) for f in expr.atoms(sympy.Float) if float(f).is_integer()}
    return expr.xreplace(floats) if floats else expr


def unique_ignoring_case(what: str, names: list[tuple[str, SourceLocation | None]]) -> None:
    """The C macros are upper case (M1_X_P_R1), so R1 and r1 would collide there."""
    seen: dict[str, str] = {}
    for name, where in names:
        if name.upper() in seen and seen[name.upper()] != name:
            raise ObjectiveError(
                f"{what} names {seen[name.upper()]!r} and {name!r} differ only in case, which the "
                "generated C macros cannot tell apart: rename one",
                where,
            )
        seen.setdefault(name.upper(), name)


#: Functions a ψ or a model may use: smooth, with derivatives among themselves, printable in
#: C99 (libm) and numpy.
SMOOTH_FUNCTIONS = (sympy.exp, sympy.log, sympy.sin, sympy.cos, sympy.tan, sympy.atan, sympy.tanh)


def check_smooth(expr: sympy.Expr, what: str, where: SourceLocation | None) -> None:
    """Only real, finite constants and smooth functions: the derivation differentiates ψ
    three times, and the printers must be able to emit every term."""
    if expr.has(sympy.zoo, sympy.oo, -sympy.oo, sympy.nan):
        raise ObjectiveError(f"{what}: the expression is infinite or undefined (a division by zero?)", where)
    if expr.has(sympy.I):
        raise ObjectiveError(f"{what}: the expression is complex (it contains I)", where)
    for number in expr.atoms(sympy.Number):  # the generated code holds every constant as a double
        try:
            finite = math.isfinite(float(number))
        except OverflowError:
            finite = False
        if not finite:
            raise ObjectiveError(f"{what}: the constant {sympy.N(number, 3)} is too large for a double", where)
    for fn in sorted(expr.atoms(sympy.Function), key=str):
        if isinstance(fn, SMOOTH_FUNCTIONS):
            continue
        name = type(fn).__name__
        if isinstance(fn, sympy.core.function.AppliedUndef):
            hint = f"{name} is an undefined function: write it out as an expression"
        elif isinstance(fn, (sympy.Abs, sympy.Min, sympy.Max, sympy.sign, sympy.Heaviside, sympy.Piecewise)):
            hint = non_smooth_hint(name)
        else:
            hint = unsupported_hint(name)
        raise ObjectiveError(f"{what}: {hint}", where)


def non_smooth_hint(name: str) -> str:
    """Why a non-smooth or discontinuous operation (``Abs``, CasADi's ``fmax``, ...) is refused."""
    return (f"{name} is not differentiable everywhere, and CBFs need a smooth psi: split "
            "it into several constraints (|e| <= c is c - e >= 0 and c + e >= 0)")


def unsupported_hint(name: str) -> str:
    """Why a function outside :data:`SMOOTH_FUNCTIONS` (and sqrt and powers) is refused."""
    allowed = ", ".join(f.__name__ for f in SMOOTH_FUNCTIONS)
    return f"{name} is not supported (use sqrt, powers, {allowed})"


def finite_number(value: Any, what: str, where: SourceLocation | None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ObjectiveError(f"{what} must be a finite number, got {value!r}", where)
    return float(value)




class OnDemandSymbols(dict):
    """Symbol table for the CasADi bridge: every SX name maps to the same-named SymPy symbol;
    names are checked afterwards against what the scenario declared."""

    def __missing__(self, name: str) -> sympy.Symbol:
        return real_symbol(name)
