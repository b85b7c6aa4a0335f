"""When two runs of a scenario on different engines count as having the same outcome: the same
lane changes, the same collisions and the objective met at the same time (within
:data:`SAME_TIME_S`). Shared by the engine comparisons (:mod:`.engines`, :mod:`.engines_highway`)."""
from __future__ import annotations

__all__ = ["SAME_TIME_S", "same_outcome", "same_time", "lane_change_moves"]

#: Met times closer than this count as the same (s): one step at Δt = 0.01 s, and a margin.
SAME_TIME_S = 0.05


def lane_change_moves(run: dict) -> list[tuple]:
    """A run's lane changes as (car, from, to), in order."""
    return [(e["car"], e["from"], e["to"]) for e in run["lane_changes"]]


def same_time(a, b) -> bool:
    """Two met times (s, or None: not met) are the same: both None, or within :data:`SAME_TIME_S`."""
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= SAME_TIME_S


def same_outcome(a: dict, b: dict) -> bool:
    """The same lane changes (car, from, to), collisions and objective time (±SAME_TIME_S)."""
    return (lane_change_moves(a) == lane_change_moves(b) and a["collisions"] == b["collisions"]
            and same_time(a["objective_met_at_s"], b["objective_met_at_s"]))
