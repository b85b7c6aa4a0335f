"""IDM's standard form, s* = s0 + max(0, z), z = v T + v Δv / (2 √(a_max b_max)): the model, the
derivation of its two pieces, the generated C and Python, and the simulator core.

Expectations are written here, never taken from SymPy or the generated code: Treiber's formula
with ``np.maximum`` (the core's reference), each piece as a plain numpy function, and, for the
derivation, central finite differences of each piece along the dynamics (each piece is smooth,
so its differences are exact to O(h²) even at the kink).
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import cbfgen
from cbfgen import IDM, Scenario
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import compile_objective
from cbfgen.cli import main
from cbfgen.errors import ObjectiveError
from cbfgen.sim.core import HUMAN, IDM_PAPER, IDM_STANDARD, ROBOT, Traffic
from cbfgen.sim.world import World, idm_acceleration

from support.idm_closed_form import IDMParams, idm_standard
from support.states import random_states, random_theta

ELL, DT = 5.0, 0.01
NORMAL = dict(v0=35.0, T=1.5, s0=2.0, a_max=1.4, b_max=2.0)
#: θ in which the kink is exact in binary: √(a_max b_max) = 1, so z = 1.5 v + v (v − v_R) / 2 is
#: 0 exactly for v = 20, v_R = 23 (every intermediate value is an integer).
KINK_THETA = dict(d=30.0, j_max=1.0, v0_H=35.0, T_H=1.5, s0_H=2.0, a_max_H=1.0, b_max_H=1.0)


def treiber(v, gap, v_lead, v0, T, s0, a_max, b_max, delta=4.0, form="standard"):
    """IDM as Treiber defines it (standard) or as docs/design.md §2 writes it (paper), with numpy."""
    z = v * T + v * (v - v_lead) / (2.0 * np.sqrt(a_max * b_max))
    s_star = s0 + (np.maximum(0.0, z) if form == "standard" else z)
    return a_max * (1.0 - (v / v0) ** delta - (s_star / gap) ** 2)


# -- the model -----------------------------------------------------------------------------
def test_the_form_is_validated_and_named():
    assert IDM.normal().form == "paper" and IDM.normal().type_name == "IDM"
    assert IDM.normal(form="standard").type_name == "IDM-standard"
    assert IDM.aggressive(form="standard") == IDM(v0=38.9, T=1.0, s0=1.0, a_max=2.0, b_max=3.0, form="standard")
    with pytest.raises(ObjectiveError, match="IDM form must be one of 'paper', 'standard', got 'treiber'") as err:
        IDM(form="treiber")
    assert err.value.where is not None and err.value.where.line > 0  # the user's line
    with pytest.raises(ObjectiveError, match="IDM form must be"):
        IDM.normal(form=None)


# -- the simulator core --------------------------------------------------------------------
def test_core_standard_idm_is_treibers_formula_and_the_paper_form_is_unchanged(rng):
    """B trials of a human behind a background car, random states with Δv from −25 to +25 m/s,
    through the core's per-car loop (the path that moves the humans) and its array helper."""
    B = 4000
    v = rng.uniform(0.0, 40.0, B)
    v_lead = np.clip(v + rng.uniform(-25.0, 25.0, B), 0.0, None)
    gap = rng.uniform(0.5, 80.0, B)
    params = {k: rng.uniform(0.8, 1.2, B)[:, None] * value for k, value in NORMAL.items()}
    human = {**{k: np.repeat(x, 2, axis=1) for k, x in params.items()}, "delta": 4.0, "s_min": 10.0, "dv_th": 3.0}
    p = np.stack([np.full(B, 100.0), 100.0 - ELL - gap], axis=1)
    kind = np.tile([2, HUMAN], (B, 1))  # 2: background
    out = {}
    for form, flag in (("standard", IDM_STANDARD), ("paper", IDM_PAPER)):
        core = Traffic(kind, np.ones((B, 2)), p, np.stack([v_lead, v], axis=1), 1, ELL, DT,
                       {**human, "idm": np.tile([0, flag], (B, 1))})
        out[form] = core.human_idm()[:, 1].copy()
        P = {k: x[:, 0] for k, x in params.items()}
        expected = treiber(v, gap, v_lead, **P, form=form)
        np.testing.assert_allclose(out[form], expected, rtol=1e-12, atol=1e-12)
        # the array helper, on the gaps as given (the core's are p_lead − p − ℓ, rounded)
        np.testing.assert_allclose(idm_acceleration(v, *P.values(), 4, gap, v_lead, form=form), out[form],
                                   rtol=1e-12, atol=1e-12)
    z = v * params["T"][:, 0] + v * (v - v_lead) / (2.0 * np.sqrt(params["a_max"][:, 0] * params["b_max"][:, 0]))
    assert 0.2 < (z < 0).mean() < 0.8  # both pieces are exercised
    np.testing.assert_array_equal(out["standard"][z >= 0], out["paper"][z >= 0])  # the same where z >= 0
    # Below the kink the paper's s*² = (s0 + z)² exceeds s0² once z < −2 s0: it brakes harder there
    # (and a little less for −2 s0 < z < 0, where |s0 + z| < s0).
    s0 = params["s0"][:, 0]
    hard, mild = z < -2 * s0, (z < 0) & (z > -2 * s0)
    assert hard.sum() > 500 and mild.sum() > 20
    assert (out["standard"][hard] > out["paper"][hard]).all()
    assert (out["standard"][mild] < out["paper"][mild]).all()


