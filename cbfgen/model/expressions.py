"""Names and expressions, whatever the spelling: identifiers valid in C99 and Python, numbers
in one canonical form, and only smooth functions in ψ and in user models.

The DSL (:mod:`cbfgen.authoring.dsl`) validates everything a user declares with these, so that both the
SymPy and the CasADi spelling of an objective reach the derivation as the same SymPy expression.
"""
from __future__ import annotations

import builtins
import functools
import keyword
import math
import re
from collections.abc import Mapping
from typing import Any

import sympy

from cbfgen.errors import ObjectiveError, SourceLocation
from cbfgen.model.symbols import real_symbol

__all__ = ["check_identifier", "unique_ignoring_case", "sympy_number", "canonical_numbers", "check_smooth",
           "non_smooth_hint", "unsupported_hint", "finite_number", "check_values", "SMOOTH_FUNCTIONS",
           "OnDemandSymbols", "RESERVED_NAMES", "RESERVED_UPPER",  # noqa: F822 - from the module __getattr__ below
           "RESERVED_OBJECTIVE_NAMES"]

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")

# -- names the generated code uses ---------------------------------------------------------------
# A parameter appears bare in the generated code: as a ``const double`` local of every C function
# and a local of every Python function. It must not be a name those functions already use, nor
# one the C compiler or Python treats specially. The list is *derived*, not kept by hand:
#   * the identifiers of the templates that emit code (templates/c, templates/python), collected
#     from their literal text when the first bare name is checked (not at import), i.e. what the
#     templates really write: the names in the generated functions' bodies (locals such as
#     theta_default, count, status) and the generated Python's module globals (NX, math, numpy:
#     the printers write math.exp, numpy.exp).
#     Lexing the templates is cheap and needs no objective, where a render of a reference
#     objective would need the DSL that calls this module; tests/authoring/test_reserved_names.py renders
#     one and checks that every identifier in it is either the user's or in this list;
#   * the arguments codegen passes into the templates as signatures (render.py's ABI strings);
#   * C99 keywords, every name <math.h>, <float.h> and <stddef.h> declare (the headers the
#     generated C includes), and what cbfgen's printers (codegen/printers.py) can write or rename:
#     their known functions and constants and their reserved words;
#   * Python keywords and builtins.
_C99_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary".split()
)
# <math.h> (C99 7.12): every function also has an f and an l variant.
_LIBM_FUNCTIONS = (
    "acos asin atan atan2 cos sin tan acosh asinh atanh cosh sinh tanh exp exp2 expm1 frexp ilogb "
    "ldexp log log10 log1p log2 logb modf scalbn scalbln cbrt fabs hypot pow sqrt erf erfc lgamma "
    "tgamma ceil floor nearbyint rint lrint llrint round lround llround trunc fmod remainder "
    "remquo copysign nan nextafter nexttoward fdim fmax fmin fma").split()
_LIBM_MACROS = (
    "float_t double_t HUGE_VAL HUGE_VALF HUGE_VALL INFINITY NAN FP_INFINITE FP_NAN FP_NORMAL "
    "FP_SUBNORMAL FP_ZERO FP_FAST_FMA FP_FAST_FMAF FP_FAST_FMAL FP_ILOGB0 FP_ILOGBNAN MATH_ERRNO "
    "MATH_ERREXCEPT math_errhandling fpclassify isfinite isinf isnan isnormal signbit isgreater "
    "isgreaterequal isless islessequal islessgreater isunordered").split()
_FLOAT_H = ["FLT_ROUNDS", "FLT_EVAL_METHOD", "FLT_RADIX", "DECIMAL_DIG"] + [
    f"{t}_{m}" for t in ("FLT", "DBL", "LDBL") for m in (
        "MANT_DIG DIG MIN_EXP MIN_10_EXP MAX_EXP MAX_10_EXP MAX EPSILON MIN TRUE_MIN").split()]
_STDDEF_H = ["NULL", "offsetof", "ptrdiff_t", "size_t", "wchar_t"]
#: The C standard headers (C99 7.1.2): an objective named like one would write ``<name>.h``,
#: which shadows the system header once its folder is an include directory (CMakeLists.txt).
_C_HEADERS = frozenset(
    "assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal "
    "stdarg stdbool stddef stdint stdio stdlib string tgmath time wchar wctype".split())
#: The arguments of the generated functions, which codegen writes into the templates' signatures
#: (``const double *x, const double *theta, double *A, double *b``, the psi and f outputs and the
#: cost terms' cost_c and cost_d).
_ABI_ARGUMENTS = frozenset({"x", "theta", "A", "b", "psi", "f", "cost_c", "cost_d"})


