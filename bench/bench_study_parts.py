"""CPU time of the study parts this session cut, each against its reference in the same run.

* the aggressive study's safe-protocol starts: :func:`draw_initial_state` (candidates checked in
  blocks) against drawing and checking one candidate at a time (the reference the test
  ``test_blocked_draws_equal_draws_one_at_a_time`` holds it equal to);
* the aggressive figure's 10-90 % band: ``percentile_band`` against ``np.nanpercentile(axis=0)`` on the
  shape of one figure's data (100 trials x 6001 steps, a few trials ending early);
* one scenario run's five figures (``cbfgen.output.plots.run_figures`` on M1), which ``reproduce
  scenarios`` now spreads over ``--jobs`` processes.

Usage: ``python bench/bench_study_parts.py [--trials 100]``.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cbfgen.model import IDM  # noqa: E402
from cbfgen.sim.core import idm_acceleration  # noqa: E402
from cbfgen.studies.aggressive import draw_initial_state  # noqa: E402
from cbfgen.studies.aggressive.study import ELL, percentile_band


def one_at_a_time(rng, models_per_candidate: bool):
    """The safe protocol's draws, one candidate and two single-car IDM calls at a time; with
    ``models_per_candidate`` the two IDM objects are built for every candidate, as the code before
    this change did."""
    aggressive, normal = IDM.aggressive(), IDM.normal()

    def braking(v, v_lead, gap, m):
        f = idm_acceleration(np.array([v]), m.v0, m.T, m.s0, m.a_max, m.b_max, m.delta, np.array([gap]),
                             np.array([v_lead]), form=m.form)[0]
        return max(-f, 0.0)

    for redrawn in range(1000):
        p_h1, p_b1 = -ELL - rng.uniform(ELL, 3 * ELL), ELL + rng.uniform(ELL, 3 * ELL)
        v_b1, v_r1, v_h1 = rng.uniform(25.0, 35.0, 3)
        if models_per_candidate:
            aggressive, normal = IDM.aggressive(), IDM.normal()
        if (braking(v_h1, v_r1, -p_h1 - ELL, aggressive) <= 1.5 * aggressive.b_max
                and braking(v_r1, v_b1, p_b1 - ELL, normal) <= 1.5 * normal.b_max):
            return redrawn


def cpu(fn) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    args = parser.parse_args()
    def trials(draw):
        rng = np.random.default_rng(3)
        return lambda: [draw(rng) for _ in range(args.trials)]

    before = cpu(trials(lambda rng: one_at_a_time(rng, True)))
    hoisted = cpu(trials(lambda rng: one_at_a_time(rng, False)))
    new = cpu(trials(lambda rng: draw_initial_state("safe", rng)))
    print(f"safe starts, {args.trials} trials: as before {before:.3f} s CPU, one at a time with the models "
          f"built once {hoisted:.3f} s, blocked {new:.3f} s ({before / new:.1f}x, {hoisted / new:.1f}x)")

    data = np.random.default_rng(0).normal(size=(100, 6001))
    data[:5, 4000:] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        old = cpu(lambda: np.nanpercentile(data, [10, 90], axis=0))
    new = cpu(lambda: percentile_band(data))
    print(f"figure band, 100 x 6001: nanpercentile {old:.3f} s CPU, percentile_band {new:.3f} s ({old / new:.1f}x)")

    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.output.plots import run_figures
    from cbfgen.sim import RunOptions, simulate

    (scenario,) = load_objective_file(str(Path(__file__).resolve().parent.parent / "objectives" / "m1.py")).scenarios
    result = simulate(scenario, RunOptions())
    figures = min(cpu(lambda: run_figures(result)) for _ in range(3))
    print(f"one scenario run's five figures (M1): {figures:.2f} s CPU (best of 3); 18 runs: {18 * figures:.0f} s")


if __name__ == "__main__":
    main()
