"""Names that pass validation must generate code that builds strict and runs (issue 11, item 4).

The candidates are every name of :data:`cbfgen.model.expressions.RESERVED_NAMES` (derived from the
templates, the printers, C and Python) and every identifier of the code generated for a
reference objective, read from the files themselves. Each one, as a parameter, either gets a
one-line :class:`ObjectiveError` naming this file and line, or compiles with the strict flags of
the build (``-std=c99 -Wall -Wextra -Werror -pedantic``) and gives the same numbers, in C and in
the generated Python module, as the same objective with its parameters renamed to ``q0, q1, …``.
Accepted names are batched into a few objectives (one parameter each), so that the whole list
costs a few compiles.
"""
from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import numpy as np
import pytest
import sympy

import cbfgen
from cbfgen import ObjectiveError, Scenario, UserModel
from cbfgen.model.expressions import RESERVED_NAMES, RESERVED_OBJECTIVE_NAMES, RESERVED_UPPER

NAME = "rn"  # the objective's name in every scenario here


def _scenario(params: list[str], name: str = NAME, accepted: list[str] | None = None) -> Scenario:
    """R1 → H1; H1 follows a user model, ψ is a gap and a cost term H1's jerk; every parameter
    enters all three.

    ``accepted`` receives the names :meth:`Scenario.param` took; a refusal is checked here.
    """
    sc = Scenario(name)
    R = sc.robot("R1", lane=1, p=0.0, v=20.0)
    symbols = []
    for i, p in enumerate(params):
        line = _LINE_OF_PARAM
        try:
            symbols.append(sc.param(p, 0.5 + 0.01 * i))
        except ObjectiveError as exc:
            _assert_one_line(exc, line, p)
            continue
        if accepted is not None:
            accepted.append(p)
    extra = sum((sympy.tanh(s) * 1e-3 for s in symbols), sympy.Integer(0))

    def model(me, P):
        lead = me.leader
        return 0.6 * (lead.v - me.v) + 0.05 * (lead.p - me.p - 20.0) + extra

    H = sc.human("H1", lane=1, p=-30.0, v=20.0, model=UserModel(model))
    sc.require("gap", R.p - H.p - 10.0 + extra,
               poles=[1.0, 2.0, 3.0])
    sc.minimize(H.jerk + extra, weight=2.0)  # so that <name>_cost_terms has every parameter too
    return sc


# The line of the sc.param call above, which a refusal must name.
_LINE_OF_PARAM = next(i for i, text in enumerate(Path(__file__).read_text().splitlines(), 1)
                      if "symbols.append(sc.param(p" in text)


def _assert_one_line(exc: ObjectiveError, line: int, name: str) -> None:
    text = str(exc)
    assert "\n" not in text, text
    assert exc.where is not None and Path(exc.where.file).resolve() == Path(__file__).resolve(), text
    assert exc.where.line == line, text
    assert repr(name) in text or name in text, text


def _identifiers_c(text: str) -> set[str]:
    text = re.sub(r"/\*.*?\*/|//[^\n]*|\"(?:\\.|[^\"\\\n])*\"", " ", text, flags=re.DOTALL)
    return set(re.findall(r"(?<![\w.])[A-Za-z_]\w*", text))


def _reference_files(cache_dir) -> dict[str, str]:
    compiled = cbfgen.compile(_scenario(["s_min", "gain"]), backend="python", cache_dir=cache_dir)
    return {p.name: p.read_text() for p in compiled.folder.iterdir() if p.suffix in (".c", ".h", ".py")}


def _candidates(cache_dir) -> list[str]:
    names = set(RESERVED_NAMES) | {n.lower() for n in RESERVED_UPPER} | set(RESERVED_UPPER)
    for fname, text in _reference_files(cache_dir).items():
        if fname.endswith(".py"):  # names only: no comments, docstrings or strings
            names |= {t.string for t in tokenize.generate_tokens(io.StringIO(text).readline)
                      if t.type == tokenize.NAME}
        else:
            names |= _identifiers_c(text)
    names |= {"Count", "SQRT", "Theta_Default", "defaults", "Defaults", "u", "n", "k", "y0", "lo", "d", "R1", "gap",
              "entry"}
    return sorted(n for n in names if n)