def _printer_names() -> set[str]:
    """What cbfgen's printers can write besides the user's names: the functions and constants
    SymPy's C99 printer knows (M_PI, hypot, …), and the reserved words every printer renames
    (SymPy's C printer writes a symbol ``entry`` as ``entry_``, which the C then lacks)."""
    # The SymPy classes that codegen/printers.py extends (importing that package here would be
    # circular: codegen imports the derivation, which imports this module); they change neither
    # table, which tests/authoring/test_reserved_names.py checks on cbfgen's own printers.
    from sympy.printing.c import C99CodePrinter as CPrinter
    from sympy.printing.numpy import NumPyPrinter as PythonBatchPrinter
    from sympy.printing.pycode import PythonCodePrinter as PythonScalarPrinter

    c = CPrinter()
    names = set(c.math_macros.values()) | set(c.reserved_words)
    for value in c.known_functions.values():
        names |= {value} if isinstance(value, str) else {v for _, v in value}
    for printer in (PythonScalarPrinter, PythonBatchPrinter):
        names |= set(printer.reserved_words)
    return {n for n in names if isinstance(n, str) and _IDENT.match(n)}


_C_NOISE = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'|^[ \t]*#[ \t]*include[^\n]*'
                      r'|^[ \t]*#[ \t]*[a-z]+', re.DOTALL | re.MULTILINE)
_PY_NOISE = re.compile(r'"""(?:.|\n)*?"""|\'\'\'(?:.|\n)*?\'\'\'|[rbf]*"(?:\\.|[^"\\\n])*"'
                       r'|[rbf]*\'(?:\\.|[^\'\\\n])*\'|#[^\n]*|(?<![\w.\x00])[A-Za-z_]\w*=(?!=)')
# An identifier standing alone: not an attribute or member (after . or ->), not glued to a
# template expression (\x00 marks where one was), which would make it a generated name's piece.
_NAME = re.compile(r"(?<![\w.\x00])(?<!->)([A-Za-z_]\w*)(?![\w\x00])")
# A module-level name of the generated Python: imported, defined or assigned at column 0.
_PY_GLOBAL = re.compile(r"^(?:import|def|class)[ \t]+(\w+)|^([A-Za-z_][\w, \t]*?)[ \t]*=(?!=)", re.MULTILINE)
# A piece written right after a template expression: ``{{ P }}_THETA_DEFAULTS``.
_SUFFIX = re.compile(r"\x00(_\w+)")


def _template_identifiers() -> tuple[frozenset[str], frozenset[str]]:
    """(names, suffixes) that the generated functions' bodies write, comments and strings left out.

    Each code template is lexed with Jinja2, and the literal text (``data``) inside its
    ``{% for fn in functions %}`` loop, which writes the functions whose locals the parameters
    become, is joined with a marker where an expression (``{{ ... }}``) writes generated text.
    Names outside that loop (the QP solver's locals, say) live in other functions and cannot
    collide with a parameter. Suffixes are the pieces glued to an expression, such as
    ``_THETA_DEFAULTS`` in ``{{ P }}_THETA_DEFAULTS``, from the whole template (the header's
    macros are file-wide).
    """
    from importlib import resources

    import jinja2

    root = resources.files("cbfgen.templates")
    env = jinja2.Environment()
    names: set[str] = set()
    suffixes: set[str] = set()
    for folder, noise in (("c", _C_NOISE), ("python", _PY_NOISE)):
        for entry in sorted(root.joinpath(folder).iterdir(), key=lambda e: e.name):
            if not entry.name.endswith(".j2"):
                continue
            everything, inside, block, depth = [], [], None, 0  # depth: for-loops open in the functions loop
            for _, kind, value in env.lex(entry.read_text(encoding="utf-8")):
                if kind == "block_begin":
                    block = []
                    continue
                if block is not None:
                    if kind == "name":
                        block.append(value)
                    if kind != "block_end":
                        continue
                    words, block = block, None
                    if words[:1] == ["for"] and (depth or words[-1:] == ["functions"]):
                        depth += 1
                    elif words[:1] == ["endfor"] and depth:
                        depth -= 1
                    piece = " "
                else:
                    piece = value if kind == "data" else "\x00" if kind == "variable_begin" else ""
                everything.append(piece)
                if depth:
                    inside.append(piece)
            names |= set(_NAME.findall(noise.sub(" ", "".join(inside))))
            if folder == "python":  # module globals, which the printed bodies may also name
                for match in _PY_GLOBAL.finditer(noise.sub(" ", "".join(everything))):
                    names |= set(re.findall(r"[A-Za-z_]\w*", match.group(1) or match.group(2)))
            suffixes |= set(_SUFFIX.findall(noise.sub(" ", "".join(everything))))
    return frozenset(names), frozenset(suffixes)


#: A parameter's macro is ``<NAME>_THETA_<PARAM>`` in upper case (header.h.j2).
_PARAM_MACRO = "_THETA_"


