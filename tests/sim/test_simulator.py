"""The simulator: IDM, the lane-change rule of docs/design.md §2, leaders, noise, the QP fallback."""
from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest

from cbfgen import IDM, Scenario
from cbfgen.model import Limits, SimulationSpec
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from cbfgen.sim.lanes import apply_lane_changes, decide_lane_changes
from cbfgen.sim.qp import CbfQp
from cbfgen.sim.run import SimulationError
from cbfgen.sim.world import World, idm_acceleration

ROOT = Path(__file__).resolve().parents[2]


def test_idm_matches_a_hand_computed_value():
    # v = 30, v0 = 35, T = 1.5, s0 = 2, a = 1.4, b = 2, gap 40 m to a leader at 28 m/s:
    # s* = 2 + 45 + 30·2 / (2·√2.8) = 64.928429…; f = 1.4 (1 − (6/7)⁴ − (s*/40)²) = −3.044423…
    f = idm_acceleration(np.array([30.0]), 35.0, 1.5, 2.0, 1.4, 2.0, 4, np.array([40.0]), np.array([28.0]))
    assert f[0] == pytest.approx(-3.044423427961643, rel=1e-12)
    free = idm_acceleration(np.array([30.0]), 35.0, 1.5, 2.0, 1.4, 2.0, 4, np.array([np.nan]), np.array([np.nan]))
    assert free[0] == pytest.approx(1.4 * (1 - (30 / 35) ** 4), rel=1e-12)


def world_of(*cars, lanes=2, incentive=True, targets=None):
    """A world from (name, kind, lane, p, v) tuples, plus a robot far ahead in lane 1."""
    sc = Scenario("w", lanes=lanes)
    for name, kind, lane, p, v in cars:
        getattr(sc, kind)(name, lane=lane, p=p, v=v)
    far = sc.robot("Rfar", lane=1, p=5000.0, v=30.0)
    sc.require("placeholder", far.v - 1.0, poles=[1.0], order=1)
    spec = SimulationSpec(horizon_s=10.0, incentive=incentive, targets=targets or {})
    return World.from_objective(sc.build(), spec)


def test_safety_needs_s_min_ahead_and_behind():
    def moves(p_other):
        w = world_of(("H", "human", 1, 0.0, 20.0), ("F", "background", 2, p_other, 30.0), incentive=False,
                     targets={"H": 2})
        return decide_lane_changes(w, 0.0) == [(0, 2)]

    assert moves(10.0)  # exactly s_min = 10 m ahead is enough
    assert not moves(9.99)
    assert not moves(-9.99)  # now behind, too close
    assert moves(-10.0)


def test_incentive_needs_a_faster_lane_and_uses_v0_when_it_is_empty():
    w = world_of(("H", "human", 1, 0.0, 26.0), ("F", "background", 2, 50.0, 29.0))
    assert decide_lane_changes(w, 0.0) == [(0, 2)]  # 29 − 26 − 3 = 0 ≥ 0: moves
    w.v[0] = 26.5
    assert decide_lane_changes(w, 0.0) == []
    alone = world_of(("H", "human", 1, 0.0, 31.9))  # nobody ahead in lane 2: 35 − 31.9 − 3 ≥ 0
    assert decide_lane_changes(alone, 0.0) == [(0, 2)]
    alone.v[0] = 32.1
    assert decide_lane_changes(alone, 0.0) == []


def test_both_sides_qualify_the_larger_incentive_wins():
    w = world_of(("H", "human", 2, 0.0, 20.0), ("L", "background", 1, 50.0, 25.0),
                 ("R", "background", 3, 50.0, 28.0), lanes=3)
    assert decide_lane_changes(w, 0.0) == [(0, 3)]


def test_without_incentive_only_targets_move_toward_their_target():
    w = world_of(("H1", "human", 1, 0.0, 20.0), ("H2", "human", 3, 100.0, 20.0), lanes=3, incentive=False,
                 targets={"H1": 3})
    assert decide_lane_changes(w, 0.0) == [(0, 2)]  # one lane at a time, toward lane 3


def test_conflicting_changes_are_applied_in_car_order():
    w = world_of(("H1", "human", 1, 0.0, 20.0), ("H2", "human", 3, 3.0, 20.0), lanes=3, incentive=False,
                 targets={"H1": 2, "H2": 2})
    proposals = decide_lane_changes(w, 0.0)
    assert sorted(proposals) == [(0, 2), (1, 2)]  # each is safe on its own
    events = apply_lane_changes(w, proposals, 0.01)
    assert [(e.car, e.to_lane) for e in events] == [("H1", 2)]  # H2 would land 3 m from H1
    assert w.lane[1] == 3


def test_a_human_changes_lanes_at_most_once_per_two_seconds():
    w = world_of(("H", "human", 1, 0.0, 20.0), lanes=3, incentive=False, targets={"H": 3})
    apply_lane_changes(w, decide_lane_changes(w, 0.0), 0.0)
    assert w.lane[0] == 2
    assert decide_lane_changes(w, 1.99) == []
    assert decide_lane_changes(w, 2.0) == [(0, 3)]


