"""Writing a run to disk: trajectory.csv, summary.json and the figures, atomically."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cbfgen.build import write_atomically
from cbfgen.output.csvtext import csv_text, significant
from cbfgen.sim.run import SimulationResult

__all__ = ["trajectory_csv", "write_run"]


def trajectory_csv(result: SimulationResult) -> str:
    """A row per step: t; p_, v_, a_, lane_ of every car; psi_ of every constraint; mode.

    Floats to 10 significant digits; lanes and modes as integers."""
    columns, blocks = ["t"], [result.t]
    for j, name in enumerate(result.names):
        columns += [f"p_{name}", f"v_{name}", f"a_{name}", f"lane_{name}"]
        blocks += [result.p[:, j], result.v[:, j], result.a[:, j], result.lane[:, j].astype(np.int64)]
    columns += [f"psi_{c}" for c in result.constraint_names]
    blocks += list(result.psi.T)
    # How the robots' controls of the step that starts at t were obtained (MODE_CODES; the
    # last row has no step after it): 0 hard QP, 1 relaxed, 2 fallback, 3 nominal, 4 hold.
    columns.append("mode")
    blocks.append(np.r_[result.mode, -1].astype(np.int64))
    # tolist: Python floats and ints, which csv_text prints as the columns say
    return csv_text(columns, zip(*(block.tolist() for block in blocks)), number=significant(10))


def write_run(result: SimulationResult, folder: Path, plots: bool = True, extra: dict | None = None) -> None:
    """Write the run's files into ``folder`` (replacing it whole, never half-written), with
    ``extra`` files (name -> content: the animation, the viewer page) among them."""
    # the cars' kinds and length, which trajectory.csv does not say (for `cbfgen view`)
    summary = {**result.summary, "cars": dict(zip(result.names, result.kinds)), "car_length_m": result.ell}
    files: dict[str, str | bytes] = {
        "trajectory.csv": trajectory_csv(result),
        "summary.json": json.dumps(summary, indent=2) + "\n",
        **result.files,  # with SUMO: the road, the cars and the configuration it ran
    }
    if plots:
        from cbfgen.output.plots import run_figures

        files.update(run_figures(result))
    files.update(extra or {})
    write_atomically(Path(folder), files)
