"""The SymPy and CasADi spellings of an objective generate identical code."""
from __future__ import annotations

import ast
import hashlib
import textwrap

import casadi as ca
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.codegen import generate
from cbfgen.derive import derive

from support.paths import OBJECTIVES


def _generate(path, source_sha256=None):
    loaded = load_objective_file(str(path))
    files = [generate(derive(o), source=path.name, source_sha256=source_sha256 or loaded.sha256)
             for o in loaded.objectives]
    return loaded, files


def _with_symbols(source: str, symbols: str) -> str:
    """The objective file with ``symbols=<symbols>`` passed to every ``Scenario(...)`` it calls
    (a file that already chooses its spelling is refused, so no call is left out)."""
    tree = ast.parse(source)
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and isinstance(node.func, ast.Name) and node.func.id in ("Scenario", "RoleScenario")]
    assert calls, "the file makes no Scenario"
    for call in calls:
        assert all(k.arg != "symbols" for k in call.keywords), "the file chooses its own spelling"
        call.keywords.append(ast.keyword(arg="symbols", value=ast.Constant(symbols)))
    return ast.unparse(tree)


def _spelling_used(loaded) -> set[str]:
    """The front end each scenario of a loaded file really used: CasADi when its handles made SX
    symbols (and it holds them), SymPy when they made none."""
    used = set()
    for scenario in loaded.scenarios:
        assert scenario.spelling in ("sympy", "casadi")
        made_sx = bool(scenario._sx_cache) and all(isinstance(s, ca.SX) for s in scenario._sx_cache.values())
        assert made_sx == (scenario.spelling == "casadi"), scenario.name
        used.add(scenario.spelling)
    return used


@pytest.mark.parametrize("path", OBJECTIVES, ids=lambda p: p.stem)
def test_every_objective_in_casadi_spelling_generates_the_same_code(path, tmp_path):
    """The objective files use only handle arithmetic, so they run in either spelling: each is
    built once with ``symbols="sympy"`` and once with ``symbols="casadi"``, by an explicit
    argument, and the generated files (for the original file's hash) are the same."""
    source = path.read_text()
    sha256 = hashlib.sha256(path.read_bytes()).hexdigest()
    results = {}
    for symbols in ("sympy", "casadi"):
        (tmp_path / symbols).mkdir()
        spelled = tmp_path / symbols / path.name
        spelled.write_text(_with_symbols(source, symbols))
        loaded, files = _generate(spelled, source_sha256=sha256)
        assert _spelling_used(loaded) == {symbols}
        results[symbols] = files
    assert results["casadi"] == results["sympy"]


SYMPY_SOURCE = """
import sympy
from cbfgen import Scenario, UserModel

sc = Scenario("spelling", lanes=2)
R1 = sc.robot("R1", lane=1, p=0.0, v=25.0)
R2 = sc.robot("R2", lane=2, p=0.0, v=25.0)
H = sc.human("H", lane=1, p=-30.0, v=25.0, model=UserModel(
    lambda me, P: P.k * (me.leader.v - me.v) + P.c * sympy.sqrt(me.leader.p - me.p) - 0.5 * me.v / 35,
    params={"k": 0.5, "c": 0.3}))
gap = sc.param("gap", 12.0)
sc.require("front", R2.p - H.p >= gap, poles=[1.0, 2.0, 3.0])
sc.require("slow", H.v <= 2 * R1.v / 3 + 5, poles=[0.5, 1.5])
sc.require("comfort", 2.5 - H.f, alpha=[2.0])
"""


def test_explicit_casadi_file_matches_sympy_file(tmp_path):
    casadi_source = (SYMPY_SOURCE.replace("import sympy", "import casadi as ca")
                     .replace("sympy.sqrt", "ca.sqrt")
                     .replace('Scenario("spelling", lanes=2)', 'Scenario("spelling", lanes=2, symbols="casadi")'))
    assert "ca.sqrt" in casadi_source and 'symbols="casadi"' in casadi_source
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text(textwrap.dedent(SYMPY_SOURCE))
    b.write_text(textwrap.dedent(casadi_source))
    (loaded_a, (files_a,)), (loaded_b, (files_b,)) = _generate(a), _generate(b)
    assert _spelling_used(loaded_a) == {"sympy"} and _spelling_used(loaded_b) == {"casadi"}
    for name in ("spelling.c", "spelling.h", "spelling.py"):
        assert files_a[name] == files_b[name], name
