"""What every engine that moves the world in another simulator (SUMO, highway-env) shares.

:class:`ExternalEngine` is phase 2 around such a simulator, for B trials (each its own road in its
own simulator): the core composes step k's accelerations (the humans' f plus their noise, the
robots' u, background 0), the docs/design.md §2 rule's lane changes are applied in the core (when the
engine takes them), the subclass's :meth:`ExternalEngine.move` hands the accelerations and lane
changes to its simulator, steps it and reads its state back into the core's arrays, and the core
then finds the leaders and the collisions and records the new state — the built-in engine's
step, with the simulator in place of the core's motion.

An external simulator drives some humans by its own car-following model; their acceleration
noise is added to what it did by :func:`add_speed_noise` (one rule for every engine).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from cbfgen.sim.core import Traffic
from cbfgen.sim.engine import StepOutcome
from cbfgen.sim.noise import NoiseBlocks

__all__ = ["ExternalEngine", "add_speed_noise", "stop_not_reverse", "noise_columns"]


def stop_not_reverse(v: np.ndarray, acc: np.ndarray, dt: float) -> np.ndarray:
    """The accelerations with which cars stop rather than reverse within the step (the core's
    rule, for a simulator that is given accelerations)."""
    return np.where(v + acc * dt < 0.0, -v / dt, acc)


def add_speed_noise(traffic: Traffic, b: int, cars: np.ndarray, noise: np.ndarray,
                    dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Add the acceleration ``noise`` of this step to what an external simulator's own model did
    to trial b's ``cars``: each speed becomes v + n Δt, never below 0, and the measured
    acceleration a + (v_new − v) / Δt, in the core's arrays. The noise's share of the position,
    n Δt²/2 (1e-5 m at Δt = 0.01 s), is left out: moving a car along its lane would disturb the
    simulator's own lane-change state. Returns the new speeds and accelerations, for the engine
    to give its simulator (SUMO's ``setPreviousSpeed``, a highway-env vehicle's ``speed``)."""
    v = traffic.v[b, cars]
    new = np.maximum(v + noise * dt, 0.0)
    a = traffic.a[b, cars] + (new - v) / dt
    traffic.v[b, cars], traffic.a[b, cars] = new, a
    return new, a


def noise_columns(traffic: Traffic, cars: np.ndarray) -> np.ndarray:
    """Where each of ``cars`` is in a noise row (the noisy cars bound by :meth:`Traffic.bind_run`)."""
    position = {int(c): j for j, c in enumerate(traffic.noise_cars.tolist())}
    return np.array([position[int(c)] for c in cars], dtype=int)


class ExternalEngine:
    """Phase 2 in another simulator, B trials (module docstring). A subclass sets ``name`` and
    ``rule_lane_changes`` and implements :meth:`start`, :meth:`move`, :meth:`info`,
    :meth:`files` and :meth:`close`."""

    name: str
    rule_lane_changes: bool
    #: ``traffic.last_change`` before this step's lane changes were applied (with the rule)
    last_change_before: np.ndarray
    #: whether this step applied lane changes by the rule (``traffic.changed`` names them)
    applied: bool = False

    def start(self, traffic: Traffic, names: Sequence[str]) -> None:
        raise NotImplementedError

    def step(self, traffic: Traffic, k: int, t: float, decided: int, noise: NoiseBlocks | None,
             row: int) -> StepOutcome:
        traffic.compose(row, None if noise is None else noise.address(k))
        # ``changed`` names this step's lane changes only (the core's apply rewrites every entry)
        traffic.changed[:] = 0
        self.applied = bool(decided and self.rule_lane_changes)  # whether move has requests to carry out
        if self.applied:
            # the proposals decided at t, applied in car order (each re-checked), from t + Δt; a
            # simulator that does not carry one out gives the human back its time of last change
            self.last_change_before = traffic.last_change.copy()
            traffic.apply(t + traffic.dt)
        changes = self.move(traffic, t, None if noise is None else noise.row(k))
        bad = int(not np.isfinite(traffic.p.sum() + traffic.v.sum()))
        topology = traffic.observe()
        traffic.record(row + 1)
        return StepOutcome(changes, bad, topology, traffic.events, -1)

    def move(self, traffic: Traffic, t: float, noise: np.ndarray | None) -> int:
        """Give every trial's simulator the composed accelerations (``traffic.acc``) and the
        applied lane changes (``traffic.changed``, with the rule), step it from t, read its state
        back into the core's arrays and add the noise (``noise``: (B, W) or None) to the humans
        it drives itself; leave in ``traffic.changed`` the lane each car that changed lanes left
        (0 elsewhere). Returns the number of lane changes."""
        raise NotImplementedError