def _groups(names: list[str], size: int) -> list[list[str]]:
    """Groups in which no two names differ only in case (the C macros would collide)."""
    groups: list[list[str]] = []
    for name in names:
        for g in groups:
            if len(g) < size and all(n.upper() != name.upper() for n in g):
                g.append(name)
                break
        else:
            groups.append([name])
    return groups


def _states(compiled, n: int, rng) -> np.ndarray:
    index = {s: i for i, s in enumerate(compiled.manifest["state"])}
    X = np.zeros((n, len(index)))
    X[:, index["p_R1"]] = rng.uniform(-20, 20, n)
    X[:, index["v_R1"]] = rng.uniform(5, 35, n)
    X[:, index["a_R1"]] = rng.uniform(-3, 2, n)
    X[:, index["p_H1"]] = X[:, index["p_R1"]] - 5.0 - rng.uniform(1, 50, n)
    X[:, index["v_H1"]] = rng.uniform(5, 35, n)
    X[:, index["a_H1"]] = rng.uniform(-3, 2, n)
    return X


def test_every_derived_or_generated_name_is_refused_or_builds_and_runs(cache_dir, rng):
    candidates = _candidates(cache_dir)
    assert len(candidates) > 400  # the derived list, not a handful
    accepted: list[str] = []
    _scenario(candidates, accepted=accepted)  # every refusal checked inside
    # The names of the issue are refused; names only other functions use are not.
    for name in ("sqrt", "theta_default", "count", "defaults", "DEFAULTS", "float", "numpy", "NX", "isfinite",
                 "rn_qp_setup", "RN_NX", "M_PI", "exp", "tanh", "psi", "f", "cost_c", "cost_d", "NK"):
        assert name not in accepted, name
    for name in ("u", "n", "k", "y0", "lo", "d", "R1", "gap"):
        assert name in accepted, name
    for group in _groups(accepted, 120):
        while True:  # a refusal when the scenario is built (a car's state name) is one line too
            try:
                compiled = cbfgen.compile(_scenario(group), backend="c", cache_dir=cache_dir)  # strict flags
                break
            except ObjectiveError as exc:
                assert "\n" not in str(exc) and exc.where is not None, str(exc)
                culprit = re.search(r"parameter '(\w+)'", str(exc)).group(1)
                group.remove(culprit)
        assert [p["name"] for p in compiled.manifest["params"]] == group
        reference = cbfgen.compile(_scenario([f"q{i}" for i in range(len(group))]), backend="python",
                                   cache_dir=cache_dir)
        X = _states(compiled, 64, rng)
        theta = compiled.theta_default * rng.uniform(0.8, 1.2, compiled.np)
        A_ref, b_ref = reference.qp_setup_batch(X, theta)
        A_c, b_c = compiled.qp_setup_batch(X, theta)  # C
        A_py, b_py, status = compiled._py.qp_setup_batch(X, theta, return_status=True)  # the module
        assert (status == 0).all()
        for got in (A_c, A_py):
            np.testing.assert_allclose(got, A_ref, rtol=1e-10, atol=1e-12)
        for got in (b_c, b_py):
            np.testing.assert_allclose(got, b_ref, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(compiled._py.psi_batch(X, theta), reference.psi_batch(X, theta), rtol=1e-12)
        np.testing.assert_allclose(compiled.human_accel_batch(X, theta), reference.human_accel_batch(X, theta),
                                   rtol=1e-12, atol=1e-12)
        for got, want in zip(compiled.cost_terms(X[0], theta), reference.cost_terms(X[0], theta)):  # C
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)
        for got, want in zip(compiled._py.cost_terms_batch(X, theta), reference._py.cost_terms_batch(X, theta)):
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)
        A1, b1 = compiled._py.qp_setup(X[0], theta)
        np.testing.assert_allclose(b1, b_ref[0], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(compiled.psi(X[0], theta), reference.psi(X[0], theta), rtol=1e-12)
        u, code, _ = compiled.control(X[0], theta)
        assert code in (0, 1, 2) and np.isfinite(u).all()


def _function_bodies_c(text: str, names: list[str]) -> str:
    """The bodies of the named C functions (brace matching from their definitions)."""
    bodies = []
    for fn in names:
        start = re.search(rf"^int {fn}\([^;{{]*\)\s*{{", text, flags=re.MULTILINE)
        assert start, fn
        depth, i = 0, start.end() - 1
        for j in range(i, len(text)):
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            if depth == 0:
                bodies.append(text[start.start():j + 1])
                break
    return "\n".join(bodies)


def test_derived_list_covers_what_the_generated_code_really_uses(cache_dir):
    """Read the generated code (not the templates): every name in the functions where parameters
    become locals, and every global of the Python module, is reserved or is the user's."""
    files = _reference_files(cache_dir)
    user = {"s_min", "gain"} | {f"{k}_{c}" for k in "pva" for c in ("R1", "H1")}

    def foreign(names: set[str]) -> set[str]:
        return {n for n in names if n not in user and not re.fullmatch(r"_tmp\d+", n)
                and not n.upper().startswith(NAME.upper() + "_")}

    body = _function_bodies_c(files[f"{NAME}.c"], [f"{NAME}_qp_setup", f"{NAME}_psi", f"{NAME}_cost_terms",
                                                   f"{NAME}_human_accel"])
    assert "theta_default" in body and "s_min" in body
    assert foreign(_identifiers_c(body)) <= RESERVED_NAMES, foreign(_identifiers_c(body)) - RESERVED_NAMES
    tree = ast.parse(files[f"{NAME}.py"])
    exported = set(ast.literal_eval(next(n.value for n in tree.body if isinstance(n, ast.Assign)
                                         and getattr(n.targets[0], "id", "") == "__all__")))
    python: set[str] = set()  # the names in the exported functions, and the module's globals
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name in exported:
            for sub in ast.walk(node):
                if isinstance(sub, ast.Name):
                    python.add(sub.id)
                elif isinstance(sub, ast.arg):
                    python.add(sub.arg)
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            python.add(node.name)
        elif isinstance(node, ast.Assign):
            python |= {n.id for target in node.targets for n in ast.walk(target) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            python |= {alias.asname or alias.name for alias in node.names}
    assert {"count", "math", "numpy", "float", "THETA_DEFAULTS", "NC"} <= python
    missing = foreign(python) - RESERVED_NAMES
    assert not missing, missing


def test_what_cbfgens_printers_can_write_or_rename_is_reserved():
    from cbfgen.codegen.printers import CPrinter, PythonBatchPrinter, PythonScalarPrinter

    c = CPrinter()
    functions = {v if isinstance(v, str) else name for name, v in c.known_functions.items()}
    functions = {f for f in functions if re.fullmatch(r"[A-Za-z]\w*", f) and f[0].islower()}
    assert {"sqrt", "exp", "tanh", "entry", "M_PI"} <= RESERVED_NAMES
    assert functions <= RESERVED_NAMES, functions - RESERVED_NAMES
    assert set(c.reserved_words) | set(c.math_macros.values()) <= RESERVED_NAMES
    for printer in (PythonScalarPrinter, PythonBatchPrinter):
        assert set(printer.reserved_words) <= RESERVED_NAMES


@pytest.mark.parametrize("name", sorted(RESERVED_OBJECTIVE_NAMES) + ["int", "while", "def"])
def test_objective_names_that_shadow_headers_or_modules_are_refused(name):
    with pytest.raises(ObjectiveError) as info:
        Scenario(name)
    text = str(info.value)
    assert "\n" not in text and repr(name) in text
    assert Path(info.value.where.file).resolve() == Path(__file__).resolve()


@pytest.mark.parametrize("name", ["sqrt", "NULL", "count", "theta_default"])
def test_objective_names_that_are_reserved_for_parameters_build_strict_and_run(name, cache_dir, rng):
    compiled = cbfgen.compile(_scenario(["s_min"], name=name), backend="c", cache_dir=cache_dir)
    reference = cbfgen.compile(_scenario(["s_min"], name="plain"), backend="python", cache_dir=cache_dir)
    X = _states(compiled, 16, rng)
    for got in (compiled.qp_setup_batch(X), compiled._py.qp_setup_batch(X)):
        np.testing.assert_allclose(got[1], reference.qp_setup_batch(X)[1], rtol=1e-12)
    assert compiled.control(X[0])[1] in (0, 1, 2)
