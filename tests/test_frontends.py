"""The SymPy and CasADi spellings of an objective generate identical code."""
from __future__ import annotations

import textwrap

import pytest

from cbfgen.codegen import generate
from cbfgen.derive import derive
from cbfgen.dsl import Scenario
from cbfgen.loader import load_objective_file
from conftest import OBJECTIVES


def _generate(path):
    loaded = load_objective_file(str(path))
    return [generate(derive(o), source=path.name, source_sha256=loaded.sha256) for o in loaded.objectives]


@pytest.mark.parametrize("path", OBJECTIVES, ids=lambda p: p.stem)
def test_every_objective_in_casadi_spelling_generates_the_same_code(path, monkeypatch):
    """The objective files use only handle arithmetic, so they run in either spelling."""
    sympy_files = _generate(path)
    defaults = list(Scenario.__init__.__defaults__)
    defaults[-1] = "casadi"  # symbols=
    monkeypatch.setattr(Scenario.__init__, "__defaults__", tuple(defaults))
    casadi_files = _generate(path)
    assert casadi_files == sympy_files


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
    (files_a,), (files_b,) = _generate(a), _generate(b)
    for name in ("spelling.c", "spelling.h", "spelling.py"):
        assert files_a[name] == files_b[name], name
