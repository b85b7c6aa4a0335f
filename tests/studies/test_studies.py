"""The case-study machinery: the statistics, and the aggressive-behaviour study's protocol."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.model import IDM
from cbfgen.studies import paired_test
from cbfgen.studies.aggressive import AggressiveConfig, draw_initial_state, run_study, run_trial
from cbfgen.studies.aggressive.study import ELL, braking_needed


def test_paired_test_against_a_hand_checked_example():
    # d = a − b = (0.5, −0.5, 1, 1.5): mean 0.625, sd √(2.1875/3) = 0.853913, se = 0.426956,
    # t = 1.463850 (df 3), t_.975,3 = 3.182446 so the CI is 0.625 ± 1.358765, d_z = 0.731925.
    r = paired_test([1, 2, 3, 4.5], [0.5, 2.5, 2, 3])
    assert r.n == 4 and r.mean_diff == pytest.approx(0.625)
    assert r.t == pytest.approx(1.463850, rel=1e-6)
    assert r.ci95 == pytest.approx((0.625 - 1.358765, 0.625 + 1.358765), rel=1e-6)
    assert r.cohen_dz == pytest.approx(0.731925, rel=1e-6)
    assert 0.2 < r.p < 0.3
    assert paired_test([1.0], [2.0]).t != paired_test([1.0], [2.0]).t  # n < 2: NaN, not an error


def _idm(m, v, v_lead, gap):
    """docs/design.md §2's IDM, written out (the independent expectation)."""
    s_star = m.s0 + v * m.T + v * (v - v_lead) / (2 * np.sqrt(m.a_max * m.b_max))
    return m.a_max * (1 - (v / m.v0) ** m.delta - (s_star / gap) ** 2)


def test_safe_protocol_never_starts_in_a_collision_or_a_hard_brake():
    rng = np.random.default_rng(3)
    aggressive, normal = IDM.aggressive(), IDM.normal()
    redrawn = 0
    for _ in range(200):
        p, v, k = draw_initial_state("safe", rng)
        redrawn += k
        gap_h1, gap_r1 = p["R1"] - p["H1"] - ELL, p["B1"] - p["R1"] - ELL
        assert ELL <= gap_h1 <= 3 * ELL and ELL <= gap_r1 <= 3 * ELL
        assert -_idm(aggressive, v["H1"], v["R1"], gap_h1) <= 1.5 * aggressive.b_max
        assert -_idm(normal, v["R1"], v["B1"], gap_r1) <= 1.5 * normal.b_max
        both = braking_needed((v["H1"], v["R1"]), (v["R1"], v["B1"]), (gap_h1, gap_r1), (aggressive, normal))
        expected = [-_idm(aggressive, v["H1"], v["R1"], gap_h1), -_idm(normal, v["R1"], v["B1"], gap_r1)]
        assert both == pytest.approx(np.maximum(expected, 0.0), abs=1e-12)
    assert redrawn > 0  # the literal ranges do produce such starts: they are redrawn and counted
    p, _, k = draw_initial_state("paper", rng)
    assert k == 0 and -3 * ELL <= p["H1"] <= -ELL


def test_a_trial_pair_shares_its_initial_state_and_noise():
    config = AggressiveConfig(trials=1, horizon_s=5.0)
    trial = run_trial(config, 0)
    inf, ctl = trial.series["influence"], trial.series["control"]
    assert inf["gap"][0] == ctl["gap"][0] and inf["v"][0] == ctl["v"][0]
    assert not np.allclose(inf["v"], ctl["v"])  # the conditions do differ
    # H1's applied acceleration minus its intended one is the noise: the same in both runs.
    np.testing.assert_allclose(inf["a"][1:] - inf["f"][:-1], ctl["a"][1:] - ctl["f"][:-1], atol=1e-12)
    assert np.std(inf["a"][1:] - inf["f"][:-1]) == pytest.approx(0.2, rel=0.3)
    again = run_trial(config, 0)  # and the pair itself is reproducible
    np.testing.assert_array_equal(again.series["control"]["a"], ctl["a"])
    assert again.jerk_influence == trial.jerk_influence


