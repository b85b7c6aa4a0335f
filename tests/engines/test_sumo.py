"""The SUMO engine: the compiled controllers run against SUMO's own IDM drivers.

Every test runs the real SUMO 1.28 (libsumo, or a SUMO process over TraCI) on a road built by
SUMO's netconvert; nothing is mocked.
"""
from __future__ import annotations

import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.engines.sumo import SumoEngine, SumoError
from cbfgen.model import IDM
from cbfgen.sim import RunOptions, simulate
from cbfgen.sim.world import idm_acceleration

from support.cli_process import run_cbfgen
from support.paths import REPO

pytestmark = pytest.mark.xdist_group("sumo_runs")  # its module-scoped fixture runs once, on one worker

SUMO = RunOptions(engine="sumo")


def scenario(name: str):
    return load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios[0]


@pytest.fixture(scope="module")
def runs(shared_cache):
    cache = shared_cache
    return {name: simulate(scenario(name), SUMO, cache_dir=cache) for name in ("s1", "s2", "m1")}


@pytest.mark.parametrize("name", ["s1", "s2", "m1"])
def test_objectives_are_reached_in_sumo_with_the_rule_based_lane_changes(runs, name):
    s = runs[name].summary
    assert s["engine"] == "sumo" and s["sumo_version"] == "1.28.0" and s["lane_change"] == "rule"
    assert s["objective_met"] and s["collisions"] == 0 and s["sumo_collisions"] == 0
    assert s["objective_met_at_s"] < 10.0
    if name == "m1":  # H2 merges between R1 and H1 (docs/design.md §6)
        assert [(e["car"], e["from"], e["to"]) for e in s["lane_changes"]] == [("H2", 2, 1)]
        lane = runs[name].lane[:, runs[name].names.index("H2")]
        assert lane[0] == 2 and lane[-1] == 1


def test_inserted_cars_start_exactly_at_the_scenario_states(runs):
    for name, result in runs.items():
        cars = scenario(name).build().cars
        assert result.names == [c.name for c in cars]
        np.testing.assert_allclose(result.p[0], [c.p for c in cars], rtol=0, atol=1e-9)
        np.testing.assert_allclose(result.v[0], [c.v for c in cars], rtol=0, atol=1e-12)
        assert list(result.lane[0]) == [c.lane for c in cars]
        # and SUMO was asked for exactly that: departPos = p + the road's offset
        routes = ET.fromstring(result.files["sumo/cars.rou.xml"])
        offset = result.summary["sumo_offset_m"]
        for vehicle, car in zip(routes.iter("vehicle"), cars):
            assert vehicle.get("id") == car.name
            assert float(vehicle.get("departPos")) == pytest.approx(car.p + offset, abs=1e-9)
            assert float(vehicle.get("departSpeed")) == car.v


def test_robot_accelerations_in_sumo_equal_the_controller_output(runs):
    for result in runs.values():
        robots = [j for j, kind in enumerate(result.kinds) if kind == "robot"]
        # a[k + 1] is the acceleration SUMO measured over step k; u[k] what the QP commanded
        np.testing.assert_allclose(result.a[1:, robots], result.u, rtol=0, atol=1e-9)
        assert np.ptp(result.u) > 0.5  # the robots really acted


def test_sumo_drives_the_humans_with_the_scenario_idm(runs):
    """SUMO's human accelerations equal docs/design.md §2's IDM with the declared parameters, evaluated
    on SUMO's own states (SUMO's car-following code, not ours, produced them)."""
    result = runs["s1"]
    vtype = {t.get("id"): t for t in ET.fromstring(result.files["sumo/cars.rou.xml"]).iter("vType")}["human_H1"]
    idm = IDM.normal()
    expected = {"accel": idm.a_max, "decel": idm.b_max, "tau": idm.T, "minGap": idm.s0, "delta": idm.delta,
                "maxSpeed": idm.v0}
    assert {k: float(vtype.get(k)) for k in expected} == pytest.approx(expected)
    assert vtype.get("carFollowModel") == "IDM"
    r, h = result.names.index("R1"), result.names.index("H1")
    gap = result.p[:-1, r] - result.p[:-1, h] - result.ell
    f = idm_acceleration(result.v[:-1, h], idm.v0, idm.T, idm.s0, idm.a_max, idm.b_max, idm.delta,
                         gap, result.v[:-1, r])
    np.testing.assert_allclose(result.a[1:, h], f, rtol=0, atol=1e-9)
    assert f.min() < -0.5 and f.max() > 0.1  # braking and accelerating phases both checked


