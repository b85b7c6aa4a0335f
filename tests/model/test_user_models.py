"""Humans that do not drive by IDM: the simulator moves them by the code cbfgen generates for
their model (``<name>_human_accel``), on the built-in engine and in SUMO; bad models are one
line naming the car, the step and the model."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen import Scenario, UserModel
from cbfgen.authoring.loader import load_objective_file
from cbfgen.sim import NoiseConfig, RunOptions, simulate

from support.paths import REPO

TANH1 = np.tanh(1.0)


def ovm_formula(result, h: int, lead: int, k: float = 0.6, v_max: float = 33.0, s_c: float = 20.0) -> np.ndarray:
    """examples/ovm_follower.py's model, written out here, on the logged states of every step."""
    s = result.p[:-1, lead] - result.p[:-1, h] - 5.0
    return k * (v_max * (np.tanh(s / s_c - 1.0) + TANH1) / (1.0 + TANH1) - result.v[:-1, h])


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
    rng = np.random.default_rng(4)
    rng.standard_normal(5)  # the IDM draws, then the example's noise= (k, v_max)
    k, v_max = max(0.6 + 0.05 * rng.standard_normal(), 0.3), 33.0 + 2.0 * rng.standard_normal()
    np.testing.assert_allclose(result.f[:-1, h], ovm_formula(result, h, r, k=k, v_max=v_max), rtol=0, atol=1e-9)
    assert np.std(result.a[1:, h] - result.f[:-1, h]) == pytest.approx(0.2, rel=0.1)


def noisy_ovm(noise: dict | None, horizon: float = 30.0) -> Scenario:
    """examples/ovm_follower.py's scenario, its driver's model declared with ``noise``."""
    import sympy

    sc = Scenario("ovm_noisy", lanes=1, dt=0.01)
    R1 = sc.robot("R1", lane=1, p=0.0, v=15.0)

    def optimal_velocity(me, P):
        s = me.leader.p - me.p - sc.ell
        return P.k * (P.v_max * (sympy.tanh(s / P.s_c - 1) + sympy.tanh(1)) / (1 + sympy.tanh(1)) - me.v)

    extra = {} if noise is None else {"noise": noise}
    H1 = sc.human("H1", lane=1, p=-25.8, v=15.0, model=UserModel(
        optimal_velocity, params={"k": 0.6, "v_max": 33.0, "s_c": 20.0}, name="ovm", **extra))
    sc.require("follow_gap", R1.p - H1.p - sc.ell - 30.0, poles=[1.0, 2.0, 3.0])
    sc.simulate(horizon=horizon)
    return sc


# declared out of the parameters' order: the draws follow the model's (k, then v_max), not this dict's
NOISY = {"v_max": (2.0, 31.0), "k": 0.05}


def expected_draws(seed: int, steps: int) -> tuple[float, float, np.ndarray]:
    """The true k and v_max of H1 and its acceleration noise, drawn here from the seed as docs/design.md §7
    and cbfgen/sim/noise.py say: the five IDM draws of each human (s0, v0, a_max, b_max, T; H1 has
    no IDM, but the draws are made), then the user model's k and v_max, then N(0, 0.2) per step."""
    rng = np.random.default_rng(seed)
    rng.standard_normal(5)
    k = 0.6 + 0.05 * rng.standard_normal()
    v_max = max(33.0 + 2.0 * rng.standard_normal(), 31.0)
    return k, v_max, 0.2 * rng.standard_normal(steps)


def test_with_noise_a_user_model_runs_with_its_drawn_true_parameters(cache_dir):
    for seed in (2, 3):  # seed 3 draws v_max below its floor of 31 (28.96)
        result = simulate(noisy_ovm(NOISY), RunOptions(noise=NoiseConfig(), seed=seed), cache_dir=cache_dir,
                          progress=False)
        h, r = result.names.index("H1"), result.names.index("R1")
        k, v_max, eps = expected_draws(seed, result.summary["steps"])
        assert abs(k - 0.6) > 1e-3
        np.testing.assert_allclose(result.f[:-1, h], ovm_formula(result, h, r, k=k, v_max=v_max), rtol=0, atol=1e-9)
        assert np.abs(result.f[:-1, h] - ovm_formula(result, h, r)).max() > 1e-3  # not the defaults
        np.testing.assert_allclose(result.a[1:, h] - result.f[:-1, h], eps, rtol=0, atol=1e-9)
        assert (v_max == 31.0) is (seed == 3)
        assert result.summary["human_parameters"] == {"H1": {"k": k, "v_max": v_max, "s_c": 20.0}}  # recorded


