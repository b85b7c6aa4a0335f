"""The robots' controller: generated A(x), b(x) of the current topology + the Clarabel QP.

The derivation depends on who follows whom, so the controller keeps one compiled objective per
leader relation (compiled on demand through cbfgen's cache) and always uses the one matching
the world now — never a stale one (DESIGN §6, M3).
"""
from __future__ import annotations

import numpy as np

from ..build import CompiledObjective, StateError, compile_objective
from ..dsl import Scenario
from ..errors import DerivationError, ObjectiveError
from ..qp import CbfQp, QpResult
from .world import ROBOT, World

__all__ = ["CbfController"]


class CbfController:
    """Computes the robots' accelerations for a scenario's constraints.

    Parameters
    ----------
    scenario : Scenario
        The objective (its constraints are the same in every topology).
    backend : {"c", "python"}
        Generated code used for A and b.
    cache_dir : path, optional
        cbfgen's compile cache.
    """

    def __init__(self, scenario: Scenario, backend: str = "c", cache_dir=None):
        self.scenario = scenario
        self.backend = backend
        self.cache_dir = cache_dir
        base = scenario.build()
        self.objective = base
        self.nu = len(base.control_symbols())
        self.nc = len(base.constraints)
        self.qp = CbfQp(self.nu, self.nc, base.limits, base.dt)
        self._by_topology: dict[tuple, CompiledObjective | None] = {}
        self.compiles = 0
        self.current: CompiledObjective | None = self.for_world_key(None, None)

    def for_world_key(self, world: World | None, leaders: np.ndarray | None) -> CompiledObjective | None:
        """The compiled objective for the world's leader relations (None: no robot can act)."""
        key = None if leaders is None else tuple(leaders.tolist())
        if key in self._by_topology:
            return self._by_topology[key]
        if world is None:
            objective = self.objective
        else:
            lanes = {n: int(l) for n, l in zip(world.names, world.lane)}
            positions = {n: float(p) for n, p in zip(world.names, world.p)}
            try:
                objective = self.scenario.build(lanes=lanes, positions=positions)
            except ObjectiveError:  # cars overlapping: a collision, no derivation to use
                objective = None
        compiled = None
        if objective is not None:
            try:
                compiled = compile_objective(objective, backend=self.backend, cache_dir=self.cache_dir)
                self.compiles += 1
            except DerivationError:  # e.g. the target human now follows a background car
                compiled = None
        self._by_topology[key] = compiled
        return compiled

    def update_topology(self, world: World, leaders: np.ndarray) -> None:
        self.current = self.for_world_key(world, leaders)

    def control(self, x: np.ndarray, v_robots: np.ndarray, u_nom: np.ndarray | None) -> QpResult | None:
        """The QP's u for state x, or None when the current topology cannot be influenced or
        the state cannot be evaluated (a collision)."""
        if self.current is None:
            return None
        try:
            A, b = self.current.qp_setup(x)
        except StateError:
            return None
        return self.qp.solve(A, b, v_robots, u_nom)

    def psi(self, x: np.ndarray) -> np.ndarray:
        compiled = self.current or self._by_topology.get(None)
        try:
            return compiled.psi(x)
        except StateError:
            return np.full(self.nc, np.nan)


def robot_indices(world: World) -> np.ndarray:
    return np.flatnonzero(world.kind == ROBOT)
