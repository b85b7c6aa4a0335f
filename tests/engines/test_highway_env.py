"""The highway-env engine: the compiled controllers against highway-env's IDMVehicles.

Every test runs the real highway-env 1.12.1 (its road network, its IDMVehicle with IDM and
MOBIL, its kinematic vehicles); nothing is mocked but the one test of a missing installation.
"""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest

pytest.importorskip("highway_env", reason="the highway extra (highway-env) is not installed")

from cbfgen.authoring.loader import load_objective_file  # noqa: E402
from cbfgen.cli import main  # noqa: E402
from cbfgen.engines.highway import ROAD_LENGTH_M, HighwayEnvEngine, HighwayEnvError, cbfgen_lane, highway_lane_id  # noqa: E402
from cbfgen.sim import RunOptions, simulate  # noqa: E402
from cbfgen.sim.world import World  # noqa: E402

from support.paths import REPO  # noqa: E402

pytestmark = pytest.mark.xdist_group("highway_s1")  # its module-scoped fixture runs once, on one worker

HIGHWAY = RunOptions(engine="highway-env")
LANE_WIDTH = 4.0  # highway-env's StraightLane.DEFAULT_WIDTH


def scenario(name: str):
    return load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios[0]


def started(name: str):
    """The scenario's world with a started engine's road (one trial), its run bound with zero
    accelerations for every car (:func:`step`)."""
    sc = scenario(name)
    objective = sc.build()
    world = World.from_objective(objective, sc.simulation)
    engine = HighwayEnvEngine(name, objective.dt, sc.simulation.horizon_s, targets=dict(sc.simulation.targets),
                              incentive=sc.simulation.incentive)
    engine.start(world.traffic, world.names)
    _bind_zero_controls(world)
    return world, engine.roads[0]


def _bind_zero_controls(world):
    """Bind a run to the world's core: robots and background at u = 0, the humans' f (the core's
    IDM; highway-env's own drives them), no noise, a log of the latest step."""
    traffic, n = world.traffic, world.n
    robots = np.flatnonzero(world.kind != 1)
    traffic.bind_run(robots, world.human_idx, np.zeros((1, 3 * n)), np.zeros((1, robots.size)),
                     {name: np.zeros((2, 1, n)) for name in ("p", "v", "a", "lane", "f")})


def step(world, road, k: int) -> list[tuple[str, float, int, int]]:
    """Step k of the road's engine (the tick's phase 2, the accelerations composed by the core);
    the lane changes as (car, t, from, to)."""
    traffic, dt = world.traffic, world.traffic.dt
    traffic.tick_decide(k * dt, False)  # the humans' f, as phase 1 leaves it
    out = road.engine.step(traffic, k, k * dt, 0, None, 0)
    changed = traffic.changed[0]
    return [(world.names[i], k * dt + dt, int(changed[i]), int(world.lane[i]))
            for i in np.flatnonzero(changed)] if out.lane_changes else []


@pytest.fixture(scope="module")
def s1(shared_cache):
    return simulate(scenario("s1"), RunOptions(engine="highway-env", horizon_s=6.0), cache_dir=shared_cache)


def test_lane_ids_count_from_the_left_on_both_sides():
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.controller import ControlledVehicle

    for lanes in (1, 2, 3, 5):
        assert [cbfgen_lane(highway_lane_id(lane)) for lane in range(1, lanes + 1)] == list(range(1, lanes + 1))
    # highway-env's own meaning of its ids: its LANE_LEFT action lowers the id, so id 0
    # (cbfgen's lane 1) is the leftmost
    road = Road(RoadNetwork.straight_road_network(3, speed_limit=None))
    car = ControlledVehicle(road, road.network.get_lane(("0", "1", 1)).position(100.0, 0.0), speed=20.0)
    car.act("LANE_LEFT")
    assert cbfgen_lane(car.target_lane_index[2]) == cbfgen_lane(1) - 1


