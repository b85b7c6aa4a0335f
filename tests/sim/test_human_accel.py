"""<name>_human_accel: every human's model, generated for C and Python, and for any topology.

The expectations are written here by hand: the IDM of docs/design.md §2 and the user model of
examples/custom_model.py, evaluated with numpy, never through SymPy or the generated code.
"""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from cbfgen import Scenario, UserModel
from cbfgen.authoring.handles import resolving_topology
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import C_FLAGS, StateError, compile_human_models, compile_objective
from cbfgen.derive import derive
from cbfgen.errors import DerivationError, ObjectiveError
from cbfgen.model.objective import Objective

from support.paths import REPO
from support.states import random_states, random_theta

FILES = {"m1": "objectives/m1.py", "m3": "objectives/m3.py", "aggressive": "objectives/aggressive.py",
         "wary": "examples/custom_model.py"}  # the objectives C and Python are compared on


def objective(name: str) -> Objective:
    return load_objective_file(str(REPO / FILES.get(name, f"objectives/{name}.py"))).objectives[0]


def both(obj, cache_dir, models_only=False):
    compile_ = compile_human_models if models_only else compile_objective
    return compile_(obj, backend="c", cache_dir=cache_dir), compile_(obj, backend="python", cache_dir=cache_dir)


def idm_by_hand(X, theta, manifest, human, leader):
    """docs/design.md §2: f = a_max (1 − (v/v0)^4 − (s*/s)²), s* = s0 + v T + v Δv / (2 √(a_max b_max))."""
    x = {n: X[:, i] for i, n in enumerate(manifest["state"])}
    P = {p["name"]: theta[i] for i, p in enumerate(manifest["params"])}
    v0, T, s0, a, b = (P[f"{k}_{human}"] for k in ("v0", "T", "s0", "a_max", "b_max"))
    v = x[f"v_{human}"]
    free = a * (1.0 - (v / v0) ** 4)
    if leader is None:
        return free
    s = x[f"p_{leader}"] - x[f"p_{human}"] - manifest["ell"]
    s_star = s0 + v * T + v * (v - x[f"v_{leader}"]) / (2.0 * np.sqrt(a * b))
    return free - a * (s_star / s) ** 2


def wary_by_hand(X, theta, manifest):
    """examples/custom_model.py: k (v_R1 − v_H1) + c (p_R1 − p_H1 − d) − 0.02 (v_R2 − v_H1)."""
    x = {n: X[:, i] for i, n in enumerate(manifest["state"])}
    P = {p["name"]: theta[i] for i, p in enumerate(manifest["params"])}
    follow = P["k_H1"] * (x["v_R1"] - x["v_H1"]) + P["c_H1"] * (x["p_R1"] - x["p_H1"] - P["d_H1"])
    return follow - 0.02 * (x["v_R2"] - x["v_H1"])


# -- C and Python, against each other and against the formulas ---------------------------------
@pytest.mark.parametrize("name", list(FILES))
def test_c_and_python_agree_and_equal_the_models_by_hand(name, cache_dir, rng):
    obj = objective(name)
    c, py = both(obj, cache_dir)
    assert c.humans == py.humans == [h.name for h in obj.humans()] == c.manifest["humans"]
    assert c.nh == len(c.humans) and "human_accel" in c.functions
    X = random_states(c.manifest, 4000, rng)
    theta = random_theta(c.manifest, rng)
    f_c, status_c = c.human_accel_batch(X, theta, return_status=True)
    f_p, status_p = py.human_accel_batch(X, theta, return_status=True)
    assert f_c.shape == (4000, c.nh) and (status_c == 0).all() and (status_p == 0).all()
    np.testing.assert_allclose(f_c, f_p, rtol=1e-12, atol=1e-12)
    for k in range(0, 4000, 397):  # the scalar entry points equal the batched ones
        np.testing.assert_array_equal(c.human_accel(X[k], theta), f_c[k])
        np.testing.assert_allclose(py.human_accel(X[k], theta), f_c[k], rtol=1e-12, atol=1e-12)
    for i, human in enumerate(c.humans):
        if obj.models[human].type_name == "IDM":
            expected = idm_by_hand(X, theta, c.manifest, human, obj.leaders[human])
        else:
            expected = wary_by_hand(X, theta, c.manifest)
        np.testing.assert_allclose(f_c[:, i], expected, rtol=1e-11, atol=1e-11)


