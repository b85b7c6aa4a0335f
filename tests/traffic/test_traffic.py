"""``cbfgen traffic`` (issue 13): the draws, the start, the robots' controls on the ring, a small
run end to end with its files, and bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.cli import main
from cbfgen.model import CAR_LENGTH_M
from cbfgen.sim.core import HUMAN, IDM_STANDARD, ROBOT, Traffic, idm_acceleration
from cbfgen.traffic import TrafficSpec, draw_traffic
from cbfgen.traffic.control import IdmRobots, RoleRobots

from support.paths import REPO

HARMONIZE = str(REPO / "objectives" / "harmonize.py")


@pytest.fixture(scope="module")
def harmonize():
    (sc,) = load_objective_file(HARMONIZE).scenarios
    return sc


def _gaps(draw, ring):
    """Each car's bumper gap to its leader on the ring, by a plain search over the lane."""
    gaps = np.full(draw.p.size, np.nan)
    for i in range(draw.p.size):
        others = [j for j in range(draw.p.size) if j != i and draw.lane[j] == draw.lane[i]]
        if others:
            gaps[i] = min((draw.p[j] - draw.p[i]) % ring for j in others) - CAR_LENGTH_M
    return gaps


def test_the_draws_do_not_depend_on_the_robot_share():
    base = TrafficSpec(cars=40, lanes=3, robot_share=0.0, seed=4, noise=True)
    a, b = draw_traffic(base), draw_traffic(TrafficSpec(**{**base.__dict__, "robot_share": 0.5}))
    for name in ("lane", "desired"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.kind == HUMAN).all() and (b.kind == ROBOT).sum() == 20
    humans = b.kind == HUMAN  # the humans of both runs have the same noisy parameters
    for name in ("v0", "T", "s0", "a_max", "b_max", "s_min", "dv_th"):
        np.testing.assert_array_equal(a.true[name][humans], b.true[name][humans])
    assert np.bincount(a.lane)[1:].tolist() == [14, 13, 13]  # dealt round-robin
    again = draw_traffic(base)
    np.testing.assert_array_equal(again.p, a.p)


@pytest.mark.parametrize("length, crowded", [(None, True), (6000.0, False)])
def test_the_start_is_each_lane_at_one_speed_and_equilibrium_gaps(length, crowded):
    spec = TrafficSpec(cars=60, lanes=2, robot_share=0.0, length_m=length, seed=3, noise=True)
    draw = draw_traffic(spec)
    ring = spec.ring_m
    assert ((draw.p >= 0) & (draw.p < ring)).all()
    gaps = _gaps(draw, ring)
    for lane in (1, 2):
        cars = draw.lane == lane
        assert np.ptp(draw.v[cars]) == 0 and draw.v[cars][0] <= draw.true["v0"][cars].min()
        assert gaps[cars].sum() + cars.sum() * CAR_LENGTH_M == pytest.approx(ring, rel=1e-9)  # the lane is full
    # the IDM (both forms agree at equal speeds) of each car at its gap behind a car at its speed
    f = idm_acceleration(draw.v, draw.true["v0"], draw.true["T"], draw.true["s0"], draw.true["a_max"],
                         draw.true["b_max"], 4, gaps, draw.v, form="standard")
    if crowded:  # 30 cars per 1200 m lane: slower than the slowest desired speed, f = 0 exactly
        assert draw.v.max() < draw.true["v0"].min()
        np.testing.assert_allclose(f, 0.0, atol=1e-9)
    else:  # room to spare, shared: no car needs to brake, but those near their own v0, where the
        # equilibrium gap is capped (at v / v0 = 0.95, as in the flow study)
        uncapped = draw.v / draw.true["v0"] <= 0.95
        assert uncapped.sum() > 40 and (f[uncapped] >= -1e-9).all()


def _core(kind, lane, p, v, ring, lanes=2):
    n = len(kind)
    full = lambda x: np.full((1, n), x)  # noqa: E731
    par = {"v0": full(33.0), "T": full(1.5), "s0": full(2.0), "a_max": full(1.4), "b_max": full(2.0),
           "delta": full(4.0), "s_min": full(7.0), "dv_th": full(3.0),
           "idm": np.where(np.array([kind]) == HUMAN, IDM_STANDARD, 0)}
    return Traffic([kind], [lane], [p], [v], lanes, CAR_LENGTH_M, 0.01, par, ring=ring)