def test_a_batch_with_a_noisy_user_model_equals_the_single_runs(cache_dir):
    from cbfgen.sim.run import simulate_batch

    sc, seeds = noisy_ovm(NOISY, horizon=8.0), [4, 5, 6]
    seen = []
    batch = simulate_batch(sc, RunOptions(noise=NoiseConfig()), seeds, cache_dir=cache_dir,
                           observer=lambda run: seen.append(run))
    (run,) = seen
    names = [p.name for p in run.objective.params]
    for b, seed in enumerate(seeds):  # the humans' models run with the draws, the controllers with θ's defaults
        k, v_max, _ = expected_draws(seed, 0)
        assert run.models[b].theta[names.index("k_H1")] == k and run.models[b].theta[names.index("v_max_H1")] == v_max
        assert run.controllers[b].theta[names.index("k_H1")] == 0.6
        assert run.controllers[b].theta[names.index("v_max_H1")] == 33.0
    for seed, got in zip(seeds, batch):
        alone = simulate(sc, RunOptions(noise=NoiseConfig(), seed=seed), cache_dir=cache_dir, progress=False)
        for what in ("p", "v", "a", "f", "lane", "psi", "u"):
            np.testing.assert_array_equal(getattr(got, what), getattr(alone, what), err_msg=what)
    assert not np.array_equal(batch[0].f, batch[1].f)


def test_a_gym_trial_that_carries_on_keeps_its_drawn_user_model_parameters(cache_dir):
    """cbfgen.gym's Trials: restarting trial 1 draws its parameters anew from its new generator;
    trial 0 drives on with the ones it drew."""
    from cbfgen.gym.trials import Trials

    trials = Trials(noisy_ovm(NOISY, 5.0), B=2, noise=NoiseConfig(), cache_dir=cache_dir)
    trials.start(np.array([True, True]), [np.random.default_rng(2), np.random.default_rng(3)], [None, None])
    for _ in range(10):
        trials.step(np.zeros((2, 1)))
    trials.start(np.array([False, True]), [None, np.random.default_rng(5)], [None, None])
    k = [p.name for p in trials.objective.params].index("k_H1")
    assert [m.theta[k] for m in trials.run.models] == [expected_draws(2, 0)[0], expected_draws(5, 0)[0]]
    assert [c.theta[k] for c in trials.run.controllers] == [0.6, 0.6]


def test_without_noise_declared_or_asked_for_nothing_changes(cache_dir):
    """Declared noise without ``--noise`` draws nothing (the run is the noise-free one of the
    defaults); ``--noise`` on a model that declares none draws only what it drew before."""
    plain = simulate(noisy_ovm(None, 8.0), RunOptions(), cache_dir=cache_dir, progress=False)
    declared = simulate(noisy_ovm(NOISY, 8.0), RunOptions(), cache_dir=cache_dir, progress=False)
    for what in ("p", "v", "a", "f", "psi", "u"):
        np.testing.assert_array_equal(getattr(declared, what), getattr(plain, what), err_msg=what)
    result = simulate(noisy_ovm(None, 8.0), RunOptions(noise=NoiseConfig(), seed=4), cache_dir=cache_dir,
                      progress=False)
    h, r = result.names.index("H1"), result.names.index("R1")
    np.testing.assert_allclose(result.f[:-1, h], ovm_formula(result, h, r), rtol=0, atol=1e-9)
    rng = np.random.default_rng(4)
    rng.standard_normal(5)  # the IDM draws, and then at once the acceleration noise
    np.testing.assert_allclose(result.a[1:, h] - result.f[:-1, h], 0.2 * rng.standard_normal(800), rtol=0,
                               atol=1e-9)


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