def test_default_theta_and_the_index_macros(cache_dir, rng):
    c, py = both(objective("m3"), cache_dir)
    x = random_states(c.manifest, 1, rng)[0]
    np.testing.assert_array_equal(c.human_accel(x), c.human_accel(x, c.theta_default))
    f = np.empty(c.nh)
    assert c._lib.m3_human_accel(c._ptr(x), None, c._ptr(f)) == 0  # NULL theta: the defaults
    np.testing.assert_array_equal(f, c.human_accel(x))
    header = (c.folder / "m3.h").read_text()
    assert "#define M3_NH 2 " in header and "#define M3_H_H1 0\n#define M3_H_H2 1\n" in header
    assert "int m3_human_accel(const M3_REAL *x, const M3_REAL *theta, M3_REAL *f);" in header


# -- errors ------------------------------------------------------------------------------------
def test_error_codes(cache_dir, rng):
    c, py = both(objective("m1"), cache_dir)
    m = c.manifest
    x = random_states(m, 1, rng)[0]
    for bad in (np.nan, np.inf):
        y = x.copy()
        y[m["state"].index("v_H2")] = bad
        for backend in (c, py):
            with pytest.raises(StateError) as err:
                backend.human_accel(y)
            assert err.value.code == -1
    theta = c.theta_default.copy()
    theta[-1] = np.nan
    for backend in (c, py):
        with pytest.raises(StateError) as err:
            backend.human_accel(x, theta)
        assert err.value.code == -1
    gap0 = x.copy()
    gap0[m["state"].index("p_H2")] = x[m["state"].index("p_R2")] - m["ell"]  # bumper gap exactly 0
    for backend in (c, py):
        with pytest.raises(StateError) as err:
            backend.human_accel(gap0)
        assert err.value.code == -2
    huge = x.copy()
    huge[m["state"].index("v_H1")] = 1e300  # finite state, non-finite f
    for backend in (c, py):
        with pytest.raises(StateError) as err:
            backend.human_accel(huge)
        assert err.value.code == -3
    X = np.stack([x, gap0, np.full_like(x, np.nan), huge])
    for backend in (c, py):
        f, status = backend.human_accel_batch(X, return_status=True)
        assert list(status) == [0, -2, -1, -3]
        assert np.isfinite(f[0]).all() and np.isnan(f[1:]).all()
    f = np.empty(2)
    assert c._lib.m1_human_accel(None, None, c._ptr(f)) == -4
    assert c._lib.m1_human_accel(c._ptr(x), None, None) == -4


def test_bind_human_accel_evaluates_in_place(cache_dir, rng):
    for compiled in both(objective("m3"), cache_dir):
        x, theta, f = np.zeros(compiled.nx), compiled.theta_default.copy(), np.zeros(compiled.nh)
        accel = compiled.bind_human_accel(x, theta, f)
        for state in random_states(compiled.manifest, 5, rng):
            x[:] = state
            assert accel() == 0
            np.testing.assert_allclose(f, compiled.human_accel(state), rtol=1e-12, atol=1e-12)
        x[0] = np.nan
        assert accel() == -1
        with pytest.raises(ValueError, match="C-contiguous float64"):
            compiled.bind_human_accel(x, theta, np.zeros(compiled.nh + 1))


# -- strict C, with and without humans ---------------------------------------------------------
def no_humans() -> Scenario:
    sc = Scenario("lonely", lanes=1)
    B1 = sc.background("B1", lane=1, p=40.0, v=30.0)
    R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
    sc.require("gap", B1.p - R1.p - 10.0, poles=[1.0, 2.0, 3.0])
    return sc


