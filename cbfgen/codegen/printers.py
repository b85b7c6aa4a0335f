"""Expression printers for the C and Python backends.

Both print floats as the shortest string that round-trips (``repr``), so C and Python read
identical constants, and small integer powers as products, which is what makes the generated
C fast (``pow(x, 4)`` is a library call at -O2 without -ffast-math).

A :class:`sympy.Piecewise` (the two pieces of a model with a kink, such as IDM's standard
form) is printed as a choice evaluated at the current state, on one line: ``c ? a : b`` in C,
``a if c else b`` in scalar Python and ``numpy.where(c, a, b)`` on arrays. Its last piece must
hold otherwise (condition True).
"""
from __future__ import annotations

import sympy
from sympy.printing.c import C99CodePrinter
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.precedence import precedence
from sympy.printing.pycode import PythonCodePrinter

__all__ = ["CPrinter", "PythonScalarPrinter", "PythonBatchPrinter", "float_literal", "MAX_UNROLLED_POWER"]

#: Integer powers up to this are written as products.
MAX_UNROLLED_POWER = 8


def float_literal(value: float) -> str:
    """Shortest round-tripping literal that C and Python both read as a double."""
    text = repr(float(value))
    if "inf" in text or "nan" in text:
        raise ValueError(f"non-finite constant {text} in generated code")
    return text if any(ch in text for ch in ".e") else text + ".0"


class _PowerMixin:
    """Integer powers as products, square roots as sqrt; shared by every backend."""

    _sqrt_name = "sqrt"

    def _product(self, base, n: int) -> str:
        b = self.parenthesize(base, precedence(sympy.Mul(2, 2, evaluate=False)) + 1)
        # Parenthesised, so that the product is one operand wherever the caller puts it
        # (a Mul prints x**-3 as "/" + this).
        return b if n == 1 else "(" + "*".join([b] * n) + ")"

    def _print_Pow(self, expr, **kwargs):  # noqa: N802 - SymPy naming
        base, exp = expr.base, expr.exp
        if exp.is_Integer and 1 <= abs(int(exp)) <= MAX_UNROLLED_POWER:
            n = int(exp)
            body = self._product(base, abs(n))
            return body if n > 0 else f"(1.0/{body})"
        if exp == sympy.Rational(1, 2):
            return f"{self._sqrt_name}({self._print(base)})"
        if exp == -sympy.Rational(1, 2):
            return f"(1.0/{self._sqrt_name}({self._print(base)}))"
        return super()._print_Pow(expr, **kwargs)

    def _print_Float(self, expr):  # noqa: N802
        return float_literal(float(expr))

    def _print_Rational(self, expr):  # noqa: N802
        # p/q in double arithmetic is correctly rounded, as is the literal of its repr.
        return float_literal(expr.p / expr.q)

    def _print_NumberSymbol(self, expr):  # noqa: N802
        # π, e and the other named constants as literals: C99's <math.h> has no M_PI or M_E
        # (they are POSIX), and a literal reads the same in C and Python.
        return float_literal(float(expr))

    _print_Pi = _print_Exp1 = _print_GoldenRatio = _print_EulerGamma = _print_Catalan = _print_NumberSymbol


def _pieces(printer, expr, choose) -> str:
    """``expr`` (a Piecewise ending in an otherwise-piece) as nested ``choose(cond, then, else)``."""
    *pieces, (last, otherwise) = expr.args
    if otherwise != sympy.true:
        raise ValueError(f"a Piecewise without an otherwise-piece cannot be printed: {expr}")
    text = printer._print(last)
    for value, cond in reversed(pieces):
        text = choose(printer._print(cond), printer._print(value), text)
    return text


class CPrinter(_PowerMixin, C99CodePrinter):
    """C99 for the generated ``.c``: doubles only, libm functions."""

    def _print_Piecewise(self, expr):  # noqa: N802 - one line, where SymPy's spans several
        return _pieces(self, expr, lambda c, a, b: f"(({c}) ? ({a}) : ({b}))")

    def _print_Integer(self, expr):  # noqa: N802 - doubles everywhere avoids int division
        return float_literal(int(expr))


class PythonScalarPrinter(_PowerMixin, PythonCodePrinter):
    """Python on floats (the ``math`` module)."""

    _sqrt_name = "math.sqrt"

    def _print_Integer(self, expr):  # noqa: N802
        return float_literal(int(expr))

    def _print_Piecewise(self, expr):  # noqa: N802
        return _pieces(self, expr, lambda c, a, b: f"(({a}) if ({c}) else ({b}))")


class PythonBatchPrinter(_PowerMixin, NumPyPrinter):
    """Python on numpy arrays of states (``numpy`` module, elementwise)."""

    _sqrt_name = "numpy.sqrt"

    def _print_Integer(self, expr):  # noqa: N802
        return float_literal(int(expr))

    def _print_Piecewise(self, expr):  # noqa: N802 - elementwise; SymPy's numpy.select needs bool lists
        return _pieces(self, expr, lambda c, a, b: f"numpy.where({c}, {a}, {b})")
