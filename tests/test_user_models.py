"""Humans that do not drive by IDM: the simulator moves them by the code cbfgen generates for
their model (``<name>_human_accel``), on the built-in engine and in SUMO; bad models are one
line naming the car, the step and the model."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen import Scenario, UserModel
from cbfgen.loader import load_objective_file
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from conftest import REPO

TANH1 = np.tanh(1.0)


def ovm_formula(result, h: int, lead: int) -> np.ndarray:
    """examples/ovm_follower.py's model, written out here, on the logged states of every step."""
    s = result.p[:-1, lead] - result.p[:-1, h] - 5.0
    return 0.6 * (33.0 * (np.tanh(s / 20.0 - 1.0) + TANH1) / (1.0 + TANH1) - result.v[:-1, h])


def ovm():
    (sc,) = load_objective_file(str(REPO / "examples" / "ovm_follower.py")).scenarios
    return sc


def test_an_ovm_driver_moves_by_its_model_and_the_robot_meets_the_objective(cache_dir):
    result = simulate(ovm(), RunOptions(), cache_dir=cache_dir, progress=False)
    h, r = result.names.index("H1"), result.names.index("R1")
    np.testing.assert_allclose(result.a[1:, h], ovm_formula(result, h, r), rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.f[:-1, h], result.a[1:, h], rtol=0, atol=0)  # no noise: a = f
    s = result.summary
    assert s["objective_met"] and s["collisions"] == 0
    alone = simulate(ovm(), RunOptions(influence=False), cache_dir=cache_dir, progress=False).summary
    assert not alone["objective_met"]  # influence is what opens the gap


def test_with_noise_the_model_gives_the_intended_and_the_noise_is_added(cache_dir):
    result = simulate(ovm(), RunOptions(noise=NoiseConfig(), seed=4), cache_dir=cache_dir, progress=False)
    h, r = result.names.index("H1"), result.names.index("R1")
    np.testing.assert_allclose(result.f[:-1, h], ovm_formula(result, h, r), rtol=0, atol=1e-9)
    assert np.std(result.a[1:, h] - result.f[:-1, h]) == pytest.approx(0.2, rel=0.1)


def test_a_model_of_several_cars_is_re_resolved_when_the_leaders_change(cache_dir):
    """examples/custom_model.py's driver follows its leader and watches R2; it changes to R2's
    lane during the run, and from then on its leader is R2."""
    (sc,) = load_objective_file(str(REPO / "examples" / "custom_model.py")).scenarios
    sc.simulate(horizon=15.0)
    result = simulate(sc, RunOptions(), cache_dir=cache_dir, progress=False)
    h, r1, r2 = (result.names.index(n) for n in ("H1", "R1", "R2"))
    assert [e["car"] for e in result.summary["lane_changes"]] == ["H1"]
    lane = result.lane[:-1, h]
    lead = np.where(lane == 1, r1, r2)
    rows = np.arange(lane.size)
    f = (0.6 * (result.v[rows, lead] - result.v[:-1, h]) + 0.05 * (result.p[rows, lead] - result.p[:-1, h] - 20.0)
         - 0.02 * (result.v[:-1, r2] - result.v[:-1, h]))
    np.testing.assert_allclose(result.a[1:, h], f, rtol=0, atol=1e-9)


def _bad(model, targets=None, lanes=1):
    sc = Scenario("bad_model", lanes=lanes, dt=0.01)
    R1 = sc.robot("R1", lane=1, p=0.0, v=20.0)
    H1 = sc.human("H1", lane=1, p=-30.0, v=20.0, model=UserModel(model, params={"k": 0.5}, name="fragile"))
    sc.require("gap", R1.p - H1.p - 40.0, poles=[1.0, 2.0, 3.0])
    sc.simulate(horizon=10.0, targets=targets or {}, incentive=not targets)
    return sc


