"""Phase 1 for the humans the core does not drive: every model other than IDM, from the code
cbfgen generates for it (``<name>_human_accel``, docs/design.md §2: "the simulator moves every human by
its own declared model").

A model is an expression of the cars it reads, resolved for the leader relations of the
moment, so the code is per topology: when the leaders change, the objective is re-resolved for
the new topology (:meth:`cbfgen.model.objective.Objective.for_topology`) and its models-only code
compiled through the cache (:func:`cbfgen.build.compile_human_models`), as the controller does
for its derivation. The models run with the humans' true parameters: a user model's declared
defaults, except those it declares ``noise=`` for, which under ``--noise`` are the trial's draws
(:attr:`cbfgen.sim.world.World.model_theta`, docs/design.md §7); the controller keeps its nominal θ.
"""
from __future__ import annotations

import numpy as np

from cbfgen.build import compile_human_models
from cbfgen.errors import ModelError, ObjectiveError
from cbfgen.sim.world import World

__all__ = ["HumanModels", "HumanModelError"]

_WHY = {-1: "a state entry is NaN or infinite", -2: "its bumper gap to its leader is not positive",
        -3: "the model gives a NaN or infinite acceleration", -4: "a NULL argument"}


class HumanModelError(ObjectiveError):
    """A human's model that cannot be evaluated during a run (named: car, step, model)."""


class HumanModels:
    """The generated models of one trial's non-IDM humans.

    Parameters
    ----------
    objective : Objective
        The scenario's objective (its θ layout and the declared models).
    world : World
        The trial; its non-IDM humans are ``world.human_idx`` minus ``world.idm_humans``, their
        true parameters θ's defaults overridden by ``world.model_theta``.
    x : (3N,) array
        The trial's state vector, filled by the core before every step.
    backend : {"c", "python"}
    cache_dir : path, optional
    """

    def __init__(self, objective, world: World, x: np.ndarray, backend: str = "c", cache_dir=None):
        self.objective, self.world, self.x = objective, world, x
        self.backend, self.cache_dir = backend, cache_dir
        humans = list(world.human_idx)
        self.cars = np.array([i for i in humans if i not in set(world.idm_humans)], dtype=int)
        self.slots = np.array([humans.index(i) for i in self.cars], dtype=int)  # their entries of f
        # the true θ: the defaults, with the trial's drawn user-model parameters (the controller's is its own)
        self.theta = np.array([world.model_theta.get(p.name, p.default) for p in objective.params], dtype=float)
        self.f = np.zeros(len(humans))
        self._by_topology: dict[tuple, object] = {}
        self._evaluate = None
        self._key = None
        self.compiles = 0

    def __bool__(self) -> bool:
        return self.cars.size > 0

    def update_topology(self, leaders: np.ndarray, step: int, t: float) -> None:
        """Use the code of the world's current leader relations (compiled on first use)."""
        key = tuple(leaders.tolist())
        if key == self._key:
            return
        if key not in self._by_topology:
            world = self.world
            lanes = {n: int(lane) for n, lane in zip(world.names, world.lane)}
            positions = {n: float(p) for n, p in zip(world.names, world.p)}
            try:
                compiled = compile_human_models(self.objective.for_topology(lanes=lanes, positions=positions),
                                                backend=self.backend, cache_dir=self.cache_dir)
            except ModelError as exc:
                raise HumanModelError(f"step {step} (t = {t:.2f} s): human {exc.car}'s {exc.model} model cannot be "
                                      f"evaluated for the topology the run reached: {exc}") from None
            self.compiles += 1
            self._by_topology[key] = compiled.bind_human_accel(self.x, self.theta, self.f)
        self._evaluate, self._key = self._by_topology[key], key

    def _culprit(self, code: int) -> int:
        """The human a failed evaluation is about (for a gap: the one touching its leader)."""
        world = self.world
        if code == -2:
            leader = world.traffic.leader[world.b]
            for i in self.cars:
                j = leader[i]
                if j >= 0 and world.p[j] - world.p[i] - world.ell <= 0.0:
                    return int(i)
        return int(self.cars[0])

    def accelerations(self, step: int, t: float) -> np.ndarray:
        """f of the non-IDM humans (in :attr:`cars` order) at the state in x."""
        code = self._evaluate()
        f = self.f[self.slots]
        if code != 0 or not np.isfinite(f).all():
            bad = int(self.cars[np.flatnonzero(~np.isfinite(f))[0]]) if code == 0 else self._culprit(code)
            model = self.objective.models[self.world.names[bad]].type_name
            why = _WHY.get(code, f"status {code}") if code else _WHY[-3]
            raise HumanModelError(f"step {step} (t = {t:.2f} s): human {self.world.names[bad]}'s {model} model "
                                  f"cannot be evaluated: {why}")
        return f