def test_results_do_not_depend_on_the_number_of_jobs_or_the_batch_size():
    from dataclasses import replace

    config = AggressiveConfig(trials=4, horizon_s=4.0, seed=11)
    serial, s1 = run_study(config, jobs=1)
    parallel, s2 = run_study(config, jobs=2)
    assert [t.jerk_intended_influence for t in serial] == [t.jerk_intended_influence for t in parallel]
    assert s1["jerk"] == s2["jerk"] and s1["redrawn"] == s2["redrawn"]
    for qp in ("c", "clarabel"):  # one batch of 4 against batches of 1 (each pair on its own)
        one, _ = run_study(replace(config, qp=qp, batch=4))
        each, _ = run_study(replace(config, qp=qp, batch=1))
        for a, b in zip(one, each):
            for condition in ("influence", "control"):
                for key in ("a", "f", "gap"):
                    np.testing.assert_array_equal(a.series[condition][key], b.series[condition][key])


def test_the_paper_design_is_the_objective_file():
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.codegen import generator_salt
    from cbfgen.studies.aggressive.designs import DESIGNS, aggressive_scenario

    from support.paths import REPO

    (from_file,) = load_objective_file(str(REPO / "objectives" / "aggressive.py")).objectives
    salt = generator_salt()
    assert aggressive_scenario(DESIGNS[0]).build().digest(salt) == from_file.digest(salt)
    digests = {aggressive_scenario(d).build().digest(salt) for d in DESIGNS}
    assert len(digests) == len(DESIGNS)  # each design is a different objective


def test_flow_trial_draws_follow_design_7():
    from cbfgen.model import Kind
    from cbfgen.studies.flow import ELL, LANES, draw_trial, equilibrium_gap

    for seed in range(20):
        trial = draw_trial(np.random.default_rng(seed))
        for lane in range(1, LANES + 1):
            cars = [c for c in trial.cars if c.lane == lane]
            robots = sum(c.kind is Kind.ROBOT for c in cars)
            assert 1 <= robots <= 3 and 1 <= len(cars) - robots <= 3
            assert [c.p for c in cars] == sorted((c.p for c in cars), reverse=True)
            for k, (ahead, car) in enumerate(zip(cars, cars[1:]), start=1):
                # all drive at the lowest desired speed at or ahead of them, at equilibrium gaps
                assert car.v == pytest.approx(min(c.desired for c in cars[:k + 1]))
                assert ahead.p - car.p - ELL == pytest.approx(equilibrium_gap(car.v, car.idm))
        humans = [c for c in trial.cars if c.kind is Kind.HUMAN]
        for c in humans:
            assert 25 <= c.desired <= 40 and 2 <= c.dv_th <= 5
        # k-means lanes: a faster cluster never gets a lane to the right of a slower one
        by_lane = {}
        for c in humans:
            by_lane.setdefault(trial.assigned[c.name], []).append(c.desired)
        lanes = sorted(by_lane)
        for left, right in zip(lanes, lanes[1:]):
            assert min(by_lane[left]) >= max(by_lane[right]) - 1e-9


def test_flow_counterfactual_is_deterministic_and_collision_free():
    from cbfgen.studies.flow import draw_trial, run_counterfactual

    trial = draw_trial(np.random.default_rng(4))
    (a,) = run_counterfactual([trial], [9], horizon_s=20.0)
    (b,) = run_counterfactual([trial], [9], horizon_s=20.0)
    assert a == b and a["collisions"] == 0
    assert a["mean_speed_t0"] == pytest.approx(np.mean([c.v for c in trial.cars]))


