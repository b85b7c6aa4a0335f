"""CasADi SX expressions into SymPy, so both spellings of an objective meet in one algebra.

The SX graph is walked node by node (it is a DAG, so nodes are memoised by their element hash)
and each operation is rebuilt in SymPy. SymPy's canonical form then makes ``p_R1 - p_H2 - s_min``
identical whichever library spelled it. Integer-valued constants become SymPy integers, as they
would have been had the user typed them into a SymPy expression.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

import sympy

__all__ = ["is_casadi", "sx_to_sympy", "UnsupportedCasadiOp"]


class UnsupportedCasadiOp(ValueError):
    """An SX operation with no SymPy counterpart in this bridge."""


def is_casadi(value: Any) -> bool:
    """True for a CasADi SX (or DM) value, without importing CasADi when it is not in use."""
    return (getattr(type(value), "__module__", None) or "").startswith("casadi")


def _number(value: float) -> sympy.Expr:
    if value == int(value) and abs(value) < 2**53:
        return sympy.Integer(int(value))
    return sympy.Float(value)


def _op_table() -> dict[int, Callable[..., sympy.Expr]]:
    import casadi as ca

    return {
        ca.OP_ADD: lambda a, b: a + b,
        ca.OP_SUB: lambda a, b: a - b,
        ca.OP_MUL: lambda a, b: a * b,
        ca.OP_DIV: lambda a, b: a / b,
        ca.OP_NEG: lambda a: -a,
        ca.OP_TWICE: lambda a: 2 * a,
        ca.OP_SQ: lambda a: a**2,
        ca.OP_INV: lambda a: 1 / a,
        ca.OP_POW: lambda a, b: a**b,
        ca.OP_CONSTPOW: lambda a, b: a**b,
        ca.OP_SQRT: sympy.sqrt,
        ca.OP_EXP: sympy.exp,
        ca.OP_LOG: sympy.log,
        ca.OP_SIN: sympy.sin,
        ca.OP_COS: sympy.cos,
        ca.OP_TAN: sympy.tan,
        ca.OP_ATAN: sympy.atan,
        ca.OP_TANH: sympy.tanh,
        ca.OP_FABS: sympy.Abs,
        ca.OP_FMIN: sympy.Min,
        ca.OP_FMAX: sympy.Max,
        # A comparison spells ψ ≥ 0 as "lhs >= rhs" (CasADi stores it as rhs <= lhs).
        ca.OP_LE: lambda a, b: sympy.GreaterThan(b, a),
        ca.OP_LT: lambda a, b: sympy.GreaterThan(b, a),
    }


def sx_to_sympy(expr: Any, symbols: Mapping[str, sympy.Symbol]) -> sympy.Expr:
    """Convert a scalar CasADi SX expression to SymPy.

    Parameters
    ----------
    expr : casadi.SX
        A scalar (1×1) expression.
    symbols : mapping of str to sympy.Symbol
        The SymPy symbol for each SX symbol name; an SX symbol not in it is an error.

    Raises
    ------
    KeyError
        For an SX symbol whose name is not in ``symbols`` (the caller names it in its message).
    UnsupportedCasadiOp
        For an operation the bridge does not know.
    """
    import casadi as ca

    expr = ca.SX(expr)
    if expr.shape != (1, 1):
        raise UnsupportedCasadiOp(f"expected a scalar expression, got shape {expr.shape}")
    table = _op_table()
    memo: dict[int, sympy.Expr] = {}

    def convert(node: "ca.SX") -> sympy.Expr:
        key = node.element_hash()
        if key in memo:
            return memo[key]
        if node.is_symbolic():
            result = symbols[node.name()]
        elif node.is_constant():
            result = _number(float(node))
        else:
            op = node.op()
            if op not in table:
                raise UnsupportedCasadiOp(f"CasADi operation code {op} is not supported in ψ")
            result = table[op](*(convert(node.dep(i)) for i in range(node.n_dep())))
        memo[key] = result
        return result

    return convert(expr)