def test_behind_a_much_faster_leader_the_paper_form_brakes_hard_and_the_standard_does_not():
    # v = 20, leader 10 m/s faster, 10 m gap, normal driver: z = 30 − 200 / (2 √2.8) = −29.76,
    # so the paper's s* = −27.76 m and f = −9.83 m/s²; the standard's s* = s0 = 2 m, f = +1.19.
    args = (np.array([20.0]), *NORMAL.values(), 4, np.array([10.0]), np.array([30.0]))
    paper, standard = idm_acceleration(*args, form="paper")[0], idm_acceleration(*args, form="standard")[0]
    s_star = 2 + 30 - 100 / np.sqrt(2.8)
    assert paper == pytest.approx(1.4 * (1 - (20 / 35) ** 4 - (s_star / 10) ** 2), rel=1e-12)
    assert paper < -9.5
    assert standard == pytest.approx(1.4 * (1 - (20 / 35) ** 4 - 0.2 ** 2), rel=1e-12) and standard > 1.0
    with pytest.raises(KeyError):
        idm_acceleration(*args, form="treiber")


# -- the derivation and the generated code -------------------------------------------------
def _scenario(form="standard"):
    """R → H with H's standard IDM: a gap constraint (b = 3) and a jerk-level one (b = 0)."""
    sc = Scenario("std_kink")
    R = sc.robot("R", lane=1, p=0.0, v=28.0)
    H = sc.human("H", lane=1, p=-17.0, v=20.0, model=IDM.normal(form=form))
    d = sc.param("d", 30.0)
    j_max = sc.param("j_max", 1.0)
    sc.require("gap", R.p - H.p - sc.ell - d, poles=[1.0, 2.0, 3.0])
    sc.require("jerk", j_max - H.jerk)
    return sc


@pytest.fixture(scope="module")
def compiled(shared_cache):
    cache = shared_cache
    obj = _scenario().build()
    return compile_objective(obj, "c", cache_dir=cache), compile_objective(obj, "python", cache_dir=cache)


def _piece(s, piece, P):
    """f of H at state ``s`` by one piece: "paper" (s* = s0 + z) or "clipped" (s* = s0)."""
    gap = s["p_R"] - s["p_H"] - ELL
    z = s["v_H"] * P["T_H"] + s["v_H"] * (s["v_H"] - s["v_R"]) / (2.0 * np.sqrt(P["a_max_H"] * P["b_max_H"]))
    s_star = P["s0_H"] + (z if piece == "paper" else 0.0)
    return P["a_max_H"] * (1.0 - (s["v_H"] / P["v0_H"]) ** 4 - (s_star / gap) ** 2)