def test_traci_gives_the_same_run_as_libsumo(runs, cache_dir):
    over_socket = simulate(scenario("s1"), RunOptions(engine="sumo", sumo_api="traci"), cache_dir=cache_dir)
    assert over_socket.summary["sumo_api"] == "traci" and runs["s1"].summary["sumo_api"] == "libsumo"
    np.testing.assert_allclose(over_socket.p, runs["s1"].p, rtol=0, atol=1e-9)


def test_sumo_lane_change_model_drives_the_humans(cache_dir):
    """With --lane-change sumo, SUMO's LC2013 decides: in S3 it changes lanes for speed gain
    later than the design's rule does (a different model), and never unsafely."""
    result = simulate(scenario("s3"), RunOptions(engine="sumo", lane_change="sumo"), cache_dir=cache_dir)
    rule = simulate(scenario("s3"), SUMO, cache_dir=cache_dir)
    assert result.summary["lane_change"] == "sumo" and result.summary["collisions"] == 0
    (change,), (rule_change,) = result.summary["lane_changes"], rule.summary["lane_changes"]
    assert (change["from"], change["to"]) == (rule_change["from"], rule_change["to"])
    assert change["t"] > rule_change["t"] + 1.0


def run_cli(*args, cwd):
    return run_cbfgen(args, cwd=cwd)  # python -m cbfgen.cli ARGS, forked from a zygote (support/cli_process.py)


def s1_variant(tmp_path, old: str, new: str):
    source = (REPO / "objectives" / "s1.py").read_text()
    assert old in source
    path = tmp_path / "variant.py"
    path.write_text(source.replace(old, new))
    return path


def test_a_human_faster_than_its_v0_starts_exactly_at_its_state(tmp_path, cache_dir):
    """SUMO inserts no car above its desired speed; cbfgen sets the speed through TraCI. SUMO's
    IDM then brakes it as the design's IDM does while that is harder than b_max, and otherwise at
    exactly b_max down to v0: SUMO caps a driver's speed at its desired speed (documented in
    the README as a difference between the engines). Here v = 15 > v0 = 12."""
    path = s1_variant(tmp_path, "model=IDM.normal())", "model=IDM.normal(v0=12.0))")
    (variant,) = load_objective_file(str(path)).scenarios
    result = simulate(variant, RunOptions(engine="sumo", horizon_s=3.0), cache_dir=cache_dir)
    r, h = result.names.index("R1"), result.names.index("H1")
    assert result.v[0, h] == 15.0 and result.p[0, h] == pytest.approx(-25.0, abs=1e-9)
    idm = IDM.normal(v0=12.0)
    gap = result.p[:-1, r] - result.p[:-1, h] - result.ell
    f = idm_acceleration(result.v[:-1, h], idm.v0, idm.T, idm.s0, idm.a_max, idm.b_max, idm.delta, gap,
                         result.v[:-1, r])
    v, dt = result.v[:-1, h], result.t[1]
    above = v > idm.v0 + 1e-9
    # SUMO's cap: the next speed is at most max(v0, v - b_max dt), i.e. above v0 it brakes at
    # least at b_max, never to below v0 on that account.
    expected = (np.minimum(v + f * dt, np.maximum(idm.v0, v - idm.b_max * dt)) - v) / dt
    np.testing.assert_allclose(result.a[1:, h], expected, rtol=0, atol=1e-6)
    assert (f[above] < -idm.b_max).any() and (f[above] > -idm.b_max).any()  # both regimes are exercised
    assert not above[-1]  # it has reached v0


