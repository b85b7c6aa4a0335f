"""Phase 2 of the tick — the world steps — behind one small interface, so that one controller
runs on three engines: cbfgen's own integrator (:class:`BuiltinEngine`), SUMO
(:class:`cbfgen.engines.sumo.SumoEngine`) and highway-env (:class:`cbfgen.engines.highway.HighwayEnvEngine`).

An engine receives every car's acceleration decided in phase 1 and the humans' lane changes
decided by the DESIGN §2 rule, moves the world to t + Δt and leaves the new state (p, v, the
measured a, lanes) in the :class:`World` the controller reads.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from cbfgen.sim.lanes import apply_lane_changes
from cbfgen.sim.world import LaneChangeEvent, World

__all__ = ["Engine", "BuiltinEngine", "stop_not_reverse"]


class Engine(Protocol):
    """What :func:`cbfgen.sim.simulate` needs from an engine."""

    #: "builtin", "sumo" or "highway-env" (``summary.json``'s ``engine``).
    name: str
    #: True when the humans' lane changes come from the DESIGN §2 rule (decided by the caller
    #: and passed to :meth:`step`); False when the engine's own lane-change model decides.
    rule_lane_changes: bool
    #: True when the engine integrates the humans' accelerations passed to :meth:`step`; False
    #: when it drives the humans with its own car-following model.
    applies_human_accelerations: bool

    def start(self, world: World) -> None:
        """Put the cars into the engine at the world's state (and read back what it made of it)."""

    def step(self, world: World, acc: np.ndarray, proposals: list[tuple[int, int]], t: float,
             dt: float, human_noise: np.ndarray | None = None) -> list[LaneChangeEvent]:
        """Move from t to t + dt; return the lane changes that took place.

        ``acc`` holds every car's acceleration of phase 1 (the humans' with their noise);
        ``human_noise`` the noise part of the humans' (in ``world.human_idx`` order), for an
        engine that computes the humans' accelerations itself and adds the noise to them.
        """

    def info(self) -> dict:
        """What ``summary.json`` records about the engine."""

    def files(self) -> dict[str, str]:
        """Input files of the run worth keeping beside its outputs (name -> text)."""

    def close(self) -> None:
        """Release the engine (idempotent)."""


def stop_not_reverse(v: np.ndarray, acc: np.ndarray, dt: float) -> np.ndarray:
    """The accelerations with which cars stop rather than reverse within the step."""
    return np.where(v + acc * dt < 0.0, -v / dt, acc)


class BuiltinEngine:
    """cbfgen's integrator, the simulator core's: lane changes applied in car order (each
    re-checked, DESIGN §2), then p ← p + v Δt + a Δt²/2 and v ← v + a Δt for every car."""

    name = "builtin"
    rule_lane_changes = True
    applies_human_accelerations = True

    def start(self, world: World) -> None:
        pass

    def step(self, world: World, acc: np.ndarray, proposals: list[tuple[int, int]], t: float,
             dt: float, human_noise: np.ndarray | None = None) -> list[LaneChangeEvent]:
        # acc already holds the humans' noise. Lane changes decided at t take effect, like the
        # accelerations, from t + dt. The motion is the core's (cars stop, never reverse).
        events = apply_lane_changes(world, proposals, t + dt) if proposals else []
        if acc is not world.acc:
            world.acc[:] = acc
        world.traffic.integrate()
        return events

    def info(self) -> dict:
        return {"engine": self.name}

    def files(self) -> dict[str, str]:
        return {}

    def close(self) -> None:
        pass
