"""Phase 2 of the tick — the world steps — behind one protocol, and the registry of engines.

An :class:`Engine` moves the B trials of a simulator core (:class:`cbfgen.sim.core.Traffic`, the
(trials, cars) arrays) from t to t + Δt, given what every car decided in phase 1
(:mod:`cbfgen.sim.tick`): the accelerations to compose (the humans' f, the robots' u in the
buffer bound by :meth:`Traffic.bind_run`, the noise) and the humans' lane-change proposals of
docs/design.md §2's rule (in ``traffic.proposal``). It leaves the new state (p, v, the measured a, lanes)
in the core's arrays, the lanes each car left in ``traffic.changed``, and records it as the next
log row. The one tick serves every engine, so one controller runs on all of them.

Engines are found by name in a registry, loaded on first use (so that nothing here imports
:mod:`cbfgen.engines`): ``builtin`` (the core's own step), ``sumo`` (SUMO through libsumo or
TraCI, a straight road or ``cbfgen traffic``'s ring) and ``highway-env``. A new engine is one
module with a factory ``(EngineSetting) -> Engine`` and one line in :data:`ENGINES`, or, from
outside cbfgen, a call of :func:`register_engine`.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Mapping, NamedTuple, Protocol, Sequence

from cbfgen.errors import ObjectiveError
from cbfgen.model import Limits

if TYPE_CHECKING:  # annotations only
    from cbfgen.sim.core import Traffic
    from cbfgen.sim.noise import NoiseBlocks

__all__ = ["Engine", "EngineSetting", "StepOutcome", "EngineFactory", "ENGINES", "register_engine", "make_engine",
           "engine_names"]


class StepOutcome(NamedTuple):
    """What phase 2 of a step did (:meth:`Engine.step`), all trials together."""

    #: lane changes that took place (``traffic.changed`` names them)
    lane_changes: int
    #: cars whose state is NaN or infinite afterwards
    non_finite: int
    #: trials whose leaders changed (``traffic.topology`` says which)
    topology: int
    #: pairs of cars that started touching (``traffic.n_new``, :meth:`Traffic.new_collisions`)
    touching: int
    #: the core's ψ check of the new row (:meth:`Traffic.check`'s count), −1 when not checked
    holding: int


@dataclass(frozen=True)
class EngineSetting:
    """What an engine is made from (its factory's one argument).

    Attributes
    ----------
    scenario : str
        The run's name, in the engine's files and error messages.
    dt, horizon_s : float
        The step and how far the run goes (an external engine sizes its road by it).
    seeds : tuple of int
        Each trial's seed (recorded in an engine's configuration; nothing random is left on in
        the external engines).
    lane_change : {"rule", "sumo"}
        With SUMO on a straight road: who decides the humans' lane changes, docs/design.md §2's rule or
        SUMO's own model. The built-in engine and highway-env refuse "sumo".
    sumo_api : {"auto", "libsumo", "traci"}
        How to talk to SUMO; the other engines refuse anything but "auto".
    limits : Limits
        The robots' limits.
    targets : mapping of str to int
        Target lanes of humans (car name → lane).
    incentive : bool
        Whether the humans' lane changes need docs/design.md §2's incentive.
    ring_m : float
        0: a straight road; > 0: ``cbfgen traffic``'s ring of this length (m).
    idm_form : str or None
        The IDM form every human drives by, when one form is chosen for all (``cbfgen traffic
        --idm``); None when each human's model says.
    """

    scenario: str
    dt: float
    horizon_s: float
    seeds: tuple[int, ...] = (0,)
    lane_change: str = "rule"
    sumo_api: str = "auto"
    limits: Limits = Limits()
    targets: Mapping[str, int] = field(default_factory=dict)
    incentive: bool = True
    ring_m: float = 0.0
    idm_form: str | None = None


class Engine(Protocol):
    """Phase 2 of the tick for B trials of a core: what every run needs from an engine."""

    #: ``summary.json``'s ``engine``: "builtin", "sumo", "highway-env", or a registered name.
    name: str
    #: True when the humans' lane changes come from docs/design.md §2's rule (decided by the core in
    #: phase 1, in ``traffic.proposal``); False when the engine's own lane-change model decides.
    rule_lane_changes: bool

    def start(self, traffic: Traffic, names: Sequence[str]) -> None:
        """Put every trial's cars (named ``names``, in car order) into the engine at the core's
        state, and read back into the core what it made of it."""

    def step(self, traffic: Traffic, k: int, t: float, decided: int, noise: NoiseBlocks | None,
             row: int) -> StepOutcome:
        """Move every trial from t to t + ``traffic.dt``: compose step k's accelerations with
        step k's ``noise`` (logging the humans' f in log row ``row``), apply the ``decided``
        lane-change proposals (with the rule), move, observe (leaders, collisions) and record the
        new state as log row ``row + 1``."""

    def info(self, b: int) -> dict:
        """What trial b's ``summary.json`` records about the engine."""

    def files(self, b: int) -> dict[str, str]:
        """Trial b's input files worth keeping beside its outputs (name -> text)."""

    def close(self) -> None:
        """Release the engine (idempotent)."""


#: An engine's factory: it checks the setting (a one-line :class:`ObjectiveError` for options the
#: engine does not take) and makes the engine; nothing starts before :meth:`Engine.start`.
EngineFactory = Callable[[EngineSetting], Engine]

#: The engines by name: ``"module:attribute"`` of a factory (loaded with importlib on first use),
#: or a factory registered by :func:`register_engine`.
ENGINES: dict[str, str | EngineFactory] = {
    "builtin": "cbfgen.engines.builtin:BuiltinEngine.from_setting",
    "sumo": "cbfgen.engines.sumo:sumo_engine",
    "highway-env": "cbfgen.engines.highway:HighwayEnvEngine.from_setting",
}


def register_engine(name: str, factory: str | EngineFactory) -> None:
    """Make ``name`` an engine: ``cbfgen.sim.RunOptions(engine=name)`` then runs on what
    ``factory(setting)`` returns (an :class:`Engine`). ``factory`` may be a ``"module:attribute"``
    string, imported on first use. Replaces an engine of the same name."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"an engine's name must be a non-empty string, got {name!r}")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ValueError(f"engine {name!r}: the factory must be callable or 'module:attribute', got {factory!r}")
    ENGINES[name] = factory


def engine_names() -> list[str]:
    """The registered engines' names, in registration order."""
    return list(ENGINES)


def _load(reference: str) -> EngineFactory:
    module, _, attribute = reference.partition(":")
    target = importlib.import_module(module)
    for part in attribute.split("."):
        target = getattr(target, part)
    return target


def make_engine(name: str, setting: EngineSetting) -> Engine:
    """The engine ``name`` for ``setting`` (an :class:`ObjectiveError` naming the engines there
    are for an unknown name, and the engine's own for options it does not take)."""
    factory = ENGINES.get(name)
    if factory is None:
        names = engine_names()
        listed = ", ".join(names[:-1]) + f" or {names[-1]}" if len(names) > 1 else names[0]
        raise ObjectiveError(f"unknown engine {name!r}: use {listed}")
    if isinstance(factory, str):
        factory = ENGINES[name] = _load(factory)
    return factory(setting)
