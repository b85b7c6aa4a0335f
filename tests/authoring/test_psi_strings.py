"""ψ strings are data: parsed by a whitelist, never run (cbfgen/authoring/psi_parser.py).

The exploit of issue 11 and variants that would leave a file behind are refused through the
command line, and the file is not there. A table of refused strings gets one line naming the
``require`` call's file:line and what was refused; a table of accepted strings gives exactly the
expression that the same ψ written with the handles (the SymPy spelling) gives, and the same
expression SymPy's own parser gave before this parser replaced it.
"""
from __future__ import annotations

import inspect
import os
import time

import pytest
import sympy

from cbfgen import Scenario
from cbfgen.authoring.psi_parser import FUNCTIONS, MAX_LENGTH, PsiStringError, parse_psi
from cbfgen.errors import ObjectiveError
from cbfgen.model import real_symbol

from support.cli_process import run_cbfgen

EXPLOIT = "p_R1 - p_H1 - 10 + 0*len(__import__('os').listdir('/'))"  # issue 11, item 3


# -- through the command line ----------------------------------------------------------------
FILE = """\
from cbfgen import IDM, Scenario
sc = Scenario("strings", lanes=1)
R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
d_min = sc.param("d_min", 10.0)
sc.require("gap", {psi!r}, poles=[1.0, 2.0, 3.0])
"""
REQUIRE_LINE = 6

#: Strings that would each create the file PWNED in the working directory if they were run.
SIDE_EFFECTS = [
    "p_R1 - p_H1 - 10 + 0*len(__import__('os').listdir('/')) + 0*len(open('PWNED', 'w').name)",
    "p_R1 - p_H1 - 10 + 0*__import__('os').system('touch PWNED')",
    "p_R1 - p_H1 - 10 + 0*len(open('PWNED', 'w').name)",
    "p_R1 - p_H1 - 10 + 0*(lambda: open('PWNED', 'w'))().closed",
    "p_R1 - p_H1 - 10 + 0*len([open('PWNED', 'w') for _ in (1,)])",
    "p_R1 - p_H1 - 10 + 0*sqrt.__globals__['__builtins__'].open('PWNED', 'w').closed",
    "p_R1 - p_H1 - 10 + 0*exec(\"open('PWNED', 'w')\")",
]


def _cli(folder, psi):
    folder.mkdir()
    (folder / "f.py").write_text(FILE.format(psi=psi))
    return run_cbfgen(["compile", "f.py", "-o", "out"], cwd=folder, env=dict(os.environ), timeout=180)


def test_the_reported_exploit_is_refused_by_the_cli(tmp_path):
    proc = _cli(tmp_path / "exploit", EXPLOIT)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"f.py:{REQUIRE_LINE}: constraint 'gap': a call of 'len' is not allowed")
    assert not (tmp_path / "exploit" / "out").exists()


@pytest.mark.parametrize("psi", SIDE_EFFECTS[:2])
def test_side_effect_strings_do_not_run_through_the_cli(tmp_path, psi):
    proc = _cli(tmp_path / "case", psi)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and proc.stderr.startswith(f"f.py:{REQUIRE_LINE}: ")
    assert not (tmp_path / "case" / "PWNED").exists(), "the string was run"
    assert not (tmp_path / "case" / "out").exists()


@pytest.mark.parametrize("psi", SIDE_EFFECTS)
def test_side_effect_strings_do_not_run(tmp_path, monkeypatch, psi):
    monkeypatch.chdir(tmp_path)  # where PWNED would appear
    with pytest.raises(ObjectiveError) as info:
        _build(psi)
    assert not (tmp_path / "PWNED").exists(), "the string was run"
    assert str(info.value).startswith(f"{__file__}:{_REQUIRE_LINE}: constraint 'gap': ")


# -- in process: refused and accepted tables -------------------------------------------------
def _build(psi):
    sc = Scenario("strings", lanes=1)
    R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
    H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
    sc.param("d_min", 10.0)
    sc.require("gap", psi, poles=[1.0, 2.0, 3.0])
    return sc.build().constraints[0].psi, (R1, H1)


_REQUIRE_LINE = next(i for i, text in enumerate(inspect.getsourcelines(_build)[0]) if "require" in text) \
    + _build.__code__.co_firstlineno

