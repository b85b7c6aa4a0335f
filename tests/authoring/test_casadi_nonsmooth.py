"""CasADi's non-smooth operations get the one line SymPy's Abs gets, and a printer never raises.

Every ``casadi.OP_*`` code is classified once in :mod:`cbfgen.authoring.casadi_bridge`; the classes are
checked against the installed CasADi, the smooth ones numerically against CasADi's own
evaluation, and every refused operation that a scalar SX can hold is compiled through the
command line (exit 2, one line ``FILE:LINE: ...``, no traceback, nothing written): each through
``cbfgen.cli.app``, and one of each kind also as a ``python -m cbfgen.cli`` process. The expected
message is not spelled here: it is what the same file gets in the SymPy spelling (``Abs`` for a
non-smooth operation, ``asin`` for an unsupported function), with the function's name swapped.

The second half checks the guard around the printers (:func:`cbfgen.build.generate_code`): an
objective whose ψ the printers cannot print (built in code, past the DSL's checks) ends in one
"internal error ... please report" line, from the API and from the command line.
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import subprocess
import sys
import traceback
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np
import pytest
import sympy

import cbfgen
from cbfgen.authoring import casadi_bridge as bridge
from cbfgen.build import internal_errors
from cbfgen.cli import main
from cbfgen.errors import InternalError, ObjectiveError
from cbfgen.model import real_symbol

EXIT_USAGE, EXIT_INTERNAL = 2, 70
pytestmark = pytest.mark.xdist_group("casadi_nonsmooth")  # its module-scoped fixture runs once, on one worker

LINE = 7  # the line of sc.require in every file below

CASADI_FILE = """\
import casadi
from cbfgen import IDM, Scenario
sc = Scenario("bad", lanes=1, symbols="casadi")
R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
e = R1.p - H1.p
sc.require("gap", {psi}, poles=[1.0, 2.0, 3.0])
"""
SYMPY_FILE = CASADI_FILE.replace("import casadi", "import sympy").replace(', symbols="casadi"', "")

#: Every refused operation a scalar SX can hold: op name -> (ψ in CasADi, the name in messages).
NON_SMOOTH_CASES = {
    "OP_FMAX": ("casadi.fmax(e, 0.0) - 10", "fmax"),  # the reported case
    "OP_FMIN": ("casadi.fmin(e, 40.0) - 10", "fmin"),
    "OP_FABS": ("casadi.fabs(e) - 10", "fabs"),
    "OP_SIGN": ("casadi.sign(e) * e - 10", "sign"),
    "OP_COPYSIGN": ("casadi.copysign(e, H1.v) - 10", "copysign"),
    "OP_FLOOR": ("casadi.floor(e) - 10", "floor"),
    "OP_CEIL": ("casadi.ceil(e) - 10", "ceil"),
    "OP_FMOD": ("casadi.fmod(e, 7.0) - 1", "fmod"),
    "OP_REMAINDER": ("casadi.remainder(e, 7.0) - 1", "remainder"),
    "OP_IF_ELSE_ZERO": ("casadi.if_else(e > 5, e, 5.0) - 10", "if_else"),
    "OP_ATAN2": ("casadi.atan2(e, H1.v) - 1", "atan2"),
    "OP_LT": ("e - 10 + (R1.v < H1.v)", "a comparison (<, >)"),
    "OP_LE": ("e - 10 + 3 * (R1.v <= H1.v)", "a comparison (<=, >=)"),
    "OP_EQ": ("e - 10 + (R1.v == H1.v)", "a comparison (==)"),
    "OP_NE": ("e - 10 + (R1.v != H1.v)", "a comparison (!=)"),
    "OP_NOT": ("e - 10 + casadi.logic_not(R1.v - H1.v)", "logic_not"),
    "OP_AND": ("e - 10 + casadi.logic_and(R1.v, H1.v)", "logic_and"),
    "OP_OR": ("e - 10 + casadi.logic_or(R1.v, H1.v)", "logic_or"),
}
UNSUPPORTED_CASES = {
    "OP_ASIN": ("casadi.asin(e / 100) - 0.1", "asin"),
    "OP_ACOS": ("casadi.acos(e / 100) - 0.1", "acos"),
    "OP_SINH": ("casadi.sinh(e / 10) - 1", "sinh"),
    "OP_COSH": ("casadi.cosh(e / 10) - 2", "cosh"),
    "OP_ASINH": ("casadi.asinh(e) - 1", "asinh"),
    "OP_ACOSH": ("casadi.acosh(e) - 1", "acosh"),
    "OP_ATANH": ("casadi.atanh(e / 100) - 0.1", "atanh"),
    "OP_ERF": ("casadi.erf(e / 10) - 0.5", "erf"),
    "OP_ERFINV": ("casadi.erfinv(e / 100) - 0.1", "erfinv"),
    "OP_LOG1P": ("casadi.log1p(e) - 2", "log1p"),
    "OP_EXPM1": ("casadi.expm1(e / 10) - 2", "expm1"),
    "OP_HYPOT": ("casadi.hypot(e, H1.v) - 30", "hypot"),
    "OP_PRINTME": ("e.printme(H1.v) - 10", "printme"),
}
#: Refused codes that no scalar SX expression holds (CasADi expands them, or they are MX-only);
#: they are checked by classification only.
NOT_IN_SCALAR_SX = {"OP_NORM1", "OP_NORMINF", "OP_MMIN", "OP_MMAX", "OP_NORM2", "OP_NORMF",
                    "OP_LOGSUMEXP"}


# -- the classification ----------------------------------------------------------------------
def test_every_casadi_op_is_classified_exactly_once():
    installed = set(bridge.op_names().values())
    classes = [set(bridge.SMOOTH), set(bridge.LEAVES), set(bridge.NON_SMOOTH), set(bridge.UNSUPPORTED)]
    assert len(installed) > 90, "CasADi's OP_* constants were not found"
    assert not installed - set().union(*classes), "classify these new CasADi ops in casadi_bridge"
    assert not set().union(*classes) - installed, "these classified ops are not in this CasADi"
    assert sum(map(len, classes)) == len(set().union(*classes)), "an op is in two classes"


def test_every_refused_op_a_scalar_sx_can_hold_has_a_cli_case():
    """Each non-smooth op and each unsupported function is compiled below; the rest are listed
    (reductions that SX expands, checked here; MX-only and bookkeeping ops, by class only)."""
    assert set(bridge.NON_SMOOTH) <= set(NON_SMOOTH_CASES) | NOT_IN_SCALAR_SX
    names = bridge.op_names()
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    for op, name in bridge.UNSUPPORTED.items():
        if op in UNSUPPORTED_CASES or op in NOT_IN_SCALAR_SX or not callable(getattr(ca, name, None)):
            continue
        for args in ((x,), (x, y)):  # any CasADi function of scalars that makes this op needs a case
            try:
                made = ca.SX(getattr(ca, name)(*args))
            except Exception:
                continue
            held = set().union(*(_ops(made[i, j], names) for i in range(made.size1())
                                 for j in range(made.size2())))
            assert op not in held, f"casadi.{name} makes {op}: add a CLI case"
    v = ca.SX.sym("v", 3)
    for reduce in (ca.norm_1, ca.norm_inf, ca.mmin, ca.mmax, ca.norm_2, ca.norm_fro, ca.logsumexp):
        assert not _ops(ca.SX(reduce(v)), names) & NOT_IN_SCALAR_SX, reduce.__name__


def _ops(expr, names) -> set[str]:
    found, stack, done = set(), [expr], set()
    while stack:
        node = stack.pop()
        if node.element_hash() in done or node.is_symbolic() or node.is_constant():
            continue
        done.add(node.element_hash())
        found.add(names[node.op()])
        stack.extend(node.dep(i) for i in range(node.n_dep()))
    return found


SMOOTH_FUNCTIONS = {"sqrt": ca.sqrt, "exp": ca.exp, "log": ca.log, "sin": ca.sin, "cos": ca.cos,
                    "tan": ca.tan, "atan": ca.atan, "tanh": ca.tanh}


def test_smooth_ops_agree_with_casadi_numerically():
    """Each smooth op rebuilt in SymPy evaluates as CasADi evaluates it (independent of SymPy)."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    exprs = [x + y, x - y, x * y, x / y, -x, 2 * x, x**2, x**3, 1 / x, x**y, x**2.5]
    exprs += [f(x / 4) for f in SMOOTH_FUNCTIONS.values()]
    names = bridge.op_names()
    covered = set()
    rng = np.random.default_rng(3)
    for expr in exprs:
        covered |= _ops(expr, names)
        converted = bridge.sx_to_sympy(expr, {"x": real_symbol("x"), "y": real_symbol("y")})
        value = sympy.lambdify((real_symbol("x"), real_symbol("y")), converted, "math")
        reference = ca.Function("f", [x, y], [expr])
        for xv, yv in rng.uniform(0.5, 3.0, size=(5, 2)):
            assert value(xv, yv) == pytest.approx(float(reference(xv, yv)), rel=1e-13), str(expr)
    assert covered == set(bridge.SMOOTH), "a smooth op is not checked"


