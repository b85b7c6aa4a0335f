"""Expression printers for the C and Python backends.

Both print floats as the shortest string that round-trips (``repr``), so C and Python read
identical constants, and small integer powers as products, which is what makes the generated
C fast (``pow(x, 4)`` is a library call at -O2 without -ffast-math).

A :class:`sympy.Piecewise` (the two pieces of a model with a kink, such as IDM's standard
form) is printed as a choice evaluated at the current state, on one line: ``c ? a : b`` in C,
``a if c else b`` in scalar Python and ``numpy.where(c, a, b)`` on arrays. Its last piece must
hold otherwise (condition True).

**Single precision.** ``CPrinter(precision="single")`` prints the same expressions for C
``float``, through SymPy's own mechanism: its ``type_aliases`` map the real type to
``float32``, so every libm call gets its float name from C99CodePrinter (``sqrtf``, ``expf``,
``fabsf``, ``powf``, …) and every literal the ``f`` suffix of ``type_literal_suffixes``. A
literal is the shortest string that reads back as the constant rounded to float (so C's
``0.1f`` and numpy's ``float32(0.1)`` are one number). The Python printers of a single build
(``precision="single"``) evaluate with numpy's float32 scalars and arrays (``numpy.sqrt``,
never ``math.sqrt``, which would return a double), so the Python module computes in the
precision of the C.
"""
from __future__ import annotations

import numpy
import sympy
from sympy.codegen.ast import float32, real
from sympy.printing.c import C99CodePrinter
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.precedence import precedence
from sympy.printing.pycode import PythonCodePrinter

__all__ = ["CPrinter", "PythonScalarPrinter", "PythonBatchPrinter", "PythonSingleScalarPrinter", "python_printers",
           "float_literal", "c_literal", "MAX_UNROLLED_POWER"]

#: Integer powers up to this are written as products.
MAX_UNROLLED_POWER = 8


def float_literal(value: float, precision: str = "double") -> str:
    """Shortest round-tripping literal that C and Python both read as a double; with
    ``precision="single"``, the shortest that reads back as the value rounded to float32 (no
    suffix: :func:`c_literal` adds C's)."""
    if precision == "single":
        with numpy.errstate(over="ignore"):
            text = str(numpy.float32(float(value)))
    else:
        text = repr(float(value))
    if "inf" in text or "nan" in text:
        raise ValueError(f"non-finite constant {value!r} in generated {precision}-precision code")
    return text if any(ch in text for ch in ".e") else text + ".0"


def c_literal(value: float, precision: str = "double") -> str:
    """A C literal of type <NAME>_REAL: :func:`float_literal`, ``f``-suffixed in single precision."""
    return float_literal(value, precision) + ("f" if precision == "single" else "")


class _PowerMixin:
    """Integer powers as products, square roots as sqrt; shared by every backend."""

    _sqrt_name = "sqrt"
    precision = "double"

    def _literal(self, value: float) -> str:
        return float_literal(value, self.precision)

    def _sqrt(self) -> str:
        return self._sqrt_name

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
            return body if n > 0 else f"({self._literal(1.0)}/{body})"
        if exp == sympy.Rational(1, 2):
            return f"{self._sqrt()}({self._print(base)})"
        if exp == -sympy.Rational(1, 2):
            return f"({self._literal(1.0)}/{self._sqrt()}({self._print(base)}))"
        return super()._print_Pow(expr, **kwargs)

    def _print_Float(self, expr):  # noqa: N802
        return self._literal(float(expr))

    def _print_Rational(self, expr):  # noqa: N802
        # p/q in double arithmetic is correctly rounded, as is the literal of its repr.
        return self._literal(expr.p / expr.q)

    def _print_NumberSymbol(self, expr):  # noqa: N802
        # π, e and the other named constants as literals: C99's <math.h> has no M_PI or M_E
        # (they are POSIX), and a literal reads the same in C and Python.
        return self._literal(float(expr))

    def _print_Integer(self, expr):  # noqa: N802 - reals everywhere avoids int division
        return self._literal(int(expr))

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
    """C99 for the generated ``.c``: <NAME>_REAL only (``double``, or ``float`` with
    ``precision="single"``: SymPy's float32 type alias, f-suffixed literals and libm's float
    functions), libm functions."""

    def __init__(self, precision: str = "double", settings=None):
        settings = dict(settings or {})
        if precision == "single":
            settings.setdefault("type_aliases", {real: float32})
            settings.setdefault("type_literal_suffixes", {float32: "f"})  # SymPy's default is "F"
        elif precision != "double":
            raise ValueError(f"precision must be 'double' or 'single', got {precision!r}")
        self.precision = precision
        super().__init__(settings)

    def _literal(self, value: float) -> str:
        return float_literal(value, self.precision) + self._get_literal_suffix(real)

    def _sqrt(self) -> str:
        return self._sqrt_name + self._get_func_suffix(real)  # sqrt or sqrtf

    def _print_Piecewise(self, expr):  # noqa: N802 - one line, where SymPy's spans several
        return _pieces(self, expr, lambda c, a, b: f"(({c}) ? ({a}) : ({b}))")


class PythonScalarPrinter(_PowerMixin, PythonCodePrinter):
    """Python on floats (the ``math`` module)."""

    _sqrt_name = "math.sqrt"

    def _print_Piecewise(self, expr):  # noqa: N802
        return _pieces(self, expr, lambda c, a, b: f"(({a}) if ({c}) else ({b}))")


class PythonBatchPrinter(_PowerMixin, NumPyPrinter):
    """Python on numpy arrays of states (``numpy`` module, elementwise)."""

    _sqrt_name = "numpy.sqrt"

    def __init__(self, precision: str = "double", settings=None):
        self.precision = precision
        super().__init__(settings)

    def _print_Piecewise(self, expr):  # noqa: N802 - elementwise; SymPy's numpy.select needs bool lists
        return _pieces(self, expr, lambda c, a, b: f"numpy.where({c}, {a}, {b})")


class PythonSingleScalarPrinter(_PowerMixin, NumPyPrinter):
    """Python on numpy float32 scalars (one state of a single-precision build): numpy's
    functions, which keep float32 (``math.sqrt`` would return a double), and literals that NumPy
    rounds to float32 where they meet one (NEP 50)."""

    _sqrt_name = "numpy.sqrt"
    precision = "single"

    def _print_Piecewise(self, expr):  # noqa: N802
        return _pieces(self, expr, lambda c, a, b: f"(({a}) if ({c}) else ({b}))")


def python_printers(precision: str = "double"):
    """(scalar, batch) printers of the Python module of a build of ``precision``."""
    if precision == "single":
        return PythonSingleScalarPrinter(), PythonBatchPrinter("single")
    return PythonScalarPrinter(), PythonBatchPrinter()
