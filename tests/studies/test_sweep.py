"""Issue 12's sweep: its statistics recompute from sweep_trials.csv, the estimators are
deterministic and agree with independent implementations, the noise floor matches a closed-form
IDM, and bad input is a one-line error before any run."""
from __future__ import annotations

import csv
import io
import math
from collections import defaultdict

import numpy as np
import pytest
from scipy import stats

from cbfgen.studies.aggressive import AggressiveConfig, noise_floor, run_study, sweep
from cbfgen.studies.aggressive.designs import NoiseDesign
from cbfgen.studies.aggressive.estimators import EstimatorSpec, ExponentialFilter, KalmanFilter

from support.cli_process import run_cbfgen
from support.idm_closed_form import IDMParams, idm
from support.paths import REPO

pytestmark = pytest.mark.xdist_group("small_sweep")  # its module-scoped fixture runs once, on one worker

#: A design whose feature is missing: the sweep records its cells as skipped, with the reason.
UNAVAILABLE = NoiseDesign("needs_magic", "", needs="a feature this branch lacks")


def _csv(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


@pytest.fixture(scope="module")
def small_sweep():
    cells = [sweep.Cell("sigma_a", 0.2, 1.0, "nominal"), sweep.Cell("sigma_a", 0.05, 1.0, "oracle"),
             sweep.Cell("design", 0.2, 1.0, "nominal", "est_kalman"),
             sweep.Cell("design", 0.2, 1.0, "nominal", UNAVAILABLE)]
    return sweep.run_sweep(cells, trials=4, seed=1001, jobs=1, horizon_s=6.0)


def test_sweep_statistics_recompute_from_the_trials_csv(small_sweep):
    cells = {r["cell"]: r for r in _csv(sweep.sweep_csv(small_sweep))}
    trials = defaultdict(list)
    for row in _csv(sweep.sweep_trials_csv(small_sweep)):
        trials[row["cell"]].append(row)
    assert set(trials) == {k for k, r in cells.items() if r["status"] == "ok"} and len(trials) == 3
    skipped = [r for r in cells.values() if r["status"] != "ok"]
    assert len(skipped) == 1 and "a feature this branch lacks" in skipped[0]["status"]  # recorded, with its reason
    for key, rows in trials.items():
        cell = cells[key]
        assert len(rows) == 4 and sorted(int(r["trial"]) for r in rows) == [0, 1, 2, 3]
        for what, a, b in (("intended", "jerk_intended_influence", "jerk_intended_control"),
                           ("applied", "jerk_influence", "jerk_control")):
            x, y = (np.array([float(r[c]) for r in rows]) for c in (a, b))
            d = x - y  # by hand: the paired t statistic, its CI and d_z
            n, mean, sd = d.size, d.mean(), d.std(ddof=1)
            t = mean / (sd / math.sqrt(n))
            half = stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)
            p = 2 * stats.t.sf(abs(t), n - 1)
            for name, value in (("influence", x.mean()), ("control", y.mean()), ("diff", mean), ("t", t), ("p", p),
                                ("ci_low", mean - half), ("ci_high", mean + half), ("dz", mean / sd), ("n", n)):
                assert float(cell[f"{what}_{name}"]) == pytest.approx(value, rel=1e-9, abs=1e-12), (key, what, name)
        for name in ("collisions_influence", "collisions_control", "relaxed_steps", "redrawn"):
            assert int(cell[name]) == sum(int(r[name]) for r in rows)
        for name in ("floor_intended_influence", "floor_intended_control", "gap_influence", "speed_control"):
            assert float(cell[name]) == pytest.approx(np.mean([float(r[name]) for r in rows]), rel=1e-12)