def test_infinite_casadi_constant_is_refused_not_crashed():
    converted = bridge.sx_to_sympy(ca.SX.sym("x") - ca.inf, {"x": real_symbol("x")})
    assert converted.has(sympy.oo) or converted.has(-sympy.oo)


# -- through the command line ----------------------------------------------------------------
def _compile(folder, source):
    """``python -m cbfgen.cli compile bad.py -o out`` in ``folder``: a real process."""
    folder.mkdir()
    (folder / "bad.py").write_text(source)
    return folder, subprocess.run([sys.executable, "-m", "cbfgen.cli", "compile", "bad.py", "-o", "out"],
                                  cwd=folder, capture_output=True, text=True, timeout=180, env=dict(os.environ))


def _compile_in_process(folder, source):
    """The same command through ``cbfgen.cli.app`` in this process (no interpreter start-up:
    the 30-odd cases would take minutes on a shared 2-core machine); an escaping exception is
    recorded as a traceback, which the checks refuse."""
    folder.mkdir()
    (folder / "bad.py").write_text(source)
    out, err, cwd = io.StringIO(), io.StringIO(), os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["compile", "bad.py", "-o", "out"])
    except BaseException:  # noqa: BLE001 - any escape is the failure under test
        code, err = 1, io.StringIO("Traceback (escaped main)\n" + traceback.format_exc())
    finally:
        os.chdir(cwd)
    return folder, subprocess.CompletedProcess([], code, out.getvalue(), err.getvalue())


