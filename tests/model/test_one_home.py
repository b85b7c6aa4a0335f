"""One home per formula (issue 21): every rule that was written in several places is now written
once, and each caller's numbers are the ones it had.

- the robots' speed limits as acceleration bounds: ``Limits.acceleration_bounds`` equals the
  generated C controller's ``<name>_box`` bit for bit (observed through ``<name>_control`` built
  with its iteration cap at 0, which returns the nominal control clipped to the box);
- the IDM equilibrium gap: ``cbfgen.model.equilibrium_gap`` gives the flow draws (Python floats)
  and the traffic draws (arrays) the numbers of their old formulas, which are written out here;
- the parameter noise: ``draw_idm_params`` in each caller's draw order reproduces the old draw
  sequences, written out here;
- the human parameter names: one tuple each in ``cbfgen.model``, spelled out nowhere else;
- the flow planner's guard: the core's IDM without the free-road term, s* floored at 0.
"""
from __future__ import annotations

import ctypes
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import cbfgen
from cbfgen import Scenario
from cbfgen.build import C_FLAGS
from cbfgen.model import (
    EQUILIBRIUM_RATIO_CAP,
    HUMAN_PARAMS,
    IDM,
    IDM_PARAMS,
    LaneChange,
    Limits,
    equilibrium_gap,
)
from cbfgen.sim.config import NoiseConfig
from cbfgen.sim.core import NO_FREE_ROAD, Traffic, idm_acceleration
from cbfgen.sim.noise import SIMULATOR_DRAW_ORDER, draw_human_params, draw_idm_params
from cbfgen.sim.qp import CbfQp

from support.paths import REPO

# -- the speed limits as acceleration bounds ---------------------------------------------------

BOX_CASES = [(Limits(), 0.01), (Limits(), 0.1), (Limits(a_min=-3.0, a_max=1.5, v_min=2.5, v_max=31.3), 0.05),
             (Limits(a_min=-0.7, a_max=0.3, v_min=0.1, v_max=33.3), 0.03)]


def _two_robots(limits: Limits, dt: float) -> Scenario:
    sc = Scenario("box", lanes=2, dt=dt, limits=limits)
    R1 = sc.robot("R1", lane=1, p=0.0, v=20.0)
    H1 = sc.human("H1", lane=1, p=-30.0, v=20.0, model=IDM.normal())
    sc.robot("R2", lane=2, p=0.0, v=20.0)
    sc.require("gap", R1.p - H1.p - sc.ell - 10.0, poles=[1.0, 2.0, 3.0])
    sc.simulate(horizon=1.0)
    return sc


def _capped_controller(folder: Path, name: str, tmp_path: Path):
    """The generated C built with ``<NAME>_QP_MAX_ITER`` 0: every call ends in FALLBACK, whose u is
    the nominal control clipped to the box ``<name>_box`` computed (the box itself, for a nominal
    control beyond it)."""
    lib = tmp_path / f"lib{name}_capped.so"
    cc = os.environ.get("CC", "cc")
    subprocess.run([cc, *C_FLAGS, "-O2", f"-D{name.upper()}_QP_MAX_ITER=0", "-fPIC", "-shared",
                    str(folder / f"{name}.c"), "-o", str(lib), "-lm"], check=True, capture_output=True)
    c = ctypes.CDLL(str(lib))
    fn = c[f"{name}_control_batch"]
    dbl, i32 = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    fn.argtypes = [ctypes.c_int, dbl, dbl, dbl, dbl, i32]
    fn.restype = ctypes.c_int
    return fn


def _speeds(limits: Limits, dt: float, rng) -> np.ndarray:
    """Speeds everywhere the box changes: inside, within one step of each speed limit, on the
    limits, outside them (above v_max; below v_min where it is positive), and the edges of those
    bands, where the two roundings differed."""
    edges = [limits.v_min, limits.v_max, limits.v_min - limits.a_min * dt, limits.v_max - limits.a_max * dt,
             limits.v_min - limits.a_max * dt, limits.v_max - limits.a_min * dt]
    near = np.concatenate([e + rng.uniform(-3.0, 3.0, 2000) * (abs(limits.a_min) + limits.a_max) * dt
                           for e in edges])
    edges = np.array(edges)
    exact = np.concatenate([np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf), edges])
    v = np.concatenate([rng.uniform(0.0, limits.v_max + 5.0, 6000), near, exact])
    return v[v >= 0.0]


