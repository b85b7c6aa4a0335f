"""``cbfgen traffic --engine sumo`` (issue 13): the drawn ring in the real SUMO 1.28 through
libsumo, checked against what does not come from the code under test — SUMO's own leader query,
the ballistic update, IDM's closed form and the built-in engine on the same draws."""
from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("libsumo", reason="SUMO (the sumo extra: bash scripts/setup.sh) is not installed")

from cbfgen.authoring.loader import load_objective_file  # noqa: E402
from cbfgen.cli import main  # noqa: E402
from cbfgen.engines.sumo_inputs import SumoError  # noqa: E402
from cbfgen.model import CAR_LENGTH_M, Limits  # noqa: E402
from cbfgen.sim.core import HUMAN, ROBOT, idm_acceleration  # noqa: E402
from cbfgen.traffic import (  # noqa: E402
    TrafficSpec,
    draw_traffic,
    run_traffic,
    run_traffic_sumo,  # noqa: E402
)

from support.paths import REPO  # noqa: E402

pytestmark = pytest.mark.xdist_group("traffic_sumo_probed")  # its module-scoped fixture runs once, on one worker

HARMONIZE = str(REPO / "objectives" / "harmonize.py")


@pytest.fixture(scope="module")
def cache(shared_cache):
    return shared_cache  # harmonize's shapes compiled once for the session


@pytest.fixture(scope="module")
def harmonize():
    (sc,) = load_objective_file(HARMONIZE).scenarios
    return sc


def _ahead(p, lane, ring):
    """Each car's nearest car ahead in its lane around the ring and the bumper gap to it, by a
    plain search over the cars (−1, NaN: alone in its lane)."""
    n = p.size
    leader, gap = np.full(n, -1), np.full(n, np.nan)
    for i in range(n):
        others = [j for j in range(n) if j != i and lane[j] == lane[i]]
        if others:
            leader[i] = min(others, key=lambda j: (p[j] - p[i]) % ring)
            gap[i] = (p[leader[i]] - p[i]) % ring - CAR_LENGTH_M
    return leader, gap


@pytest.fixture(scope="module")
def probed(harmonize, cache):
    """12 cars on 2 lanes of a 1500 m ring for 3 s with harmonize (acting: the humans have room to
    close in) and noise, looked at every step; SUMO's LC2013 moves some humans."""
    spec = TrafficSpec(cars=12, lanes=2, robot_share=1 / 3, length_m=1500.0, horizon_s=3.0, seed=1, noise=True)
    seen = []

    def probe(k, run, acc, info, sumo):
        t = run.traffic
        row = {"p": t.p[0].copy(), "v": t.v[0].copy(), "a": t.a[0].copy(), "lane": t.lane[0].copy(),
               "leader": t.leader[0].copy(), "acc": acc.copy(), "mask": info.mask[0].copy(),
               "u_idm": run.controller.u_idm[0].copy()}
        if k % 10 == 0:  # SUMO's own view of who leads whom, at what bumper gap, and of its cars
            row["sumo_leader"] = [sumo.vehicle.getLeader(f"c{i}", 1500.0) for i in range(spec.cars)]
            row["count"] = sumo.vehicle.getIDCount()
        if k == 0:
            row["robots"], row["ids"] = run.robots[0].copy(), sumo.vehicle.getIDList()
        seen.append(row)

    result = run_traffic_sumo(spec, [harmonize], cache_dir=cache, progress=False,
                              probe=probe)
    return spec, result, seen


def test_every_car_stays_on_the_ring_and_leads_across_the_seam_as_sumo_says(probed):
    spec, result, seen = probed
    ring = spec.ring_m
    assert result.summary["engine"] == "sumo" and result.summary["sumo_version"] == "1.28.0"
    assert result.summary["sumo_api"] == "libsumo" and len(seen) == spec.steps
    assert len(seen[0]["ids"]) == spec.cars
    across = 0
    for row in seen:
        assert ((row["p"] >= 0) & (row["p"] < ring)).all() and np.isin(row["lane"], [1, 2]).all()
        leader, gap = _ahead(row["p"], row["lane"], ring)
        np.testing.assert_array_equal(row["leader"], leader)  # the core's leaders on SUMO's state
        across += int(np.sum((leader >= 0) & (row["p"][leader] < row["p"])))
        if "sumo_leader" in row:
            assert row["count"] == spec.cars
            for i, (name, distance) in enumerate(row["sumo_leader"]):
                assert name == f"c{leader[i]}"
                # SUMO's distance leaves out the follower's minGap (0 for robots, s0 for humans)
                min_gap = 0.0 if i in seen[0]["robots"] else result_min_gap(result, i)
                assert distance + min_gap == pytest.approx(gap[i], abs=1e-6)
    assert across >= spec.steps * 2  # each lane's front car follows its rear car, across the seam
    lanes = np.array([row["lane"] for row in seen])
    robots = seen[0]["robots"]
    assert result.summary["lane_changes"] == int(np.count_nonzero(np.diff(lanes, axis=0))) > 0  # by LC2013
    assert (lanes[:, robots] == lanes[0, robots]).all()  # robots keep their lanes (lane-change mode 0)
    # the whole run, as recorded: every car, always on the ring
    assert result.p.shape == (31, 12) and ((result.p >= 0) & (result.p < ring)).all()


