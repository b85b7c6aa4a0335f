"""The flow planner's QPs solved for all trials at once (cbfgen/studies/flow/qps.py) against the
single-instance generated controller, one call per robot decision (the planner's old path)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cbfgen.model import IDM, Kind
from cbfgen.studies.flow import planner as flow_planner
from cbfgen.studies.flow.batch import FlowBatch
from cbfgen.studies.flow.draws import FlowCar, FlowTrial
from cbfgen.studies.flow.qps import PlannerQPs

STEPS = 60


def _car(name, lane, p, v, desired, dv_th=3.0):
    kind = Kind.HUMAN if name.startswith("H") else Kind.ROBOT
    return FlowCar(name, kind, lane, p, v, desired, dv_th if kind is Kind.HUMAN else float("nan"),
                   IDM.normal(v0=desired))


def _mover(r1: float, r2: float, r3: float, v_h: float, desired_h: float, dv_th: float) -> FlowTrial:
    """H1 in lane 2 behind the robot R3, assigned lane 1 where R1 is ahead of it and R2 behind:
    the planner acts with L = R3, F = R1, B = R2 (all robots); lane 3 holds R4 and H2 (staying)."""
    cars = (_car("R1", 1, r1, 28.0, 28.0), _car("R2", 1, r2, 28.0, 28.0), _car("R3", 2, r3, 28.0, 28.0),
            _car("H1", 2, 0.0, v_h, desired_h, dv_th), _car("R4", 3, 45.0, 28.0, 28.0), _car("H2", 3, 0.0, 28.0, 28.0))
    return FlowTrial(cars, {"H1": 1, "H2": 3})


class _Recording(PlannerQPs):
    """PlannerQPs that keeps each step's requests and u before and after they are solved."""

    def __init__(self, *args):
        super().__init__(*args)
        self.steps = []

    def add(self, planner, view, bound):
        # The view's lists are replaced every step: keep this step's (what guard_at reads, too).
        state = SimpleNamespace(b=view.b, p=view.p, v=view.v, a=view.a, nominal=view.nominal, leader=view.leader,
                                is_human=view.is_human)
        self.steps[-1][0].append((state, bound))
        super().add(planner, view, bound)

    def __call__(self, batch, u):
        requests, _, _ = self.steps[-1]
        before = u.copy()
        super().__call__(batch, u)
        self.steps[-1] = (requests, before, u.copy())


def _run(trials, qp, cache_dir):
    batch = FlowBatch(trials, list(range(len(trials))), horizon_s=STEPS * 0.01, dt=0.01)
    qps = _Recording(qp, 0.01)
    planners = [flow_planner.InfluencePlanner(t, v, qps, cache_dir) for t, v in zip(trials, batch.views)]
    for _ in range(STEPS):
        qps.steps.append(([], None, None))
        batch.step(planners, qps)
    return qps.steps


def test_batched_planner_decisions_equal_the_single_instance_controller(cache_dir):
    trials = [_mover(60.0, -40.0, 50.0, 28.0, 30.0, 3.0), _mover(75.0, -35.0, 40.0, 27.0, 31.0, 2.5),
              _mover(58.0, -50.0, 55.0, 28.5, 33.0, 3.5), _mover(64.0, -45.0, 48.0, 27.5, 29.0, 2.0)]
    steps = _run(trials, "c", cache_dir)
    first, _, _ = steps[0]
    # Step 0, every trial: H1 (car 3) with L = R3 (2), F = R1 (0), B = R2 (1), in the order H L F B.
    assert [view.b for view, _ in first] == [0, 1, 2, 3]
    assert all(bound.members.tolist() == [3, 2, 0, 1] for _, bound in first)
    shared = 0
    for requests, before, after in steps:
        acting = {(view.b, j) for view, bound in requests for j in bound.controls}
        by_shape = {}
        for view, bound in requests:
            by_shape.setdefault(id(bound.compiled), []).append(view.b)
            # The independent expectation: the planner's old path, x from the trial's own lists
            # (a robot's applied acceleration, a human's nominal model one), one control call.
            x = np.array([q for j in bound.members for q in
                          (view.p[j], view.v[j], view.nominal[j] if view.is_human[j] else view.a[j])])
            u_nom = np.array([before[view.b, j] for j in bound.controls])
            out, status, _ = bound.compiled.control(x, bound.theta, u_nom)
            assert status >= 0
            for j, value in zip(bound.controls, out):
                assert after[view.b, j] == min(float(value), flow_planner.guard_at(view, j))  # exact
        shared += sum(len(b) > 1 for b in by_shape.values())
        # Everything no QP controls keeps the command it had.
        untouched = np.ones(before.shape, dtype=bool)
        for b, j in acting:
            untouched[b, j] = False
        np.testing.assert_array_equal(after[untouched], before[untouched])
    assert shared >= STEPS // 2  # rows of several trials did go through one batched call
    # The acting robots' u differ between the trials of one call (each row is its own QP).
    _, _, after = steps[0]
    assert len({tuple(after[b, :3]) for b in range(4)}) == 4

    # Clarabel on the generated A, b (docs/design.md §4's reference) gives the same decisions at the
    # shared initial state, to the solvers' tolerance.
    (requests, _, clarabel), = _run(trials, "clarabel", cache_dir)[:1]
    for view, bound in requests:
        for j in bound.controls:
            assert clarabel[view.b, j] == pytest.approx(after[view.b, j], abs=1e-5)


def test_planner_qps_refuse_an_unknown_solver():
    with pytest.raises(ValueError, match="qp must be"):
        PlannerQPs("osqp", 0.01)
