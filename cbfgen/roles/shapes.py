"""Objectives compiled once per *shape* (which cars an objective has, who leads whom) and their θ
built by name: what the flow study's planner and the role controller (:mod:`.role_control`)
share.

An objective built in code for a configuration met at run time (a flow-study configuration, a
role objective's instance) is compiled through cbfgen's on-disk cache the first time its shape
is met; a shape whose constraints do not derive (no robot can influence one of them there) is
remembered as having none, so it is not derived again every step.
"""
from __future__ import annotations

from typing import Callable, Hashable, Mapping

import numpy as np

from cbfgen.build import CompiledObjective, compile_objective
from cbfgen.errors import ObjectiveError
from cbfgen.model.objective import Objective

__all__ = ["CompiledShapes", "theta_rows"]


class CompiledShapes:
    """The compiled objective of every shape met, made on demand.

    Parameters
    ----------
    build : callable
        ``build(key)`` -> the :class:`~cbfgen.model.objective.Objective` of the shape ``key``.
    backend : {"c", "python"}
    cache_dir : path, optional
        cbfgen's compile cache (:func:`cbfgen.build.cache_root`).
    keep : type, optional
        The errors that leave a shape without code (kept in :attr:`failures`); any other
        :class:`~cbfgen.errors.ObjectiveError` propagates. Default every ObjectiveError (the flow
        study's planner, whose configurations may not derive); a role objective keeps only
        :class:`~cbfgen.errors.UninfluencedError`, so that a user error in any of its shapes is
        the one line ``cbfgen compile`` prints (issue 23).

    Attributes
    ----------
    failures : dict
        Shape -> the one-line reason it has no compiled objective.
    errors : dict
        Shape -> the error itself (its message and location).
    """

    def __init__(self, build: Callable[[Hashable], Objective], backend: str = "c", cache_dir=None,
                 keep: type = ObjectiveError):
        self._build, self.backend, self.cache_dir, self.keep = build, backend, cache_dir, keep
        self._compiled: dict[Hashable, CompiledObjective | None] = {}
        self.failures: dict[Hashable, str] = {}
        self.errors: dict[Hashable, ObjectiveError] = {}  # the same, the errors themselves

    def get(self, key: Hashable) -> CompiledObjective | None:
        """The compiled objective of shape ``key``, or None where its objective does not build
        or derive (an error of type ``keep``, kept in :attr:`failures`; any other propagates)."""
        if key not in self._compiled:
            try:
                self._compiled[key] = compile_objective(self._build(key), backend=self.backend,
                                                        cache_dir=self.cache_dir)
            except self.keep as exc:  # e.g. no robot can influence a constraint in this shape
                self._compiled[key], self.failures[key], self.errors[key] = None, str(exc), exc
        return self._compiled[key]

    def __len__(self) -> int:
        return sum(c is not None for c in self._compiled.values())


def theta_rows(compiled: CompiledObjective, values: Mapping[str, float | np.ndarray], n: int = 1) -> np.ndarray:
    """θ of ``n`` instances, (n, NP): the manifest's defaults, with ``values`` by parameter name
    (a scalar for every row or an (n,) array of one value per row); names the objective does
    not have are ignored (one table of values serves every shape)."""
    rows = np.tile(np.array([p["default"] for p in compiled.manifest["params"]], dtype=float), (n, 1))
    for column, param in enumerate(compiled.manifest["params"]):
        if param["name"] in values:
            rows[:, column] = values[param["name"]]
    return rows