@pytest.mark.parametrize("limits, dt", BOX_CASES, ids=lambda x: repr(x) if isinstance(x, float) else "limits")
def test_the_python_bounds_are_the_c_controllers_bit_for_bit(limits, dt, tmp_path, rng):
    compiled = cbfgen.compile(_two_robots(limits, dt), backend="c", cache_dir=tmp_path / "cache")
    m = compiled.manifest
    control = _capped_controller(compiled.folder, compiled.name, tmp_path)
    speeds = [m["state"].index(f"v_{u[2:]}") for u in m["controls"]]
    v = _speeds(limits, dt, rng)
    n = v.size
    x = np.zeros((n, compiled.nx))  # accelerations 0; R1 and R2 side by side, H1 20 m behind R1
    index = {s: k for k, s in enumerate(m["state"])}
    x[:, index["p_R1"]], x[:, index["p_H1"]], x[:, index["p_R2"]] = 0.0, -30.0, 0.0
    x[:, index["v_H1"]] = 20.0
    x[:, speeds[0]] = v
    x[:, speeds[1]] = v[::-1]
    x = np.ascontiguousarray(x)
    theta = np.ascontiguousarray(np.tile(compiled.theta_default, (n, 1)))
    dbl, i32 = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    qp = CbfQp(compiled.nu, compiled.nc, limits, dt)
    for sign, which in ((1.0, 1), (-1.0, 0)):  # a nominal control beyond hi, then beyond lo
        u_nom = np.full((n, compiled.nu), sign * 1e300)
        u, status = np.empty((n, compiled.nu)), np.empty(n, dtype=np.intc)
        assert control(n, x.ctypes.data_as(dbl), theta.ctypes.data_as(dbl), u_nom.ctypes.data_as(dbl),
                       u.ctypes.data_as(dbl), status.ctypes.data_as(i32)) == 0
        assert (status == 2).all()  # FALLBACK: u is u_nom clipped to the C box
        mine = limits.acceleration_bounds(x[:, speeds], dt)[which]
        assert mine.tobytes() == u.tobytes()  # bit for bit, signed zeros included
        assert qp.box(x[:, speeds])[which].tobytes() == u.tobytes()  # the QP's box is that function
    # every branch of the box was taken: a speed bound tighter than the acceleration limit at
    # each end, and robots outside their speed range
    lo, hi = limits.acceleration_bounds(v, dt)
    assert (lo <= hi).all()
    assert (lo > limits.a_min).any() and (hi < limits.a_max).any()
    assert (v > limits.v_max).any() and (lo == limits.a_min)[v > limits.v_max].all()


def test_the_bounds_are_the_c_expression_not_the_old_python_one():
    """(v_max − v)/Δt, not v_max/Δt − v/Δt: the two differ in the last bit (the old CbfQp.box)."""
    limits, dt = Limits(), 0.01
    v = np.linspace(34.97, 35.0, 20001)
    _, hi = limits.acceleration_bounds(v, dt)
    assert np.array_equal(hi, np.minimum(limits.a_max, (limits.v_max - v) / dt))
    assert not np.array_equal(hi, np.minimum(limits.a_max, limits.v_max / dt - v / dt))


# -- the equilibrium gap ---------------------------------------------------------------------------

def test_the_equilibrium_gap_keeps_each_callers_numbers(rng):
    # the flow draws' old formula, on Python floats (Python's ** is the C library's pow)
    for _ in range(2000):
        v, idm = float(rng.uniform(0.0, 45.0)), IDM(v0=float(rng.uniform(20.0, 45.0)), T=float(rng.uniform(0.5, 2.0)),
                                                    s0=float(rng.uniform(0.0, 3.0)))
        old = (idm.s0 + v * idm.T) / np.sqrt(1.0 - min(v / idm.v0, 0.95) ** idm.delta)
        assert idm.equilibrium_gap(v) == old
        assert equilibrium_gap(v, idm.v0, idm.T, idm.s0, idm.delta) == old
    # the traffic draws' old formula, on arrays (numpy's power rounds differently from pow)
    v0, T, s0 = rng.uniform(20.0, 45.0, 5000), rng.uniform(0.5, 2.0, 5000), rng.uniform(0.0, 3.0, 5000)
    for v in (0.0, 12.5, 30.0, 44.0):
        old = (s0 + v * T) / np.sqrt(1.0 - np.minimum(v / v0, 0.95) ** 4.0)
        assert equilibrium_gap(v, v0, T, s0).tobytes() == old.tobytes()
    assert EQUILIBRIUM_RATIO_CAP == 0.95


