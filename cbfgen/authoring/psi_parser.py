"""ψ strings as data: a whitelist parser that builds the SymPy expression itself and runs nothing.

An objective *file* is Python and runs as such, but a ψ given as a string
(``sc.require("gap", "p_R1 - p_H1 - 10")``) may come from a config file, a sweep's JSON or a web
form, so it must never be evaluated: ``sympy.parse_expr`` would ``eval`` it. Here the string is
parsed with :mod:`ast` (``mode="eval"``) and only these nodes are turned into SymPy:

- names of the scenario (the caller's symbol table); any other name goes to the caller's
  ``unknown`` hook, which refuses it with the scenario's hints;
- numbers (``int`` and ``float`` literals; not ``True``, ``None``, complex or strings);
- unary ``+`` and ``-``, binary ``+ - * / **`` and parentheses;
- calls, with one positional argument, of the functions in :data:`FUNCTIONS` (``sqrt`` and
  :data:`cbfgen.model.expressions.SMOOTH_FUNCTIONS`);
- one comparison ``<=``, ``>=``, ``<`` or ``>`` as the whole string, which spells ψ ≥ 0 as in the
  SymPy and CasADi spellings.

Everything else (attribute access, subscripts, lambdas, comprehensions, keyword arguments,
names starting with ``_``, strings, calls of anything else) is refused with
:class:`PsiStringError`, whose message names what was refused.
"""
from __future__ import annotations

import ast
import math
from typing import Callable, Mapping

import sympy

from cbfgen.model.expressions import SMOOTH_FUNCTIONS

__all__ = ["parse_psi", "PsiStringError", "FUNCTIONS", "MAX_LENGTH"]

#: The functions a ψ string may call: the same as the SymPy spelling may use.
FUNCTIONS: dict[str, Callable[[sympy.Expr], sympy.Expr]] = {
    "sqrt": sympy.sqrt, **{f.__name__: f for f in SMOOTH_FUNCTIONS}}

#: Longest ψ string accepted (characters): a bound on the work a string from outside can cause.
MAX_LENGTH = 10_000
# number ** integer is evaluated exactly by SymPy: refuse results with more digits than this.
_MAX_DIGITS = 10_000

_ALLOWED = ("the scenario's names, numbers, + - * / ** and parentheses, and "
            + ", ".join(f"{name}()" for name in FUNCTIONS))

_BINARY = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
           ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b}
_OPERATORS = {ast.Mod: "%", ast.FloorDiv: "//", ast.MatMult: "@", ast.LShift: "<<",
              ast.RShift: ">>", ast.BitOr: "|", ast.BitXor: "^ (write powers as **)",
              ast.BitAnd: "&", ast.Not: "not", ast.Invert: "~", ast.And: "and", ast.Or: "or",
              ast.Eq: "==", ast.NotEq: "!=", ast.Is: "is", ast.IsNot: "is not", ast.In: "in",
              ast.NotIn: "not in", ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}
_COMPARISONS = {ast.GtE: sympy.GreaterThan, ast.Gt: sympy.StrictGreaterThan,
                ast.LtE: sympy.LessThan, ast.Lt: sympy.StrictLessThan}
_KINDS = {ast.Attribute: "attribute access", ast.Subscript: "a subscript", ast.Lambda: "a lambda",
          ast.ListComp: "a comprehension", ast.SetComp: "a comprehension",
          ast.DictComp: "a comprehension", ast.GeneratorExp: "a comprehension",
          ast.IfExp: "a conditional expression", ast.Dict: "a dict", ast.Set: "a set",
          ast.List: "a list", ast.Tuple: "a tuple", ast.JoinedStr: "an f-string",
          ast.NamedExpr: "an assignment expression (:=)", ast.Starred: "a starred argument",
          ast.Await: "await", ast.Yield: "yield", ast.YieldFrom: "yield"}


class PsiStringError(ValueError):
    """A ψ string that is not in the whitelist; the message names what was refused."""


def _refused(what: str) -> PsiStringError:
    return PsiStringError(f"{what} is not allowed in a psi string (allowed: {_ALLOWED})")


def _unknown_name(name: str) -> sympy.Symbol:
    raise PsiStringError(f"unknown name {name!r} in a psi string")


