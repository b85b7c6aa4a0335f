"""Writing a run to disk: trajectory.csv, summary.json and the figures, atomically."""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from ..build import write_atomically
from .run import SimulationResult

__all__ = ["trajectory_csv", "write_run"]


def trajectory_csv(result: SimulationResult) -> str:
    """A row per step: t; p_, v_, a_, lane_ of every car; psi_ of every constraint."""
    columns, blocks = ["t"], [result.t[:, None]]
    for j, name in enumerate(result.names):
        columns += [f"p_{name}", f"v_{name}", f"a_{name}", f"lane_{name}"]
        blocks.append(np.column_stack([result.p[:, j], result.v[:, j], result.a[:, j], result.lane[:, j]]))
    columns += [f"psi_{c}" for c in result.constraint_names]
    blocks.append(result.psi)
    # How the robots' controls of the step that starts at t were obtained (MODE_CODES; the
    # last row has no step after it): 0 hard QP, 1 relaxed, 2 fallback, 3 nominal, 4 hold.
    columns.append("mode")
    blocks.append(np.r_[result.mode, -1][:, None])
    table = np.hstack(blocks)
    buffer = io.StringIO()
    buffer.write(",".join(columns) + "\n")
    lane_columns = {i for i, c in enumerate(columns) if c.startswith("lane_") or c == "mode"}
    formats = ["%d" if i in lane_columns else "%.10g" for i in range(len(columns))]
    np.savetxt(buffer, table, fmt=formats, delimiter=",")
    return buffer.getvalue()


def write_run(result: SimulationResult, folder: Path, plots: bool = True) -> None:
    """Write the run's files into ``folder`` (replacing it whole, never half-written)."""
    files: dict[str, str | bytes] = {
        "trajectory.csv": trajectory_csv(result),
        "summary.json": json.dumps(result.summary, indent=2) + "\n",
        **result.files,  # with SUMO: the road, the cars and the configuration it ran
    }
    if plots:
        from ..plots import run_figures

        files.update(run_figures(result))
    write_atomically(Path(folder), files)