#: (string, words the one-line message must contain): what was refused is named.
REFUSED = [
    ("p_R1.real - p_H1", "attribute access (.real)"),
    ("p_R1 - p_H1 - (1, 2)[0]", "a subscript"),
    ("p_R1 - p_H1 - (lambda: 10)()", "a lambda"),
    ("p_R1 - p_H1 - sum([1 for i in range(3)])", "a call of 'sum'"),
    ("p_R1 - p_H1 - [i for i in (1, 2)][0]", "a subscript"),
    ("p_R1 - p_H1 - sqrt(x=4)", "keyword argument x="),
    ("p_R1 - p_H1 - sqrt(*[4])", "starred argument"),
    ("p_R1 - p_H1 - __name__", "the name '__name__'"),
    ("p_R1 - p_H1 - _x", "the name '_x'"),
    ("p_R1 - p_H1 - len('abc')", "a call of 'len'"),
    ("p_R1 - p_H1 - 'ten'", "a string"),
    ("p_R1 - p_H1 - b'x'", "a string"),
    ("p_R1 - p_H1 - f'{d_min}'", "an f-string"),
    ("p_R1 - p_H1 - True", "the constant True"),
    ("p_R1 - p_H1 - None", "the constant None"),
    ("p_R1 - p_H1 - 1j", "complex number"),
    ("p_R1 - p_H1 - Abs(d_min)", "a call of 'Abs'"),
    ("p_R1 - p_H1 - sympify('10')", "a call of 'sympify'"),
    ("p_R1 - p_H1 - eval('10')", "a call of 'eval'"),
    ("p_R1 - p_H1 - (d_min + 1)(2)", "a call of an expression"),
    ("p_R1 - p_H1 - d_min(2)", "a call of 'd_min'"),
    ("p_R1 - p_H1 - sqrt([i for i in (1, 2)])", "a comprehension"),
    ("p_R1 - p_H1 - sqrt((i for i in (1, 2)))", "a comprehension"),
    ("p_R1 - p_H1 - sqrt", "the function sqrt without a call"),
    ("p_R1 - p_H1 - sqrt(1, 2)", "takes one argument"),
    ("p_R1 - p_H1 - log(d_min, 2)", "takes one argument"),
    ("p_R1 - p_H1 - d_min % 3", "operator %"),
    ("p_R1 - p_H1 - d_min // 3", "operator //"),
    ("p_R1 - p_H1 - d_min ^ 2", "operator ^ (write powers as **)"),
    ("p_R1 - p_H1 - (d_min if p_R1 else 3)", "a conditional expression"),
    ("p_R1 - p_H1 - (d_min and 3)", "operator and"),
    ("p_R1 - p_H1 - (not d_min)", "operator not"),
    ("p_R1 - p_H1 - ~3", "operator ~"),
    ("p_R1 - p_H1 - (x := 3)", "assignment expression"),
    ("p_R1 - p_H1 - {1: 2}", "a dict"),
    ("p_R1 - p_H1 - 10 == 0", "comparison =="),
    ("0 <= p_R1 - p_H1 <= 10", "comparison <="),
    ("p_R1 - (p_H1 >= 10)", "comparison >= here"),
    ("p_R1 - p_H1 - 10; import os", "cannot parse"),
    ("import os", "cannot parse"),
    ("p_R1 - p_H1 - pi", "unknown car or parameter 'pi'"),  # names go to the scenario's checks
    ("p_R9 - p_H1", "unknown car or parameter 'p_R9'"),
    ("p_R1 - a_H1", "measured accelerations cannot appear"),
    ("p_R1 - p_H1 - 9**9**9", "too large a number"),
    ("p_R1 - p_H1 - 10**400", "the constant -1.00E+400 is too large for a double"),
    ("p_R1 - p_H1 - 1e999", "infinite"),
    ("p_R1 - p_H1 - 10/0", "infinite or undefined"),
    ("p_R1 - p_H1 - asin(d_min)", "a call of 'asin'"),
    ("1" + "+1" * MAX_LENGTH, "characters long"),
    ("(" * 300 + "p_R1" + ")" * 300, "cannot parse"),
]


@pytest.mark.parametrize("psi, words", REFUSED, ids=[w for _, w in REFUSED])
def test_refused_strings_get_one_line_at_the_require_call(psi, words):
    started = time.perf_counter()
    with pytest.raises(ObjectiveError) as info:
        _build(psi)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{__file__}:{_REQUIRE_LINE}: constraint 'gap': "), text
    assert words in text, text
    assert time.perf_counter() - started < 5, "a refusal must be quick"


p_R1, p_H1, v_R1, v_H1, f_H1, j_H1, d_min = map(real_symbol, ["p_R1", "p_H1", "v_R1", "v_H1", "f_H1", "j_H1", "d_min"])