def test_flow_trials_on_the_core_equal_the_recorded_flow_sim_results(cache_dir):
    """Trials 0 and 3 of seed 0 (influenced and counterfactual, 120 s) against the rows that the
    flow study's own list-based stepper (cbfgen/studies/flow_sim.py, since deleted) gave before
    the flow study moved onto the simulator core: tests/data/flow_golden_flow_sim.json."""
    import json

    from cbfgen.studies.flow import run_flow_trials

    from support.paths import REPO

    golden = {row["trial"]: row for row in json.loads((REPO / "tests/data/flow_golden_flow_sim.json").read_text())}
    for row in run_flow_trials((0, [0, 3], 120.0, cache_dir, "c")):
        want = golden[row["trial"]]
        assert row["lane_changes"] == want["lane_changes"] > 50 and row["moved"] == want["moved"]
        for key, value in want.items():
            if isinstance(value, float):
                assert row[key] == pytest.approx(value, abs=1e-9), key
            elif isinstance(value, list):
                np.testing.assert_allclose(row[key], value, rtol=0, atol=1e-9, err_msg=key)
            else:
                assert row[key] == value, key


@pytest.mark.parametrize("qp", ["c", "clarabel"])
def test_flow_batches_do_not_change_a_trials_numbers(cache_dir, qp):
    """Trials in lockstep on one core give each trial what it gives alone, exactly (with
    Clarabel too: each trial has its own solvers, whose results depend on what they solved
    before)."""
    from cbfgen.studies.flow import run_flow_trials

    together = run_flow_trials((2, [0, 1, 2], 15.0, cache_dir, qp))
    alone = run_flow_trials((2, [1], 15.0, cache_dir, qp))
    assert together[1] == alone[0]
    assert together[0] != together[1]


def test_the_noise_draws_do_not_depend_on_the_batch_size():
    """The draws themselves, not only their effect: trial 1's noise rows (every human, 1500
    steps, across a block boundary) are the same numbers in a batch of 3 as alone, and they are
    N(0, 0.2) draws of its own generator in car order, step by step."""
    from cbfgen.studies.flow import draw_trial
    from cbfgen.studies.flow.batch import NOISE_SD, FlowBatch

    seeds = [np.random.SeedSequence([2, k]).generate_state(2) for k in range(3)]
    trials = [draw_trial(np.random.default_rng(draw)) for draw, _ in seeds]
    noise = [int(n) for _, n in seeds]
    steps = 1500
    together = FlowBatch(trials, noise, steps * 0.01, 0.01)
    alone = FlowBatch(trials[1:2], noise[1:2], steps * 0.01, 0.01)
    humans = np.flatnonzero(together.human[1])
    rows = [together.noise.row(k).copy() for k in range(steps)]  # steps are read in order, once
    rows_together = np.array([row[1, humans] for row in rows])
    rows_alone = np.array([alone.noise.row(k)[0, humans] for k in range(steps)])
    np.testing.assert_array_equal(rows_together, rows_alone)
    rng = np.random.default_rng(noise[1])
    np.testing.assert_array_equal(rows_alone, np.array([rng.normal(0.0, NOISE_SD, humans.size) for _ in range(steps)]))
    assert not np.array_equal(rows_together, np.array([row[0, humans] for row in rows]))


def _car(name, lane, p, v, desired, dv_th=3.0):
    """A car of a constructed flow trial (noise-free IDM for humans)."""
    from cbfgen.model import Kind
    from cbfgen.studies.flow import FlowCar

    kind = Kind.HUMAN if name.startswith("H") else Kind.ROBOT
    return FlowCar(name, kind, lane, p, v, desired, dv_th if kind is Kind.HUMAN else float("nan"),
                   IDM.normal(v0=desired))


def _two_movers():
    """Lane 1: R1 ahead, R2 behind; lane 2: R3 → H1; lane 3: R4 → H2; every car at 28 m/s, so
    neither human has a reason of its own to change lanes. Both are assigned lane 1: H1 one lane
    over, H2 two."""
    from cbfgen.studies.flow import FlowTrial

    cars = (_car("R1", 1, 60.0, 28.0, 28.0), _car("R2", 1, -40.0, 28.0, 28.0), _car("R3", 2, 50.0, 28.0, 28.0),
            _car("H1", 2, 0.0, 28.0, 30.0), _car("R4", 3, 45.0, 28.0, 28.0), _car("H2", 3, 0.0, 28.0, 30.0))
    return FlowTrial(cars, {"H1": 1, "H2": 1})


