"""The built-in engine: phase 2 of the tick is the simulator core's own step, one C call for every
trial (:meth:`cbfgen.sim.core.Traffic.tick_step`): compose the accelerations with the noise, apply
the lane changes decided by docs/design.md §2's rule in car order (each re-checked), move every car
(p ← p + v Δt + a Δt²/2, v ← v + a Δt, stopping rather than reversing, wrapping on a ring),
find the leaders and the collisions, record the new state and, when the run bound ψ, check it.
"""
from __future__ import annotations

from typing import Sequence

from cbfgen.errors import ObjectiveError
from cbfgen.sim.core import Traffic
from cbfgen.sim.engine import EngineSetting, StepOutcome
from cbfgen.sim.noise import NoiseBlocks

__all__ = ["BuiltinEngine"]

#: StepOutcome from the core's list without a Python frame (``StepOutcome._make`` is one: a
#: tenth of the tick's own cost on a small scenario's 8 µs step).
_outcome = tuple.__new__


class BuiltinEngine:
    """The simulator core stepping the world (module docstring); any number of trials."""

    name = "builtin"
    rule_lane_changes = True

    @classmethod
    def from_setting(cls, setting: EngineSetting) -> "BuiltinEngine":
        """The registry's factory: refuses the options of other engines (one line each)."""
        if setting.lane_change != "rule":
            raise ObjectiveError("--lane-change sumo needs --engine sumo: the built-in engine "
                                 "changes lanes by docs/design.md §2's rule")
        if setting.sumo_api != "auto":
            raise ObjectiveError(f"--sumo-api {setting.sumo_api} needs --engine sumo")
        return cls()

    def start(self, traffic: Traffic, names: Sequence[str]) -> None:
        pass  # the core's arrays are the world

    def step(self, traffic: Traffic, k: int, t: float, decided: int, noise: NoiseBlocks | None,
             row: int) -> StepOutcome:
        # Lane changes decided at t take effect, like the accelerations, from t + Δt.
        return _outcome(StepOutcome, traffic.tick_step(row, None if noise is None else noise.address(k),
                                                       t + traffic.dt, decided))

    def info(self, b: int) -> dict:
        return {"engine": self.name}

    def files(self, b: int) -> dict[str, str]:
        return {}

    def close(self) -> None:
        pass