def test_the_equilibrium_gap_is_where_idm_neither_speeds_up_nor_slows():
    idm = IDM.normal(v0=30.0)
    for form in ("paper", "standard"):
        for v in (0.0, 5.0, 15.0, 25.0):
            gap = idm.equilibrium_gap(v)
            f = idm_acceleration([v], idm.v0, idm.T, idm.s0, idm.a_max, idm.b_max, idm.delta, [gap], [v], form=form)
            assert abs(f[0]) < 1e-12
        # above the cap (v/v0 > 0.95) the gap is shorter than equilibrium: the car brakes there
        v = 29.5
        f = idm_acceleration([v], idm.v0, idm.T, idm.s0, idm.a_max, idm.b_max, idm.delta,
                             [idm.equilibrium_gap(v)], [v], form=form)
        assert f[0] < 0.0


def test_the_flow_and_traffic_draws_use_it():
    from cbfgen.studies.flow import draws as flow_draws
    from cbfgen.traffic import draws as traffic_draws

    assert traffic_draws.equilibrium_gaps is equilibrium_gap
    assert not hasattr(traffic_draws, "RATIO_CAP") and not hasattr(flow_draws, "EQUILIBRIUM_RATIO_CAP")
    idm = IDM.normal(v0=33.0)
    assert flow_draws.equilibrium_gap(27.0, idm) == idm.equilibrium_gap(27.0)


# -- the parameter noise ---------------------------------------------------------------------------

def _old_simulator_draws(params, humans, noise, rng):
    """draw_human_params before it called draw_idm_params (cbfgen/sim/noise.py)."""
    for i in humans:
        params["s0"][i] += rng.normal(0.0, noise.s0)
        params["v0"][i] += rng.normal(0.0, noise.v0)
        params["a_max"][i] = max(params["a_max"][i] + rng.normal(0.0, noise.a_max), 0.1)
        params["b_max"][i] = max(params["b_max"][i] + rng.normal(0.0, noise.b_max), 0.1)
        params["T"][i] = max(params["T"][i] + rng.normal(0.0, noise.T), 0.1)
        params["s0"][i] = max(params["s0"][i], 0.0)


def _old_flow_draws(desired, rng):
    """The flow draws' _noisy_idm before it called draw_idm_params, σ typed in."""
    n = IDM.normal()
    return dict(v0=desired + rng.normal(0.0, 2.0), T=max(n.T + rng.normal(0.0, 0.1), 0.1),
                s0=max(n.s0 + rng.normal(0.0, 0.2), 0.0), a_max=max(n.a_max + rng.normal(0.0, 0.1), 0.1),
                b_max=max(n.b_max + rng.normal(0.0, 0.1), 0.1))


@pytest.mark.parametrize("scale", [1.0, 8.0])  # 8σ: the floors are reached
def test_the_simulators_draws_are_the_old_ones(scale):
    noise = NoiseConfig(s0=0.2 * scale, v0=2.0 * scale, a_max=0.1 * scale, b_max=0.1 * scale, T=0.1 * scale)
    start = {k: np.random.default_rng(1).uniform(0.05, 3.0, 40) for k in IDM_PARAMS}
    old, new = ({k: a.copy() for k, a in start.items()} for _ in range(2))
    _old_simulator_draws(old, np.arange(0, 40, 3), noise, np.random.default_rng(9))
    draw_human_params(new, np.arange(0, 40, 3), noise, np.random.default_rng(9))
    for k in IDM_PARAMS:
        assert old[k].tobytes() == new[k].tobytes(), k
    if scale > 1.0:
        assert (new["s0"] == 0.0).any() and (new["T"] == 0.1).any()


def test_the_flow_draws_are_the_old_ones():
    for seed in range(300):
        old_rng, new_rng = np.random.default_rng(seed), np.random.default_rng(seed)
        desired = float(old_rng.uniform(25.0, 40.0))
        new_rng.uniform(25.0, 40.0)
        nominal = IDM.normal(v0=desired).parameter_defaults()
        assert draw_idm_params(nominal, NoiseConfig(), new_rng, order=IDM_PARAMS) == _old_flow_draws(desired, old_rng)
        assert old_rng.random() == new_rng.random()  # the same number of draws


