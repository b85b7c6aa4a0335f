"""The ring's linear string stability (docs/design.md §7.5), against independent expectations.

IDM is written out here again with Δv = v_lead − v and its partials taken by central finite
differences; the optimal-velocity and full-velocity-difference models have closed-form partials
(f_s = k V'(s), f_Δv = λ, f_v = −k). The named cases are the issue's: the benchmark ring (the
``flow`` set, 22 cars on 230 m) is unstable, the normal set at 25 cars/km/lane is stable.
"""
from __future__ import annotations

import math

import pytest
import sympy

from cbfgen import IDM, ObjectiveError, UserModel
from cbfgen.model.stability import car_following_form, string_stability

ELL = 5.0


def idm(s, dv, v, v0, T, s0, a, b, delta=4):
    """IDM with Δv = v_lead − v (IDM's own Δv is −dv)."""
    s_star = s0 + v * T - v * dv / (2 * math.sqrt(a * b))
    return a * (1 - (v / v0) ** delta - (s_star / s) ** 2)


FLOW = dict(v0=30.0, T=1.0, s0=2.0, a=1.0, b=1.5)
NORMAL = dict(v0=35.0, T=1.5, s0=2.0, a=1.4, b=2.0)


def finite_difference_partials(f, s, v, h=1e-5):
    return ((f(s + h, 0, v) - f(s - h, 0, v)) / (2 * h), (f(s, h, v) - f(s, -h, v)) / (2 * h),
            (f(s, 0, v + h) - f(s, 0, v - h)) / (2 * h))


@pytest.mark.parametrize("model, params, cars, length", [
    (IDM.flow(), FLOW, 22, 230.0),
    (IDM.flow(form="standard"), FLOW, 22, 230.0),
    (IDM.normal(), NORMAL, 25, 1000.0),
    (IDM.normal(form="standard"), NORMAL, 40, 1000.0),
    (IDM.aggressive(), dict(v0=38.9, T=1.0, s0=1.0, a=2.0, b=3.0), 20, 1000.0),
])
def test_idm_against_finite_differences(model, params, cars, length):
    r = string_stability(model, cars=cars, ring_length=length)
    s, v = length / cars - ELL, r["equilibrium_speed"]
    assert r["equilibrium_gap"] == pytest.approx(s, rel=1e-15)
    f = lambda s, dv, v: idm(s, dv, v, **params)  # noqa: E731
    assert f(s, 0, v) == pytest.approx(0.0, abs=1e-12)
    assert 0 < v < params["v0"]
    f_s, f_dv, f_v = finite_difference_partials(f, s, v)
    assert (r["f_s"], r["f_dv"], r["f_v"]) == pytest.approx((f_s, f_dv, f_v), rel=1e-7)
    assert r["criterion"] == pytest.approx(f_v ** 2 / 2 - f_dv * f_v - f_s, rel=1e-6)
    assert r["stable"] is (r["criterion"] >= 0)


def test_the_benchmark_ring_is_unstable():
    """22 cars of the flow set on 230 m (Sugiyama's circuit): string-unstable, at about 3.45 m/s."""
    r = string_stability(IDM.flow(), cars=22, ring_length=230.0)
    assert r["stable"] is False
    assert r["criterion"] == pytest.approx(-0.1097, abs=1e-4)
    assert r["equilibrium_speed"] == pytest.approx(3.454, abs=1e-3)
    assert f"{r['f_s']:.4f} {r['f_dv']:.4f} {r['f_v']:.4f}" == "0.3666 0.5170 -0.3668"


def test_the_normal_set_at_25_cars_per_km_is_stable():
    r = string_stability(IDM.normal(), cars=25, ring_length=1000.0)
    assert r["stable"] is True
    assert r["criterion"] == pytest.approx(0.0070, abs=1e-4)
    assert r["equilibrium_speed"] == pytest.approx(20.565, abs=1e-3)


def test_flow_set_values():
    m = IDM.flow()
    assert (m.v0, m.T, m.s0, m.a_max, m.b_max, m.delta, m.form) == (30.0, 1.0, 2.0, 1.0, 1.5, 4, "paper")
    assert IDM.flow(v0=25.0, form="standard").v0 == 25.0


# -- user models, against their closed forms --------------------------------------------------------
OVM = dict(k=0.6, v_max=33.0, s_c=20.0)


def optimal_velocity(me, P):
    s = me.leader.p - me.p - ELL
    return P.k * (P.v_max * (sympy.tanh(s / P.s_c - 1) + sympy.tanh(1)) / (1 + sympy.tanh(1)) - me.v)


def full_velocity_difference(me, P):
    return optimal_velocity(me, P) + P.lam * (me.leader.v - me.v)


def V(s, v_max=33.0, s_c=20.0):
    return v_max * (math.tanh(s / s_c - 1) + math.tanh(1)) / (1 + math.tanh(1))


def V_prime(s, v_max=33.0, s_c=20.0):
    return v_max / (s_c * (1 + math.tanh(1))) / math.cosh(s / s_c - 1) ** 2


