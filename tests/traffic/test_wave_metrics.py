"""The wave metrics (cbfgen/traffic/waves.py, issue 20 item 4) on constructed trajectories whose
answers are worked out by hand here."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.traffic.waves import WaveStats, tractive_power


def test_the_power_model_is_flows_power_demand_model():
    # m = 2041 kg, A = 3.2 m^2, C_r = 0.0027, C_d = 0.4, rho = 1.225 kg/m^3, g = 9.807 m/s^2
    rolling = 2041 * 9.807 * 0.0027 * 10.0
    drag = 0.5 * 1.225 * 3.2 * 0.4 * 10.0 ** 3
    assert float(tractive_power(10.0, 0.0)) == pytest.approx(rolling + drag)
    assert float(tractive_power(10.0, 1.0)) == pytest.approx(2041 * 10.0 + rolling + drag)
    assert float(tractive_power(0.0, 1.0)) == 0.0


def _two_cars():
    """Car 0 (a robot) at 10 m/s braking hard in two steps, car 1 (a human) standing; dt = 1 s, ring
    100 m, 5 m cars. Car 0 at 0 m follows car 1 at 45, 44, 43.5 and 50 m (gaps 40, 39, 38.5, 45 m);
    car 1 follows car 0 across the seam (gaps 50, 51, none in the third step, 45 m)."""
    stats = WaveStats(np.array([1]), dt=1.0, ring_m=100.0, ell=5.0, engaged_s=0.0)
    a = [[0.0, -2.5], [-3.0, 0.0], [-3.0, -2.5], [0.0, 0.0]]
    f = [[9.0, -1.0], [9.0, 1.0], [9.0, -1.0], [9.0, 1.0]]  # a robot's f is not read
    p = [[0.0, 45.0], [0.0, 44.0], [0.0, 43.5], [0.0, 50.0]]
    leader = [[1, 0], [1, 0], [1, -1], [1, 0]]
    for k in range(4):
        stats.add(k + 1.0, np.array([10.0, 0.0]), np.array(a[k]), np.array(f[k]), np.array(p[k]),
                  np.array(leader[k]))
    return stats.summary(collisions=2)


def test_the_metrics_of_a_constructed_trajectory():
    w = _two_cars()
    assert w["speed_std"] == pytest.approx(5.0)  # half the samples 10, half 0
    assert w["speed_std_across_cars"] == pytest.approx(5.0)
    assert w["mean_speed"] == pytest.approx(5.0) and w["min_speed"] == 0.0
    assert w["stopped_share"] == pytest.approx(0.5)
    assert w["throughput_veh_per_h"] == pytest.approx(10.0 / 100.0 * 3600.0)
    # 40 m in all, 0.04 vehicle-km; onsets: car 1 at step 0 (no step before), car 0 at step 1, car 1 at step 2
    assert w["vehicle_km"] == pytest.approx(0.04) and w["hard_brake_onsets"] == 3
    assert w["hard_brakes_per_vkm"] == pytest.approx(3 / 0.04)
    # car 0 draws power in the two steps at a = 0 (1324.43 W each, 1 s), none while braking; car 1 stands
    cruise = 2041 * 9.807 * 0.0027 * 10.0 + 0.5 * 1.225 * 3.2 * 0.4 * 1000.0
    assert w["energy_per_vkm"] == pytest.approx(2 * cruise / 1000.0 / 0.04)
    assert w["human_jerk"] == pytest.approx(2.0)  # |f_k - f_k-1| = 2 in steps 1, 2, 3
    assert w["human_jerk_applied"] == pytest.approx(2.5)
    assert w["min_gap"] == pytest.approx(38.5) and w["collisions"] == 2
    assert w["dissipation_s"] is None  # the across-car sd is 5 m/s to the end


@pytest.mark.parametrize("rows, engaged, expected", [
    # across-car sd: 8.16, 0.47, 0.82, 0, 0.24 -> last above 0.5 m/s at t = 3, below from t = 4
    ([[0, 10, 20], [5, 5, 6], [5, 6, 7], [5, 5, 5], [5, 5, 5.5]], 1.0, 3.0),
    ([[5, 5, 5], [5, 5, 5.2], [5, 5, 5]], 1.0, 0.0),  # never above: dissipated when engaged
    ([[5, 5, 5], [0, 5, 10]], 1.0, None),             # the last sample above
])
def test_dissipation_is_when_the_across_car_sd_stays_below_half_a_metre_per_second(rows, engaged, expected):
    stats = WaveStats(np.array([0, 1, 2]), dt=1.0, ring_m=100.0, ell=5.0, engaged_s=engaged)
    for k, row in enumerate(rows):
        stats.add(k + 1.0, np.array(row, dtype=float), np.zeros(3), np.zeros(3), np.array([0.0, 30.0, 60.0]),
                  np.array([1, 2, 0]))
    got = stats.summary(0)["dissipation_s"]
    assert got == (None if expected is None else pytest.approx(expected))


def test_the_first_measured_step_takes_its_jerk_and_onsets_from_the_warm_up():
    # the step before the measurement braked hard already: no onset in the first measured step
    stats = WaveStats(np.array([0]), dt=0.5, ring_m=100.0, ell=5.0, a_before=np.array([-3.0]),
                      f_before=np.array([0.0]))
    stats.add(1.0, np.array([2.0]), np.array([-3.0]), np.array([1.0]), np.array([10.0]), np.array([-1]))
    w = stats.summary(0)
    assert w["hard_brake_onsets"] == 0 and w["human_jerk"] == pytest.approx(2.0)  # |1 - 0| / 0.5


@pytest.mark.parametrize("n", [6, 100])
def test_a_long_run_gives_the_whole_arrays_metrics(n):
    """The metrics, added a step at a time by the core (``cbf_wave_step``), equal those computed
    here with numpy from the whole run's arrays at once."""
    from cbfgen.traffic.waves import HARD_BRAKE_M_S2

    rng = np.random.default_rng(5)
    steps, dt = 300, 0.1
    humans = np.array([1, 2, 4])
    V = rng.uniform(0.0, 20.0, (steps, n))
    A = rng.uniform(-4.0, 2.0, (steps, n))
    F_all = rng.uniform(-4.0, 2.0, (steps, n))
    F = F_all[:, humans]
    P = rng.uniform(0.0, 230.0, (steps, n))
    L = np.array([rng.permutation(n) for _ in range(steps)])
    L[rng.random((steps, n)) < 0.1] = -1  # some cars without a leader
    G = np.array([[(P[k, L[k, i]] - P[k, i]) % 230.0 - 5.0 for i in range(n) if L[k, i] >= 0] for k in range(steps)],
                 dtype=object)
    stats = WaveStats(humans, dt=dt, ring_m=230.0, ell=5.0)
    for k in range(steps):
        stats.add((k + 1) * dt, V[k], A[k], F_all[k], P[k], L[k])
    w = stats.summary(0)
    assert w["samples"] == steps
    assert w["speed_std"] == pytest.approx(V.std(), abs=2e-6)
    assert w["speed_std_across_cars"] == pytest.approx(V.std(axis=1).mean(), abs=2e-6)
    assert w["min_speed"] == pytest.approx(V.min(), abs=1e-6)
    assert w["min_gap"] == pytest.approx(min(min(g) for g in G if g), abs=1e-6)
    hard = A < HARD_BRAKE_M_S2
    assert w["hard_brake_onsets"] == int(hard[0].sum() + (hard[1:] & ~hard[:-1]).sum())
    jerk = np.abs(np.diff(F, axis=0)).sum() / dt / (humans.size * (steps - 1))
    assert w["human_jerk"] == pytest.approx(jerk, abs=2e-6)
    applied = np.abs(np.diff(A[:, humans], axis=0)).sum() / dt / (humans.size * (steps - 1))
    assert w["human_jerk_applied"] == pytest.approx(applied, abs=2e-6)
    assert w["vehicle_km"] == pytest.approx(V.sum() * dt / 1000.0, abs=1e-6)
    power = 2041 * A * V + 2041 * 9.807 * 0.0027 * V + 0.5 * 1.225 * 3.2 * 0.4 * V ** 3  # Flow's model, by hand
    assert w["energy_per_vkm"] == pytest.approx(np.maximum(power, 0).sum() * dt / 1000.0 / (V.sum() * dt / 1000.0),
                                                rel=1e-9)