def test_the_rows_rebuild_from_the_csv_files(small_sweep):
    rebuilt = sweep.rows_from_csv(sweep.sweep_csv(small_sweep), sweep.sweep_trials_csv(small_sweep))
    assert sweep.sweep_csv(rebuilt) == sweep.sweep_csv(small_sweep)  # every statistic, to the last bit
    assert sweep.sweep_trials_csv(rebuilt) == sweep.sweep_trials_csv(small_sweep)
    meta = {"trials": 4, "seed": 1001, "jobs": 1, "wall_s": 0.0}
    assert sweep.sweep_markdown(rebuilt, meta) == sweep.sweep_markdown(small_sweep, meta)


def test_the_sweep_writes_findings_and_a_figure(small_sweep):
    meta = {"trials": 4, "seed": 1001, "jobs": 1, "wall_s": 0.0}
    text = sweep.sweep_markdown(small_sweep, meta)
    assert "sigma_a" in text and "skipped: design 'needs_magic' needs a feature" in text
    assert sweep.sweep_figure(small_sweep)[:8] == b"\x89PNG\r\n\x1a\n"
    # two σ_a on different models: one curve each, no crossing to report on a single point
    assert len(sweep.findings(small_sweep)) == 4


def test_crossing_interpolates_between_the_grid_points():
    curve = [(0.0, {"diff": -0.02}), (0.05, {"diff": -0.01}), (0.1, {"diff": 0.01}), (0.2, {"diff": 0.03})]
    assert sweep.crossing(curve) == pytest.approx(0.075)
    assert sweep.crossing(curve[:2]) is None


def test_exponential_filter_is_the_recursive_filter():
    from scipy.signal import lfilter

    z = np.random.default_rng(5).normal(size=(40, 3))
    ema = ExponentialFilter(0.3)
    out = np.array([ema(row).copy() for row in z])
    # â_k = 0.3 z_k + 0.7 â_{k−1}, started at â_0 = z_0
    expected = lfilter([0.3], [1.0, -0.7], z[1:], axis=0, zi=0.7 * z[:1])[0]
    np.testing.assert_allclose(out[1:], expected, rtol=1e-12)
    np.testing.assert_array_equal(out[0], z[0])


def test_kalman_filter_matches_a_textbook_loop():
    dt, q, r_v, sigma = 0.1, 0.8, 0.01, 0.2
    rng = np.random.default_rng(8)
    intended = 0.5 * np.sin(np.arange(80) * 0.05)  # a smooth intended acceleration
    eps = rng.normal(0, sigma, 80)
    v = 30 + np.r_[0.0, np.cumsum((intended + eps)[:-1]) * dt]  # v_{k+1} = v_k + (a_k + ε_k) Δt
    measured_a = np.r_[0.0, (intended + eps)[:-1]]
    kf = KalmanFilter(dt, q, r_v, sigma)
    ours = np.array([kf(v[k:k + 1], measured_a[k:k + 1])[0] for k in range(80)])
    # the textbook filter, matrices and numpy.linalg.inv
    F, H = np.array([[1, dt], [0, 1]]), np.array([[1.0, 0.0]])
    Q = q * q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) + np.diag([(sigma * dt) ** 2, 0.0])
    m, P, ref = np.array([v[0], measured_a[0]]), np.diag([r_v ** 2, sigma ** 2]), [measured_a[0]]
    for k in range(1, 80):
        m, P = F @ m, F @ P @ F.T + Q
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r_v ** 2)
        m, P = m + (K * (v[k] - H @ m)).ravel(), (np.eye(2) - K @ H) @ P
        ref.append(m[1])
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)
    # it does filter: closer to the intended acceleration than the measured one is
    late = slice(30, 80)
    assert np.std(ours[late] - intended[late]) < 0.8 * np.std(measured_a[late] - intended[late])


