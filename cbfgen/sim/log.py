"""What a run logs: the state of every step, ψ, the humans' intended accelerations, the robots'
controls and modes, lane changes, collisions and when the objective first held."""
from __future__ import annotations

import numpy as np

from .world import LaneChangeEvent, World

__all__ = ["RunLog"]


class RunLog:
    """Preallocated logs of one run of ``steps`` steps.

    Attributes
    ----------
    p, v, a, lane : (steps + 1, N) arrays (views)
        The state at the start of every step and at the end.
    f : (steps + 1, N) array
        The humans' intended (model, noise-free) accelerations at each step's start (NaN
        otherwise).
    psi : (steps + 1, NC) array
    u : (steps, robots) array
        The robots' commanded accelerations.
    mode : (steps,) int array
        :data:`cbfgen.sim.policy.MODE_CODES`.
    """

    def __init__(self, steps: int, nc: int, robots: int, targets: dict[int, int], p: np.ndarray, v: np.ndarray,
                 a: np.ndarray, lane: np.ndarray, f: np.ndarray):
        # The state logs are this trial's slices of its batch's (steps + 1, B, N) arrays, which
        # the batch fills for every trial at once.
        self.p, self.v, self.a, self.lane, self.f = p, v, a, lane, f
        self.psi = np.empty((steps + 1, nc))
        self.u = np.empty((steps, robots))
        self.mode = np.empty(steps, dtype=int)
        self.events: list[LaneChangeEvent] = []
        self.collision_events: list[dict] = []
        self.collisions = 0
        self.met_at: float | None = None  # every constraint holds
        self.objective_met_at: float | None = None  # … and every target human is in its lane
        self._targets = list(targets.items())  # (car index, lane)

    def record(self, k: int, world: World, psi: np.ndarray, t: float) -> bool:
        """Log ψ at step k (time t); True when the objective is met there for the first time."""
        self.psi[k] = psi
        if self.objective_met_at is not None or not (psi >= 0.0).all():
            return False
        if self.met_at is None:
            self.met_at = t
        if all(world.lane[i] == lane for i, lane in self._targets):
            self.objective_met_at = t
            return True
        return False

    def collided(self, world: World, t: float) -> None:
        """Count the pairs that started touching in the last step (the core found them)."""
        traffic = world.traffic
        for first, second in traffic.new_collisions(world.b):
            self.collision_events.append({"t": round(t, 6), "cars": [world.names[first], world.names[second]],
                                          "lane": int(world.lane[first])})
            self.collisions += 1