HARNESS = r"""
#include <stdio.h>
#include "NAME.h"
int main(void) {
    double x[PFX_NX], f[PFX_NH + 1];
    int i, rc;
    for (i = 0; i < PFX_NX; ++i) {
        if (scanf("%lf", &x[i]) != 1) return 10;
    }
    rc = NAME_human_accel(x, NULL, f);
    if (rc != PFX_OK) return 20;
    if (NAME_human_accel_batch(1, x, NULL, f, NULL) != 0) return 30;
    if (NAME_human_accel(NULL, NULL, f) != PFX_ERR_NULL) return 40;
    for (i = 0; i < PFX_NH; ++i) printf("%.17g\n", f[i]);
    return 0;
}
"""


def build_and_run(folder, name, x, tmp_path):
    main = tmp_path / f"main_{name}.c"
    main.write_text(HARNESS.replace("NAME", name).replace("PFX", name.upper()))
    exe = tmp_path / f"prog_{name}"
    subprocess.run(["gcc", *C_FLAGS, "-O2", "-I", str(folder), str(main), str(folder / f"{name}.c"),
                    "-o", str(exe), "-lm"], check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], input=" ".join(repr(float(v)) for v in x), capture_output=True,
                         text=True, check=True)
    return np.array([float(v) for v in out.stdout.split()])


@pytest.mark.parametrize("case", ["m3", "m3_models", "lonely", "lonely_models"])
def test_strict_c99_including_no_humans_and_models_only(case, cache_dir, tmp_path, rng):
    obj = no_humans().build() if case.startswith("lonely") else objective("m3")
    c, py = both(obj, cache_dir, models_only=case.endswith("_models"))
    assert c.name == case
    x = random_states(c.manifest, 1, rng)[0]
    values = build_and_run(c.folder, case, x, tmp_path)
    np.testing.assert_allclose(values, py.human_accel(x), rtol=1e-12, atol=1e-12)
    if case.startswith("lonely"):
        assert c.nh == 0 and c.humans == [] and c.human_accel(x).shape == (0,)
        assert getattr(c._lib, f"{case}_human_accel")(c._ptr(x), None, None) == 0  # f may be NULL
        f, status = py.human_accel_batch(np.stack([x, x]), return_status=True)
        assert f.shape == (2, 0) and list(status) == [0, 0]
        assert py.human_accel_batch(np.empty((0, c.nx))).shape == (0, 0)


# -- other topologies --------------------------------------------------------------------------
def test_for_topology_reresolves_leaders_and_models_without_touching_the_scenario():
    loaded = load_objective_file(str(REPO / FILES["m3"]))
    scenario, base = loaded.scenarios[0], loaded.objectives[0]
    positions = {c.name: c.p for c in base.cars} | {"H1": -90.0}
    moved = base.for_topology(lanes={"H1": 2}, positions=positions)
    assert moved.leaders == {"R1": None, "H1": "R2", "H2": "R1", "R2": None, "R3": "H1"}
    assert moved.constraints == base.constraints and moved.params == base.params and moved.name == "m3"
    assert "p_R1" in {s.name for s in moved.models["H2"].expr.free_symbols}
    assert moved.digest() != base.digest()
    # The scenario's own cars are as declared, and the old entry point is a thin wrapper.
    assert scenario.build().leaders == base.leaders and scenario.build() == base
    assert scenario.build(lanes={"H1": 2}, positions=positions).digest() == moved.digest()
    assert base.for_topology().digest() == base.digest()
    assert moved.for_topology(lanes={"H1": 1}, positions={c.name: c.p for c in base.cars}).digest() == base.digest()


def test_for_topology_calls_a_user_model_again_with_the_new_leader():
    base = objective("wary")
    moved = base.for_topology(lanes={"H1": 2}, positions={"H1": -30.0})
    assert moved.leaders["H1"] == "R2"
    names = {s.name for s in moved.models["H1"].expr.free_symbols}
    assert "p_R2" in names and "p_R1" not in names
    assert "p_R1" in {s.name for s in base.models["H1"].expr.free_symbols}