@pytest.mark.parametrize("name", ["sm3", "m2"])
def test_cars_are_placed_on_the_road_exactly_at_the_scenario_state(name):
    """Three-lane scenarios: each car's world position is (p + offset, 4 m × (lane − 1)) on
    highway-env's road and reads back as the scenario's p, v and lane."""
    world, engine = started(name)
    cars = scenario(name).build().cars
    for i, car in enumerate(cars):
        vehicle = engine.vehicles[i]
        assert vehicle.position[0] == pytest.approx(car.p + engine.offset, abs=1e-12)
        assert vehicle.position[1] == pytest.approx(LANE_WIDTH * (car.lane - 1), abs=1e-12)
        assert vehicle.heading == 0.0 and vehicle.speed == car.v
        assert (world.p[i], world.v[i], world.lane[i]) == (pytest.approx(car.p, abs=1e-9), car.v, car.lane)
    assert engine.offset + world.p.min() == pytest.approx(2 * world.ell + 50.0)


def test_the_lane_read_back_is_the_closest_lane_and_a_change_is_counted_once():
    """S3: MOBIL moves H1 from lane 1 to lane 2. Every step the lane cbfgen reads is the lane
    whose centre is nearest H1's lateral position, and the change is one event, at the step
    H1 crosses the line between the lanes."""
    world, engine = started("s3")
    h = world.names.index("H1")
    dt, lanes, ys, events = world.traffic.dt, [], [], []
    for k in range(300):
        events += step(world, engine, k)
        lanes.append(int(world.lane[h]))
        ys.append(float(engine.vehicles[h].position[1]))
    ys = np.array(ys)
    assert lanes == list(1 + np.rint(ys / LANE_WIDTH).astype(int))
    assert [(car, from_lane, to_lane) for car, _, from_lane, to_lane in events] == [("H1", 1, 2)]
    k = int(round(events[0][1] / dt)) - 1
    assert ys[k - 1] < LANE_WIDTH / 2 <= ys[k]
    # the engine's replay of MOBIL's checks agrees with MOBIL: it recommended the lane at the one
    # check at which highway-env's MOBIL chose it
    b = engine.blocked["H1"]
    assert b.checks >= 1 and b.mobil_yes == len(b.decided_at) == 1 and b.decided_at[0] < events[0][1]
    # the robots and the background car, steered at 0, never leave their lane's centre line
    assert all(engine.vehicles[i].position[1] == LANE_WIDTH * (world.lane[i] - 1) for i in range(world.n) if i != h)


def test_robot_accelerations_equal_the_controller_output(s1):
    robots = [j for j, kind in enumerate(s1.kinds) if kind == "robot"]
    np.testing.assert_allclose(s1.a[1:, robots], s1.u, rtol=0, atol=1e-9)
    assert np.ptp(s1.u) > 0.5  # the robot really acted
    assert s1.summary["objective_met"] and s1.summary["collisions"] == 0


def test_highway_env_drives_the_human_by_its_idm_with_the_scenario_parameters(s1):
    """H1's acceleration is highway-env's IDM form, evaluated here in closed form on the run's
    states: the centre distance d = s + ℓ, jam distance s0 + ℓ, clipped at ±ACC_MAX = 6 m/s²."""
    from cbfgen.model import IDM

    idm, ell = IDM.normal(), s1.ell
    r, h = s1.names.index("R1"), s1.names.index("H1")
    v, vl, d = s1.v[:-1, h], s1.v[:-1, r], s1.p[:-1, r] - s1.p[:-1, h]
    s_star = idm.s0 + ell + v * idm.T + v * (v - vl) / (2 * np.sqrt(idm.a_max * idm.b_max))
    f = np.clip(idm.a_max * (1 - (v / idm.v0) ** idm.delta - (s_star / d) ** 2), -6.0, 6.0)
    np.testing.assert_allclose(s1.a[1:, h], f, rtol=0, atol=1e-9)
    assert f.min() < -0.3 and f.max() > 0.05  # braking and accelerating both checked
    # and it is not the design's form (bumper gap, jam distance s0): the two differ measurably here
    assert np.abs(s1.f[:-1, h] - f).max() > 0.05