def test_a_role_instance_across_the_seam_gets_the_u_it_gets_away_from_it(harmonize):
    """R just past the seam, H behind it before the seam and L ahead: the controller is given
    unwrapped positions, so u equals that of the same cars shifted to the middle of the ring."""
    ring, kind, lane = 1000.0, [ROBOT, HUMAN, HUMAN, ROBOT], [1, 1, 1, 2]
    p, v = np.array([3.0, 983.0, 25.0, 500.0]), [30.0, 32.0, 29.0, 30.0]
    u = []
    for shift in (0.0, 500.0):
        t = _core(kind, lane, np.mod(p + shift, ring), v, ring)
        robots = np.flatnonzero(np.array(kind) == ROBOT)
        t.tick_decide(0.0, False)
        nominal = {k: t.params[k] for k in ("v0", "T", "s0", "a_max", "b_max")}
        control = RoleRobots(t, robots, np.full((1, 2), 30.0), [harmonize], nominal, ring=ring)
        t.tick_decide(0.0, False)
        U, info = control.controls(t, 0)
        assert info.controlled == 1 and info.mask[0].tolist() == [True, False]  # the lone robot: no H
        u.append(U.copy())
        assert U[0, 1] == pytest.approx(control.u_idm[0, 1])  # IDM where nothing matches
    np.testing.assert_allclose(u[0], u[1], rtol=0, atol=1e-9)
    assert abs(u[0][0, 0] - control.u_idm[0, 0]) > 1e-3  # the objective acts (H is close and fast)


def test_idm_robots_drive_the_standard_form_within_the_limits():
    ring = 1000.0
    t = _core([ROBOT, HUMAN], [1, 1], [0.0, 40.0], [20.0, 30.0], ring)  # the robot 35 m behind, slower
    control = IdmRobots(t, np.array([0]), np.array([[30.0]]), "standard")
    t.tick_decide(0.0, False)
    u, _ = control.controls(t, 0)
    expected = idm_acceleration(np.array([20.0]), 30.0, 1.5, 2.0, 1.4, 2.0, 4, np.array([35.0]), np.array([30.0]),
                                form="standard")
    assert u[0, 0] == pytest.approx(float(np.clip(expected[0], -4.0, 2.0)), rel=1e-12)