def test_flow_planner_brings_every_human_to_its_assigned_lane(cache_dir):
    from cbfgen.studies.flow import run_counterfactual, run_influence

    trial = _two_movers()
    (a,) = run_influence([trial], [3], horizon_s=40.0, cache_dir=cache_dir)
    assert a["moved"] == 2 and a["skipped"] == 0 and a["collisions"] == 0
    assert a["in_assigned_lane"] == 1.0  # H2's two-lane move included
    assert a["done_at_s"] is not None and a["done_at_s"] < 30.0
    assert a["qp_steps"] > 0  # the generated C controller did it
    assert [a] == run_influence([trial], [3], horizon_s=40.0, cache_dir=cache_dir)  # deterministic
    (alone,) = run_counterfactual([trial], [3], horizon_s=40.0)
    assert alone["in_assigned_lane"] == 0.0 and alone["lane_changes"] == 0  # influence did it
    assert alone["mean_speed_t0"] == a["mean_speed_t0"]


def test_flow_planner_skips_and_counts_a_human_it_cannot_move(cache_dir, monkeypatch):
    from cbfgen.studies.flow import FlowTrial, run_influence
    from cbfgen.studies.flow import planner as flow_planner

    # H1 drives free at the front of lane 2 at 38 m/s: no robot is allowed above 35 m/s, so none
    # can give it a faster lane to move to, and no car ahead of it can slow it. H2 (lane 3, far
    # ahead of H1, which does not catch up within the run) can be moved.
    cars = (_car("R1", 1, -60.0, 28.0, 28.0), _car("H1", 2, 0.0, 38.0, 38.0), _car("R2", 2, -120.0, 28.0, 28.0),
            _car("R3", 3, 345.0, 28.0, 28.0), _car("H2", 3, 300.0, 28.0, 28.0))
    (a,) = run_influence([FlowTrial(cars, {"H1": 1, "H2": 2})], [1], horizon_s=25.0, cache_dir=cache_dir)
    assert a["skipped"] == a["skipped_no_robot"] == 1 and a["moved"] == 1
    assert a["done_at_s"] is not None and a["done_at_s"] < 20.0
    # A move that takes longer than the budget is skipped as a timeout, and the next human goes on.
    monkeypatch.setattr(flow_planner, "STEP_BUDGET_S", 0.5)
    (b,) = run_influence([_two_movers()], [3], horizon_s=10.0, cache_dir=cache_dir)
    assert b["skipped_timeout"] == 2 and b["moved"] == 0 and b["done_at_s"] < 2.0


def test_a_human_changing_lanes_back_and_forth_cannot_hold_the_planner(cache_dir):
    """Trial 12 of seed 0: H1 (lane 1, assigned lane 3) moves between lanes 1 and 2 by its own
    rule every few seconds. Its turn must end within one budget per lane it had to go (it used
    to last the whole run, so H2–H6 never had theirs), and the first-pass counts add up."""
    from cbfgen.studies.flow import draw_trial, run_influence
    from cbfgen.studies.flow import planner as flow_planner

    draw_seed, noise_seed = np.random.SeedSequence([0, 12]).generate_state(2)
    trial = draw_trial(np.random.default_rng(draw_seed))
    assert trial.assigned["H1"] == 3 and trial.cars[[c.name for c in trial.cars].index("H1")].lane == 1
    (a,) = run_influence([trial], [int(noise_seed)], horizon_s=60.0, cache_dir=cache_dir)
    assert a["skipped_timeout"] >= 1
    assert a["done_at_s"] is not None and a["done_at_s"] <= 2 * flow_planner.STEP_BUDGET_S * len(trial.assigned)
    assert a["turns"] == a["moved"] + a["skipped"] + a["unfinished"]
    assert a["unfinished"] == a["not_reached"] == 0


