"""CasADi SX expressions into SymPy, so both spellings of an objective meet in one algebra.

The SX graph is walked node by node (it is a DAG, so nodes are memoised by their element hash)
and each operation is rebuilt in SymPy. SymPy's canonical form then makes ``p_R1 - p_H2 - s_min``
identical whichever library spelled it. Integer-valued constants become SymPy integers, as they
would have been had the user typed them into a SymPy expression.

Every operation code CasADi defines (its ``OP_*`` constants) is in exactly one class:
:data:`SMOOTH` (rebuilt in SymPy), :data:`LEAVES` (constants and symbols), :data:`NON_SMOOTH`
(refused with the message SymPy's ``Abs`` gets) or :data:`UNSUPPORTED` (refused like a SymPy
function cbfgen cannot print). A code in none of them, from a newer CasADi, is refused as
unsupported, and ``tests/authoring/test_casadi_nonsmooth.py`` fails until it is classified.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

import sympy

from cbfgen.model.expressions import non_smooth_hint, sympy_number, unsupported_hint

__all__ = ["is_casadi", "sx_to_sympy", "UnsupportedCasadiOp", "NonSmoothCasadiOp", "op_names",
           "SMOOTH", "LEAVES", "NON_SMOOTH", "UNSUPPORTED"]


class UnsupportedCasadiOp(ValueError):
    """An SX operation with no SymPy counterpart in this bridge."""


class NonSmoothCasadiOp(UnsupportedCasadiOp):
    """An SX operation that is not differentiable everywhere (or not continuous)."""


def is_casadi(value: Any) -> bool:
    """True for a CasADi SX (or DM) value, without importing CasADi when it is not in use."""
    return (getattr(type(value), "__module__", None) or "").startswith("casadi")


#: Operations rebuilt in SymPy: arithmetic, powers and the functions of
#: :data:`cbfgen.model.expressions.SMOOTH_FUNCTIONS`, nothing the SymPy spelling would refuse.
SMOOTH: dict[str, Callable[..., sympy.Expr]] = {
    "OP_ADD": lambda a, b: a + b,
    "OP_SUB": lambda a, b: a - b,
    "OP_MUL": lambda a, b: a * b,
    "OP_DIV": lambda a, b: a / b,
    "OP_NEG": lambda a: -a,
    "OP_TWICE": lambda a: 2 * a,
    "OP_SQ": lambda a: a**2,
    "OP_INV": lambda a: 1 / a,
    "OP_POW": lambda a, b: a**b,
    "OP_CONSTPOW": lambda a, b: a**b,
    "OP_SQRT": sympy.sqrt,
    "OP_EXP": sympy.exp,
    "OP_LOG": sympy.log,
    "OP_SIN": sympy.sin,
    "OP_COS": sympy.cos,
    "OP_TAN": sympy.tan,
    "OP_ATAN": sympy.atan,
    "OP_TANH": sympy.tanh,
}

#: Nodes that are not operations: a constant, a symbol (OP_PARAMETER) and function inputs.
LEAVES = frozenset({"OP_CONST", "OP_PARAMETER", "OP_INPUT"})

#: Non-smooth or discontinuous operations, by the name a CasADi user wrote. A comparison is
#: allowed only as the whole ψ (``lhs >= rhs``, see :func:`sx_to_sympy`), never inside it.
NON_SMOOTH: dict[str, str] = {
    "OP_FABS": "fabs", "OP_FMIN": "fmin", "OP_FMAX": "fmax", "OP_SIGN": "sign",
    "OP_COPYSIGN": "copysign", "OP_FLOOR": "floor", "OP_CEIL": "ceil", "OP_FMOD": "fmod",
    "OP_REMAINDER": "remainder", "OP_IF_ELSE_ZERO": "if_else", "OP_ATAN2": "atan2",
    "OP_LT": "a comparison (<, >)", "OP_LE": "a comparison (<=, >=)", "OP_EQ": "a comparison (==)",
    "OP_NE": "a comparison (!=)", "OP_NOT": "logic_not", "OP_AND": "logic_and",
    "OP_OR": "logic_or",
    # matrix reductions: non-smooth (SX expands them to fabs/fmax, but name them if met)
    "OP_NORM1": "norm_1", "OP_NORMINF": "norm_inf", "OP_MMIN": "mmin", "OP_MMAX": "mmax",
}

#: Everything else CasADi defines: smooth functions cbfgen does not print (the SymPy spelling
#: refuses them too), and matrix, call and bookkeeping operations that a scalar ψ cannot hold.
UNSUPPORTED: dict[str, str] = {
    **{f"OP_{n.upper()}": n for n in (
        "asin", "acos", "sinh", "cosh", "asinh", "acosh", "atanh", "erf", "erfinv", "log1p",
        "expm1", "hypot", "logsumexp", "norm2", "normf")},
    **{f"OP_{n}": n.lower() for n in (
        "ASSIGN", "OUTPUT", "CALL", "FIND", "LOW", "MAP", "MTIMES", "SOLVE", "TRANSPOSE",
        "DETERMINANT", "INVERSE", "DOT", "BILIN", "RANK1", "HORZCAT", "VERTCAT", "DIAGCAT",
        "HORZSPLIT", "VERTSPLIT", "DIAGSPLIT", "RESHAPE", "SUBREF", "SUBASSIGN", "GETNONZEROS",
        "GETNONZEROS_PARAM", "ADDNONZEROS", "ADDNONZEROS_PARAM", "SETNONZEROS",
        "SETNONZEROS_PARAM", "PROJECT", "ASSERTION", "MONITOR", "HORZREPMAT", "HORZREPSUM",
        "PRINTME", "LIFT", "EINSTEIN", "BSPLINE", "CONVEXIFY", "SPARSITY_CAST", "DUMP", "KRON",
        "KRON_CONTRACT")},
}


def op_names() -> dict[int, str]:
    """Every operation code of the installed CasADi, by its ``OP_*`` name."""
    import casadi as ca

    return {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_") and isinstance(getattr(ca, n), int)}


def _op_table() -> dict[int, Callable[..., sympy.Expr]]:
    import casadi as ca

    return {getattr(ca, name): rebuild for name, rebuild in SMOOTH.items() if hasattr(ca, name)}


def _refuse(name: str | None, code: int) -> UnsupportedCasadiOp:
    """The error for an operation outside :data:`SMOOTH`, worded as for the SymPy spelling."""
    if name in NON_SMOOTH:
        return NonSmoothCasadiOp(non_smooth_hint(NON_SMOOTH[name]))
    if name in UNSUPPORTED:
        return UnsupportedCasadiOp(unsupported_hint(UNSUPPORTED[name]))
    label = name[3:].lower() if name else f"CasADi operation code {code}"
    return UnsupportedCasadiOp(unsupported_hint(label))


def sx_to_sympy(expr: Any, symbols: Mapping[str, sympy.Symbol]) -> sympy.Expr | sympy.core.relational.Relational:
    """Convert a scalar CasADi SX expression to SymPy.

    Parameters
    ----------
    expr : casadi.SX
        A scalar (1×1) expression.
    symbols : mapping of str to sympy.Symbol
        The SymPy symbol for each SX symbol name; an SX symbol not in it is an error.

    Returns
    -------
    sympy.Expr or sympy.core.relational.Relational
        The expression; a comparison only when it is the whole of ``expr`` (``lhs >= rhs``
        spells ψ = lhs - rhs ≥ 0, and the caller decides what ``==`` and ``!=`` mean there).

    Raises
    ------
    KeyError
        For an SX symbol whose name is not in ``symbols`` (the caller names it in its message).
    NonSmoothCasadiOp
        For a non-smooth or discontinuous operation (:data:`NON_SMOOTH`), including a
        comparison inside the expression; the message is the one SymPy's ``Abs`` gets.
    UnsupportedCasadiOp
        For any other operation outside :data:`SMOOTH`.
    """
    import casadi as ca

    expr = ca.SX(expr)
    if expr.shape != (1, 1):
        raise UnsupportedCasadiOp(f"expected a scalar expression, got shape {expr.shape}")
    table = _op_table()
    names = op_names()
    memo: dict[int, sympy.Expr] = {}

    def convert(node: "ca.SX") -> sympy.Expr:
        key = node.element_hash()
        if key in memo:
            return memo[key]
        if node.is_symbolic():
            result = symbols[node.name()]
        elif node.is_constant():
            result = sympy_number(float(node))
        else:
            op = node.op()
            if op not in table:
                raise _refuse(names.get(op), op)
            result = table[op](*(convert(node.dep(i)) for i in range(node.n_dep())))
        memo[key] = result
        return result

    if not (expr.is_symbolic() or expr.is_constant()):
        # A comparison as the whole ψ: CasADi stores lhs >= rhs as rhs <= lhs.
        root = names.get(expr.op())
        if root in ("OP_LE", "OP_LT"):
            return sympy.GreaterThan(convert(expr.dep(1)), convert(expr.dep(0)))
        if root in ("OP_EQ", "OP_NE"):
            relation = sympy.Eq if root == "OP_EQ" else sympy.Ne
            return relation(convert(expr.dep(0)), convert(expr.dep(1)), evaluate=False)
    return convert(expr)
