"""The wave ring of ``cbfgen traffic`` (issue 20 items 1, 2 and 4): the humans' sets, the uniform
start, the acceleration noise, the perturbation, the warm-up, the robots' nominal controllers, the
string stability in the summary, and bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cbfgen.cli import main
from cbfgen.errors import ObjectiveError
from cbfgen.model import CAR_LENGTH_M, IDM
from cbfgen.model.stability import string_stability
from cbfgen.sim.core import HUMAN, ROBOT
from cbfgen.traffic import TrafficSpec, draw_traffic, run_traffic
from cbfgen.traffic.ring import human_model
from cbfgen.traffic.run import acceleration_noise

from support.paths import REPO

RING = dict(cars=22, lanes=1, length_m=230.0, humans="flow", dt=0.1)
V_STAR = 3.454066  # the flow set's uniform equilibrium on 22 cars / 230 m (docs/design.md §7.5)


def test_named_sets_and_overrides():
    assert human_model("normal", "paper") == IDM.normal()
    flow = human_model("flow,T=1.2,v0=25", "standard")
    assert (flow.a_max, flow.b_max, flow.T, flow.delta, flow.s0, flow.v0, flow.form) \
        == (1.0, 1.5, 1.2, 4, 2.0, 25.0, "standard")
    draw = draw_traffic(TrafficSpec(**{**RING, "humans": "aggressive,b_max=2.5"}, robot_share=0.0))
    assert (draw.true["T"] == 1.0).all() and (draw.true["b_max"] == 2.5).all() and (draw.true["v0"] == 38.9).all()


@pytest.mark.parametrize("text, words", [
    ("fast", "unknown parameter set 'fast'"), ("flow,T=0", "T must be > 0"), ("flow,s0=-1", "s0 must be >= 0"),
    ("flow,Q=1", "'Q=1' is not k=v"), ("flow,T=x", "T='x' is not a number"), ("flow,delta=2.5", "whole number"),
    ("flow,T=1,T=2", "T is given twice"),
])
def test_bad_sets_are_one_line_errors_naming_the_option(text, words):
    with pytest.raises(ObjectiveError, match="--humans") as err:
        human_model(text)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_the_uniform_start_spaces_the_cars_evenly_at_the_given_speed():
    draw = draw_traffic(TrafficSpec(**RING, start="uniform", start_speed=2.5))
    p = np.sort(draw.p)
    gaps = np.diff(np.concatenate([p, [p[0] + 230.0]])) - CAR_LENGTH_M
    np.testing.assert_allclose(gaps, 230.0 / 22 - CAR_LENGTH_M, rtol=1e-9)
    assert (draw.v == 2.5).all()
    assert (draw_traffic(TrafficSpec(**RING, start="uniform")).v == 0.0).all()  # default: at rest


def test_the_acceleration_noise_is_the_seeded_generators_normal_draws():
    spec = TrafficSpec(**RING, accel_noise=0.3, seed=7, horizon_s=5.0)
    # a draw for every car whatever its kind (the core adds none to a robot); a batch's trials
    # each from their own seed's generator
    blocks = acceleration_noise([spec, TrafficSpec(**RING, accel_noise=0.3, seed=2, horizon_s=5.0)])
    expected = [np.random.default_rng([seed, 1]).normal(0.0, 0.3, (spec.steps, 22)) for seed in (7, 2)]
    for k in (0, 1, 49):
        np.testing.assert_array_equal(blocks.row(k), [expected[0][k], expected[1][k]])
    assert acceleration_noise([TrafficSpec(**RING, accel_noise=0.0)]) is None
    assert acceleration_noise([TrafficSpec(**RING)]) is None  # no --noise, no --accel-noise


def test_a_uniform_equilibrium_stays_put_and_a_perturbed_human_brakes_as_told():
    base = dict(**RING, start="uniform", start_speed=V_STAR, horizon_s=4.0, robot_share=0.0)
    still = run_traffic(TrafficSpec(**base), progress=False)
    assert still.summary["waves"]["speed_std"] < 1e-4
    braked = run_traffic(TrafficSpec(**base, perturb="5,1,1.5,2"), progress=False)
    v = braked.v.astype(float)
    t = braked.t
    # car 5 brakes at 1.5 m/s^2 from t = 1 to 3 s (its IDM replaced; no noise): 3 m/s slower
    assert v[np.isclose(t, 3.0), 5][0] == pytest.approx(V_STAR - 3.0, abs=1e-4)
    assert v[np.isclose(t, 1.0), 5][0] == pytest.approx(V_STAR, abs=1e-4)
    behind, ahead = (braked.p[0, 5] - braked.p[0]) % 230.0, (braked.p[0] - braked.p[0, 5]) % 230.0
    behind[5] = ahead[5] = np.inf
    follower, leader = int(np.argmin(behind)), int(np.argmin(ahead))
    assert np.abs(v[t <= 1.0 + 1e-9] - V_STAR).max() < 1e-4  # nothing moved before the perturbation
    # the disturbance travels backwards: the car behind brakes, the car ahead does not notice
    assert np.abs(v[:, leader] - V_STAR).max() < 1e-4 < 0.3 < np.abs(v[:, follower][t <= 3.0] - V_STAR).max()


def test_a_perturbed_robot_brakes_too():
    spec = TrafficSpec(**RING, start="uniform", start_speed=V_STAR, horizon_s=3.0, robot_share=1 / 22)
    robot = int(np.flatnonzero(draw_traffic(spec).kind == ROBOT)[0])
    run = run_traffic(TrafficSpec(**{**spec.__dict__, "perturb": f"{robot},1,1,1"}), progress=False)
    v = run.v.astype(float)
    assert v[np.isclose(run.t, 2.0), robot][0] == pytest.approx(V_STAR - 1.0, abs=1e-4)


def test_the_all_human_flow_ring_forms_waves_and_is_string_unstable():
    spec = TrafficSpec(**RING, start="uniform", accel_noise=0.2, horizon_s=600.0, warmup_s=300.0, robot_share=0.0,
                       seed=100)
    s = run_traffic(spec, progress=False).summary
    w = s["waves"]
    assert w["speed_std"] >= 1.0 and w["min_speed"] < 0.5 and w["stopped_share"] > 0.05
    assert w["samples"] == 3000 and w["collisions"] == 0
    expected = string_stability(IDM.flow(form="standard"), cars=22, ring_length=230.0)
    ss = s["string_stability"]
    assert ss["stable"] is False and ss["criterion"] == pytest.approx(expected["criterion"], abs=1e-6)
    assert ss["equilibrium_speed"] == pytest.approx(V_STAR, abs=1e-6)
    normal = run_traffic(TrafficSpec(cars=25, lanes=1, length_m=1000.0, humans="normal", horizon_s=1.0),
                         progress=False).summary["string_stability"]
    assert normal["stable"] is True  # the normal set at 25 cars/km (docs/design.md §7.5: +0.0070)


def test_the_warm_up_is_excluded_and_the_controller_engages_at_its_end():
    seen = {}

    def probe(k, run, acc, info, sumo):
        seen[k] = (acc.copy(), run.controller.u_idm[0].copy())

    spec = TrafficSpec(**RING, start="uniform", accel_noise=0.2, horizon_s=20.0, warmup_s=10.0,
                       robot_share=1 / 22, robot_controller="followerstopper", fs_speed=3.0, seed=101)
    s = run_traffic(spec, probe=probe).summary
    assert s["waves"]["samples"] == 100 and s["robot_controller"] == "followerstopper"
    for k in (0, 50, 99):  # the warm-up: IDM of the flow set
        np.testing.assert_array_equal(seen[k][0], np.clip(seen[k][1], -4.0, 2.0))
    assert any(abs(seen[k][0][0] - seen[k][1][0]) > 1e-6 for k in range(100, 200))  # then FollowerStopper


def test_followerstopper_drives_the_robot_by_its_published_law():
    from cbfgen.sim.controllers import follower_stopper_speed

    rows = []

    def probe(k, run, acc, info, sumo):
        t = run.traffic
        r = int(run.robots[0, 0])
        lead = int(t.leader[0, r])
        gap = (t.p[0, lead] - t.p[0, r]) % 230.0 - CAR_LENGTH_M
        rows.append((acc[0], gap, t.v[0, r], t.v[0, lead]))

    spec = TrafficSpec(**RING, start="uniform", accel_noise=0.2, horizon_s=30.0, robot_share=1 / 22,
                       robot_controller="followerstopper", fs_speed=4.0, seed=102)
    run_traffic(spec, probe=probe)
    for acc, gap, v, v_lead in rows[::37]:
        v_cmd = float(follower_stopper_speed(np.array([gap]), np.array([v]), np.array([v_lead]), 4.0)[0])
        low = max(-4.0, (0.0 - v) / 0.1)
        assert acc == pytest.approx(min(max((v_cmd - v) / 0.1, low), 2.0), abs=1e-9)


@pytest.mark.parametrize("name, controller", [("harmonize", "pi-saturation"), ("wave_brake", "followerstopper"),
                                              ("wave_chain", "idm")])
def test_an_objective_filters_the_nominal_controller(name, controller):
    from cbfgen.authoring.loader import load_objective_file

    (sc,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
    spec = TrafficSpec(**{**RING, "dt": sc.dt}, start="uniform", accel_noise=0.2, horizon_s=30.0, warmup_s=10.0,
                       robot_share=1 / 22, robot_controller=controller, seed=103)
    s = run_traffic(spec, [sc], progress=False).summary
    steps = spec.steps - spec.warmup_steps  # no instance during the warm-up, one robot-step per step after it
    assert s["robot_qp_steps"] == steps and s["robot_controller"] == controller and s["collisions"] == 0


def test_a_callable_drives_the_robots():
    calls = []

    def brake_gently(t, gap, v, v_lead):
        calls.append(v.shape)
        return np.full(v.shape, -0.5)

    spec = TrafficSpec(**RING, start="uniform", start_speed=V_STAR, horizon_s=2.0, robot_share=2 / 22,
                       robot_controller=brake_gently)
    run = run_traffic(spec, progress=False)
    robots = run.kind == ROBOT
    assert calls and calls[0] == (2,) and run.summary["robot_controller"] == "brake_gently"
    np.testing.assert_allclose(run.v[-1, robots], V_STAR - 1.0, atol=1e-4)
    assert (run.kind == HUMAN).sum() == 20


def test_the_command_line_runs_without_an_objective(tmp_path, capsys):
    out = tmp_path / "w"
    code = main(["traffic", "--cars", "22", "--lanes", "1", "--length", "230", "--humans", "flow", "--start",
                 "uniform", "--accel-noise", "0.2", "--dt", "0.1", "--horizon", "20", "--warmup", "5",
                 "--robot-share", "0.0455", "--robot-controller", "pi-saturation", "--no-plots", "--out", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    s = json.loads((out / "summary.json").read_text())
    assert s["objectives"] == [] and s["robots"] == 1 and s["warmup_s"] == 5.0 and s["humans_set"] == "flow"
    assert set(s["waves"]) >= {"speed_std", "speed_std_across_cars", "mean_speed", "min_speed", "stopped_share",
                               "throughput_veh_per_h", "hard_brakes_per_vkm", "energy_per_vkm", "human_jerk",
                               "min_gap", "collisions", "dissipation_s"}
    assert "waves after 5 s" in printed.out


@pytest.mark.parametrize("args, words", [
    (["--humans", "fast"], "--humans: unknown parameter set"),
    (["--humans", "flow,T=-1"], "--humans: T must be > 0"),
    (["--robot-controller", "pid"], "--robot-controller must be one of"),
    (["--warmup", "20"], "--warmup 20 s leaves nothing"),
    (["--warmup", "-1"], "--warmup must be in [0, 1e+09] s, got -1"),
    (["--perturb", "22,1,1,1"], "--perturb: car 22 is not on the ring"),
    (["--perturb", "0,19,1,2"], "--perturb: 19 s + 2 s is outside the run"),
    (["--perturb", "0,1,-1,2"], "--perturb: DECEL must be a positive"),
    (["--perturb", "0,1,1"], "--perturb takes CAR,T,DECEL,DURATION"),
    (["--start", "uniform", "--length", "150"], "--start uniform does not fit"),
    (["--start", "uniform", "--start-speed", "40"], "--start-speed must be in [0, 30]"),
    (["--start-speed", "1"], "--start-speed needs --start uniform"),
    (["--start", "random"], "--start must be one of"),
    (["--accel-noise", "-0.1"], "--accel-noise must be in [0, 10] m/s², got -0.1"),
])
def test_bad_ring_options_are_one_line_exit_2_and_write_nothing(args, words, tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["traffic", "--cars", "22", "--lanes", "1", "--length", "230", "--humans", "flow", "--dt", "0.1",
                 "--horizon", "20", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1, err
    assert not out.exists()


def test_the_humans_mean_jerk_is_over_the_measured_steps_only():
    """summary.json's human_mean_abs_jerk (the wave metrics' human_jerk): |f_k − f_(k−1)| / Δt over
    the humans and the steps after the warm-up, the step before the first measured one included,
    here from the intended accelerations a probe saw at every step."""
    spec = TrafficSpec(**RING, start="uniform", accel_noise=0.2, horizon_s=20.0, warmup_s=10.0,
                       robot_share=1 / 22, robot_controller="pi-saturation", seed=4)
    seen = []
    result = run_traffic(spec, progress=False, probe=lambda k, run, acc, info, sumo: seen.append(
        run.traffic.f[0, run.humans[0]].copy()))
    f = np.array(seen)  # (steps, humans): step k's intended accelerations
    W = spec.warmup_steps
    expected = np.abs(np.diff(f[W - 1:], axis=0)).mean() / spec.dt
    jerk = result.summary["human_mean_abs_jerk"]
    assert jerk["intended"] == pytest.approx(expected, abs=1e-6)
    assert jerk["intended"] == result.summary["waves"]["human_jerk"]
    assert jerk["applied"] > jerk["intended"]  # the acceleration noise's own jerk comes on top
