"""Human lane changes, docs/design.md §2, as lists: decide on the state at t, apply in car order.

The rule is the core's (:mod:`.core`, ``cbf_decide`` and ``cbf_apply``); these functions give a
single run's decisions and changes as (car, lane) pairs and :class:`LaneChangeEvent` records.
"""
from __future__ import annotations

import numpy as np

from cbfgen.sim.world import LaneChangeEvent, World

__all__ = ["decide_lane_changes", "apply_lane_changes"]


def decide_lane_changes(world: World, t: float) -> list[tuple[int, int]]:
    """(car, new lane) for every human that wants to move at t.

    With the incentive, a human moves to a side where both z^S and z^I hold, the larger
    incentive winning. Without it, only the scenario's target humans move — toward their target
    lane, as soon as z^S holds — and the others keep their lanes.
    """
    world.traffic.observe()  # the sorted order the decision reads, for the state as it is now
    if not world.traffic.decide(t):
        return []
    proposal = world.traffic.proposal[world.b]
    return [(int(i), int(proposal[i])) for i in np.flatnonzero(proposal)]


def apply_lane_changes(world: World, proposals: list[tuple[int, int]], t: float) -> list[LaneChangeEvent]:
    """Apply proposals in car order; one no longer safe after those already applied is dropped
    (so two humans never swap into each other)."""
    traffic = world.traffic
    traffic.proposal[:] = 0  # one world's changes (the core applies every trial's proposals)
    proposal = traffic.proposal[world.b]
    if not proposals:
        return []
    for i, new in proposals:
        proposal[i] = new
    traffic.apply(t)
    changed = traffic.changed[world.b]
    return [LaneChangeEvent(world.names[i], t, int(changed[i]), int(world.lane[i])) for i in np.flatnonzero(changed)]
