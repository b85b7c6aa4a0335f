"""``sc.minimize(e, weight=w)``: a cost term w·e², e derived and ruled like a constraint's g.

Expectations are independent of the compiler: e's affine form c(x)ᵀu + d(x) is checked against
central finite differences of the expression along the dynamics (of a user model, and of the
hand-written IDM of idm_closed_form.py), and the QP's cost convention
J = ‖u − u_nom‖² + Σ w (cᵀu + d)² against its closed-form unconstrained minimum. The C and
Clarabel QPs with cost terms are compared in tests/build/test_c_controller.py; bad input through the
command line in tests/cli/test_bad_input.py.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import cbfgen
from cbfgen import IDM, Scenario
from cbfgen.authoring.loader import load_objective_file
from cbfgen.derive import derive
from cbfgen.model import Limits
from cbfgen.sim.qp import CbfQp

from support.c_build import ADVERSARIAL_HARNESS, SANITIZED, WORKSPACE, check_ctypes_bindings, program, run
from support.idm_closed_form import IDMParams, idm
from support.paths import DATA, REPO
from support.qp import QpCase
from support.states import random_states
from support.user_model import jerk_by_finite_differences, model_value, random_user_state, user_scenario

AGGRESSIVE = IDMParams(38.9, 1.0, 1.0, 2.0, 3.0)


def state_of(compiled, values: dict[str, float]) -> np.ndarray:
    return np.array([values[n] for n in compiled.manifest["state"]], dtype=float)


@pytest.mark.parametrize("backend", ["python", "c"])
def test_jerk_term_equals_finite_differences_of_a_user_model(backend, cache_dir, rng):
    """e = ḟ_H (b = 0, direct-influence rule over two robots): cᵀu + d = d/dt f along the dynamics."""
    sc, H = user_scenario()
    sc.require("accel_floor", H.f + 3.0, poles=[2.0])
    sc.minimize(H.jerk, weight=2.5)
    sc.minimize(H.f + 3.0, weight=0.5, name="soft_floor", poles=[2.0])  # below the jerk level: b = 1
    compiled = cbfgen.compile(sc, backend=backend, cache_dir=cache_dir)
    assert compiled.nk == 2 and list(compiled.cost_weights) == [2.5, 0.5]
    assert [k["order"] for k in compiled.manifest["costs"]] == [0, 1]
    worst = 0.0
    for _ in range(30):
        s = random_user_state(rng)
        c, d = compiled.cost_terms(state_of(compiled, s))
        for u in rng.uniform(-4, 2, (3, 2)):
            jerk = jerk_by_finite_differences(s, u)
            assert c[0] @ u + d[0] == pytest.approx(jerk, rel=1e-6, abs=1e-6)
            g = jerk + 2.0 * (model_value(s) + 3.0)  # ḟ + α0 (f + 3), as the constraint's g
            assert c[1] @ u + d[1] == pytest.approx(g, rel=1e-6, abs=1e-6)
            worst = max(worst, abs(c[0] @ u + d[0] - jerk) / (1.0 + abs(jerk)))
    assert worst < 1e-6


def _idmjerk_by_finite_differences(s, u, h=1e-4):
    """d/dt f_H1 of the aggressive IDM behind R1 (ṗ = v, v̇_R1 = u, v̇_H1 = a_H1), by a
    fourth-order central difference: at bumper gaps under a metre f is steep enough that the
    plain one's h² error shows."""
    def f(shift):
        return idm(s["p_H1"] + shift * s["v_H1"], s["v_H1"] + shift * s["a_H1"],
                   s["p_R1"] + shift * s["v_R1"], s["v_R1"] + shift * u, AGGRESSIVE)[0]
    return (8.0 * (f(h) - f(-h)) - (f(2 * h) - f(-2 * h))) / (12.0 * h)


def test_aggressive_jerk_term_equals_finite_differences_of_idm(cache_dir, rng):
    """tests/data/aggressive_jerk.py: sc.minimize(H1.jerk) with H1 behind R1 (IDM, by hand)."""
    (scenario,) = load_objective_file(str(DATA / "aggressive_jerk.py")).scenarios
    compiled = cbfgen.compile(scenario, backend="c", cache_dir=cache_dir)
    X = random_states(compiled.manifest, 200, rng)
    names = compiled.manifest["state"]
    errors = []
    for x in X:
        s = dict(zip(names, x))
        c, d = compiled.cost_terms(x)
        for u in rng.uniform(-4, 2, 3):
            jerk = _idmjerk_by_finite_differences(s, u)
            errors.append(abs(c[0, 0] * u + d[0] - jerk) / (1.0 + abs(jerk)))
    assert max(errors) < 1e-6, max(errors)


