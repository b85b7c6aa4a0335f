"""What a run's output files mean, shared by the layers that write them and the ones that read
them: the codes of the trajectory's ``mode`` column, the lane width of the figures and pages, and
the summary fields that measure a run's cost rather than its result.

It sits in the lowest layer so that the simulator (which writes ``mode``), the viewer, the plots
and ``cbfgen compare`` (which read the files) take the same values from one place.
"""
from __future__ import annotations

__all__ = ["MODE_CODES", "MODE_NAMES", "LANE_WIDTH_M", "COST_FIELDS"]

#: How the robots' controls of a step were obtained (the ``mode`` column of the log).
MODE_CODES = {"hard": 0, "relaxed": 1, "fallback": 2, "nominal": 3, "hold": 4, "external": 5}
#: The ``mode`` codes' names; -1: the last row, which has no step after it.
MODE_NAMES = {**{code: name for name, code in MODE_CODES.items()}, -1: ""}
#: A lane's width (m) in the figures and the viewer.
LANE_WIDTH_M = 3.7
#: Summary fields that report what a run cost (measured times, the batch it ran in), not what it
#: found: ``cbfgen compare`` ignores them and the viewer's page leaves them out, so that two runs
#: of the same settings compare equal and write the same page.
COST_FIELDS = ("wall_s", "controller_s", "engine_s", "real_time_factor", "sumo_step_wall_s", "trials_in_batch")