def _jerk(s, u, piece, P, h=1e-4):
    """ḟ_H of one piece along the dynamics: ṗ = v, v̇_R = u, v̇_H = a_H (the direct rule)."""
    rate = {"p_R": s["v_R"], "p_H": s["v_H"], "v_R": u, "v_H": s["a_H"]}
    fwd = {k: s[k] + h * rate.get(k, 0.0) for k in s}
    bwd = {k: s[k] - h * rate.get(k, 0.0) for k in s}
    return (_piece(fwd, piece, P) - _piece(bwd, piece, P)) / (2 * h)


def _rows(s, u, piece, P):
    """g of both constraints at (s, u) by one piece: ψ''' + 6ψ'' + 11ψ' + 6ψ and j_max − ḟ."""
    f, jerk = _piece(s, piece, P), _jerk(s, u, piece, P)
    psi = s["p_R"] - s["p_H"] - ELL - P["d"]
    gap = (u - s["a_R"]) / DT - jerk + 6.0 * (u - f) + 11.0 * (s["v_R"] - s["v_H"]) + 6.0 * psi
    return np.array([gap, P["j_max"] - jerk])


KINK = dict(p_R=0.0, v_R=23.0, a_R=0.5, p_H=-17.0, v_H=20.0, a_H=1.0)  # bumper gap 12 m, z = 0


@pytest.mark.parametrize("side, dv_R, piece", [("above", -1e-7, "paper"), ("at", 0.0, "paper"),
                                               ("below", 1e-7, "clipped")])