@pytest.mark.parametrize("api", ["libsumo", "traci"])
def test_a_car_sumo_cannot_insert_is_one_line_and_writes_nothing(tmp_path, api):
    # SUMO's road is limited to 100 m/s (cbfgen.engines.sumo.SPEED_LIMIT_M_S): a car faster than
    # that is refused.
    path = s1_variant(tmp_path, 'sc.robot("R1", lane=1, p=0.0, v=15.0)', 'sc.robot("R1", lane=1, p=0.0, v=150.0)')
    proc = run_cli("simulate", path, "--engine", "sumo", "--sumo-api", api, "--out", tmp_path / "o", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr + proc.stdout
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("SUMO could not insert the cars of scenario s1:") and "'R1'" in line
    assert not (tmp_path / "o").exists() and proc.stdout == ""


def test_a_network_that_fails_to_build_is_one_line(tmp_path):
    from cbfgen.engines.sumo_inputs import build_network

    (tmp_path / "road.nod.xml").write_text('<nodes><node id="start" x="0" y="0"/></nodes>')
    (tmp_path / "road.edg.xml").write_text('<edges><edge id="road" from="start" to="nowhere"/></edges>')
    with pytest.raises(SumoError) as caught:
        build_network(tmp_path, "broken")
    message = str(caught.value)
    assert message.startswith("netconvert could not build the road of scenario broken:")
    assert "\n" not in message and "nowhere" in message
    assert not (tmp_path / "road.net.xml").exists()


def test_missing_sumo_says_how_to_install_it(monkeypatch):
    for module in ("libsumo", "traci"):
        monkeypatch.setitem(sys.modules, module, None)  # as if not installed
    with pytest.raises(SumoError, match=r"pip install 'eclipse-sumo==1\.28\.0' 'libsumo==1\.28\.0'"):
        SumoEngine("s1", dt=0.01, horizon_s=1.0)


def test_lane_change_sumo_needs_the_sumo_engine(tmp_path):
    proc = run_cli("simulate", REPO / "objectives" / "s1.py", "--lane-change", "sumo", "--out", tmp_path / "o",
                   cwd=tmp_path)
    assert proc.returncode == 2 and "--engine sumo" in proc.stderr and not (tmp_path / "o").exists()


def test_engine_comparison_finds_the_same_m1_and_names_the_braking_clamp():
    from cbfgen.studies.engines import compare_engines, sumo_report

    (row,) = compare_engines(REPO / "objectives", names=("m1",))
    runs = row["runs"]
    assert row["same_outcome"]  # same merge, same time, no collision
    # the design's IDM brakes the merged-behind human far beyond what SUMO allows (9 m/s²)
    assert runs["builtin"]["hardest_human_braking"] > 15.0
    assert runs["sumo_rule"]["hardest_human_braking"] == pytest.approx(9.0, abs=1e-6)
    assert any("clamps braking" in note for note in row["differences"])
    # with SUMO's own lane-change model H2 does not merge into the 10 m slot
    assert not runs["sumo_lc"]["objective_met"] and runs["sumo_lc"]["lane_changes"] == []
    assert any("LC2013" in note for note in row["differences"])
    mismatch = [{"scenario": "m1", "seeds": 1, **{k: {"success": 1, "met": 1, "collisions": 0, "met_at_median_s": 4.2,
                                                      "failed_seeds": []}
                                                  for k in ("sumo", "sumo_full", "sumo_lc", "builtin_params",
                                                            "builtin_full")}}]
    text = sumo_report([row], mismatch, "1.28.0", "libsumo")
    assert "| m1 | SUMO, rule | 4.27 | H2 2→1 at 4.27 s | 0 |" in text


def test_mismatch_study_perturbs_the_drivers_not_the_controller():
    from cbfgen.studies.engines import mismatch_study

    (row,) = mismatch_study(REPO / "objectives", seeds=2, names=("s1",))
    for variant in ("sumo", "sumo_full", "sumo_lc", "builtin_params", "builtin_full"):
        assert row[variant]["success"] == 2 and row[variant]["collisions"] == 0
    # same parameter draws, same IDM: SUMO and the built-in engine meet S1 at the same time
    assert row["sumo"]["met_at_median_s"] == pytest.approx(row["builtin_params"]["met_at_median_s"], abs=0.011)
    assert row["sumo"]["met_at_median_s"] != pytest.approx(4.59, abs=0.011)  # but not the nominal run's
    assert row["sumo_full"]["met_at_median_s"] == pytest.approx(row["builtin_full"]["met_at_median_s"], abs=0.011)


def test_sumo_humans_get_the_same_acceleration_noise_as_on_the_built_in_engine(cache_dir):
    """--noise in SUMO: SUMO's IDM plus the run's N(0, 0.2) draw of each step. The measured
    acceleration minus the model's f at the step's start is exactly the draw, on both engines."""
    from cbfgen.sim import NoiseConfig

    noise = NoiseConfig(s0=0.0, v0=0.0, a_max=0.0, b_max=0.0, T=0.0, accel=0.2)  # acceleration noise only
    runs = {engine: simulate(scenario("s1"), RunOptions(engine=engine, noise=noise, seed=4, horizon_s=10.0),
                             cache_dir=cache_dir) for engine in ("builtin", "sumo")}
    h = runs["sumo"].names.index("H1")
    draws = {engine: r.a[1:, h] - r.f[:-1, h] for engine, r in runs.items()}
    np.testing.assert_allclose(draws["sumo"], draws["builtin"], rtol=0, atol=1e-9)
    assert 0.18 < draws["sumo"].std() < 0.22 and abs(draws["sumo"].mean()) < 0.02
    assert runs["sumo"].summary["objective_met"]


def test_sumo_idm_is_the_standard_form(tmp_path, cache_dir):
    """Behind a robot 10 m/s faster (z = v T + v Δv / (2√(ab)) < 0 throughout), SUMO's IDM human
    accelerates as IDM's standard form does (s* = s0 + max(0, z)), not as the paper's form, and
    the built-in engine with IDM(form="standard") gives the same trajectory."""
    path = s1_variant(tmp_path, 'p=0.0, v=15.0)', 'p=0.0, v=25.0)')  # R1
    path.write_text(path.read_text().replace("model=IDM.normal())", 'model=IDM.normal(form="standard"))'))
    (variant,) = load_objective_file(str(path)).scenarios
    options = dict(horizon_s=3.0, influence=False)
    result = simulate(variant, RunOptions(engine="sumo", **options), cache_dir=cache_dir)
    builtin = simulate(variant, RunOptions(**options), cache_dir=cache_dir)
    r, h = result.names.index("R1"), result.names.index("H1")
    idm = IDM.normal(form="standard")
    gap = result.p[:-1, r] - result.p[:-1, h] - result.ell
    v, v_lead = result.v[:-1, h], result.v[:-1, r]
    z = v * idm.T + v * (v - v_lead) / (2.0 * np.sqrt(idm.a_max * idm.b_max))
    assert (z < -5.0).all()
    forms = {form: idm_acceleration(v, idm.v0, idm.T, idm.s0, idm.a_max, idm.b_max, idm.delta, gap, v_lead,
                                    form=form) for form in ("standard", "paper")}
    np.testing.assert_allclose(result.a[1:, h], forms["standard"], rtol=0, atol=1e-9)
    assert (forms["standard"] - forms["paper"])[:50].min() > 0.5  # the paper form brakes 1.4 m/s² harder
    np.testing.assert_allclose(builtin.p, result.p, rtol=0, atol=1e-9)