@pytest.mark.parametrize("design", ["est_model", "est_ema", "est_kalman"])
def test_estimator_designs_are_deterministic_for_a_seed(design):
    config = AggressiveConfig(trials=2, seed=1002, horizon_s=5.0, noise_design=design)
    (one, _), (two, _) = run_study(config), run_study(config)
    measured, _ = run_study(AggressiveConfig(trials=2, seed=1002, horizon_s=5.0))
    for a, b, c in zip(one, two, measured):
        np.testing.assert_array_equal(a.series["influence"]["a"], b.series["influence"]["a"])
        assert a.jerk_intended_influence == b.jerk_intended_influence
        # the estimate reaches the controller (the influenced run changes) but not the control run
        assert not np.array_equal(a.series["influence"]["v"], c.series["influence"]["v"])
        np.testing.assert_array_equal(a.series["control"]["v"], c.series["control"]["v"])


def test_model_estimator_gives_the_controller_the_nominal_idm():
    from cbfgen.authoring.dsl import IDM
    from cbfgen.sim import NoiseConfig, RunOptions
    from cbfgen.sim.run import simulate_batch
    from cbfgen.studies.aggressive.designs import aggressive_scenario
    from cbfgen.studies.aggressive.estimators import ControllerView

    seen = []

    def observer(run):  # the view's hook, then a look at what the controllers got
        hook = ControllerView("H1", EstimatorSpec("model"))(run)

        def look(k):
            hook(k)
            seen.append(run.X[0].copy())

        return look

    scenario = aggressive_scenario().variant(dt=0.1)
    simulate_batch(scenario, RunOptions(noise=NoiseConfig(background=True), horizon_s=2.0, qp="c"), [3],
                   observer=observer)
    nominal = IDM.aggressive()
    P = IDMParams(nominal.v0, nominal.T, nominal.s0, nominal.a_max, nominal.b_max)
    for x in seen:  # x = p, v, a of B1, R1, H1
        f = idm(x[6], x[7], x[3], x[4], P)[0]
        assert x[8] == pytest.approx(f, rel=1e-9, abs=1e-12)
    assert len(seen) == 20


def test_noise_floor_against_the_closed_form_idm():
    rng = np.random.default_rng(2)
    P = IDMParams(38.0, 1.1, 1.2, 2.1, 2.9)
    params = {"v0": P.v0, "T": P.T, "s0": P.s0, "a_max": P.a, "b_max": P.b, "delta": 4.0}
    steps, dt = 50, 0.1
    v = 28 + rng.uniform(-1, 1, steps + 1)
    p = -20 + rng.uniform(-2, 2, steps + 1)
    p_lead, v_lead = np.zeros(steps + 1), 29 + rng.uniform(-1, 1, steps + 1)
    f = idm(p, v, p_lead, v_lead, P)[0]
    eps = rng.normal(0, 0.2, steps)
    a = np.r_[0.0, f[:-1] + eps]
    intended, applied = noise_floor(p, v, a, f, p_lead, v_lead, params, dt)
    clean = idm(p[1:] - 0.5 * eps * dt * dt, v[1:] - eps * dt, p_lead[1:], v_lead[1:], P)[0]
    n = (f[1:] - clean)[:-1]
    assert intended == pytest.approx(np.mean(np.abs(n)) / dt, rel=1e-12)
    assert applied == pytest.approx(np.mean(np.abs(n + eps[1:] - eps[:-1])) / dt, rel=1e-12)
    assert noise_floor(p, v, np.r_[0.0, f[:-1]], f, p_lead, v_lead, params, dt) == pytest.approx((0, 0), abs=1e-12)