def test_a_small_run_end_to_end_writes_its_files(tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["traffic", HARMONIZE, "--cars", "24", "--lanes", "2", "--horizon", "1", "--noise", "--seed", "2",
                 "--compare", "--out", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["cars"], summary["robots"], summary["steps"], summary["lanes"]) == (24, 8, 100, 2)
    assert summary["ring_m"] == pytest.approx(480.0)  # 24 cars / (25 per km x 2 lanes)
    assert summary["instances"]["max"] > 0 and summary["robot_qp_steps"] > 0
    assert summary["collisions"] == 0 and summary["real_time_factor"] > 0
    assert set(summary["violations"]) == {"gap", "speed", "accel_min", "accel_max", "own_gap"}
    with np.load(out / "trajectory.npz") as z:
        assert z["p"].shape == (11, 24) and z["t"][-1] == pytest.approx(1.0)
        assert ((z["p"] >= 0) & (z["p"] < 480.0)).all()
        assert int((z["kind"] == ROBOT).sum()) == 8 and z["controlled"][:, z["kind"] == HUMAN].sum() == 0
        v_mean = float(z["v"][1:].astype(float).mean())
    assert summary["speed"]["all"]["mean"] == pytest.approx(v_mean, rel=1e-5)
    for name in ("space_time_lane1.png", "space_time_lane2.png", "speeds.png", "without_robots/summary.json"):
        assert (out / name).stat().st_size > 0
    without = json.loads((out / "without_robots" / "summary.json").read_text())
    assert without["robots"] == 0 and without["instances"]["max"] == 0
    diff = json.loads((out / "compare.json").read_text())["difference"]
    assert diff["mean_speed"] == pytest.approx(summary["speed"]["all"]["mean"] - without["speed"]["all"]["mean"],
                                               abs=1e-6)
    assert "difference (with - without)" in printed.out


def test_an_objective_that_matches_nothing_is_a_warning_with_counts(tmp_path, capsys):
    # every car a robot: harmonize's H (a human behind the robot) exists nowhere
    code = main(["traffic", HARMONIZE, "--cars", "12", "--lanes", "2", "--robot-share", "1", "--horizon", "0.2",
                 "--no-plots", "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err
    assert code == 0
    assert "warning: role objective harmonize matched nothing: 0 instances in 20 steps of 12 robots" in err


@pytest.mark.parametrize("args, words", [
    (["--robot-share", "1.5"], "--robot-share must be in [0, 1]"),
    (["--robot-share", "-0.1"], "--robot-share must be in [0, 1]"),
    (["--lanes", "0"], "--lanes must be a whole number from 1 to 100"),
    (["--cars", "300", "--lanes", "1", "--length", "1000"], "need 2100 m at the minimum gap"),
    (["--horizon", "0"], "--horizon must be positive"),
])
def test_bad_input_is_one_line_and_writes_nothing(args, words, tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["traffic", HARMONIZE, "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1
    assert not out.exists()


def test_a_file_without_role_objectives_is_one_line(tmp_path, capsys):
    code = main(["traffic", str(REPO / "objectives" / "s1.py"), "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err
    assert code == 2 and "defines no role objective" in err and err.count("\n") == 1
    assert not (tmp_path / "t").exists()


def test_the_study_pairs_by_seed_and_does_not_depend_on_the_executor(tmp_path):
    import distributed

    from cbfgen.studies.traffic_study import run_traffic_study

    def study(jobs, **executor):
        return run_traffic_study(HARMONIZE, seeds=2, seed=5, cars=12, lanes=2, horizon_s=0.3, shares=(0.0, 0.5),
                                 jobs=jobs, **executor)

    (rows, summary), (rows2, _) = study(1), study(2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as cluster:
        rows3, _ = study(1, executor="dask", scheduler=cluster.scheduler_address)
    drop = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    assert drop(rows) == drop(rows2) == drop(rows3)  # two processes, a Dask cluster: the same numbers
    assert [(r["robots_run"], r["share"], r["seed"]) for r in rows] == [
        ("objective", 0.0, 5), ("objective", 0.0, 6), ("objective", 0.5, 5), ("objective", 0.5, 6),
        ("idm", 0.5, 5), ("idm", 0.5, 6)]
    test = summary["against_share_0"]["0.5"]["human_mean_speed"]
    by = {(r["robots_run"], r["share"], r["seed"]): r["human_mean_speed"] for r in rows}
    diffs = [by[("objective", 0.5, s)] - by[("objective", 0.0, s)] for s in (5, 6)]
    assert test["mean_diff"] == pytest.approx(np.mean(diffs), abs=1e-12) and test["n"] == 2
    test = summary["against_idm_robots"]["0.5"]["human_mean_speed"]
    diffs = [by[("objective", 0.5, s)] - by[("idm", 0.5, s)] for s in (5, 6)]
    assert test["mean_diff"] == pytest.approx(np.mean(diffs), abs=1e-12)
    idm = [r for r in rows if r["robots_run"] == "idm"]
    assert all(r["instances_mean"] == 0 and r["robots"] == 6 for r in idm)  # robots there, no instance


def test_reproduce_traffic_writes_its_table_and_the_report(tmp_path, capsys):
    code = main(["reproduce", "traffic", "--seeds", "2", "--cars", "12", "--horizon", "0.2", "--jobs", "1",
                 "--out", str(tmp_path / "out")])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "out" / "traffic" / "traffic.json").read_text())
    conditions = summary["conditions"]
    assert [(c["density_per_km_per_lane"], c["idm"]) for c in conditions] == [
        (25, "standard"), (25, "paper"), (55, "standard"), (55, "paper")]
    assert all(c["seeds"] == 2 and set(c["against_share_0"]) == {"0.1", "0.3", "0.5"} for c in conditions)
    assert (tmp_path / "out" / "traffic" / "traffic_trials.csv").read_text().count("\n") == 57  # 1 + 4 x 7 x 2 runs
    assert "harmonization at traffic scale" in (tmp_path / "out" / "report.md").read_text()


def test_a_run_that_ends_in_collisions_reports_them(tmp_path, capsys):
    # Δt = 2 s: the humans' IDM overshoots and cars run into each other
    out = tmp_path / "t"
    code = main(["traffic", HARMONIZE, "--cars", "30", "--lanes", "2", "--robot-share", "0", "--dt", "2",
                 "--horizon", "30", "--noise", "--seed", "1", "--no-plots", "--out", str(out)])
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["collisions"] > 0
    assert f"{summary['collisions']} collisions: see collision_events" in err
    assert len(summary["collision_events"]) == min(100, summary["collisions"])
    with np.load(out / "trajectory.npz") as z:  # every step recorded (2 s > 0.1 s)
        t, p, lane, ring = z["t"], z["p"].astype(float), z["lane"], float(z["ring_m"])
    for event in summary["collision_events"]:  # each pair touches in the trajectory: one lane, gap <= 0
        k = int(np.argmin(np.abs(t - event["t"])))
        i, j = event["cars"]
        assert lane[k, i] == lane[k, j]
        gap = min((p[k, j] - p[k, i]) % ring, (p[k, i] - p[k, j]) % ring) - CAR_LENGTH_M
        assert gap <= 1e-3  # float32 positions


def test_the_bound_batched_controller_equals_control_batch(harmonize):
    """RoleControl.step's bound <name>_control_batch_theta (pointers converted once per match)
    gives control_batch's u and status on the same rows, step after step."""
    from cbfgen.roles.control import RoleControl

    spec = TrafficSpec(cars=60, lanes=3, robot_share=0.4, seed=7, noise=True)
    draw = draw_traffic(spec)
    t = _core(list(draw.kind), list(draw.lane), draw.p, draw.v, spec.ring_m, lanes=3)
    control = RoleControl([harmonize], ring_length=spec.ring_m)
    u_nom = np.random.default_rng(1).uniform(-1.0, 1.0, t.kind.shape)
    for k in range(3):
        step = control.step(t, u_nom=u_nom)
        assert step.match.count() > 5 and step.controlled.sum() > 5
        for group in step.match.groups:
            X, theta = control.rows(group, t)
            U, codes = control.layout(group.objective, group.shape).compiled.control_batch(
                X, theta, u_nom[group.trial, group.cars[:, 0]][:, None])
            anchors = group.cars[:, 0]
            np.testing.assert_array_equal(step.status[group.trial, anchors], codes)
            np.testing.assert_array_equal(step.u[group.trial, anchors], np.where(codes >= 0, U[:, 0], np.nan))
        t.acc[:] = 0.0
        t.integrate()
        t.observe()