@pytest.mark.parametrize("gap, stable", [(20.0, False), (10.0, False), (80.0, True), (45.0, True)])
def test_optimal_velocity_model_is_bandos_criterion(gap, stable):
    """f = k (V(s) − v): f_s = k V'(s), f_Δv = 0, f_v = −k, unstable iff V'(s*) > k/2."""
    k = OVM["k"]
    r = string_stability(UserModel(optimal_velocity, params=OVM, name="ovm"), gap=gap)
    assert r["equilibrium_speed"] == pytest.approx(V(gap), rel=1e-12)
    assert (r["f_s"], r["f_dv"], r["f_v"]) == pytest.approx((k * V_prime(gap), 0.0, -k), rel=1e-12, abs=1e-15)
    assert r["criterion"] == pytest.approx(k ** 2 / 2 - k * V_prime(gap), rel=1e-12)
    assert r["stable"] is stable is (V_prime(gap) <= k / 2)


def test_full_velocity_difference_model():
    """f = k (V(s) − v) + λ Δv: the leader's speed stabilises, criterion k²/2 + λk − k V'(s)."""
    params = {**OVM, "lam": 0.8}
    k, lam, gap = params["k"], params["lam"], 20.0
    model = UserModel(full_velocity_difference, params=params, name="fvdm")
    r = string_stability(model, cars=10, ring_length=10 * (gap + ELL))
    assert (r["f_s"], r["f_dv"], r["f_v"]) == pytest.approx((k * V_prime(gap), lam, -k), rel=1e-12)
    assert r["criterion"] == pytest.approx(k ** 2 / 2 + lam * k - k * V_prime(gap), rel=1e-12)
    assert r["stable"] is True  # the OVM alone is unstable at this gap
    assert string_stability(model, gap=gap, params={"lam": 0.0})["stable"] is False


# -- the ways to give the equilibrium, and bad input ---------------------------------------------
def test_speed_gap_and_ring_agree():
    ring = string_stability(IDM.normal(), cars=25, ring_length=1000.0)
    by_gap = string_stability(IDM.normal(), gap=35.0)
    by_speed = string_stability(IDM.normal(), speed=ring["equilibrium_speed"])
    both = string_stability(IDM.normal(), gap=35.0, speed=ring["equilibrium_speed"])
    assert by_gap == ring
    assert by_speed["equilibrium_gap"] == pytest.approx(35.0, rel=1e-12)
    assert by_speed["criterion"] == pytest.approx(ring["criterion"], rel=1e-9)
    assert both["criterion"] == pytest.approx(ring["criterion"], rel=1e-9)


def test_parameter_overrides():
    """The benchmark ring's drivers with a longer headway are stable."""
    assert string_stability(IDM.flow(), cars=22, ring_length=230.0, params={"T": 1.0}) == \
        string_stability(IDM.flow(), cars=22, ring_length=230.0)
    longer = string_stability(IDM.flow(), cars=22, ring_length=230.0, params={"T": 3.0})
    assert longer["equilibrium_speed"] < 3.454
    form = car_following_form(IDM.flow(), params={"v0": 20.0})
    assert form.values["v0"] == 20.0 and form.at(100.0, 0.0, 20.0) == pytest.approx(-(2 + 20) ** 2 / 100 ** 2)


@pytest.mark.parametrize("kwargs, message", [
    (dict(cars=50, ring_length=230.0), "50 cars of 5.0 m do not fit a ring of 230.0 m"),
    (dict(cars=22), "a ring needs both cars= and ring_length="),
    (dict(cars=22, ring_length=230.0, gap=5.0), "not both"),
    (dict(), "give the equilibrium"),
    (dict(gap=-1.0), "gap must be positive"),
    (dict(gap=1.0), "the model brakes even at rest"),  # below s0: no moving equilibrium
    (dict(speed=40.0), "brakes at every gap"),  # above v0
    (dict(gap=10.0, speed=10.0), "not an equilibrium"),
    (dict(gap=10.0, params={"tau": 1.0}), "has no parameter 'tau'"),
    (dict(gap=float("nan")), "finite number"),
    (dict(cars=2.5, ring_length=230.0), "positive integer"),
])
def test_bad_input(kwargs, message):
    with pytest.raises(ObjectiveError, match=message):
        string_stability(IDM.flow(), **kwargs)


def test_model_of_other_cars_is_refused():
    other = sympy.Symbol("v_R1", real=True)
    model = UserModel(lambda me, P: P.k * (other - me.v), params={"k": 0.5}, name="looks_elsewhere")
    with pytest.raises(ObjectiveError, match="reads v_R1"):
        string_stability(model, gap=20.0)
    broken = UserModel(lambda me, P: P.missing * me.v, params={"k": 0.5}, name="broken")
    with pytest.raises(ObjectiveError, match="failed on a car behind a leader"):
        string_stability(broken, gap=20.0)