def result_min_gap(result, i):
    """Car i's minGap in SUMO's route file (its drawn, noisy s0)."""
    types = {t.get("id"): t for t in ET.fromstring(result.files["sumo/cars.rou.xml"]).iter("vType")}
    return float(types[f"human_c{i}"].get("minGap"))


def test_sumo_applies_the_controllers_u_to_the_robots(probed):
    """What SUMO did to each robot over step k is what the controller commanded: the measured
    acceleration, the speed and the ballistic position of step k + 1; where no instance controls
    a robot, that u is IDM's closed form (standard) on SUMO's state within the robot limits."""
    spec, result, seen = probed
    robots, dt, ring, limits = seen[0]["robots"], spec.dt, spec.ring_m, Limits()
    draw = draw_traffic(spec)
    v0 = draw.robot_v0
    controlled = 0
    for now, after in zip(seen[:-1], seen[1:]):
        u = now["acc"]
        np.testing.assert_allclose(after["a"][robots], u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(after["v"][robots], now["v"][robots] + u * dt, rtol=0, atol=1e-9)
        moved = np.mod(after["p"][robots] - now["p"][robots], ring)
        np.testing.assert_allclose(moved, now["v"][robots] * dt + 0.5 * u * dt * dt, rtol=0, atol=1e-8)
        leader, gap = _ahead(now["p"], now["lane"], ring)
        free = ~now["mask"]
        lead = leader[robots]
        f = idm_acceleration(now["v"][robots], v0, 1.5, 2.0, 1.4, 2.0, 4, np.where(lead >= 0, gap[robots], np.inf),
                             now["v"][lead], form="standard")
        np.testing.assert_allclose(u[free], np.clip(f, limits.a_min, limits.a_max)[free], rtol=0, atol=1e-9)
        np.testing.assert_allclose(now["u_idm"], np.clip(f, limits.a_min, limits.a_max), rtol=0, atol=1e-9)
        controlled += int(now["mask"].sum())
        # the QP's u differs from the robot's IDM: the objective really acted
    assert controlled > 100
    assert max(np.abs(r["acc"] - r["u_idm"])[r["mask"]].max(initial=0.0) for r in seen) > 1e-3
    assert result.summary["robot_qp_steps"] == sum(int(r["mask"].sum()) for r in seen)


def test_one_lane_sumo_idm_humans_equal_the_built_in_engine(harmonize, cache):
    """On one lane (no lane changes), SUMO's IDM humans with the drawn parameters and the robots
    with harmonize's u give the built-in engine's trajectories: SUMO's IDM is the standard form."""
    spec = TrafficSpec(cars=12, lanes=1, robot_share=1 / 3, length_m=1500.0, horizon_s=3.0, seed=0)
    sumo = run_traffic_sumo(spec, [harmonize], cache_dir=cache, progress=False)
    builtin = run_traffic(spec, [harmonize], cache_dir=cache, progress=False)
    assert sumo.summary["instances"]["mean"] > 0 and np.ptp(builtin.v) > 0.5  # traffic that moves
    d = np.abs(np.mod(sumo.p - builtin.p + 750.0, 1500.0) - 750.0)
    assert d.max() < 1e-3  # float32 positions
    np.testing.assert_allclose(sumo.v, builtin.v, rtol=0, atol=1e-4)


def test_humans_at_equilibrium_spacing_stay_there_in_sumo(cache_dir):
    """Share 0, no noise, one crowded lane: every car starts at one speed v and its own IDM
    equilibrium gap (the closed form: a (1 − (v/v0)^δ − ((s0 + vT)/s)²) = 0), and SUMO's IDM keeps
    every speed and gap."""
    spec = TrafficSpec(cars=12, lanes=1, robot_share=0.0, length_m=300.0, horizon_s=3.0, seed=1)
    draw = draw_traffic(spec)
    leader, gap = _ahead(draw.p, draw.lane, spec.ring_m)
    T = draw.true
    v = draw.v[0]
    closed = T["a_max"] * (1 - (v / T["v0"]) ** 4 - ((T["s0"] + v * T["T"]) / gap) ** 2)
    np.testing.assert_allclose(closed, 0.0, atol=1e-9)
    assert 5.0 < v < T["v0"].min()
    result = run_traffic_sumo(spec, [], cache_dir=cache_dir, progress=False)
    np.testing.assert_allclose(result.v, v, rtol=0, atol=1e-5)
    for row in result.p:
        np.testing.assert_allclose(_ahead(row.astype(float), draw.lane, spec.ring_m)[1], gap, rtol=0, atol=2e-3)


def test_cbfgen_traffic_engine_sumo_end_to_end(tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["traffic", HARMONIZE, "--engine", "sumo", "--cars", "12", "--lanes", "2", "--horizon", "3",
                 "--noise", "--seed", "3", "--out", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert printed.out.startswith("traffic in SUMO: 12 cars (4 robots) on 2 lanes")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "sumo" and summary["lane_change_model"] == "LC2013"
    assert (summary["cars"], summary["robots"], summary["steps"]) == (12, 4, 300)
    assert summary["instances"]["max"] > 0 and summary["collisions"] == 0 and summary["sumo_collisions"] == 0
    ring = summary["ring_m"]
    with np.load(out / "trajectory.npz") as z:
        assert z["p"].shape == (31, 12) and ((z["p"] >= 0) & (z["p"] < ring)).all()
        assert int((z["kind"] == ROBOT).sum()) == 4 and z["controlled"][:, z["kind"] == HUMAN].sum() == 0
    for name in ("space_time_lane1.png", "space_time_lane2.png", "speeds.png"):
        assert (out / name).stat().st_size > 0
    routes = ET.fromstring((out / "sumo" / "cars.rou.xml").read_text())
    humans = [t for t in routes.iter("vType") if t.get("id").startswith("human_")]
    assert len(humans) == 8 and {(t.get("carFollowModel"), t.get("laneChangeModel")) for t in humans} == {
        ("IDM", "LC2013")}
    net = ET.fromstring((out / "sumo" / "road.net.xml").read_text())
    lengths = [float(e.get("length")) for e in net.iter("lane") if not e.get("id").startswith(":")]
    assert len(lengths) == 8 and sum(lengths) == pytest.approx(2 * ring, abs=0.05)  # 4 edges x 2 lanes


@pytest.mark.parametrize("args, words", [
    (["--idm", "paper"], "--engine sumo drives the humans by SUMO's IDM, which is the standard form"),
    (["--robot-share", "2"], "--robot-share must be in [0, 1]"),
])
def test_bad_input_with_sumo_is_one_line_and_writes_nothing(args, words, tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["traffic", HARMONIZE, "--engine", "sumo", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1
    assert not out.exists()


def test_missing_sumo_is_one_line(monkeypatch, tmp_path, capsys):
    for module in ("libsumo", "traci"):
        monkeypatch.setitem(sys.modules, module, None)  # as if not installed
    out = tmp_path / "t"
    code = main(["traffic", HARMONIZE, "--engine", "sumo", "--cars", "12", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "pip install 'eclipse-sumo==1.28.0'" in err
    assert not out.exists()
    with pytest.raises(SumoError):
        run_traffic_sumo(TrafficSpec(cars=12, lanes=2, horizon_s=1.0))


def test_a_perturbed_human_on_sumo_is_one_line_and_a_perturbed_robot_runs(tmp_path, capsys):
    args = ["traffic", "--cars", "22", "--lanes", "1", "--length", "230", "--humans", "flow", "--start", "uniform",
            "--dt", "0.1", "--horizon", "3", "--engine", "sumo", "--no-plots"]
    out = tmp_path / "h"
    code = main([*args, "--robot-share", "0", "--perturb", "3,1,1,1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "--perturb of a human needs --engine builtin" in err and err.count("\n") == 1
    assert not out.exists()
    spec = TrafficSpec(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", start_speed=3.0, dt=0.1,
                       horizon_s=3.0, robot_share=1 / 22)
    robot = int(np.flatnonzero(draw_traffic(spec).kind == ROBOT)[0])
    run = run_traffic(TrafficSpec(**{**spec.__dict__, "perturb": f"{robot},1,1,1"}), engine="sumo", progress=False)
    v = run.v[:, robot].astype(float)
    assert v[np.isclose(run.t, 2.0)][0] == pytest.approx(v[np.isclose(run.t, 1.0)][0] - 1.0, abs=1e-4)  # 1 m/s^2, 1 s


def test_a_batch_of_seeds_on_sumo_is_each_seed_alone():
    """A lockstep batch on SUMO (each trial its own SUMO, through TraCI) gives each seed's run
    alone (libsumo), number for number: the wave ring with noise and a PI robot."""
    from cbfgen.traffic.run import run_traffic_batch

    ring = dict(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2, dt=0.1,
                horizon_s=8.0, warmup_s=3.0, robot_share=1 / 22, robot_controller="pi-saturation")
    specs = [TrafficSpec(**ring, seed=s) for s in (1, 2)]
    batch = run_traffic_batch(specs, engine="sumo", progress=False)
    for b, spec in enumerate(specs):
        alone = run_traffic(spec, engine="sumo", progress=False)
        np.testing.assert_array_equal(batch[b].v, alone.v)
        np.testing.assert_array_equal(batch[b].p, alone.p)
        assert batch[b].summary["waves"] == alone.summary["waves"]
    assert not np.array_equal(batch[0].v, batch[1].v)  # two seeds, two rings