def test_the_draw_order_is_a_permutation_of_the_parameters():
    assert sorted(SIMULATOR_DRAW_ORDER) == sorted(IDM_PARAMS)
    with pytest.raises(ValueError, match="permutation"):
        draw_idm_params(IDM.normal().parameter_defaults(), NoiseConfig(), np.random.default_rng(0), order=("v0", "T"))


# -- the parameter names -----------------------------------------------------------------------

def test_the_parameter_names_have_one_home():
    assert IDM_PARAMS == ("v0", "T", "s0", "a_max", "b_max") == tuple(IDM.normal().parameter_defaults())
    assert HUMAN_PARAMS == (*IDM_PARAMS, "delta", *LaneChange.__dataclass_fields__)
    spelled = re.compile(r'"v0",\s*"T",\s*"s0",\s*"a_max",\s*"b_max"')
    homes = {REPO / "cbfgen" / "model" / "behaviour.py"}
    elsewhere = [p for p in (REPO / "cbfgen").rglob("*.py") if p not in homes and spelled.search(p.read_text())]
    assert elsewhere == []
    traffic = Traffic([[0]], [[1]], [[0.0]], [[10.0]], 1, 5.0, 0.1, {**{k: 1.0 for k in HUMAN_PARAMS}, "idm": 0})
    assert tuple(traffic.params)[:len(HUMAN_PARAMS)] == HUMAN_PARAMS


# -- the flow planner's guard ----------------------------------------------------------------------

def _old_guard(state, r, square):
    """The flow planner's guard before it called the core (cbfgen/studies/flow/planner.py)."""
    j = state.leader[r]
    if j < 0:
        return 2.0
    v = state.v[r]
    gap = state.p[j] - state.p[r] - 5.0
    s_star = 2.0 + v * 0.8 + v * (v - state.v[j]) / (2.0 * np.sqrt(2.0 * 2.0))
    return 2.0 * (1.0 - square(max(s_star, 0.0) / gap)) if gap > 0.0 else -4.0


def test_the_guard_is_the_cores_idm_without_free_road_with_s_star_floored_at_0(rng):
    from types import SimpleNamespace

    from cbfgen.studies.flow.batch import ROBOT_A_MAX, ROBOT_A_MIN
    from cbfgen.studies.flow.planner import GUARD_T, guard_at

    # car 0 follows car 1 (bumper gap 20 m); car 2 has no leader; car 3 touches car 1
    state = SimpleNamespace(p=[0.0, 25.0, 100.0, 20.0], v=[20.0, 30.0, 10.0, 20.0], leader=[1, -1, -1, 1])
    assert guard_at(state, 2) == ROBOT_A_MAX  # free road: a_max, whatever the speed
    assert guard_at(state, 3) == ROBOT_A_MIN
    # the leader pulls away at 10 m/s: s* = s0 + v T + v Δv / 4 = 2 + 16 − 50 < 0, floored at 0
    assert guard_at(state, 0) == ROBOT_A_MAX
    for v_lead in (23.4, 20.0, 15.0):  # s* between 0 and s0, then above s0: not floored
        state.v[1] = v_lead
        s_star = 2.0 + 20.0 * GUARD_T + 20.0 * (20.0 - v_lead) / 4.0
        assert 0.0 < s_star
        assert guard_at(state, 0) == ROBOT_A_MAX - ROBOT_A_MAX * ((s_star / 20.0) * (s_star / 20.0))
    assert NO_FREE_ROAD == float("inf")
    # the old Python guard, on random states: equal, except that it squared with libm's pow
    # where the core multiplies, which differs in the last bit on about 1 state in 1000
    n, same, exact = 20000, 0, 0
    for _ in range(n):
        gap, v, v_lead = rng.uniform(-1.0, 80.0), rng.uniform(0.0, 35.0), rng.uniform(0.0, 40.0)
        state = SimpleNamespace(p=[0.0, gap + 5.0], v=[v, v_lead], leader=[1, -1])
        new = guard_at(state, 0)
        exact += new == _old_guard(state, 0, lambda q: q * q)
        old = _old_guard(state, 0, lambda q: q**2)
        same += new == old
        assert new == old or abs(new - old) <= 4 * np.spacing(max(abs(old), 2.0)), (gap, v, v_lead)
    assert exact == n and same >= 0.99 * n
