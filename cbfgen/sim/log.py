"""What a run logs: the state of every step, ψ, the humans' intended accelerations, the robots'
controls and modes, lane changes, collisions and when the objective first held."""
from __future__ import annotations

import numpy as np

from cbfgen.sim.world import LaneChangeEvent, World

__all__ = ["RunLog", "BatchLog"]


class RunLog:
    """One trial's logs: views of its batch's arrays (:class:`BatchLog`) and its events.

    Attributes
    ----------
    p, v, a, lane, f : (steps + 1, N) arrays
        The state at the start of every step and at the end; f the humans' intended (model,
        noise-free) accelerations at each step's start (NaN otherwise).
    psi : (steps + 1, NC) array
    u : (steps, robots) array
        The robots' commanded accelerations.
    mode : (steps,) int array
        :data:`cbfgen.sim.policy.MODE_CODES`.
    """

    def __init__(self, batch: "BatchLog", b: int, targets: dict[int, int]):
        self.p, self.v, self.a, self.lane, self.f = (x[:, b] for x in (batch.p, batch.v, batch.a, batch.lane, batch.f))
        self.psi, self.u, self.mode = batch.psi[:, b], batch.u[:, b], batch.mode[:, b]
        self.events: list[LaneChangeEvent] = []
        self.collision_events: list[dict] = []
        self.collisions = 0
        self.met_at: float | None = None  # every constraint holds
        self.objective_met_at: float | None = None  # … and every target human is in its lane
        self._targets = list(targets.items())  # (car index, lane)

    def holds(self, world: World, t: float) -> bool:
        """Every constraint holds at t (ψ ≥ 0, checked by the batch): True when the objective
        (with every target human in its lane) is met there for the first time."""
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


class BatchLog:
    """The logs of B trials of ``steps`` steps, (step, trial, …) arrays filled once per step."""

    @staticmethod
    def bytes_needed(steps: float, B: int, n: int, nc: int, robots: int) -> float:
        """The bytes of the arrays :class:`BatchLog` allocates (as a float: ``steps`` may be far
        past what can be allocated, and the answer is then refused, not computed in int64)."""
        steps = float(steps)
        return 8.0 * ((steps + 1) * B * (5 * n + nc) + steps * B * (robots + 1))

    def __init__(self, steps: int, B: int, n: int, nc: int, robots: int):
        self.p, self.v, self.a, self.lane = (np.empty((steps + 1, B, n)) for _ in range(4))
        self.f = np.full((steps + 1, B, n), np.nan)
        self.psi = np.empty((steps + 1, B, nc))
        self.u = np.empty((steps, B, robots))
        self.mode = np.empty((steps, B), dtype=int)
        self.met = np.zeros(B, dtype=np.intc)  # 1: the objective met (no more checks; the core reads it)