@functools.cache
def _reserved() -> tuple[frozenset[str], frozenset[str]]:
    """(:data:`RESERVED_NAMES`, :data:`RESERVED_UPPER`), derived on first use, not at import:
    lexing the templates and making SymPy's printers is work that only checking a bare name
    (a parameter's) needs, and ``cbfgen --help`` or a folder to view need none."""
    template_names, template_suffixes = _template_identifiers()
    names = frozenset(
        template_names | _ABI_ARGUMENTS | _C99_KEYWORDS | set(_LIBM_MACROS) | set(_FLOAT_H)
        | set(_STDDEF_H) | {f + s for f in _LIBM_FUNCTIONS for s in ("", "f", "l")} | _printer_names()
        | set(keyword.kwlist) | set(dir(builtins))
    )
    upper = frozenset(s[len(_PARAM_MACRO):] for s in template_suffixes if s.startswith(_PARAM_MACRO))
    return names, upper


def __getattr__(name: str):
    # RESERVED_NAMES: every name a parameter may not have (its spelling is what appears in the
    # generated code). RESERVED_UPPER: the parameter macros ``<NAME>_THETA_<PARAM>`` the
    # templates already define (``_THETA_DEFAULTS``), in any case. Both from :func:`_reserved`.
    if name == "RESERVED_NAMES":
        return _reserved()[0]
    if name == "RESERVED_UPPER":
        return _reserved()[1]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: Objective names that would shadow a module or header the generated code imports or includes.
RESERVED_OBJECTIVE_NAMES = frozenset(_C_HEADERS | {"math", "numpy", "cmath"})


def check_identifier(name: Any, what: str, where: SourceLocation | None, bare: bool = False,
                     prefix: str | None = None) -> str:
    """A name that is a valid identifier in C99 and Python.

    ``bare`` names (parameters, which appear as they are in the generated code) must also not be
    one the generated code uses (:data:`RESERVED_NAMES`, and :data:`RESERVED_UPPER` in any case),
    nor start with ``prefix`` + ``_`` (the objective's name: every generated C function and macro
    starts with it). ``what == "scenario"`` names must not be in :data:`RESERVED_OBJECTIVE_NAMES`.
    """
    if not isinstance(name, str) or not _IDENT.match(name):
        raise ObjectiveError(
            f"{what} name {name!r} is not a valid C identifier: use letters, digits and _ "
            "(starting with a letter)",
            where,
        )
    if name in _C99_KEYWORDS or keyword.iskeyword(name):
        raise ObjectiveError(f"{what} name {name!r} is reserved (a C or Python keyword): choose another name", where)
    if bare and (name in _reserved()[0] or name.upper() in _reserved()[1]):
        raise ObjectiveError(f"{what} name {name!r} is used by the generated code (C or Python): "
                             "choose another name", where)
    if bare and prefix is not None and name.upper().startswith(prefix.upper() + "_"):
        raise ObjectiveError(f"{what} name {name!r} starts with the objective's name {prefix}_, like "
                             "the generated C functions and macros: choose another name", where)
    if what == "scenario" and name in RESERVED_OBJECTIVE_NAMES:
        raise ObjectiveError(f"{what} name {name!r} is reserved: the generated {name}.h or {name}.py "
                             "would shadow the system's: choose another name", where)
    return name


def sympy_number(value: float) -> sympy.Expr:
    """A float as SymPy: an integer-valued one as an Integer (as if the user had typed it into a
    SymPy expression), a non-finite one as ``nan`` or ``±oo`` (which :func:`check_smooth`
    refuses), any other as a Float."""
    if not math.isfinite(value):
        return sympy.nan if math.isnan(value) else (sympy.oo if value > 0 else -sympy.oo)
    if value == int(value) and abs(value) < 2**53:
        return sympy.Integer(int(value))
    return sympy.Float(value)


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


def check_values(owner: object, what: str, rules: Mapping[str, str], where: SourceLocation | None) -> None:
    """Check the named fields of ``owner``: each a finite number, and ``> 0`` or ``>= 0`` as
    ``rules`` says (``""``: any finite value), raising the user's one-line error at ``where``."""
    for name, rule in rules.items():
        value = finite_number(getattr(owner, name), f"{what} {name}", where)
        if (rule == ">" and not value > 0) or (rule == ">=" and not value >= 0):
            raise ObjectiveError(f"{what} {name} must be {rule} 0, got {value!r}", where)


class OnDemandSymbols(dict):
    """Symbol table for the CasADi bridge: every SX name maps to the same-named SymPy symbol;
    names are checked afterwards against what the scenario declared."""

    def __missing__(self, name: str) -> sympy.Symbol:
        return real_symbol(name)
