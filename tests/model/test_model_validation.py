"""Nonsense model parameters are refused where the model is declared (issue 11, item 2).

The rules (cbfgen/model/situation.py): IDM's v0, T, a_max, b_max and δ are > 0 and s0 ≥ 0; a UserModel's
defaults are finite, its noise names declared parameters with σ ≥ 0 and a floor at most
the default; LaneChange's s_min and Δv_th are ≥ 0; robot Limits have a_min < 0 < a_max
and 0 ≤ v_min < v_max; every value is a finite number. Each rule is checked twice: through the
command line on a real objective file (exit 2, one line ``bad.py:LINE: ...`` with the line of
the declaration, no traceback, nothing written) and through the Python API (ObjectiveError at
the line of this file that made the model). The values just inside each rule must compile.
"""
from __future__ import annotations

import os
import textwrap
from concurrent.futures import ThreadPoolExecutor

import pytest

from cbfgen import IDM, LaneChange, Limits, ObjectiveError, Scenario, UserModel

from support.cli import assert_one_line_error, run_compile, snapshot

pytestmark = pytest.mark.xdist_group("model_validation")  # its module-scoped fixture runs once, on one worker

MARK = "# <-- declared here"

# (id, the declaration with one bad value, a word the message must contain)
BAD = [
    ("idm_v0_negative", "IDM(v0=-35.0)", "v0 must be > 0"),
    ("idm_v0_zero", "IDM(v0=0.0)", "v0 must be > 0"),
    ("idm_T_zero", "IDM(T=0.0)", "T must be > 0"),
    ("idm_a_max_negative", "IDM(a_max=-1.4)", "a_max must be > 0"),
    ("idm_b_max_zero", "IDM(b_max=0)", "b_max must be > 0"),
    ("idm_delta_zero", "IDM(delta=0)", "delta must be > 0"),
    ("idm_s0_negative", "IDM(s0=-2.0)", "s0 must be >= 0"),
    ("idm_v0_inf", "IDM(v0=float('inf'))", "v0 must be a finite number"),
    ("idm_T_nan", "IDM(T=float('nan'))", "T must be a finite number"),
    ("idm_s0_text", "IDM(s0='2')", "s0 must be a finite number"),
    ("idm_a_max_bool", "IDM(a_max=True)", "a_max must be a finite number"),
    ("idm_aggressive_v0", "IDM.aggressive(v0=-1.0)", "v0 must be > 0"),
    ("user_default_inf", "UserModel(lambda me, P: P.k * me.v, params={'k': float('inf')})", "finite number"),
    ("user_default_nan", "UserModel(lambda me, P: P.k * me.v, params={'k': float('nan')})", "finite number"),
    ("user_default_text", "UserModel(lambda me, P: P.k * me.v, params={'k': 'fast'})", "finite number"),
    ("user_params_list", "UserModel(lambda me, P: me.v, params=[0.5])", "map parameter names"),
    ("user_fn_not_callable", "UserModel(0.5)", "needs a function"),
    ("user_name_table_breaking", "UserModel(lambda me, P: -me.v, name='a|b')", "UserModel name"),
    ("user_noise_unknown", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'c': 0.1})",
     "noise names 'c', which is not one of its parameters (declared: 'k')"),
    ("user_noise_negative", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': -0.1})",
     "standard deviation of UserModel parameter 'k' must be >= 0"),
    ("user_noise_nan", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': float('nan')})",
     "standard deviation of UserModel parameter 'k' must be a finite number"),
    ("user_noise_inf", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': (float('inf'), 0)})",
     "standard deviation of UserModel parameter 'k' must be a finite number"),
    ("user_noise_text", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': 'some'})",
     "must be a finite number"),
    ("user_noise_floor_above", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': (0.1, 0.6)})",
     "floor of UserModel parameter 'k' must be at most its default 0.5"),
    ("user_noise_floor_nan", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': (0.1, float('nan'))})",
     "floor of UserModel parameter 'k' must be a finite number"),
    ("user_noise_triple", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise={'k': (0.1, 0, 1)})",
     "(standard deviation, floor)"),
    ("user_noise_list", "UserModel(lambda me, P: P.k * me.v, params={'k': 0.5}, noise=[0.1])",
     "noise must map parameter names"),
]
BAD_LANE_CHANGE = [
    ("lane_change_s_min_negative", "LaneChange(s_min=-10.0)", "s_min must be >= 0"),
    ("lane_change_dv_th_negative", "LaneChange(dv_th=-3.0)", "dv_th must be >= 0"),
    ("lane_change_s_min_nan", "LaneChange(s_min=float('nan'))", "s_min must be a finite number"),
]
BAD_LIMITS = [
    ("limits_a_min_positive", "Limits(a_min=1.0)", "a_min < 0 < a_max"),
    ("limits_a_max_zero", "Limits(a_max=0.0)", "a_min < 0 < a_max"),
    ("limits_v_min_above_v_max", "Limits(v_min=30.0, v_max=20.0)", "v_min < v_max"),
    ("limits_v_min_equal_v_max", "Limits(v_min=20.0, v_max=20.0)", "v_min < v_max"),
    ("limits_v_min_negative", "Limits(v_min=-5.0)", "v_min must be >= 0"),
    ("limits_v_max_inf", "Limits(v_max=float('inf'))", "v_max must be a finite number"),
]
# Just inside every rule: these must compile.
GOOD = [
    ("idm_s0_zero", "IDM(s0=0.0)"),
    ("idm_small_positive", "IDM(v0=1e-3, T=1e-3, a_max=1e-3, b_max=1e-3, delta=1)"),
    ("user_defaults", "UserModel(lambda me, P: P.k * (me.leader.v - me.v), params={'k': 0})"),
    ("user_noise_edges", "UserModel(lambda me, P: P.k * (me.leader.v - me.v) + P.c, params={'k': 0.5, 'c': 0}, "
                         "noise={'k': (0, 0.5), 'c': 0.0})"),
]
GOOD_LANE_CHANGE = [("lane_change_zero", "LaneChange(s_min=0.0, dv_th=0.0)")]
GOOD_LIMITS = [("limits_v_min_zero", "Limits(a_min=-0.5, a_max=0.5, v_min=0.0, v_max=0.1)")]


