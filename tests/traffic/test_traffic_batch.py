"""A lockstep batch of seeds (:func:`cbfgen.traffic.run.run_traffic_batch`) against each seed run
alone: the same numbers, trial by trial, for every kind of robot controller, with lane changes,
noise, a perturbation and role objectives; and its one-line refusals."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.errors import ObjectiveError
from cbfgen.traffic.draws import TrafficSpec, draw_traffic
from cbfgen.traffic.run import run_traffic, run_traffic_batch

ROOT = Path(__file__).resolve().parents[2]
RING = dict(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2, dt=0.1,
            horizon_s=40.0, warmup_s=10.0, robot_share=1 / 22)
#: what a batch shares, so differs from a run alone: the wall time and the matcher's re-matches
SHARED = ("wall_s", "real_time_factor")


def _summary(result) -> dict:
    summary = {k: v for k, v in result.summary.items() if k not in SHARED}
    summary["instances"] = {k: v for k, v in summary["instances"].items() if k != "rematches"}
    return summary


def _same(batch, alone) -> None:
    assert len(batch) == len(alone)
    for b, a in zip(batch, alone):
        assert b.spec == a.spec
        assert _summary(b) == _summary(a)
        for name in ("t", "p", "v", "lane", "controlled", "kind"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)


@pytest.mark.parametrize("controller", ["idm", "followerstopper", "pi-saturation"])
def test_a_batch_of_seeds_is_each_seed_run_alone(controller):
    specs = [TrafficSpec(**RING, robot_controller=controller, seed=s) for s in (3, 4, 5)]
    # the robot sits in a different slot in each trial: the batch must follow each trial's own
    assert len({int(np.flatnonzero(draw_traffic(s).kind == 0)[0]) for s in specs}) > 1
    _same(run_traffic_batch(specs, progress=False), [run_traffic(s, progress=False) for s in specs])


def test_a_batch_with_role_objectives_lane_changes_and_a_perturbation_is_each_seed_alone(cache_dir):
    objectives = load_objective_file(str(ROOT / "objectives" / "harmonize.py")).scenarios
    # few cars with room to pass on a long ring: the humans change lanes (a crowded ring seldom does)
    base = dict(cars=12, lanes=2, length_m=1500.0, robot_share=0.25, horizon_s=12.0, dt=0.05, noise=True)
    specs = [TrafficSpec(**base, seed=s) for s in (1, 2, 3, 4)]
    kinds = np.array([draw_traffic(s).kind for s in specs])
    # a car that is a robot in some trials and a human in others: both kinds of braking
    car = int(np.flatnonzero((kinds == 0).any(axis=0) & (kinds == 1).any(axis=0))[0])
    specs = [dataclasses.replace(s, perturb=f"{car},1,3,1") for s in specs]
    batch = run_traffic_batch(specs, objectives, cache_dir=cache_dir, progress=False)
    alone = [run_traffic(s, objectives, cache_dir=cache_dir, progress=False) for s in specs]
    _same(batch, alone)
    assert sum(r.summary["robot_qp_steps"] for r in batch) > 0  # the objective acted
    assert sum(r.summary["lane_changes"] for r in batch) > 0


def test_a_batch_with_a_wave_objective_over_pi_is_each_seed_alone(cache_dir):
    objectives = load_objective_file(str(ROOT / "objectives" / "wave_brake.py")).scenarios
    specs = [TrafficSpec(**RING, robot_controller="pi-saturation", seed=s) for s in (8, 9)]
    batch = run_traffic_batch(specs, objectives, cache_dir=cache_dir, progress=False)
    _same(batch, [run_traffic(s, objectives, cache_dir=cache_dir, progress=False) for s in specs])
    assert batch[0].summary["robot_qp_steps"] > 0


def test_a_batch_refuses_specs_that_differ_in_more_than_the_seed():
    specs = [TrafficSpec(**RING, seed=1), TrafficSpec(**{**RING, "cars": 20}, seed=2)]
    with pytest.raises(ObjectiveError, match="differ in cars as well"):
        run_traffic_batch(specs, progress=False)
    with pytest.raises(ObjectiveError, match="at least one"):
        run_traffic_batch([], progress=False)
    with pytest.raises(ValueError, match="probe"):
        run_traffic_batch([TrafficSpec(**RING, seed=1), TrafficSpec(**RING, seed=2)], progress=False,
                          probe=lambda *a: None)
