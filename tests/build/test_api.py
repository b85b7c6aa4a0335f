"""cbfgen.compile: the on-disk cache, both backends, objectives built in code."""
from __future__ import annotations

import numpy as np
import pytest

import cbfgen
import cbfgen.build.cache as build
from cbfgen import IDM, Scenario

from support.states import random_states


def merge(p_h2: float = -35.0, s_min: float = 10.0) -> Scenario:
    sc = Scenario("api_m1", lanes=2)
    R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
    H1 = sc.human("H1", lane=1, p=-30.0, v=30.0, model=IDM.normal())
    sc.robot("R2", lane=2, p=-5.0, v=30.0)
    H2 = sc.human("H2", lane=2, p=p_h2, v=30.0, model=IDM.normal())
    gap = sc.param("s_min", s_min)
    sc.require("front", R1.p - H2.p - gap, poles=[1, 2, 3])
    sc.require("back", H2.p - H1.p - gap, poles=[1, 2, 3])
    return sc


def test_compile_returns_working_code_for_both_backends(cache_dir, rng):
    py = cbfgen.compile(merge(), backend="python", cache_dir=cache_dir)
    c = cbfgen.compile(merge(), backend="c", cache_dir=cache_dir)
    assert (py.nx, py.np, py.nu, py.nc) == (12, 11, 2, 2)
    assert py.folder == c.folder and (c.folder / "libapi_m1.so").exists()
    X = random_states(py.manifest, 200, rng)
    A_py, b_py = py.qp_setup_batch(X)
    A_c, b_c = c.qp_setup_batch(X)
    np.testing.assert_allclose(A_c, A_py, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(b_c, b_py, rtol=1e-11, atol=1e-7)


def test_cache_is_keyed_by_what_the_code_depends_on(private_cache):
    a = cbfgen.compile(merge(), cache_dir=private_cache)
    assert cbfgen.compile(merge(), cache_dir=private_cache) is a  # memory cache
    # Initial positions do not change the code (same leaders): same entry.
    assert cbfgen.compile(merge(p_h2=-40.0), cache_dir=private_cache).folder == a.folder
    # A different default does.
    assert cbfgen.compile(merge(s_min=12.0), cache_dir=private_cache).folder != a.folder


def test_a_cached_objective_is_loaded_without_deriving_again(private_cache, monkeypatch):
    first = cbfgen.compile(merge(), backend="c", cache_dir=private_cache)
    monkeypatch.setattr(build, "_loaded", {})  # as in a new process

    def refuse(*_):
        raise AssertionError("derived again although the objective is cached")

    monkeypatch.setattr(build, "derive", refuse)
    monkeypatch.setattr(build, "generate", refuse)
    again = cbfgen.compile(merge(), backend="c", cache_dir=private_cache)
    assert again is not first and again.folder == first.folder
    x = random_states(again.manifest, 1, np.random.default_rng(1))[0]
    np.testing.assert_array_equal(again.qp_setup(x)[0], first.qp_setup(x)[0])


def test_state_errors_carry_their_code(cache_dir):
    compiled = cbfgen.compile(merge(), backend="c", cache_dir=cache_dir)
    x = np.zeros(compiled.nx)  # every car at 0: gaps are negative
    with pytest.raises(build.StateError) as err:
        compiled.qp_setup(x)
    assert err.value.code == -2
    with pytest.raises(ValueError, match="shape"):
        compiled.qp_setup(np.zeros(3))


def test_unknown_backend_is_refused(cache_dir):
    with pytest.raises(ValueError, match="backend"):
        cbfgen.compile(merge(), backend="fortran", cache_dir=cache_dir)


def test_named_constants_compile_in_strict_c99_and_agree_with_python(cache_dir, rng):
    """π and e in ψ: C99's <math.h> has no M_PI or M_E, so they must reach C as literals."""
    import sympy
    sc = Scenario("api_consts")
    R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
    H1 = sc.human("H1", lane=1, p=-30.0, v=30.0, model=IDM.normal())
    sc.require("gap", R1.p - H1.p - sympy.pi * sympy.E - sympy.GoldenRatio, poles=[1, 2, 3])
    c = cbfgen.compile(sc, backend="c", cache_dir=cache_dir)
    py = cbfgen.compile(sc, backend="python", cache_dir=cache_dir)
    source = (c.folder / "api_consts.c").read_text()
    assert "M_PI" not in source and "M_E" not in source
    X = random_states(py.manifest, 50, rng)
    np.testing.assert_allclose(c.qp_setup_batch(X)[1], py.qp_setup_batch(X)[1], rtol=1e-12, atol=1e-9)
    x = X[0]
    i = {name: k for k, name in enumerate(py.manifest["state"])}
    gap = x[i["p_R1"]] - x[i["p_H1"]] - np.pi * np.e - (1 + 5 ** 0.5) / 2
    assert np.isclose(c.psi(x)[0], gap, rtol=0, atol=1e-12) and np.isclose(py.psi(x)[0], gap, rtol=0, atol=1e-12)