def objective_file(model: str = "IDM.normal()", lane_change: str = "LaneChange()",
                   limits: str = "Limits()") -> str:
    """A valid one-lane objective, R1 ahead of H1, with the given declarations (the marked line
    is the one that holds them)."""
    return textwrap.dedent(f"""\
        from cbfgen import IDM, LaneChange, Limits, Scenario, UserModel

        sc = Scenario("checked", lanes=1,
                      limits={limits})  {MARK if limits != "Limits()" else ""}
        R1 = sc.robot("R1", lane=1, p=0.0, v=20.0)
        H1 = sc.human("H1", lane=1, p=-30.0, v=20.0,
                      model={model},  {MARK if model != "IDM.normal()" else ""}
                      lane_change={lane_change})  {MARK if lane_change != "LaneChange()" else ""}
        sc.require("gap", R1.p - H1.p - 10.0, poles=[1.0, 2.0, 3.0])
        """)


def _marked_line(source: str) -> int:
    (line,) = [i for i, text in enumerate(source.splitlines(), start=1) if MARK in text]
    return line


CASES = ([(name, objective_file(model=decl), word) for name, decl, word in BAD]
         + [(name, objective_file(lane_change=decl), word) for name, decl, word in BAD_LANE_CHANGE]
         + [(name, objective_file(limits=decl), word) for name, decl, word in BAD_LIMITS])
GOOD_CASES = ([(name, objective_file(model=decl)) for name, decl in GOOD]
              + [(name, objective_file(lane_change=decl)) for name, decl in GOOD_LANE_CHANGE]
              + [(name, objective_file(limits=decl)) for name, decl in GOOD_LIMITS])


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """Every file of CASES and GOOD_CASES through ``cbfgen compile``, in parallel."""
    root = tmp_path_factory.mktemp("model_validation")

    def one(case):
        name, source = case[0], case[1]
        folder = root / name
        folder.mkdir()
        (folder / "bad.py").write_text(source)
        return name, (folder, run_compile(["bad.py"], "out", folder))

    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        return dict(pool.map(one, CASES + GOOD_CASES))


@pytest.mark.parametrize("name, source, word", CASES, ids=[c[0] for c in CASES])
def test_cli_refuses_the_declaration_in_one_line(name, source, word, compiled):
    folder, proc = compiled[name]
    assert_one_line_error(proc, f"bad.py:{_marked_line(source)}:", word)
    assert snapshot(folder / "out") is None, "nothing may be written"


@pytest.mark.parametrize("name, source", GOOD_CASES, ids=[c[0] for c in GOOD_CASES])
def test_cli_compiles_values_just_inside_the_rules(name, source, compiled):
    folder, proc = compiled[name]
    assert proc.returncode == 0, proc.stderr
    assert (folder / "out" / "checked" / "checked.c").is_file()


# -- the Python API: the error names this file and the line of the declaration ---------------
API_CASES = [(name, decl, word) for name, decl, word in BAD + BAD_LANE_CHANGE + BAD_LIMITS]


@pytest.mark.parametrize("name, decl, word", API_CASES, ids=[c[0] for c in API_CASES])
def test_api_raises_at_the_declaring_line(name, decl, word):
    scope = {"IDM": IDM, "UserModel": UserModel, "LaneChange": LaneChange, "Limits": Limits}
    code = compile(f"\n\n{decl}\n", __file__, "eval")  # the declaration on line 3 of "this file"
    with pytest.raises(ObjectiveError) as err:
        eval(code, scope)
    assert word in err.value.message
    assert err.value.where is not None
    assert (err.value.where.file, err.value.where.line) == (__file__, 3)
    assert str(err.value).startswith(f"{__file__}:3: ") and "\n" not in str(err.value)


def test_api_error_points_at_the_model_in_a_multi_line_declaration():
    sc = Scenario("api", lanes=1)
    sc.robot("R1", lane=1, p=0.0, v=20.0)
    with pytest.raises(ObjectiveError, match="v0 must be > 0") as err:
        sc.human("H1", lane=1, p=-30.0, v=20.0,
                 model=IDM(v0=-35.0))
    line = test_api_error_points_at_the_model_in_a_multi_line_declaration.__code__.co_firstlineno + 5
    assert (err.value.where.file, err.value.where.line) == (__file__, line)


def test_values_are_kept_as_declared():
    """Validation changes nothing: δ stays an integer (the exponent the code is generated with)."""
    idm = IDM(v0=30, delta=4)
    assert idm.parameter_defaults() == {"v0": 30, "T": 1.5, "s0": 2.0, "a_max": 1.4, "b_max": 2.0}
    assert isinstance(idm.delta, int) and isinstance(idm.v0, int)
    assert IDM.aggressive() == IDM(v0=38.9, T=1.0, s0=1.0, a_max=2.0, b_max=3.0)


def test_studies_draws_build_valid_models():
    """The flow study's perturbed IDMs are clipped into the rules: many draws build without error."""
    import numpy as np

    from cbfgen.studies.flow.draws import draw_trial

    rng = np.random.default_rng(11)
    for _ in range(200):
        trial = draw_trial(rng)
        assert all(c.idm.v0 > 0 and c.idm.T > 0 and c.idm.s0 >= 0 for c in trial.cars)