def test_a_model_that_turns_non_finite_is_one_line_naming_car_step_and_model(cache_dir):
    import sympy

    from cbfgen.sim.humans import HumanModelError

    # sqrt of (centre distance − 24 m): real while the human, speeding up, is more than 24 m back
    sc = _bad(lambda me, P: P.k * sympy.sqrt(me.leader.p - me.p - 24.0) + 0.5)
    with pytest.raises(HumanModelError, match=r"^step \d+ \(t = [\d.]+ s\): human H1's fragile model cannot be "
                                              r"evaluated: the model gives a NaN or infinite acceleration$"):
        simulate(sc, RunOptions(influence=False), cache_dir=cache_dir, progress=False)


def test_a_model_that_cannot_be_resolved_for_the_new_topology_is_one_line(cache_dir):
    from cbfgen.sim.humans import HumanModelError

    # The model needs a leader; H1 is sent to the empty lane 2, where it has none.
    sc = _bad(lambda me, P: P.k * (me.leader.v - me.v), targets={"H1": 2}, lanes=2)
    with pytest.raises(HumanModelError, match=r"^step 1 \(t = 0\.01 s\): human H1's fragile model cannot be "
                                              r"evaluated for the topology the run reached: .*the model of H1 failed"):
        simulate(sc, RunOptions(influence=False), cache_dir=cache_dir, progress=False)


def test_of_two_modelled_humans_the_line_names_the_one_whose_model_failed(cache_dir):
    from cbfgen.sim.humans import HumanModelError

    # H1's model needs no leader; H2's does, and H2 is sent to the empty lane 2.
    sc = Scenario("two_models", lanes=2, dt=0.01)
    R1 = sc.robot("R1", lane=1, p=0.0, v=20.0)
    H1 = sc.human("H1", lane=1, p=-30.0, v=20.0, model=UserModel(lambda me, P: P.k * (20.0 - me.v),
                                                                  params={"k": 0.5}, name="cruise"))
    sc.human("H2", lane=1, p=-60.0, v=20.0, model=UserModel(lambda me, P: P.k * (me.leader.v - me.v),
                                                             params={"k": 0.5}, name="fragile"))
    sc.require("gap", R1.p - H1.p - 40.0, poles=[1.0, 2.0, 3.0])
    sc.simulate(horizon=10.0, targets={"H2": 2}, incentive=False)
    with pytest.raises(HumanModelError, match=r"^step 1 \(t = 0\.01 s\): human H2's fragile model cannot be "
                                              r"evaluated for the topology the run reached: .*the model of H2 failed"):
        simulate(sc, RunOptions(influence=False), cache_dir=cache_dir, progress=False)


def test_the_cli_prints_that_line_and_no_traceback(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "fragile.py"
    path.write_text("from cbfgen import Scenario, UserModel\n"
                    "sc = Scenario('fragile', lanes=2)\n"
                    "R1 = sc.robot('R1', lane=1, p=0.0, v=20.0)\n"
                    "H1 = sc.human('H1', lane=1, p=-30.0, v=20.0, model=UserModel(lambda me, P: P.k * (me.leader.v "
                    "- me.v), params={'k': 0.5}))\n"
                    "sc.require('gap', R1.p - H1.p - 40.0, poles=[1.0, 2.0, 3.0])\n"
                    "sc.simulate(horizon=5.0, targets={'H1': 2}, incentive=False)\n")
    done = subprocess.run([sys.executable, "-m", "cbfgen.cli", "simulate", str(path), "--no-influence", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "human H1" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()


def test_in_sumo_the_ovm_driver_gets_its_models_acceleration(cache_dir):
    pytest.importorskip("libsumo")
    result = simulate(ovm(), RunOptions(engine="sumo"), cache_dir=cache_dir, progress=False)
    h, r = result.names.index("H1"), result.names.index("R1")
    np.testing.assert_allclose(result.a[1:, h], ovm_formula(result, h, r), rtol=0, atol=1e-9)
    assert result.summary["objective_met"]
