"""The cars as an objective file sees them: :class:`CarHandle`, the ``P`` of a user model
(:class:`ParamView`), and the topology a model is being resolved for.

A scenario's own cars are never changed after they are declared: a model is resolved for a
topology (the declared one, or another from :meth:`Objective.for_topology`) with that topology
bound to a :class:`contextvars.ContextVar` (:func:`resolving`), which is where the handles'
``leader`` and ``lane`` look first. A handle reaches its scenario only through the scenario's
``_symbol``, ``_leaders`` and ``_handles``, so this module does not import :mod:`cbfgen.authoring.dsl`.
"""
from __future__ import annotations

import contextlib
import contextvars
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Iterator, Mapping, Sequence

from cbfgen.errors import ObjectiveError, caller_location
from cbfgen.model import Car, Kind

if TYPE_CHECKING:  # for the annotations only: dsl imports this module
    from cbfgen.authoring.dsl import Scenario

__all__ = ["CarHandle", "ParamView", "resolving", "resolving_topology"]


@dataclass(frozen=True)
class _Topology:
    """The cars and leaders a model is being resolved for."""

    cars: Mapping[str, Car]
    leaders: Mapping[str, str | None]


# Bound only by :func:`resolving`, while a scenario runs a user's model function, so that every
# handle it reaches (``me``, ``me.leader`` and the handles the objective file captured) reports
# the topology being resolved; context-local, so concurrent resolutions do not see each other's.
_RESOLVING: contextvars.ContextVar[_Topology | None] = contextvars.ContextVar("cbfgen_topology", default=None)


@contextlib.contextmanager
def resolving(cars: Iterable[Car], leaders: Mapping[str, str | None]) -> Iterator[None]:
    """Bind the topology of ``cars`` and ``leaders`` while a model is resolved for it.

    Parameters
    ----------
    cars : iterable of Car
        The cars of the topology, with their lanes and positions.
    leaders : mapping of str to str or None
        Each car's leader in that topology.

    Notes
    -----
    The previous binding is restored on leaving, also when a user's model raises, so that a
    failed resolution leaves no topology bound.
    """
    token = _RESOLVING.set(_Topology({c.name: c for c in cars}, dict(leaders)))
    try:
        yield
    finally:
        _RESOLVING.reset(token)


def resolving_topology() -> _Topology | None:
    """The topology bound by :func:`resolving` now, or None outside a resolution."""
    return _RESOLVING.get()


class CarHandle:
    """A car as an objective file sees it: symbols ``p``, ``v`` and, for humans, ``f`` and ``jerk``.

    The symbols are SymPy or CasADi SX, as the scenario's spelling.
    """

    def __init__(self, scenario: "Scenario", car: Car):
        self._scenario = scenario
        self._car = car

    name = property(lambda self: self._car.name)
    kind = property(lambda self: self._car.kind)

    def _topology(self) -> _Topology | None:
        # By name, not by scenario: a model function of a Scenario.variant (a deep copy) still
        # holds the original's handles, which name the same cars.
        topology = _RESOLVING.get()
        return topology if topology is not None and self.name in topology.cars else None

    @property
    def lane(self) -> int:
        """The car's lane: the declared one, or inside a model the topology being resolved."""
        topology = self._topology()
        return self._car.lane if topology is None else topology.cars[self.name].lane

    @property
    def p(self):
        """Position along the lane (m)."""
        return self._scenario._symbol(f"p_{self.name}")

    @property
    def v(self):
        """Speed (m/s)."""
        return self._scenario._symbol(f"v_{self.name}")

    @property
    def f(self):
        """A human's model acceleration f(x) (m/s²); level 2 in the order of ψ."""
        self._only_human("f")
        return self._scenario._symbol(f"f_{self.name}")

    @property
    def jerk(self):
        """A human's jerk ḟ (m/s³); a ψ containing it is its own constraint (b = 0)."""
        self._only_human("jerk")
        return self._scenario._symbol(f"j_{self.name}")

    j = jerk

    @property
    def a(self):
        raise ObjectiveError(
            f"{self.name}.a is the measured acceleration, which only the derivation rules use: "
            f"write a human's acceleration as {self.name}.f",
            caller_location(),
        )

    @property
    def leader(self) -> "CarHandle | None":
        """The nearest car ahead in the same lane, from the lanes and positions declared (inside
        a model: those of the topology the model is resolved for)."""
        topology = self._topology()
        name = (self._scenario._leaders() if topology is None else topology.leaders)[self.name]
        return None if name is None else self._scenario._handles[name]

    def _only_human(self, attr: str) -> None:
        if self.kind is not Kind.HUMAN:
            raise ObjectiveError(
                f"{self.name} is a {self.kind.value} car: only humans have .{attr}",
                caller_location(),
            )

    def __repr__(self) -> str:
        return f"<{self.kind.value} {self.name} lane {self.lane}>"


class ParamView:
    """``P.k`` inside a user model: the parameter ``k_<car>`` in the scenario's spelling."""

    def __init__(self, scenario: "Scenario", car: str, names: Sequence[str]):
        self._scenario, self._car, self._names = scenario, car, tuple(names)

    def __getattr__(self, base: str):
        if base.startswith("_") or base not in self._names:
            raise ObjectiveError(
                f"the model of {self._car} has no parameter {base!r} (it has {list(self._names)})",
                caller_location(),
            )
        return self._scenario._symbol(f"{base}_{self._car}")
