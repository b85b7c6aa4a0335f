"""FollowerStopper and PI with saturation (cbfgen/sim/controllers.py, issue 20) against the published
formulas worked by hand on a few states (Stern et al. 2018, as issue 20 states them)."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.sim.controllers import FollowerStopper, PISaturation, follower_stopper_speed, speed_to_acceleration


@pytest.mark.parametrize("gap, v, v_lead, U, expected", [
    # v_lead < v: dv- = -1, dx = (4.5 + 1/3, 5.25 + 1/2, 6 + 1) = (4.8333, 5.75, 7), v~ = 3
    (4.0, 4.0, 3.0, 5.0, 0.0),                   # below dx1: stop
    (5.0, 4.0, 3.0, 5.0, 6.0 / 11.0),            # 3 (5 - 29/6) / (5.75 - 29/6) = 3 (1/6) / (11/12)
    (6.5, 4.0, 3.0, 5.0, 3.0 + 2.0 * 0.75 / 1.25),  # v~ + (U - v~)(6.5 - 5.75)/(7 - 5.75) = 4.2
    (7.5, 4.0, 3.0, 5.0, 5.0),                   # beyond dx3: U
    # v_lead > v: dv- = 0, dx = (4.5, 5.25, 6), v~ = min(6, U) = 5
    (5.0, 4.0, 6.0, 5.0, 5.0 * 0.5 / 0.75),
    (5.5, 4.0, 6.0, 5.0, 5.0),                   # v~ = U: the upper ramp is flat at U
    (np.inf, 4.0, 4.0, 5.0, 5.0),                # no leader
    (4.6, 2.0, -1.0, 5.0, 0.0),                  # dv- = -3: dx1 = 4.5 + 3 = 7.5, below it
])
def test_follower_stopper_commands_the_published_speed(gap, v, v_lead, U, expected):
    assert float(follower_stopper_speed(np.array([gap]), np.array([v]), np.array([v_lead]), U)[0]) \
        == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_follower_stopper_is_vectorised_and_its_acceleration_tracks_the_speed_in_one_step():
    fs = FollowerStopper(5.0, dt=0.1)
    gap, v, vl = np.array([5.0, 6.5, 30.0]), np.array([4.0, 4.0, 4.9]), np.array([3.0, 3.0, 5.0])
    np.testing.assert_allclose(fs.command(0.0, gap, v, vl), [6.0 / 11.0, 4.2, 5.0], rtol=1e-12)
    # (v_cmd - v)/dt clipped to [-4, 2]: (0.545 - 4)/0.1 -> -4, (4.2 - 4)/0.1 = 2, (5 - 4.9)/0.1 = 1
    np.testing.assert_allclose(fs(0.0, gap, v, vl), [-4.0, 2.0, 1.0], rtol=1e-9)


def test_speed_to_acceleration_respects_the_speed_box():
    # at 0.1 m/s a command of 0 needs -1 m/s^2, within -4: the speed floor v_min = 0 binds, not a_min
    assert float(speed_to_acceleration(0.0, 0.1, 0.1)) == pytest.approx(-1.0)
    assert float(speed_to_acceleration(40.0, 34.95, 0.1)) == pytest.approx(0.5)  # (35 - 34.95)/0.1


def test_pi_with_saturation_follows_the_published_update_by_hand():
    pi = PISaturation(1, dt=0.1)
    # first command: U = the own speed 3 (the only one recorded), v_cmd,prev = 3
    # gap 20: phase (20 - 7)/23, target = 3 + 13/23; dx_s = max(2 (4 - 3), 4) = 4, alpha = clip(16/2) = 1,
    # beta = 1/2: v_cmd = (3 + 13/23)/2 + 3/2
    first = 0.5 * (3.0 + 13.0 / 23.0) + 0.5 * 3.0
    assert float(pi.command(0.0, np.array([20.0]), np.array([3.0]), np.array([4.0]))[0]) == pytest.approx(first)
    pi.record(np.array([3.2]))  # U = mean(3, 3.2) = 3.1
    # gap 5: phase 0, target 3.1; dx_s = max(2 (2 - 3.2), 4) = 4, alpha = 0.5, beta = 0.75
    second = 0.75 * (0.5 * 3.1 + 0.5 * 2.0) + 0.25 * first
    assert float(pi.command(0.1, np.array([5.0]), np.array([3.2]), np.array([2.0]))[0]) == pytest.approx(second)
    # gap 4.5 below dx_s = 2 (6 - 3) = 6: alpha = 0, beta = 1: v_cmd = v_lead
    assert float(pi.command(0.2, np.array([4.5]), np.array([3.0]), np.array([6.0]))[0]) == pytest.approx(6.0)


def test_pi_with_saturation_averages_its_own_speed_over_38_s():
    pi = PISaturation(2, dt=1.0)  # a window of 38 speeds
    for s in range(1, 41):
        pi.record(np.array([float(s), 2.0 * s]))
    np.testing.assert_allclose(pi.mean_speed, [np.mean(np.arange(3, 41)), 2.0 * np.mean(np.arange(3, 41))])
    # far behind its leader (alpha = 1, beta = 1/2) at the full catch-up phase: v_cmd = (U + 1)/2 + v_cmd,prev/2
    v = np.array([10.0, 10.0])
    got = pi.command(0.0, np.array([100.0, 100.0]), v, v)
    np.testing.assert_allclose(got, 0.5 * (pi.mean_speed + 1.0) + 0.5 * v)