def test_a_cost_term_is_derived_as_the_same_constraint(cache_dir):
    """One implementation of the rules: e's c and d are the A row and −b of ψ = e."""
    def build(as_cost: bool):
        sc = Scenario("same_rules", lanes=1, dt=0.1)
        sc.background("B1", lane=1, p=20.0, v=30.0)
        R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
        H1 = sc.human("H1", lane=1, p=-20.0, v=30.0, model=IDM.aggressive())
        sc.require("gap", R1.p - H1.p - 15.0, poles=[1.0, 2.0, 3.0])
        if as_cost:
            sc.minimize(H1.v - 25.0, weight=3.0, poles=[1.0, 2.0])
        else:
            sc.require("speed", H1.v - 25.0, poles=[1.0, 2.0])
        return derive(sc.build())

    with_cost, as_constraint = build(True), build(False)
    assert with_cost.cost_matrix()[0] == as_constraint.A_matrix()[1]
    assert with_cost.cost_offsets()[0] == -as_constraint.b_vector()[1]
    assert with_cost.A_matrix() == as_constraint.A_matrix()[:1]  # the constraints are untouched


def test_python_and_c_cost_terms_agree(cache_dir, rng):
    (scenario,) = load_objective_file(str(DATA / "m1_jerk.py")).scenarios
    c_code = cbfgen.compile(scenario, backend="c", cache_dir=cache_dir)
    py_code = cbfgen.compile(scenario, backend="python", cache_dir=cache_dir)
    X = random_states(c_code.manifest, 300, rng)
    C_batch, D_batch = py_code._py.cost_terms_batch(X)
    for k, x in enumerate(X):
        c1, d1 = c_code.cost_terms(x)
        c2, d2 = py_code.cost_terms(x)
        np.testing.assert_allclose(c1, c2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d1, d2, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(C_batch[k], c2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(D_batch[k], d2, rtol=1e-12, atol=1e-9)
    assert c_code.manifest["functions"] == ["qp_setup", "psi", "cost_terms", "human_accel"]
    assert c1.shape == (2, 2) and (c1[0] != 0).all()  # both robots in e_1: a dense Hessian


def test_no_cost_terms_leave_the_interface_as_it_was(generated_copy):
    """An objective without sc.minimize has no cost entries at all (its goldens are unchanged)."""
    folder = generated_copy("aggressive")
    compiled = cbfgen.build.CompiledObjective(folder, "c")
    assert compiled.nk == 0 and "costs" not in compiled.manifest
    assert "cost_terms" not in compiled.manifest["functions"]
    assert "COST" not in (folder / "aggressive.h").read_text()


@pytest.mark.parametrize("nu", [1, 3])
def test_qp_cost_convention_closed_form(nu, rng):
    """J = ‖u − u_nom‖² + Σ w (cᵀu + d)²: with nothing active, u* = M⁻¹(u_nom − Σ w d c),
    M = I + Σ w c cᵀ; with a bound active, the KKT conditions of the same J hold."""
    qp = CbfQp(nu, 1, Limits(a_min=-1e3, a_max=1e3, v_min=0.0, v_max=1e6), 0.1, weights=[0.7, 3.0])
    for _ in range(20):
        c, d = rng.normal(size=(2, nu)), rng.normal(size=2)
        u_nom = rng.normal(size=nu)
        A, b = rng.normal(size=(1, nu)), np.array([-1e4])  # never active
        M = np.eye(nu) + c.T @ np.diag([0.7, 3.0]) @ c
        expected = np.linalg.solve(M, u_nom - c.T @ (np.array([0.7, 3.0]) * d))
        result = qp.solve(A, b, np.full(nu, 1e5), u_nom, cost=(c, d))
        assert result.mode == "hard"
        np.testing.assert_allclose(result.u, expected, rtol=1e-7, atol=1e-8)
        # An active CBF row a·u >= a·u* + 1: the solution is u* + M⁻¹aᵀ t with a·M⁻¹aᵀ t = 1.
        a = A[0]
        step = np.linalg.solve(M, a)
        hard = qp.solve(A, np.array([a @ expected + 1.0]), np.full(nu, 1e5), u_nom, cost=(c, d))
        np.testing.assert_allclose(hard.u, expected + step / (a @ step), rtol=1e-7, atol=1e-8)


def test_qp_needs_cost_exactly_when_it_has_weights():
    qp = CbfQp(1, 1, Limits(), 0.1, weights=[1.0])
    with pytest.raises(ValueError, match="cost"):
        qp.solve(np.ones((1, 1)), np.zeros(1), np.array([20.0]))
    with pytest.raises(ValueError, match="finite and > 0"):
        CbfQp(1, 1, Limits(), 0.1, weights=[0.0])


def test_simulation_with_a_cost_term_clarabel_equals_c(cache_dir):
    """cbfgen simulate's controller passes the cost terms to Clarabel as the C controller uses them:
    at every step of each run, the u it applied is as good an answer to that state's QP (with the
    cost term) as the other solver's, judged by cost and feasibility (tests/support/qp.py)."""
    from cbfgen.sim import RunOptions, simulate

    (scenario,) = load_objective_file(str(DATA / "aggressive_jerk.py")).scenarios
    runs = {qp: simulate(scenario, RunOptions(horizon_s=5.0, qp=qp)) for qp in ("clarabel", "c")}
    robot = runs["c"].names.index("R1")
    a = {qp: run.a[:, robot] for qp, run in runs.items()}
    compiled = cbfgen.compile(scenario, backend="c", cache_dir=cache_dir)
    m = compiled.manifest
    qp = CbfQp(compiled.nu, compiled.nc, Limits(**m["limits"]), m["dt"], weights=compiled.cost_weights)
    speed = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    modes = {"hard": 0, "relaxed": 1}
    for name, result in runs.items():
        for k in range(len(result.u)):
            x = np.array([getattr(result, q)[k, result.names.index(car)]
                          for q, car in (n.split("_", 1) for n in m["state"])])
            A, b = compiled.qp_setup(x)
            c, d = compiled.cost_terms(x)
            case = QpCase.of(A, b, *qp.box(x[speed]), None, (c, d, compiled.cost_weights))
            u_c, status, _ = compiled.control(x)
            ref = qp.solve(A, b, x[speed], cost=(c, d))
            other, other_mode = (ref.u, modes[ref.mode]) if name == "c" else (u_c, status)
            if result.mode[k] != other_mode:  # one hard, the other relaxed: only at the boundary of feasibility
                assert case.violation(result.u[k] if result.mode[k] == 0 else other) <= 1e-6, (name, k)
                continue
            problem = case.check_no_worse(result.u[k], other, relaxed=result.mode[k] == 1)
            assert problem is None, (name, k, problem)
    (plain,) = load_objective_file(str(REPO / "objectives" / "aggressive.py")).scenarios
    without = simulate(plain, RunOptions(horizon_s=5.0, qp="c")).a[:, robot]
    assert np.abs(a["c"] - without).max() > 1e-3  # the cost term changes what R1 does


def test_cost_controller_under_sanitizers_with_adversarial_states(tmp_path, cache_dir):
    """The C controller with a dense cost Hessian (m1_jerk), through the harness the M1
    controller passes: random and NaN/inf/huge states, every call a status code, finite u."""
    import shutil

    from cbfgen.build import C_FLAGS

    (scenario,) = load_objective_file(str(DATA / "m1_jerk.py")).scenarios
    folder = shutil.copytree(cbfgen.compile(scenario, backend="python", cache_dir=cache_dir).folder,
                             tmp_path / "m1_jerk")
    (tmp_path / "harness.c").write_text(ADVERSARIAL_HARNESS.replace("m1", "m1_jerk").replace("M1_", "M1_JERK_"))
    exe = tmp_path / "harness"
    run(["gcc", *C_FLAGS, *SANITIZED, "-I", str(folder), str(tmp_path / "harness.c"),
          str(folder / "m1_jerk.c"), "-lm", "-o", str(exe)])
    out = run([str(exe)])
    counts = [int(c) for c in out.stdout.split()]
    assert counts[4 - 1] > 0 and counts[4 - 2] > 0 and counts[4] + counts[5] > 0
    assert "runtime error" not in out.stderr


def _compiled_folder(name: str, cache_dir, tmp_path):
    """A copy of the generated folder of tests/data/<name>.py (as generated_copy gives one of
    generated/), so that building the C in it leaves the cache alone."""
    import shutil

    (scenario,) = load_objective_file(str(DATA / f"{name}.py")).scenarios
    compiled = cbfgen.compile(scenario, backend="python", cache_dir=cache_dir)
    return shutil.copytree(compiled.folder, tmp_path / name)


@pytest.mark.parametrize("name", ["aggressive_jerk", "m1_jerk"])
def test_cost_abi_equals_the_c_layout_and_the_header(name, cache_dir, tmp_path):
    """test_embedding's ABI check on objectives with cost terms: the workspace sizes (with the
    cost arrays), the info struct and every declared function (cost_terms too) match the ctypes binding
    (cbfgen.build.shared_library)."""
    folder = _compiled_folder(name, cache_dir, tmp_path / "src")
    check_ctypes_bindings(name, folder, tmp_path)


def test_cost_control_work_in_an_exact_workspace_equals_control(cache_dir, tmp_path, rng):
    """test_embedding's exact-workspace check (ASan/UBSan, garbage-filled heap buffers of exactly
    WORK_DOUBLES and WORK_INTS) on the controller with a dense cost Hessian."""
    folder = _compiled_folder("m1_jerk", cache_dir, tmp_path)
    exe = program(tmp_path, folder, "m1_jerk", WORKSPACE.replace("m3", "m1_jerk").replace("M3_", "M1_JERK_"),
                   *SANITIZED)
    X = random_states(json.loads((folder / "manifest.json").read_text()), 400, rng)
    out = run([str(exe)], input="\n".join(" ".join(repr(float(v)) for v in x) for x in X))
    count, same, solved, relaxed, _ = (int(v) for v in out.stdout.split())
    assert count == 400 and same == 400 and solved > 0 and relaxed > 0
    assert "runtime error" not in out.stderr