def test_flow_study_is_independent_of_jobs_and_writes_the_trial_columns(cache_dir):
    from cbfgen.studies.flow import CSV_COLUMNS, flow_trials_csv, run_flow_study

    serial, s1 = run_flow_study(2, seed=3, jobs=1, horizon_s=8.0, cache_dir=cache_dir)
    parallel, s2 = run_flow_study(2, seed=3, jobs=2, horizon_s=8.0, cache_dir=cache_dir)
    assert [r["mean_speed_t120"] for r in serial] == [r["mean_speed_t120"] for r in parallel]
    assert s1["mean_speed"] == s2["mean_speed"]
    assert flow_trials_csv(serial).splitlines()[0].split(",") == CSV_COLUMNS
    for key in ("trials", "skipped", "in_assigned_lane", "mean_speed", "speed_gap"):
        assert key in s1
    assert {"t0", "t120", "t", "p", "ci95", "noinf"} <= set(s1["mean_speed"])


def test_dask_executor_gives_the_local_results():
    """--executor dask on a LocalCluster: the same numbers as local processes."""
    import distributed

    config = AggressiveConfig(trials=3, horizon_s=3.0, seed=5)
    local, summary_local = run_study(config, jobs=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as cluster:
        remote, summary_remote = run_study(config, executor="dask", scheduler=cluster.scheduler_address)
    assert [t.jerk_intended_influence for t in remote] == [t.jerk_intended_influence for t in local]
    assert summary_remote["jerk"] == summary_local["jerk"]


def test_the_figure_band_equals_nanpercentile():
    from cbfgen.studies.aggressive.study import percentile_band

    data = np.random.default_rng(0).normal(size=(30, 50))
    data[3, 10:] = np.nan  # a trial that ended early
    data[:, 40] = np.nan  # a step no trial reached
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        expected = np.nanpercentile(data, [10, 90], axis=0)
    lo, hi = percentile_band(data)
    np.testing.assert_array_equal(np.vstack([lo, hi]), expected)


def _draw_one_at_a_time(protocol, rng):
    """The protocol's draws one candidate at a time (the reference for the blocked draw)."""
    aggressive, normal = IDM.aggressive(), IDM.normal()
    for redrawn in range(1000):
        if protocol == "paper":
            p_h1, p_b1 = rng.uniform(-3 * ELL, -ELL), rng.uniform(ELL, 3 * ELL)
        else:
            p_h1, p_b1 = -ELL - rng.uniform(ELL, 3 * ELL), ELL + rng.uniform(ELL, 3 * ELL)
        v_b1, v_r1, v_h1 = rng.uniform(25.0, 35.0, 3)
        state = ({"B1": float(p_b1), "R1": 0.0, "H1": float(p_h1)}, {"B1": float(v_b1), "R1": float(v_r1),
                                                                    "H1": float(v_h1)})
        if protocol == "paper" or (-_idm(aggressive, v_h1, v_r1, -p_h1 - ELL) <= 1.5 * aggressive.b_max
                                   and -_idm(normal, v_r1, v_b1, p_b1 - ELL) <= 1.5 * normal.b_max):
            return (*state, redrawn)


@pytest.mark.parametrize("protocol", ["safe", "paper"])
def test_blocked_draws_equal_draws_one_at_a_time(protocol):
    fast, slow = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(150):
        assert draw_initial_state(protocol, fast) == _draw_one_at_a_time(protocol, slow)
    assert fast.random() == slow.random()  # and the generator is left where it would be


# issue 10: the study APIs refuse counts that make no sense before anything runs, with the
# rule and words of `cbfgen reproduce` (one check, cbfgen.studies.executor)
def _never(_):
    raise AssertionError("a trial ran")


@pytest.mark.parametrize("config, words", [
    (AggressiveConfig(trials=3, batch=-1), "batch must be at least 1 trial, got -1 (or None"),
    (AggressiveConfig(trials=3, batch=0), "batch must be at least 1 trial, got 0"),
    (AggressiveConfig(trials=3, batch=1.5), "batch must be at least 1 trial, got 1.5"),
    (AggressiveConfig(trials=3, batch=True), "batch must be at least 1 trial, got True"),
    (AggressiveConfig(trials=0), "trials must be at least 2 for a paired test, got 0"),
    (AggressiveConfig(trials=1), "trials must be at least 2 for a paired test, got 1"),
    (AggressiveConfig(trials=-4), "trials must be at least 2 for a paired test, got -4"),
    (AggressiveConfig(trials=2.5), "trials must be at least 2 for a paired test, got 2.5"),
    (AggressiveConfig(trials=3, qp="gurobi"), "qp must be one of"),
    (AggressiveConfig(trials=3, horizon_s=-1.0), "horizon_s must be positive, got -1.0"),
    (AggressiveConfig(trials=3, horizon_s=float("nan")), "horizon_s must be positive, got nan"),
])
def test_run_study_refuses_nonsense_before_any_trial(config, words):
    with pytest.raises(ValueError) as error:
        run_study(config, progress=_never)
    assert words in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize("trials, batch, qp, words", [
    (3, -1, "c", "batch must be at least 1 trial, got -1"),
    (3, 0, "c", "batch must be at least 1 trial, got 0"),
    (1, None, "c", "trials must be at least 2 for a paired test, got 1"),
    (0, None, "c", "trials must be at least 2 for a paired test, got 0"),
    (3, None, "gurobi", "qp must be one of"),
    (3, None, "c", "horizon_s must be positive, got 0.0"),
])
def test_run_flow_study_refuses_nonsense_before_any_trial(trials, batch, qp, words):
    from cbfgen.studies.flow import run_flow_study

    horizon_s = 0.0 if "horizon" in words else 120.0
    with pytest.raises(ValueError, match=words):
        run_flow_study(trials, seed=0, jobs=1, batch=batch, qp=qp, progress=_never, horizon_s=horizon_s)


def test_batches_split_by_the_batch_given_and_refuse_nonsense():
    from cbfgen.studies.executor import batches

    assert batches(5, 1, 2) == [range(0, 2), range(2, 4), range(4, 5)]
    assert batches(5, 2, None) == [range(0, 3), range(3, 5)]  # the even split over 2 jobs
    assert batches(120, 1, None) == [range(0, 50), range(50, 100), range(100, 120)]  # at most 50 each
    for bad in (0, -1, 2.0, "3"):
        with pytest.raises(ValueError, match="batch must be at least 1 trial"):
            batches(5, 1, bad)


def test_the_sweep_traffic_and_mismatch_studies_refuse_too_few_trials_or_seeds():
    from cbfgen.studies.aggressive import sweep
    from cbfgen.studies.engines import mismatch_study
    from cbfgen.studies.traffic_study import run_traffic_grid, run_traffic_study

    from support.paths import REPO

    cell = sweep.Cell("sigma_a", 0.1, 1.0, "nominal")
    for trials in (1, 0, -1):
        with pytest.raises(ValueError, match=f"trials must be at least 2 for a paired test, got {trials}"):
            sweep.run_sweep([cell], trials=trials, seed=0, progress=_never)
    harmonize = str(REPO / "objectives" / "harmonize.py")
    for seeds in (1, 0):
        with pytest.raises(ValueError, match=f"seeds must be at least 2 for a paired test, got {seeds}"):
            run_traffic_grid(harmonize, seeds=seeds, progress=_never)
        with pytest.raises(ValueError, match=f"seeds must be at least 2 for a paired test, got {seeds}"):
            run_traffic_study(harmonize, seeds=seeds, progress=_never)
    with pytest.raises(ValueError, match="seeds must be at least 1, got 0"):
        mismatch_study(REPO / "objectives", seeds=0, progress=_never)
