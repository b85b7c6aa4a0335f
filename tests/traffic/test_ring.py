"""The ring road of the simulator core (``Traffic(..., ring=L)``): leaders, gaps, lane-change
safety and collisions across the seam, against hand-computed values and a plain-Python model."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.sim.core import BACKGROUND, HUMAN, ROBOT, Traffic, idm_acceleration

RING = 1000.0


def _params(n, **over):
    par = {"v0": np.full((1, n), 35.0), "T": np.full((1, n), 1.5), "s0": np.full((1, n), 2.0),
           "a_max": np.full((1, n), 1.4), "b_max": np.full((1, n), 2.0), "delta": np.full((1, n), 4.0),
           "s_min": np.full((1, n), 10.0), "dv_th": np.full((1, n), 3.0)}
    par.update(over)
    return par


def ring_of(cars, lanes=2, ring=RING, dt=0.01, **kw):
    """A one-trial core from (kind, lane, p, v) tuples on a ring."""
    kind = [[c[0] for c in cars]]
    par = _params(len(cars), idm=np.array(kind) == HUMAN)
    return Traffic(kind, [[c[1] for c in cars]], [[c[2] for c in cars]], [[c[3] for c in cars]], lanes, 5.0, dt,
                   par, ring=ring, **kw)


def test_the_front_most_car_follows_the_rear_most_across_the_seam():
    t = ring_of([(HUMAN, 1, 10.0, 20.0), (HUMAN, 1, 500.0, 20.0), (HUMAN, 1, 990.0, 25.0), (HUMAN, 2, 300.0, 20.0)])
    assert t.leader[0].tolist() == [1, 2, 0, -1]  # 990 follows 10; the lone car of lane 2 has none
    f = t.human_idm()[0]
    # the car at 990 behind the one at 10: bumper gap 10 + 1000 - 990 - 5 = 15 m
    expected = idm_acceleration(np.array([25.0]), 35.0, 1.5, 2.0, 1.4, 2.0, 4, np.array([15.0]), np.array([20.0]))
    assert f[2] == pytest.approx(expected[0], rel=1e-14)
    # by hand: s* = 2 + 37.5 + 25 * 5 / (2 sqrt(2.8)); f = 1.4 (1 - (25/35)^4 - (s*/15)^2)
    s_star = 2.0 + 25 * 1.5 + 25 * 5.0 / (2 * np.sqrt(2.8))
    assert f[2] == pytest.approx(1.4 * (1 - (25 / 35) ** 4 - (s_star / 15.0) ** 2), rel=1e-12)
    assert f[3] == pytest.approx(1.4 * (1 - (20 / 35) ** 4), rel=1e-14)  # free road


def test_a_car_through_the_seam_re_enters_at_the_start_and_keeps_its_leader_and_follower():
    # A (at 995) is the front-most car, led by B (at 5) across the seam, and leads C.
    t = ring_of([(HUMAN, 1, 995.0, 20.0), (HUMAN, 1, 5.0 + 20.0, 20.0), (HUMAN, 1, 960.0, 20.0)], lanes=1, dt=0.1)
    assert t.leader[0].tolist() == [1, 2, 0]
    crossed = False
    for _ in range(10):
        t.acc[:] = 0.0
        t.integrate()
        assert t.observe() == 0  # no leader changed
        assert t.leader[0].tolist() == [1, 2, 0]
        assert np.all((t.p >= 0) & (t.p < RING))
        crossed |= t.p[0, 0] < 100.0
    assert crossed
    assert t.p[0, 0] == pytest.approx((995.0 + 20.0) % RING, abs=1e-9)  # 10 steps of 2 m


def test_a_collision_across_the_seam_is_counted_once():
    t = ring_of([(ROBOT, 1, 996.0, 30.0), (BACKGROUND, 1, 2.0, 0.0)], lanes=1, dt=0.1)
    assert t.n_new[0] == 0  # bumper gap 2 + 1000 - 996 - 5 = 1 m
    t.acc[:] = 0.0
    t.integrate()  # 3 m on: the gap is -2 m
    t.observe()
    assert t.new_collisions(0) == [(0, 1)]
    t.integrate()
    t.observe()
    assert t.n_new[0] == 0 and t.touching_pairs(0) == {(0, 1)}  # still touching, not counted again


@pytest.mark.parametrize("p_other, safe", [(3.0, False), (6.0, True)])
def test_the_lane_change_safety_check_wraps_ahead(p_other, safe):
    # H at 995 in lane 1; the only car of lane 2 at p_other, 8 or 11 m ahead across the seam
    # (s_min = 10 m); it is both its front and its back (992 or 989 m behind).
    t = ring_of([(HUMAN, 1, 995.0, 20.0), (BACKGROUND, 2, p_other, 30.0)])
    assert (t.decide(10.0) == 1) is safe  # decide: the sorted lanes
    t.proposal[0, 0] = 2
    assert (t.apply(10.0) == 1) is safe  # apply: the re-check by a scan


@pytest.mark.parametrize("p_other, safe", [(995.0, False), (989.0, True)])
def test_the_lane_change_safety_check_wraps_behind(p_other, safe):
    t = ring_of([(HUMAN, 1, 3.0, 20.0), (BACKGROUND, 2, p_other, 30.0), (BACKGROUND, 2, 500.0, 30.0)])
    assert (t.decide(10.0) == 1) is safe
    t.proposal[0, 0] = 2
    assert (t.apply(10.0) == 1) is safe


def test_a_ring_rejects_positions_outside_it():
    with pytest.raises(ValueError, match=r"\[0, 1000\)"):
        ring_of([(HUMAN, 1, 1000.0, 20.0)])


def test_the_core_on_a_ring_agrees_with_a_plain_python_model_on_random_traffic():
    """A second implementation of docs/design.md §2 on a ring, distances taken modulo the ring: 400
    steps of 10 random cars on 3 lanes of a 260 m ring (the cars cross the seam about once each),
    2 trials in one core: the same lane changes, states and leaders."""
    rng = np.random.default_rng(11)
    B, N, dt, ell, ring = 2, 10, 0.05, 5.0, 260.0
    kind = np.where(rng.random((B, N)) < 0.7, HUMAN, ROBOT)
    lane = rng.integers(1, 4, (B, N))
    p = np.sort(rng.uniform(0.0, ring, (B, N)), axis=1)
    v = rng.uniform(15.0, 25.0, (B, N))
    par = {"v0": rng.uniform(28, 36, (B, N)), "T": np.full((B, N), 1.0), "s0": np.full((B, N), 2.0),
           "a_max": np.full((B, N), 1.4), "b_max": np.full((B, N), 2.0), "delta": np.full((B, N), 4.0),
           "s_min": np.full((B, N), 7.0), "dv_th": rng.uniform(1.0, 3.0, (B, N)), "idm": kind == HUMAN}
    core = Traffic(kind, lane, p, v, 3, ell, dt, par, ring=ring)
    P, V, L, last = p.copy(), v.copy(), lane.copy(), np.full((B, N), -np.inf)
    u = rng.uniform(-1.0, 1.0, (400, B, N))
    changes = wraps = 0
    for k in range(400):
        t = k * dt
        core.human_idm()
        core.acc[:] = np.where(kind == HUMAN, core.f, u[k])
        core.decide(t)
        changes += core.apply(t + dt)
        core.integrate()
        core.observe()
        for b in range(B):
            def near(i, ln):
                others = [j for j in range(N) if j != i and L[b, j] == ln]
                ahead = [j for j in others if (P[b, j] - P[b, i]) % ring > 0]
                return (min(ahead, key=lambda j: (P[b, j] - P[b, i]) % ring) if ahead else -1,
                        min(others, key=lambda j: (P[b, i] - P[b, j]) % ring) if others else -1)

            def safe(i, ln):
                front, back = near(i, ln)
                return ((front < 0 or (P[b, front] - P[b, i]) % ring - 7.0 >= 0)
                        and (back < 0 or (P[b, i] - P[b, back]) % ring - 7.0 >= 0))

            acc = u[k, b].copy()
            for i in range(N):
                if kind[b, i] == HUMAN:
                    front = near(i, L[b, i])[0]
                    f = 1.4 * (1 - (V[b, i] / par["v0"][b, i]) ** 4)
                    if front >= 0:
                        s_star = 2.0 + V[b, i] * 1.0 + V[b, i] * (V[b, i] - V[b, front]) / (2 * np.sqrt(2.8))
                        f -= 1.4 * (s_star / ((P[b, front] - P[b, i]) % ring - ell)) ** 2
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
            new = P[b] + V[b] * dt + 0.5 * acc * dt * dt
            wraps += int(np.sum(new >= ring))
            P[b], V[b] = np.where(new >= ring, new - ring, new), V[b] + acc * dt
            leaders = [near(i, L[b, i])[0] for i in range(N)]
            np.testing.assert_array_equal(core.leader[b], leaders)
        np.testing.assert_array_equal(core.lane, L)
        np.testing.assert_allclose(core.p, P, rtol=0, atol=1e-8)
        np.testing.assert_allclose(core.v, V, rtol=0, atol=1e-8)
    assert changes >= 3 and wraps >= B * N
