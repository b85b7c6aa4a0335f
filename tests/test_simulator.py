"""The simulator: IDM, the lane-change rule of DESIGN §2, leaders, noise, the QP fallback."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen import IDM, Scenario
from cbfgen.model import Limits, SimulationSpec
from cbfgen.qp import CbfQp
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from cbfgen.sim.lanes import apply_lane_changes, decide_lane_changes
from cbfgen.sim.run import SimulationError
from cbfgen.sim.world import World, idm_acceleration


def test_idm_matches_a_hand_computed_value():
    # v = 30, v0 = 35, T = 1.5, s0 = 2, a = 1.4, b = 2, gap 40 m to a leader at 28 m/s:
    # s* = 2 + 45 + 30·2 / (2·√2.8) = 64.928429…; f = 1.4 (1 − (6/7)⁴ − (s*/40)²) = −3.044423…
    f = idm_acceleration(np.array([30.0]), 35.0, 1.5, 2.0, 1.4, 2.0, 4, np.array([40.0]), np.array([28.0]))
    assert f[0] == pytest.approx(-3.044423427961643, rel=1e-12)
    free = idm_acceleration(np.array([30.0]), 35.0, 1.5, 2.0, 1.4, 2.0, 4, np.array([np.nan]), np.array([np.nan]))
    assert free[0] == pytest.approx(1.4 * (1 - (30 / 35) ** 4), rel=1e-12)


def world_of(*cars, lanes=2):
    """A world from (name, kind, lane, p, v) tuples, plus a robot far ahead in lane 1."""
    sc = Scenario("w", lanes=lanes)
    for name, kind, lane, p, v in cars:
        getattr(sc, kind)(name, lane=lane, p=p, v=v)
    far = sc.robot("Rfar", lane=1, p=5000.0, v=30.0)
    sc.require("placeholder", far.v - 1.0, poles=[1.0], order=1)
    return World.from_objective(sc.build())


SPEC = SimulationSpec(horizon_s=10.0, incentive=True)


def test_safety_needs_s_min_ahead_and_behind():
    w = world_of(("H", "human", 1, 0.0, 20.0), ("F", "background", 2, 10.0, 30.0))
    assert w.safe_to_enter(0, 2)  # exactly s_min = 10 m ahead is enough
    w.p[1] = 9.99
    assert not w.safe_to_enter(0, 2)
    w.p[1] = -9.99  # now behind, too close
    assert not w.safe_to_enter(0, 2)


def test_incentive_needs_a_faster_lane_and_uses_v0_when_it_is_empty():
    w = world_of(("H", "human", 1, 0.0, 26.0), ("F", "background", 2, 50.0, 29.0))
    assert w.incentive(0, 2) == pytest.approx(29.0 - 26.0 - 3.0)
    assert decide_lane_changes(w, 0.0, SPEC) == [(0, 2)]  # 0 ≥ 0: moves
    w.v[0] = 26.5
    assert decide_lane_changes(w, 0.0, SPEC) == []
    empty = world_of(("H", "human", 1, 0.0, 26.0))
    assert empty.incentive(0, 2) == pytest.approx(35.0 - 26.0 - 3.0)


def test_both_sides_qualify_the_larger_incentive_wins():
    w = world_of(("H", "human", 2, 0.0, 20.0), ("L", "background", 1, 50.0, 25.0),
                 ("R", "background", 3, 50.0, 28.0), lanes=3)
    assert decide_lane_changes(w, 0.0, SPEC) == [(0, 3)]


def test_without_incentive_only_targets_move_toward_their_target():
    w = world_of(("H1", "human", 1, 0.0, 20.0), ("H2", "human", 3, 100.0, 20.0), lanes=3)
    spec = SimulationSpec(horizon_s=10.0, incentive=False, targets={"H1": 3})
    assert decide_lane_changes(w, 0.0, spec) == [(0, 2)]  # one lane at a time, toward lane 3


def test_conflicting_changes_are_applied_in_car_order():
    w = world_of(("H1", "human", 1, 0.0, 20.0), ("H2", "human", 3, 3.0, 20.0), lanes=3)
    spec = SimulationSpec(horizon_s=10.0, incentive=False, targets={"H1": 2, "H2": 2})
    proposals = decide_lane_changes(w, 0.0, spec)
    assert sorted(proposals) == [(0, 2), (1, 2)]  # each is safe on its own
    events = apply_lane_changes(w, proposals, 0.01)
    assert [(e.car, e.to_lane) for e in events] == [("H1", 2)]  # H2 would land 3 m from H1
    assert w.lane[1] == 3


def test_a_human_changes_lanes_at_most_once_per_two_seconds():
    w = world_of(("H", "human", 1, 0.0, 20.0), lanes=3)
    spec = SimulationSpec(horizon_s=10.0, incentive=False, targets={"H": 3})
    apply_lane_changes(w, decide_lane_changes(w, 0.0, spec), 0.0)
    assert w.lane[0] == 2
    assert decide_lane_changes(w, 1.99, spec) == []
    assert decide_lane_changes(w, 2.0, spec) == [(0, 3)]


def test_leaders_are_recomputed_from_lanes_and_positions():
    w = world_of(("H1", "human", 1, 0.0, 20.0), ("A", "background", 1, 40.0, 20.0),
                 ("B", "background", 2, 20.0, 20.0))
    assert w.leaders()[0] == 1
    w.lane[0] = 2
    assert w.leaders()[0] == 2 and w.leaders()[2] == -1


def _s1(horizon=5.0):
    sc = Scenario("s1_test")
    R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)
    H1 = sc.human("H1", lane=1, p=-25.0, v=15.0, model=IDM.normal())
    sc.require("gap", R1.p - H1.p - sc.ell - 30.0, poles=[1.0, 2.0, 3.0])
    sc.simulate(horizon=horizon)
    return sc


def test_noise_is_deterministic_given_the_seed(cache_dir):
    runs = [simulate(_s1(), RunOptions(seed=s, noise=NoiseConfig()), cache_dir=cache_dir) for s in (3, 3, 4)]
    np.testing.assert_array_equal(runs[0].p, runs[1].p)
    np.testing.assert_array_equal(runs[0].a, runs[1].a)
    assert not np.allclose(runs[0].a[1:, 1], runs[2].a[1:, 1])
    clean = simulate(_s1(), RunOptions(seed=3), cache_dir=cache_dir)
    assert not np.allclose(clean.a[1:, 1], runs[0].a[1:, 1])


def test_relaxed_qp_when_the_hard_one_is_infeasible():
    qp = CbfQp(nu=1, nc=2, limits=Limits(), dt=0.01)
    # u ≥ 5 is beyond a_max = 2: infeasible, so the relaxed QP answers with slack 3 on row 0.
    result = qp.solve(np.array([[1.0], [1.0]]), np.array([5.0, -1.0]), np.array([20.0]))
    assert result.mode == "relaxed"
    assert result.u[0] == pytest.approx(2.0, abs=1e-6)
    assert result.max_slack == pytest.approx(3.0, rel=1e-4)
    hard = qp.solve(np.array([[1.0], [1.0]]), np.array([1.0, -1.0]), np.array([20.0]))
    assert hard.mode == "hard" and hard.u[0] == pytest.approx(1.0, abs=1e-6)
    # A robot at its top speed may not accelerate: v + u Δt ≤ 35.
    capped = qp.solve(np.array([[1.0], [1.0]]), np.array([1.0, -1.0]), np.array([35.0]))
    assert capped.mode == "relaxed" and capped.u[0] == pytest.approx(0.0, abs=1e-6)
    broken = qp.solve(np.array([[np.nan], [1.0]]), np.array([1.0, -1.0]), np.array([20.0]))
    assert broken.mode == "fallback" and broken.u[0] == 0.0


def test_a_non_finite_state_names_the_step_and_car(cache_dir):
    sc = _s1()
    sc.background("B1", lane=1, p=500.0, v=1e308)
    with pytest.raises(SimulationError, match=r"step \d+ .*car B1"):
        simulate(sc, RunOptions(), cache_dir=cache_dir)


def test_the_robot_follows_the_qp_and_the_log_says_how(cache_dir):
    result = simulate(_s1(), RunOptions(), cache_dir=cache_dir)
    s = result.summary
    assert s["objective_met"] and s["collisions"] == 0
    assert 0 < s["infeasible_steps"] < s["steps"]  # relaxed at the start, hard later
    assert (result.a[1:, 0] <= 2.0 + 1e-9).all() and (result.a[1:, 0] >= -4.0 - 1e-9).all()