def test_leaders_are_recomputed_from_lanes_and_positions():
    w = world_of(("H1", "human", 1, 0.0, 20.0), ("A", "background", 1, 40.0, 20.0),
                 ("B", "background", 2, 20.0, 20.0))
    assert w.leaders()[0] == 1
    w.lane[0] = 2
    assert w.leaders()[0] == 2 and w.leaders()[2] == -1


def test_the_core_agrees_with_a_plain_python_model_of_design_2_on_random_traffic():
    """A second, independent implementation of docs/design.md §2 written here (IDM, the lane-change rule
    with the incentive, car-order application with a re-check, the motion): 300 steps of 8 random
    cars on 3 lanes, 4 trials in one core, the same lane changes and states to 1e-9."""
    from cbfgen.sim.core import HUMAN, ROBOT, Traffic

    rng = np.random.default_rng(5)
    B, N, dt, ell = 4, 8, 0.05, 5.0
    kind = np.where(rng.random((B, N)) < 0.6, HUMAN, ROBOT)
    lane = rng.integers(1, 4, (B, N))
    p = np.cumsum(rng.uniform(8.0, 30.0, (B, N)), axis=1)
    v = rng.uniform(20.0, 32.0, (B, N))
    par = {"v0": rng.uniform(28, 36, (B, N)), "T": np.full((B, N), 1.5), "s0": np.full((B, N), 2.0),
           "a_max": np.full((B, N), 1.4), "b_max": np.full((B, N), 2.0), "delta": np.full((B, N), 4.0),
           "s_min": np.full((B, N), 10.0), "dv_th": rng.uniform(1.0, 3.0, (B, N)), "idm": kind == HUMAN}
    core = Traffic(kind, lane, p, v, 3, ell, dt, par)
    P, V, L, last = p.copy(), v.copy(), lane.copy(), np.full((B, N), -np.inf)
    u = rng.uniform(-1.0, 1.0, (300, B, N))
    changes = 0
    for k in range(300):
        t = k * dt
        core.human_idm()
        core.acc[:] = np.where(kind == HUMAN, core.f, u[k])
        core.decide(t)
        changes += core.apply(t + dt)
        core.integrate()
        core.observe()
        for b in range(B):  # the reference, one trial at a time
            def near(i, ln):
                ahead = [j for j in range(N) if j != i and L[b, j] == ln and P[b, j] > P[b, i]]
                behind = [j for j in range(N) if j != i and L[b, j] == ln and P[b, j] <= P[b, i]]
                return (min(ahead, key=lambda j: P[b, j]) if ahead else -1,
                        max(behind, key=lambda j: P[b, j]) if behind else -1)

            def safe(i, ln):
                front, back = near(i, ln)
                return ((front < 0 or P[b, front] - P[b, i] - 10.0 >= 0)
                        and (back < 0 or P[b, i] - P[b, back] - 10.0 >= 0))

            acc = u[k, b].copy()
            for i in range(N):
                if kind[b, i] == HUMAN:
                    front = near(i, L[b, i])[0]
                    f = 1.4 * (1 - (V[b, i] / par["v0"][b, i]) ** 4)
                    if front >= 0:
                        s_star = 2.0 + V[b, i] * 1.5 + V[b, i] * (V[b, i] - V[b, front]) / (2 * np.sqrt(2.8))
                        f -= 1.4 * (s_star / (P[b, front] - P[b, i] - ell)) ** 2
                    acc[i] = f
            proposals = []
            for i in range(N):
                if kind[b, i] != HUMAN or t - last[b, i] < 2.0 - 1e-9:
                    continue
                best, gain_best = None, -np.inf
                for ln in (L[b, i] - 1, L[b, i] + 1):
                    if 1 <= ln <= 3 and safe(i, ln):
                        front = near(i, ln)[0]
                        gain = (par["v0"][b, i] if front < 0 else V[b, front]) - V[b, i] - par["dv_th"][b, i]
                        if gain >= 0 and gain > gain_best:
                            best, gain_best = ln, gain
                if best is not None:
                    proposals.append((i, best))
            for i, ln in proposals:
                if safe(i, ln):
                    L[b, i], last[b, i] = ln, t + dt
            acc = np.where(V[b] + acc * dt < 0, -V[b] / dt, acc)
            P[b], V[b] = P[b] + V[b] * dt + 0.5 * acc * dt * dt, V[b] + acc * dt
        np.testing.assert_array_equal(core.lane, L)
        np.testing.assert_allclose(core.p, P, rtol=0, atol=1e-9)
        np.testing.assert_allclose(core.v, V, rtol=0, atol=1e-9)
    assert changes >= 3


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