def test_derivation_at_the_kink_takes_the_active_piece(compiled, side, dv_R, piece):
    """Just above the kink (z > 0), exactly at it (z = 0) and just below (z < 0): each A u − b
    row equals g of the piece that is active there — the paper's for z ≥ 0 (the documented
    choice at z = 0), s* = s0 for z < 0 — and not g of the other piece, which differs by far more
    than the tolerance."""
    c, py = compiled
    P = KINK_THETA
    theta = np.array([P[prm["name"]] for prm in c.manifest["params"]])
    s = dict(KINK, v_R=KINK["v_R"] + dv_R)
    z = s["v_H"] * P["T_H"] + s["v_H"] * (s["v_H"] - s["v_R"]) / 2.0
    assert {"above": z > 0, "at": z == 0.0, "below": z < 0}[side]
    x = np.array([s[n] for n in c.manifest["state"]])
    other = {"paper": "clipped", "clipped": "paper"}[piece]
    for backend in (c, py):
        A, b = backend.qp_setup(x, theta)
        for u in (-2.0, 0.0, 1.5):
            got = A[:, 0] * u - b
            np.testing.assert_allclose(got, _rows(s, u, piece, P), rtol=1e-7, atol=1e-6)
            assert np.abs(got - _rows(s, u, other, P)).max() > 0.05  # the other piece is far off
        # f is continuous: both pieces agree on it at the kink, and the code gives it
        f = backend.human_accel(x, theta)[0]
        assert f == pytest.approx(_piece(s, piece, P), rel=1e-13, abs=1e-13)
        psi = backend.psi(x, theta)
        assert psi[1] == pytest.approx(P["j_max"] - (_piece(s, piece, P) - s["a_H"]) / DT, rel=1e-12)
    # C and Python agree to rounding, and the simulator core moves H by the same f
    np.testing.assert_allclose(c.qp_setup(x, theta)[0], py.qp_setup(x, theta)[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c.qp_setup(x, theta)[1], py.qp_setup(x, theta)[1], rtol=1e-12, atol=1e-10)
    core = Traffic([[ROBOT, HUMAN]], [[1, 1]], [[s["p_R"], s["p_H"]]], [[s["v_R"], s["v_H"]]], 1, ELL, DT,
                   {"v0": P["v0_H"], "T": P["T_H"], "s0": P["s0_H"], "a_max": P["a_max_H"], "b_max": P["b_max_H"],
                    "delta": 4.0, "s_min": 10.0, "dv_th": 3.0, "idm": [[0, IDM_STANDARD]]})
    assert core.human_idm()[0, 1] == pytest.approx(c.human_accel(x, theta)[0], rel=1e-14, abs=1e-14)


def test_c_and_python_agree_and_equal_the_pieces_by_hand_on_random_states(compiled, rng):
    """4000 random states (a third to two thirds of them below the kink) and θ: C and Python
    agree, and A, b, f equal the hand-written partials of the active piece (idm_closed_form)."""
    c, py = compiled
    X = random_states(c.manifest, 4000, rng)
    theta = random_theta(c.manifest, rng)
    (A_c, b_c), (A_p, b_p) = c.qp_setup_batch(X, theta), py.qp_setup_batch(X, theta)
    np.testing.assert_allclose(A_c, A_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b_c, b_p, rtol=1e-12, atol=1e-9)
    f_c, f_p = c.human_accel_batch(X, theta), py.human_accel_batch(X, theta)
    np.testing.assert_allclose(f_c, f_p, rtol=1e-12, atol=1e-12)
    for k in range(0, 4000, 499):  # the scalar entry points equal the batched ones
        A, b = py.qp_setup(X[k], theta)
        np.testing.assert_allclose(A, A_c[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b, b_c[k], rtol=1e-12, atol=1e-9)
    x = {n: X[:, i] for i, n in enumerate(c.manifest["state"])}
    P = {prm["name"]: theta[i] for i, prm in enumerate(c.manifest["params"])}
    params = IDMParams(P["v0_H"], P["T_H"], P["s0_H"], P["a_max_H"], P["b_max_H"])
    f, dp, dv, dpl, dvl = idm_standard(x["p_H"], x["v_H"], x["p_R"], x["v_R"], params)
    z = x["v_H"] * params.T + x["v_H"] * (x["v_H"] - x["v_R"]) / (2.0 * np.sqrt(params.a * params.b))
    assert 0.2 < (z < 0).mean() < 0.8
    lam = dp * x["v_H"] + dv * x["a_H"] + dpl * x["v_R"]
    psi = x["p_R"] - x["p_H"] - ELL - P["d"]
    np.testing.assert_allclose(f_c[:, 0], f, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(A_c[:, 0, 0], 1 / DT + 6 - dvl, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(A_c[:, 1, 0], -dvl, rtol=1e-10, atol=1e-12)
    expected_b = x["a_R"] / DT + lam + 6 * f - 11 * (x["v_R"] - x["v_H"]) - 6 * psi
    np.testing.assert_allclose(b_c[:, 0], expected_b, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(b_c[:, 1], lam - P["j_max"], rtol=1e-9, atol=1e-8)


def test_the_generated_code_shows_the_two_pieces_and_the_paper_form_has_none(compiled, cache_dir):
    c, _ = compiled
    source = (c.folder / "std_kink.c").read_text()
    assert "const STD_KINK_REAL _kink0 = " in source and "((_kink0 >= 0.0) ? (" in source
    assert c.manifest["cars"][1]["model"]["type"] == "IDM-standard"
    paper = cbfgen.compile(_scenario("paper"), backend="c", cache_dir=cache_dir)
    assert "_kink0" not in (paper.folder / "std_kink.c").read_text()
    assert paper.manifest["cars"][1]["model"]["type"] == "IDM"


def test_the_simulator_moves_a_standard_human_by_the_standard_form(compiled):
    """World.from_objective flags the human for the core's standard IDM, and the f the core
    computes is the generated human_accel's (declared state: z = 1.5·20 − 20·8/(2√2.8) < 0)."""
    c, _ = compiled
    obj = _scenario().build()
    world = World.from_objective(obj)
    h = world.names.index("H")
    assert world.traffic.idm[0, h] == IDM_STANDARD and list(world.idm_humans) == [h]
    x = np.array([{"p": car.p, "v": car.v, "a": 0.0}[n[0]] for car in obj.cars for n in ("p", "v", "a")])
    f = world.human_accelerations()[h]
    assert f == pytest.approx(c.human_accel(x)[0], rel=1e-14)
    assert f == pytest.approx(treiber(20.0, 12.0, 28.0, **NORMAL), rel=1e-12)
    assert f > treiber(20.0, 12.0, 28.0, **NORMAL, form="paper") + 2.0


TWO_KINKS = '''\
from cbfgen import IDM, Scenario

sc = Scenario("two_kinks", lanes=2, dt=0.01)
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-74.3, v=30.0, model=IDM.normal(form="standard"))
R2 = sc.robot("R2", lane=2, p=-5.0, v=30.0)
H2 = sc.human("H2", lane=2, p=-79.3, v=30.0, model=IDM.aggressive(form="standard"))
s_min = sc.param("s_min", 10.0)
sc.require("front", R1.p - H2.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("back", H2.p - H1.p - s_min, poles=[1.0, 2.0, 3.0])
sc.require("calm", 1.0 - H1.jerk)
'''


def test_two_standard_humans_two_kinks_deterministic_and_backends_agree(tmp_path, rng, cache_dir):
    """M1 with both humans on the standard form: one selector per kink, the same files under
    another hash seed (SymPy's sets must not order the output), C = Python = the pieces by hand."""

    source = tmp_path / "two_kinks.py"
    source.write_text(TWO_KINKS)
    assert main(["compile", str(source), "-o", str(tmp_path / "here")]) == 0
    command = [sys.executable, "-m", "cbfgen.cli", "compile", str(source), "-o", str(tmp_path / "there")]
    done = subprocess.run(command, env=dict(os.environ, PYTHONHASHSEED="4242"), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    outs = [{f.name: f.read_text() for f in (tmp_path / where / "two_kinks").iterdir()} for where in ("here", "there")]
    assert outs[0] == outs[1]
    c_source = outs[0]["two_kinks.c"]
    assert "const TWO_KINKS_REAL _kink0 = " in c_source and "const TWO_KINKS_REAL _kink1 = " in c_source
    (obj,) = load_objective_file(str(source)).objectives
    c, py = (compile_objective(obj, backend, cache_dir=cache_dir) for backend in ("c", "python"))
    X = random_states(c.manifest, 3000, rng)
    theta = random_theta(c.manifest, rng)
    (A_c, b_c), (A_p, b_p) = c.qp_setup_batch(X, theta), py.qp_setup_batch(X, theta)
    np.testing.assert_allclose(A_c, A_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b_c, b_p, rtol=1e-12, atol=1e-8)
    f = c.human_accel_batch(X, theta)
    np.testing.assert_allclose(f, py.human_accel_batch(X, theta), rtol=1e-12, atol=1e-12)
    x = {n: X[:, i] for i, n in enumerate(c.manifest["state"])}
    P = {prm["name"]: theta[i] for i, prm in enumerate(c.manifest["params"])}
    for k, (human, leader) in enumerate((("H1", "R1"), ("H2", "R2"))):
        params = IDMParams(*(P[f"{n}_{human}"] for n in ("v0", "T", "s0", "a_max", "b_max")))
        expected = idm_standard(x[f"p_{human}"], x[f"v_{human}"], x[f"p_{leader}"], x[f"v_{leader}"], params)
        np.testing.assert_allclose(f[:, k], expected[0], rtol=1e-11, atol=1e-11)
        # jerk row "calm" (b = 0): A = −∂f_H1/∂v_R1 on u_R1, nothing on u_R2
        if human == "H1":
            np.testing.assert_allclose(A_c[:, 2, 0], -expected[4], rtol=1e-10, atol=1e-12)
            assert (A_c[:, 2, 1] == 0).all()


def test_an_unknown_form_is_one_line_at_its_declaration(tmp_path, capsys):
    path = tmp_path / "bad_form.py"
    path.write_text(TWO_KINKS.replace('IDM.aggressive(form="standard")', 'IDM.aggressive(form="Standard")'))
    assert main(["compile", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"{path}:7: IDM form must be one of 'paper', 'standard', got 'Standard'"
    assert not (tmp_path / "out").exists()