#: Cases also run as a real ``python -m cbfgen.cli`` process: the reported one, and one of each kind.
IN_A_PROCESS = {"OP_FMAX", "OP_LT", "OP_IF_ELSE_ZERO", "OP_ASIN"}


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory):
    """Every case and the two SymPy references, compiled once; see :data:`IN_A_PROCESS`."""
    root = tmp_path_factory.mktemp("casadi_nonsmooth")
    jobs = {op: CASADI_FILE.format(psi=psi) for op, (psi, _) in {**NON_SMOOTH_CASES, **UNSUPPORTED_CASES}.items()}
    jobs["sympy_abs"] = SYMPY_FILE.format(psi="sympy.Abs(e) - 10")
    jobs["sympy_asin"] = SYMPY_FILE.format(psi="sympy.asin(e / 100) - 0.1")
    processes = {k: v for k, v in jobs.items() if k in IN_A_PROCESS or k.startswith("sympy_")}
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = dict(pool.map(lambda item: (item[0], _compile(root / item[0], item[1])), processes.items()))
    results.update({f"{k}/in_process": _compile_in_process(root / f"{k}-in_process", v) for k, v in jobs.items()})
    return results


def _one_line(result, exit_code=EXIT_USAGE) -> str:
    folder, proc = result
    report = f"exit {proc.returncode}\nstdout: {proc.stdout}\nstderr: {proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr + proc.stdout, report
    assert proc.returncode == exit_code, report
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, report
    assert not (folder / "out").exists(), "nothing may be written"
    return lines[0]


def test_sympy_references_are_what_the_casadi_lines_are_compared_with(cli_results):
    assert _one_line(cli_results["sympy_abs"]).startswith(f"bad.py:{LINE}: constraint 'gap': Abs is not differentiable")
    assert _one_line(cli_results["sympy_asin"]).startswith(f"bad.py:{LINE}: constraint 'gap': asin is not supported")


@pytest.mark.parametrize("op", NON_SMOOTH_CASES)
def test_non_smooth_op_gets_the_abs_line(op, cli_results):
    expected = _one_line(cli_results["sympy_abs"]).replace("Abs", NON_SMOOTH_CASES[op][1], 1)
    assert _one_line(cli_results[f"{op}/in_process"]) == expected
    if op in IN_A_PROCESS:
        assert _one_line(cli_results[op]) == expected