def _cbfgen(*args, cwd):
    return run_cbfgen(args, cwd=cwd, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


@pytest.mark.parametrize("args, words", [
    (["--noise-designs", "est_magic"], "unknown design 'est_magic'"),
    (["--sigmas", ""], "empty list"),
    (["--sigmas", "0.1,-0.2"], "≥ 0"),
    (["--scales", "-1"], "≥ 0"),
    (["--models", "psychic"], "unknown controller model"),
    (["--sigmas", "0.1,abc"], "not a comma-separated list"),
    (["--protocol", "paper"], "fixes its own settings"),
])
def test_bad_sweep_input_is_one_line_before_any_run(tmp_path, args, words):
    out = tmp_path / "out"
    run = _cbfgen("reproduce", "sweep", "--trials", "2", "--out", str(out), *args, cwd=tmp_path)
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in run.stderr, run.stderr
    assert not out.exists()  # nothing run, nothing written


def test_empty_cell_list_and_negative_sigma_in_the_api():
    with pytest.raises(ValueError, match="no cells"):
        sweep.check_cells([])
    with pytest.raises(ValueError, match="≥ 0"):
        sweep.run_sweep([sweep.Cell("sigma_a", -0.1, 1.0, "nominal")], trials=2, seed=1000)
    with pytest.raises(ValueError, match="unknown design"):
        sweep.check_cells([sweep.Cell("design", 0.1, 1.0, "nominal", "nope")])


def test_a_shared_control_gives_the_same_pairs_as_each_cell_alone():
    from dataclasses import asdict

    from cbfgen.studies.aggressive import run_trials, run_trials_shared

    base = AggressiveConfig(trials=2, seed=1003, horizon_s=4.0)
    configs = (base, AggressiveConfig(trials=2, seed=1003, horizon_s=4.0, model="oracle"),
               AggressiveConfig(trials=2, seed=1003, horizon_s=4.0, noise_design="robust_margin"),
               AggressiveConfig(trials=2, seed=1003, horizon_s=4.0, noise_design="est_ema"))
    shared = run_trials_shared((configs, [0, 1]))
    for config, together in zip(configs, shared):
        for a, b in zip(together, run_trials((config, [0, 1]))):
            one, two = asdict(a), asdict(b)
            series_a, series_b = one.pop("series"), two.pop("series")
            assert one == pytest.approx(two, rel=0, abs=0, nan_ok=True)
            for condition in series_a:
                for key in series_a[condition]:
                    np.testing.assert_array_equal(series_a[condition][key], series_b[condition][key])
    with pytest.raises(ValueError, match="share a control|sharing a control"):
        run_trials_shared(((base, AggressiveConfig(trials=2, seed=1003, horizon_s=4.0, accel_sd=0.1)), [0]))


def test_the_jerk_cost_design_is_the_paper_objective_with_one_cost_term():
    import dataclasses

    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.codegen import generator_salt
    from cbfgen.studies.aggressive.designs import DESIGNS, Design, aggressive_scenario, noise_design

    salt = generator_salt()
    (paper,) = load_objective_file(str(REPO / "objectives" / "aggressive.py")).objectives
    (jerk,) = load_objective_file(str(REPO / "tests" / "data" / "aggressive_jerk.py")).objectives
    # w = 0: no cost term, the paper's objective to the digest
    assert aggressive_scenario(Design("w0", "", jerk_weight=0.0)).build().digest(salt) == paper.digest(salt)
    # w > 0: the file's one extra line, sc.minimize(H1.jerk, weight=4.0, name="jerk_H1"), and nothing else
    built = aggressive_scenario(Design("w4", "", jerk_weight=4.0)).build()
    assert built.digest(salt) == dataclasses.replace(jerk, name=paper.name).digest(salt)
    design = noise_design("jerk_cost")
    assert design.needs is None and design.jerk_weight > 0
    for sigma in (0.1, 0.2):  # the weight does not depend on σ_a; without the term it is the paper's
        objective = aggressive_scenario(design.objective_design(sigma)).build()
        assert [(k.name, k.weight) for k in objective.costs] == [("jerk_H1", design.jerk_weight)]
        assert objective.costs[0].term.psi == jerk.costs[0].term.psi  # H1.jerk
        assert dataclasses.replace(objective, costs=()).digest(salt) == paper.digest(salt)
    assert aggressive_scenario(DESIGNS[0]).build().digest(salt) == paper.digest(salt)