def test_handles_a_model_captured_follow_the_topology_being_resolved():
    sc = Scenario("watcher", lanes=2)
    R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
    sc.background("B1", lane=1, p=50.0, v=30.0)
    sc.robot("R2", lane=2, p=-5.0, v=30.0)
    H2 = sc.human("H2", lane=2, p=-35.0, v=30.0)
    # H1 watches H2's leader through the handle the file holds, not through ``me``.
    H1 = sc.human("H1", lane=1, p=-30.0, v=30.0, model=UserModel(
        lambda me, P: P.k * (H2.leader.v - me.v) + 0.0 * H2.lane, params={"k": 0.5}))
    sc.require("gap", R1.p - H1.p - 10.0, poles=[1.0, 2.0, 3.0])
    base = sc.build()
    moved = base.for_topology(lanes={"H2": 1}, positions={"H2": 20.0} | {c.name: c.p for c in base.cars
                                                                        if c.name != "H2"})
    assert "v_R2" in {s.name for s in base.models["H1"].expr.free_symbols}
    assert moved.leaders["H2"] == "B1" and "v_B1" in {s.name for s in moved.models["H1"].expr.free_symbols}
    assert H2.leader.name == "R2" and H2.lane == 2  # outside a resolution: the declared topology


@pytest.mark.parametrize("lanes, positions, message", [
    ({}, {"H1": -2.0}, "overlap in lane 1"),
    ({"H1": 2}, {"H1": 60.0}, "the model of H1 failed"),  # no leader: me.leader is None
    ({"H9": 1}, {}, "no car named 'H9'"),
    ({"H1": 3}, {}, "lane 3 does not exist"),
    ({}, {"H1": float("nan")}, "not a finite number"),
])
def test_for_topology_errors_are_one_line(lanes, positions, message):
    with pytest.raises(ObjectiveError, match=message) as err:
        objective("wary").for_topology(lanes=lanes, positions=positions)
    assert "\n" not in str(err.value)
    assert resolving_topology() is None  # a failing model leaves no topology bound


def test_an_objective_built_by_hand_cannot_be_reresolved():
    base = objective("m1")
    bare = Objective(**{f: getattr(base, f) for f in base.__dataclass_fields__ if f != "resolver"})
    assert bare == base and bare.digest() == base.digest()
    with pytest.raises(ObjectiveError, match="not built by a Scenario"):
        bare.for_topology(lanes={"H2": 1})


def test_models_of_a_topology_that_does_not_derive(cache_dir, rng):
    """S3 after the lane change: H1 follows the background car, so no robot can influence the
    incentive (a DerivationError), but its model must still be evaluated."""
    base = objective("s3")
    moved = base.for_topology(lanes={"H1": 2}, positions={"R1": 0.0, "H1": 20.0, "B1": 40.0})
    assert moved.leaders["H1"] == "B1"
    with pytest.raises(DerivationError, match="no robot can influence"):
        derive(moved)
    c, py = both(moved, cache_dir, models_only=True)
    assert c.name == py.name == "s3_models" and c.functions == ["human_accel"] and c.nc == 0
    assert c.manifest["cars"][1]["leader"] == "B1" and c.manifest["humans"] == ["H1"]
    with pytest.raises(ValueError, match="only the human models"):
        c.qp_setup(np.zeros(c.nx))
    assert not hasattr(py._py, "qp_setup")
    X = random_states(c.manifest, 2000, rng)
    theta = random_theta(c.manifest, rng)
    assert theta.shape == (len(base.params),)  # θ keeps its layout
    f_c, f_p = c.human_accel_batch(X, theta), py.human_accel_batch(X, theta)
    np.testing.assert_allclose(f_c, f_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f_c[:, 0], idm_by_hand(X, theta, c.manifest, "H1", "B1"), rtol=1e-11, atol=1e-11)
    assert compile_human_models(moved, backend="c", cache_dir=cache_dir) is c  # cached


def test_models_only_of_the_declared_topology_equal_the_full_objective(cache_dir, rng):
    obj = objective("m1")
    full = compile_objective(obj, backend="c", cache_dir=cache_dir)
    models = compile_human_models(obj, backend="c", cache_dir=cache_dir)
    assert models.folder != full.folder and models.name == "m1_models"
    assert models.manifest["params"] == full.manifest["params"]
    X = random_states(full.manifest, 500, rng)
    np.testing.assert_array_equal(models.human_accel_batch(X), full.human_accel_batch(X))


def test_a_parameter_named_f_is_refused():
    sc = Scenario("clash")
    with pytest.raises(ObjectiveError, match="'f' is used by the generated code"):
        sc.param("f", 1.0)