@pytest.mark.parametrize("op", UNSUPPORTED_CASES)
def test_unsupported_op_gets_the_unsupported_function_line(op, cli_results):
    expected = _one_line(cli_results["sympy_asin"]).replace("asin", UNSUPPORTED_CASES[op][1], 1)
    assert _one_line(cli_results[f"{op}/in_process"]) == expected
    if op in IN_A_PROCESS:
        assert _one_line(cli_results[op]) == expected


def test_in_process_runs_print_what_the_processes_print(cli_results):
    for key in (*IN_A_PROCESS, "sympy_abs", "sympy_asin"):
        assert _one_line(cli_results[f"{key}/in_process"]) == _one_line(cli_results[key]), key


def test_top_level_comparisons_still_spell_psi(tmp_path):
    """``lhs >= rhs`` is ψ = lhs - rhs, and ``==`` as the whole ψ is not an inequality."""
    def built(psi):
        sc = cbfgen.Scenario("cmp", lanes=1, symbols="casadi")
        R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
        H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
        sc.require("gap", psi(R1, H1), poles=[1.0, 2.0, 3.0])
        return sc.build().constraints[0].psi

    p_R1, p_H1 = real_symbol("p_R1"), real_symbol("p_H1")
    assert built(lambda R1, H1: R1.p - H1.p >= 10) == p_R1 - p_H1 - 10
    assert built(lambda R1, H1: R1.p - 10 > H1.p) == p_R1 - p_H1 - 10
    assert built(lambda R1, H1: H1.p + 10 <= R1.p) == p_R1 - p_H1 - 10
    with pytest.raises(ObjectiveError, match="only >= and <="):
        built(lambda R1, H1: R1.p - H1.p == 10)


# -- the guard around the printers -------------------------------------------------------------
def test_guard_turns_a_failure_into_one_internal_error_line():
    def failing():
        raise KeyError("a\nmultiline\n  message")

    with pytest.raises(InternalError) as info:
        with internal_errors("printing m1"):
            failing()
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("internal error while printing m1: KeyError:") and "please report" in text
    assert isinstance(info.value.__cause__, KeyError)


def test_guard_lets_user_errors_and_interrupts_through():
    error = ObjectiveError("bad objective")
    with pytest.raises(ObjectiveError) as info:
        with internal_errors("printing"):
            raise error
    assert info.value is error
    with pytest.raises(KeyboardInterrupt):
        with internal_errors("printing"):
            raise KeyboardInterrupt
    with internal_errors("printing"):
        result = 1 + 1
    assert result == 2


def _unprintable(objective):
    """The objective with a ψ no printer can print (Bessel J0), as code past the DSL could build."""
    c = objective.constraints[0]
    return dataclasses.replace(objective, constraints=(dataclasses.replace(c, psi=sympy.besselj(0, c.psi)),))


def test_api_printer_failure_is_an_internal_error(tmp_path):
    sc = cbfgen.Scenario("unprintable", lanes=1)
    R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
    H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
    sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
    with pytest.raises(InternalError, match=r"^internal error while generating the code of unprintable: "
                                            r"PrintMethodNotImplementedError: .*besselj.*please report"):
        cbfgen.compile(_unprintable(sc.build()), cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == [], "no cache entry may be left"


UNPRINTABLE_FILE = """\
import dataclasses
import sympy
from cbfgen import Scenario


class Unprintable(Scenario):  # builds an objective past the DSL's checks
    def build(self):
        objective = super().build()
        c = objective.constraints[0]
        return dataclasses.replace(objective, constraints=(dataclasses.replace(c, psi=sympy.besselj(0, c.psi)),))


sc = Unprintable("unprintable", lanes=1)
R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
H1 = sc.human("H1", lane=1, p=-25.0, v=15.0)
sc.require("gap", R1.p - H1.p - 10, poles=[1.0, 2.0, 3.0])
"""


def test_cli_printer_failure_is_one_internal_error_line(tmp_path):
    line = _one_line(_compile(tmp_path / "case", UNPRINTABLE_FILE), exit_code=EXIT_INTERNAL)
    assert line.startswith("internal error while generating the code of unprintable:")
    assert "besselj" in line and "please report" in line