def parse_psi(text: str, symbols: Mapping[str, sympy.Symbol],
              unknown: Callable[[str], sympy.Expr] = _unknown_name):
    """Parse a ψ string into SymPy without running any of it.

    Parameters
    ----------
    text : str
        The ψ, e.g. ``"p_R1 - p_H1 - 10"`` or ``"v_max >= v_H1"``.
    symbols : mapping of str to sympy.Symbol
        The names the string may use (the scenario's states and parameters).
    unknown : callable, optional
        Called with a name that is neither in ``symbols`` nor in :data:`FUNCTIONS` (and does
        not start with ``_``); it returns the name's expression or raises. By default such a
        name is refused with :class:`PsiStringError`.

    Returns
    -------
    sympy.Expr or sympy.core.relational.Relational
        The expression, or a comparison if the whole string is one.

    Raises
    ------
    PsiStringError
        For anything outside the whitelist, or text that is not a Python expression.
    """
    if len(text) > MAX_LENGTH:
        raise PsiStringError(f"the psi string is {len(text)} characters long (at most {MAX_LENGTH})")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise PsiStringError(f"cannot parse the psi string {_short(text)} ({exc.msg})") from None
    except (ValueError, RecursionError, MemoryError) as exc:  # null bytes; absurd nesting
        raise PsiStringError(f"cannot parse the psi string {_short(text)} ({type(exc).__name__})") from None
    builder = _Builder(symbols, unknown)
    try:
        body = tree.body
        if isinstance(body, ast.Compare) and len(body.ops) == 1 and type(body.ops[0]) in _COMPARISONS:
            relation = _COMPARISONS[type(body.ops[0])]
            return relation(builder.build(body.left), builder.build(body.comparators[0]))
        return builder.build(body)
    except RecursionError:
        raise PsiStringError(f"the psi string {_short(text)} is nested too deeply") from None


def _short(text: str) -> str:
    return repr(text if len(text) <= 80 else text[:77] + "...")


class _Builder:
    """The SymPy expression of a whitelisted AST, node by node."""

    def __init__(self, symbols: Mapping[str, sympy.Symbol], unknown: Callable[[str], sympy.Expr]):
        self.symbols = symbols
        self.unknown = unknown

    def build(self, node: ast.AST) -> sympy.Expr:
        if isinstance(node, ast.Constant):
            return self._number(node.value)
        if isinstance(node, ast.Name):
            return self._name(node.id)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            operand = self.build(node.operand)
            return operand if isinstance(node.op, ast.UAdd) else -operand
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return _BINARY[type(node.op)](self.build(node.left), self.build(node.right))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            return self._power(self.build(node.left), self.build(node.right))
        if isinstance(node, ast.Call):
            return self._call(node)
        if isinstance(node, (ast.BinOp, ast.UnaryOp, ast.BoolOp)):
            return self._raise_operator(node.op)
        if isinstance(node, ast.Compare):
            raise _refused(f"the comparison {_OPERATORS.get(type(node.ops[0]), '?')} here (only one "
                           "<= or >= comparison, as the whole psi, can express psi >= 0)")
        kind = _KINDS.get(type(node), f"a {type(node).__name__} expression")
        if isinstance(node, ast.Attribute):
            kind = f"attribute access (.{node.attr})"
        raise _refused(kind)

    @staticmethod
    def _raise_operator(op: ast.AST):
        raise _refused(f"the operator {_OPERATORS.get(type(op), type(op).__name__)}")

    @staticmethod
    def _number(value) -> sympy.Expr:
        if isinstance(value, bool) or value is None or value is Ellipsis:
            raise _refused(f"the constant {value!r}")
        if isinstance(value, int):
            return sympy.Integer(value)
        if isinstance(value, float):
            return sympy.Float(value) if math.isfinite(value) else sympy.oo  # 1e999
        if isinstance(value, complex):
            raise _refused(f"the complex number {value!r}")
        raise _refused("a string" if isinstance(value, (str, bytes)) else f"the constant {value!r}")

    def _name(self, name: str) -> sympy.Expr:
        if name.startswith("_"):
            raise _refused(f"the name {name!r}")
        if name in self.symbols:
            return self.symbols[name]
        if name in FUNCTIONS:
            raise _refused(f"the function {name} without a call (write {name}(...))")
        return self.unknown(name)

    def _call(self, node: ast.Call) -> sympy.Expr:
        if not isinstance(node.func, ast.Name):
            self.build(node.func)  # refuses the attribute, subscript, ... being called
            raise _refused("a call of an expression")
        name = node.func.id
        if name.startswith("_"):
            raise _refused(f"the name {name!r}")
        if name not in FUNCTIONS:
            raise _refused(f"a call of {name!r}")
        if node.keywords:
            raise _refused(f"the keyword argument {node.keywords[0].arg or '**'}= of {name}()")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise _refused(f"a starred argument of {name}()")
        if len(node.args) != 1:
            raise PsiStringError(f"{name}() takes one argument in a psi string, got {len(node.args)}")
        return FUNCTIONS[name](self.build(node.args[0]))

    @staticmethod
    def _power(base: sympy.Expr, exponent: sympy.Expr) -> sympy.Expr:
        # SymPy evaluates rational ** integer exactly: "9**9**9" would never finish.
        if isinstance(base, sympy.Rational) and isinstance(exponent, sympy.Integer) and base != 0:
            size = max(abs(base.p), abs(base.q))
            if size > 1 and abs(int(exponent)) * math.log10(size) > _MAX_DIGITS:
                raise PsiStringError(f"the power {base}**{exponent} in a psi string is too large a number")
        return base**exponent
