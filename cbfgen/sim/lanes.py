"""Human lane changes, DESIGN §2: decide on the state at t, apply in car order after the step."""
from __future__ import annotations

import numpy as np

from ..model import SimulationSpec
from .world import HUMAN, LaneChangeEvent, World

__all__ = ["decide_lane_changes", "apply_lane_changes"]


def decide_lane_changes(world: World, t: float, spec: SimulationSpec) -> list[tuple[int, int]]:
    """(car, new lane) for every human that wants to move now.

    With the incentive, a human moves to a side where both z^S and z^I hold, the larger
    incentive winning. Without it, only the scenario's target humans move — toward their target
    lane, as soon as z^S holds — and the others keep their lanes.
    """
    proposals = []
    if world.lanes < 2:  # one lane: nowhere to go
        return proposals
    for i in np.flatnonzero(world.kind == HUMAN):
        if t - world.last_change[i] < spec.lane_change_interval_s - 1e-9:
            continue
        lane = int(world.lane[i])
        if spec.incentive:
            best, best_gain = None, -np.inf
            for side in (-1, +1):
                new = lane + side
                if 1 <= new <= world.lanes and world.safe_to_enter(i, new):
                    gain = world.incentive(i, new)
                    if gain >= 0.0 and gain > best_gain:
                        best, best_gain = new, gain
            if best is not None:
                proposals.append((int(i), best))
        else:
            target = spec.targets.get(world.names[i])
            if target is not None and target != lane:
                new = lane + int(np.sign(target - lane))
                if world.safe_to_enter(i, new):
                    proposals.append((int(i), new))
    return proposals


def apply_lane_changes(world: World, proposals: list[tuple[int, int]], t: float) -> list[LaneChangeEvent]:
    """Apply proposals in car order; one no longer safe after those already applied is dropped
    (so two humans never swap into each other)."""
    events = []
    for i, new in sorted(proposals):
        if world.safe_to_enter(i, new):
            events.append(LaneChangeEvent(world.names[i], t, int(world.lane[i]), new))
            world.lane[i] = new
            world.last_change[i] = t
    return events