#: (string, the same ψ written with SymPy objects, independently of any parser).
ACCEPTED = [
    ("p_R1 - p_H1 - 10", p_R1 - p_H1 - 10),
    ("  p_R1 - p_H1 - d_min  ", p_R1 - p_H1 - d_min),
    ("p_R1 - p_H1 - 5.0 - d_min", p_R1 - p_H1 - 5 - d_min),
    ("p_R1 - p_H1 - 12.5", p_R1 - p_H1 - sympy.Float(12.5)),
    ("p_R1 - p_H1 - 1/2", p_R1 - p_H1 - sympy.Rational(1, 2)),
    ("p_R1 - p_H1 - 1_000", p_R1 - p_H1 - 1000),
    ("-(p_H1 - p_R1) - +d_min", p_R1 - p_H1 - d_min),
    ("2*(p_R1 - p_H1)/3 - d_min", sympy.Rational(2, 3) * (p_R1 - p_H1) - d_min),
    ("(p_R1 - p_H1)**2 - d_min**2", (p_R1 - p_H1) ** 2 - d_min**2),
    ("p_R1 - p_H1 - 2**-1", p_R1 - p_H1 - sympy.Rational(1, 2)),
    ("sqrt(p_R1 - p_H1) - 3", sympy.sqrt(p_R1 - p_H1) - 3),
    ("p_R1 - p_H1 - d_min*exp(-v_H1/10)", p_R1 - p_H1 - d_min * sympy.exp(-v_H1 / 10)),
    ("p_R1 - p_H1 - 10*tanh(v_R1 - v_H1) - log(d_min)", p_R1 - p_H1 - 10 * sympy.tanh(v_R1 - v_H1) - sympy.log(d_min)),
    ("sin(v_H1/40) + cos(v_H1/40) + tan(v_H1/80) + atan(v_H1) - 1",
     sympy.sin(v_H1 / 40) + sympy.cos(v_H1 / 40) + sympy.tan(v_H1 / 80) + sympy.atan(v_H1) - 1),
    ("2.5 - f_H1", sympy.Float(2.5) - f_H1),
    ("3 - j_H1", 3 - j_H1),
    ("p_R1 - p_H1 >= d_min", p_R1 - p_H1 - d_min),
    ("p_R1 - p_H1 > d_min", p_R1 - p_H1 - d_min),
    ("d_min <= p_R1 - p_H1", p_R1 - p_H1 - d_min),
    ("v_H1 < 25", 25 - v_H1),
]


def _handles_spelling(expected):
    """The ψ the same Scenario gets from a SymPy expression, not a string."""
    return _build(expected)[0]


@pytest.mark.parametrize("psi, expected", ACCEPTED, ids=[s for s, _ in ACCEPTED])
def test_accepted_strings_give_the_expected_expression(psi, expected):
    built, _ = _build(psi)
    assert built == _handles_spelling(expected)  # identical: the same code is generated
    assert sympy.simplify(built - _handles_spelling(expected)) == 0


def _parse_expr_was(psi):
    """What the string gave before: SymPy's parser (which evaluates Python; only ever given the
    safe strings of ACCEPTED here)."""
    names = {s.name: s for s in (p_R1, p_H1, v_R1, v_H1, f_H1, j_H1, d_min)}
    return _handles_spelling(sympy.parse_expr(psi, local_dict=names, evaluate=True))


@pytest.mark.parametrize("psi", [s for s, _ in ACCEPTED])
def test_accepted_strings_give_what_sympys_parser_gave(psi):
    assert _build(psi)[0] == _parse_expr_was(psi)


def test_a_string_and_the_handles_give_the_same_objective():
    sc_string, sc_handles = Scenario("same", lanes=1), Scenario("same", lanes=1)
    for sc, psi in ((sc_string, "p_R1 - p_H1 - 5.0 - d_min"), (sc_handles, None)):
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        d = sc.param("d_min", 10.0)
        sc.require("gap", psi if psi is not None else R1.p - H1.p - sc.ell - d, poles=[1.0, 2.0, 3.0])
    assert sc_string.build().digest() == sc_handles.build().digest()


# -- the parser on its own -------------------------------------------------------------------
def test_parser_refuses_unknown_names_by_default():
    with pytest.raises(PsiStringError, match="unknown name 'q'"):
        parse_psi("p + q", {"p": real_symbol("p")})
    assert parse_psi("p + q", {"p": real_symbol("p")}, unknown=real_symbol) == real_symbol("p") + real_symbol("q")


def test_parser_calls_exactly_the_functions_the_dsl_supports():
    from cbfgen.model.expressions import SMOOTH_FUNCTIONS

    assert set(FUNCTIONS) == {"sqrt"} | {f.__name__ for f in SMOOTH_FUNCTIONS}
    x = real_symbol("x")
    for name, function in FUNCTIONS.items():
        assert parse_psi(f"{name}(x + 1)", {"x": x}) == function(x + 1)