def test_simulate_on_highway_env_from_the_command_line_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "s1"
    code = main(["simulate", str(REPO / "objectives" / "s1.py"), "--engine", "highway-env", "--horizon", "6",
                 "--no-plots", "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "highway-env" and summary["highway_env_version"] == "1.12.1"
    assert summary["objective_met"] and summary["collisions"] == 0 and summary["highway_env_crashed"] == []
    header, first = (out / "trajectory.csv").read_text().splitlines()[:2]
    row = dict(zip(header.split(","), map(float, first.split(","))))
    assert (row["p_R1"], row["v_R1"], row["p_H1"], row["v_H1"], row["lane_H1"]) == (0.0, 15.0, -25.0, 15.0, 1.0)
    assert "objective met at" in capsys.readouterr().out


def test_missing_highway_env_is_one_line_with_the_install_hint(tmp_path, monkeypatch, capsys):
    for module in [m for m in sys.modules if m == "highway_env" or m.startswith("highway_env.")]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setitem(sys.modules, "highway_env", None)  # as if not installed
    with pytest.raises(HighwayEnvError, match=r"pip install 'highway-env==1\.12\.1' 'gymnasium==1\.4\.0'"):
        HighwayEnvEngine("s1", dt=0.01, horizon_s=1.0)
    code = main(["simulate", str(REPO / "objectives" / "s1.py"), "--engine", "highway-env", "--out",
                 str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "highway-env is not installed" in err
    assert not (tmp_path / "o").exists()


def variant(tmp_path, old: str, new: str):
    source = (REPO / "objectives" / "s1.py").read_text()
    assert old in source
    path = tmp_path / "variant.py"
    path.write_text(source.replace(old, new))
    return path


def test_a_scenario_off_the_road_is_one_line_and_writes_nothing(tmp_path, capsys):
    # 20 km between the cars: more than highway-env's 10 km road holds
    path = variant(tmp_path, 'sc.robot("R1", lane=1, p=0.0, v=15.0)', 'sc.robot("R1", lane=1, p=20000.0, v=15.0)')
    code = main(["simulate", str(path), "--engine", "highway-env", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "Traceback" not in err
    assert err.startswith(f"scenario s1 does not fit highway-env's {ROAD_LENGTH_M:.0f} m road: car R1 (p = 20000 m)")
    assert not (tmp_path / "o").exists()
    # so is a horizon that would carry the cars past its end
    code = main(["simulate", str(REPO / "objectives" / "s1.py"), "--engine", "highway-env", "--horizon", "400",
                 "--out", str(tmp_path / "o")])
    assert code == 2 and "does not fit highway-env's" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_sumo_options_need_the_sumo_engine(tmp_path, capsys):
    code = main(["simulate", str(REPO / "objectives" / "s1.py"), "--engine", "highway-env", "--lane-change", "sumo",
                 "--out", str(tmp_path / "o")])
    assert code == 2 and "MOBIL" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_engine_comparison_explains_s3_from_the_run_data():
    """S3 on the built-in engine and highway-env: MOBIL moves H1 to lane 2 well before the design's
    Δv_th holds, so R1 no longer leads it and the objective is never met; the explanation
    quotes the decision time and the speed difference, checked here against the run's rows."""
    from cbfgen.studies.engines import compare_engines
    from cbfgen.studies.engines_highway import engines_report

    short = (("builtin", RunOptions(horizon_s=4.0)), ("highway_env", RunOptions(engine="highway-env", horizon_s=4.0)))
    (row,) = compare_engines(REPO / "objectives", names=("s3",), engines=short)
    base, he = row["runs"]["builtin"], row["runs"]["highway_env"]
    assert base["objective_met"] and not he["objective_met"]
    (change,) = he["highway_changes"]
    assert change["decided_at"] < change["t"] < base["lane_changes"][0]["t"]
    assert change["at_decision"]["dv_leader"] < 3.0  # the design's Δv_th does not hold yet
    assert change["mobil"]["gain"] >= he["mobil"]["lane_change_min_acc_gain"]  # MOBIL's does
    assert change["best_psi_after"] < 0
    note = next(n for n in row["highway_differences"] if n.startswith("H1 1→2"))
    assert f"MOBIL decided at {change['decided_at']:.2f} s" in note and "left the robots' reach" in note
    text = engines_report([row], {"sumo": "-", "highway_env": "1.12.1"})
    assert f"| s3 | highway-env | not met | H1 1→2 at {change['t']:.2f} s | 0 |" in text
    assert "SUMO beside the built-in engine" not in text  # no SUMO runs in this comparison


def test_engine_comparison_quotes_the_scenarios_own_lane_change_rule(tmp_path):
    """The explanation quotes the mover's s_min and Δv_th from its scenario, not the design's defaults:
    S3 with H1's rule at s_min = 12 m and Δv_th = 4 m/s (and the incentive's dv_th with it)."""
    from cbfgen.studies.engines import compare_engines

    source = (REPO / "objectives" / "s3.py").read_text()
    changed = source.replace("from cbfgen import IDM, Scenario", "from cbfgen import IDM, LaneChange, Scenario")
    changed = changed.replace("model=IDM.normal())",
                              "model=IDM.normal(), lane_change=LaneChange(s_min=12.0, dv_th=4.0))")
    changed = changed.replace('sc.param("dv_th", 3.0)', 'sc.param("dv_th", 4.0)')
    assert changed.count("4.0") == 2 and "s_min=12.0" in changed  # the file still declares what it did
    (tmp_path / "s3.py").write_text(changed)
    short = (("builtin", RunOptions(horizon_s=4.0)), ("highway_env", RunOptions(engine="highway-env", horizon_s=4.0)))
    (row,) = compare_engines(tmp_path, names=("s3",), engines=short)
    (change,) = row["runs"]["highway_env"]["highway_changes"]
    assert (change["s_min"], change["dv_th"]) == (12.0, 4.0)
    assert change["at_decision"]["dv_leader"] < 4.0  # the scenario's Δv_th does not hold yet
    note = next(n for n in row["highway_differences"] if n.startswith("H1 1→2"))
    assert "s_min = 12 m in §6" in note and "Δv_th = 4 m/s faster" in note
    assert "s_min = 10 m" not in note and "Δv_th = 3 m/s" not in note


def test_mobil_sees_a_robot_follower_as_a_driver_content_with_its_speed():
    """MOBIL's safety test evaluates the new follower's IDM toward its target_speed. A plain
    highway-env Vehicle has none (read as 0 m/s: braking of order 1e13 m/s²), which would veto
    every lane change in front of a robot; the engine gives robots target_speed = their speed,
    so the follower's IDM is the interaction term alone (closed form below)."""
    from cbfgen.model import IDM

    sc = scenario("sm1")
    objective = sc.build()
    world = World.from_objective(objective, sc.simulation)
    r2, h1 = world.names.index("R2"), world.names.index("H1")
    world.p[r2] = -90.0  # R2 behind H1 in the next lane
    engine = HighwayEnvEngine("sm1", objective.dt, 1.0, targets=dict(sc.simulation.targets),
                              incentive=sc.simulation.incentive)
    engine.start(world.traffic, world.names)
    _bind_zero_controls(world)
    step(world, engine.roads[0], 0)
    human, robot = engine.roads[0].vehicles[h1], engine.roads[0].vehicles[r2]
    idm, ell = IDM.normal(), world.ell
    v, d = world.v[r2], world.p[h1] - world.p[r2]
    s_star = idm.s0 + ell + v * idm.T + v * (v - world.v[h1]) / (2 * np.sqrt(idm.a_max * idm.b_max))
    expected = -idm.a_max * (s_star / d) ** 2
    assert human.acceleration(ego_vehicle=robot, front_vehicle=human) == pytest.approx(expected, rel=1e-12)
    del robot.target_speed  # highway-env's reading of a vehicle without one
    assert human.acceleration(ego_vehicle=robot, front_vehicle=human) < -1e10


@pytest.mark.parametrize("args, message", [(["--horizon", "3"],
                                            "--horizon does not apply to `cbfgen reproduce engines`"),
                                           (["--noise"], "--noise applies to `cbfgen reproduce scenarios`"),
                                           (["--qp", "c"], "--qp does not apply to `cbfgen reproduce engines`")])
def test_reproduce_engines_refuses_options_it_would_ignore(tmp_path, capsys, args, message):
    code = main(["reproduce", "engines", *args, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
