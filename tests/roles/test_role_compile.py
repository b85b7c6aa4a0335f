"""A role objective is compiled the way ``cbfgen compile`` compiles it (issue 23).

Before, a role objective whose constraint had the wrong number of poles, or one about a human no
robot can influence, ran silently as plain IDM (0 QPs, exit 0). Now a user error in any shape is
the same one line ``cbfgen compile`` prints, exit 2, before anything runs (``cbfgen traffic``,
``cbfgen reproduce traffic``, :class:`cbfgen.roles.RoleControl`); a shape in which no robot can
influence a constraint is a warning, its instance-steps counted in summary.json under
``uncompiled`` with the reason; an objective none of whose shapes compiles is refused.
"""
from __future__ import annotations

import json
import textwrap

import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.errors import ObjectiveError
from cbfgen.roles import RoleControl

from support.cli import assert_one_line_error, cli_env, marked_line, snapshot
from support.cli_process import run_cbfgen

HEAD = """\
from cbfgen import IDM, RoleScenario

sc = RoleScenario("{name}", lanes=1, dt=0.01, cost="nominal")
R = sc.role("R", robot=True, p=0.0, v=30.0)
H = sc.role("H", behind=R, kind="human", model=IDM.normal(), p=-20.0, v=30.0)
"""

#: cap2 on H is differentiated twice (ψ is at the speed level): three poles are a user error
POLES = HEAD + """\
sc.require("gap", R.p - H.p - sc.ell - 10.0, poles=[1.0, 2.0, 3.0])
sc.require("cap2", 30.0 - H.v, poles=[1.0, 2.0, 3.0])  # <-- error
"""
#: H2 follows H, which follows R: under direct influence no robot reaches H2's speed
UNREACHABLE = HEAD + """\
H2 = sc.role("H2", behind=H, kind="human", model=IDM.normal(), p=-40.0, v=30.0)
sc.require("cap2", 30.0 - H2.v, poles=[1.0, 2.0])  # <-- error
"""
#: the same H2, optional: the shape with H2 has no code, the shape without it controls R
MIXED = HEAD + """\
H2 = sc.role("H2", behind=H, kind="human", optional=True, model=IDM.normal(), p=-40.0, v=30.0)
sc.require("speed", 32.0 - H.v, poles=[1.0, 2.0])
sc.require("cap2", 35.0 - H2.v, poles=[1.0, 2.0])  # <-- error
"""


def _file(tmp_path, name, text):
    path = tmp_path / f"{name}.py"
    path.write_text(textwrap.dedent(text).format(name=name))
    return path


def _cbfgen(tmp_path, *args):
    return run_cbfgen(args, cwd=tmp_path, env=cli_env(), timeout=300)


@pytest.mark.parametrize("name, text, keyword", [("poles", POLES, "needs 2 poles, got 3"),
                                                 ("unreachable", UNREACHABLE, "no robot can influence")])
def test_traffic_refuses_what_compile_refuses_with_its_line(tmp_path, name, text, keyword):
    path = _file(tmp_path, name, text)
    compiled = _cbfgen(tmp_path, "compile", path.name, "-o", "gen")
    expected = assert_one_line_error(compiled, f"{path.name}:{marked_line(path.read_text())}:", keyword)
    for args in (["traffic", path.name, "--cars", "12", "--horizon", "1", "--out", "out/t"],
                 ["reproduce", "traffic", "--objectives", "objs", "--seeds", "2", "--cars", "12", "--horizon", "1",
                  "--out", "out/r"]):
        if args[0] == "reproduce":
            (tmp_path / "objs").mkdir()
            (tmp_path / "objs" / "harmonize.py").write_text(path.read_text())
        line = assert_one_line_error(_cbfgen(tmp_path, *args), None, keyword)
        assert line.split(":", 1)[1].startswith(expected.split(":", 1)[1]), (line, expected)  # same line, same words
        assert snapshot(tmp_path / "out") is None, "nothing written"


def test_a_shape_no_robot_can_influence_is_counted_and_warned(tmp_path):
    path = _file(tmp_path, "mixed", MIXED)
    proc = _cbfgen(tmp_path, "traffic", path.name, "--cars", "30", "--horizon", "2", "--no-plots", "--out", "t")
    assert proc.returncode == 0, proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1 and "shape mixed of role objective mixed has no code" in warnings[0]
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    (entry,) = summary["uncompiled"]
    assert entry["objective"] == "mixed" and entry["shape"] == "mixed" and entry["roles"] == ["R", "H", "H2"]
    assert entry["reason"].startswith(f"mixed.py:{marked_line(path.read_text())}: no robot can influence "
                                      "constraint 'cap2'")
    assert entry["instance_steps"] > 0  # robots with a human behind and another behind it
    assert summary["robot_qp_steps"] > 0  # the shape without H2 ran its QP


def test_the_api_compiles_every_shape_up_front(tmp_path, cache_dir):
    def roles(name, text):
        return list(load_objective_file(str(_file(tmp_path, name, text))).scenarios)

    with pytest.raises(ObjectiveError, match=r"poles\.py:\d+: constraint 'cap2' .* needs 2 poles, got 3"):
        RoleControl(roles("poles", POLES), cache_dir=cache_dir)
    with pytest.raises(ObjectiveError, match="no robot can influence .* role objective 'unreachable' would control "
                                             "no robot"):
        RoleControl(roles("unreachable", UNREACHABLE), cache_dir=cache_dir)
    control = RoleControl(roles("mixed", MIXED), cache_dir=cache_dir)
    assert list(control.uncompiled) == [(0, ("R", "H", "H2"))]
    assert control.shape_name((0, ("R", "H"))) == "mixed_no_H2"
    assert control.layout(0, ("R", "H")) is not None