def test_noise_blocks_equal_drawing_step_by_step_across_a_block_boundary():
    from cbfgen.sim.noise import NoiseBlocks, NoiseStream
    steps, width = NoiseStream.BLOCK_STEPS + 300, 3
    stepwise = [np.random.default_rng(s) for s in (5, 6)]
    expected = np.array([[g.normal(0.0, 0.2, width) for g in stepwise] for _ in range(steps)])
    blocks = NoiseBlocks([NoiseStream(np.random.default_rng(s), 0.2, width, steps) for s in (5, 6)], steps)
    got = np.array([blocks.row(k).copy() for k in range(steps)])
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("noise", [None, NoiseConfig()])
def test_a_batch_of_trials_equals_the_single_runs_even_when_their_lane_changes_diverge(cache_dir, noise):
    """sm3 from different initial speeds (and noise): the humans change lanes at different
    steps, so the batch's trials leave their shared topology; each must still equal its own
    run (a batch of one; ``simulate`` for the declared start) to 1e-12."""
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.sim.run import simulate_batch

    from support.paths import REPO
    (sc,) = load_objective_file(str(REPO / "objectives" / "sm3.py")).scenarios
    seeds, speeds = [11, 12, 13, 14], [{}, {"H1": 24.0}, {}, {"H1": 21.0}]
    options = RunOptions(noise=noise, horizon_s=6.0)
    batch = simulate_batch(sc, options, seeds, speeds=speeds, cache_dir=cache_dir)
    changes = set()
    for seed, speed, got in zip(seeds, speeds, batch):
        (one,) = simulate_batch(sc, options, [seed], speeds=[speed], cache_dir=cache_dir)
        alone = [one] + ([simulate(sc, RunOptions(seed=seed, noise=noise, horizon_s=6.0), cache_dir=cache_dir)]
                         if not speed else [])
        for reference in alone:
            for what in ("p", "v", "a", "lane", "psi", "u"):
                np.testing.assert_allclose(getattr(got, what), getattr(reference, what), rtol=0, atol=1e-12,
                                           err_msg=what)
            np.testing.assert_array_equal(got.mode, reference.mode)
        changes.add(tuple((e.car, round(e.t, 2)) for e in got.lane_changes))
    assert len(changes) > 1  # the trials really took different topologies


@pytest.mark.parametrize("name", ["m1", "sm3"])
def test_psi_evaluated_in_the_core_equals_the_python_backend_and_meets_at_the_same_step(cache_dir, name):
    # With the C backend the core calls each trial's generated <name>_psi (switched with the
    # topology) and checks psi >= 0 itself; with the Python backend this loop evaluates the
    # generated Python module. M1 changes topology when H2 merges; SM3 hands over when met.
    sc = runpy.run_path(str(ROOT / "objectives" / f"{name}.py"))["sc"]
    core = simulate(sc, RunOptions(generated="c"), cache_dir=cache_dir)
    python = simulate(sc, RunOptions(generated="python"), cache_dir=cache_dir)
    np.testing.assert_allclose(core.psi, python.psi, rtol=0, atol=1e-9)
    for key in ("met_at_s", "objective_met_at_s", "handed_over_at_s", "lane_changes", "infeasible_steps"):
        assert core.summary[key] == python.summary[key], key
    np.testing.assert_allclose(core.u, python.u, rtol=0, atol=1e-7)


def test_with_noise_the_humans_drive_their_drawn_parameters_and_the_summary_records_them(cache_dir):
    """m1 under --noise: each human's s0, v0, a_max, b_max, T drawn once, in car order, from the
    run's generator (docs/design.md §7, recomputed here); H1's intended acceleration is the paper's IDM
    (written out here) with those values, and summary.json records them."""
    from cbfgen.authoring.loader import load_objective_file

    from support.paths import REPO

    (sc,) = load_objective_file(str(REPO / "objectives" / "m1.py")).scenarios
    noise, seed = NoiseConfig(), 7
    result = simulate(sc, RunOptions(noise=noise, seed=seed, horizon_s=2.0), cache_dir=cache_dir, progress=False)
    rng, nominal, expected = np.random.default_rng(seed), IDM.normal(), {}
    for name in ("H1", "H2"):  # the humans, in car order
        s0 = nominal.s0 + rng.normal(0.0, noise.s0)
        v0 = nominal.v0 + rng.normal(0.0, noise.v0)
        a_max = max(nominal.a_max + rng.normal(0.0, noise.a_max), 0.1)
        b_max = max(nominal.b_max + rng.normal(0.0, noise.b_max), 0.1)
        T = max(nominal.T + rng.normal(0.0, noise.T), 0.1)
        expected[name] = {"v0": v0, "T": T, "s0": max(s0, 0.0), "a_max": a_max, "b_max": b_max}
    recorded = result.summary["human_parameters"]
    assert recorded.keys() == expected.keys()
    for name, values in expected.items():
        assert recorded[name] == pytest.approx(values, rel=0, abs=1e-12), name
    h, r = result.names.index("H1"), result.names.index("R1")  # R1 leads H1 all along
    P = expected["H1"]
    v, dv, gap = result.v[:-1, h], result.v[:-1, h] - result.v[:-1, r], result.p[:-1, r] - result.p[:-1, h] - sc.ell
    s_star = P["s0"] + v * P["T"] + v * dv / (2.0 * np.sqrt(P["a_max"] * P["b_max"]))
    f = P["a_max"] * (1.0 - (v / P["v0"]) ** nominal.delta - (s_star / gap) ** 2)
    np.testing.assert_allclose(result.f[:-1, h], f, rtol=0, atol=1e-9)
