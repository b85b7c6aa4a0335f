"""Typed configuration of a run (never dicts)."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["NoiseConfig", "RunOptions"]


@dataclass(frozen=True)
class NoiseConfig:
    """The noise of docs/design.md §7: standard deviations of normal draws.

    Model parameters are drawn once per human at the start; the acceleration noise is added to
    every applied human acceleration (and, with ``background=True``, to background cars').
    """

    s0: float = 0.2  # m
    v0: float = 2.0  # m/s
    a_max: float = 0.1  # m/s²
    b_max: float = 0.1  # m/s²
    T: float = 0.1  # s
    accel: float = 0.2  # m/s², per step
    background: bool = False


@dataclass(frozen=True)
class RunOptions:
    """Options of one simulation run.

    Attributes
    ----------
    seed : int
        Seed of the one ``numpy.random.Generator`` every draw of the run comes from.
    noise : NoiseConfig or None
        None: a noise-free run.
    influence : bool
        False: the robots do not influence; they follow ``baseline``.
    baseline : {"hold", "idm"}
        What robots that do not influence do: hold their initial speed (the counterfactual of
        docs/design.md §6), or drive IDM with the normal parameters (the control of docs/design.md §7).
    horizon_s : float or None
        Overrides the scenario's horizon.
    generated : {"c", "python"}
        Which generated code evaluates A, b and ψ (the C built as a shared library, or the
        Python module).
    qp : {"clarabel", "c"}
        Who solves the QP: Clarabel (docs/design.md §4), or the generated C controller's dual
        active-set solver (needs ``generated="c"``).
    engine : {"builtin", "sumo", "highway-env"}
        Who steps the world: cbfgen's integrator, SUMO (:mod:`cbfgen.engines.sumo`) or highway-env
        (:mod:`cbfgen.engines.highway`, its humans driven by its IDM and MOBIL).
    precision : {"double", "single"} or None
        Of the robots' generated controller: their A, b (and, with ``qp="c"``, the whole C
        controller) from the double or the single-precision build; None: the scenario's own
        (``Scenario(precision=)``, double by default). ψ, the objective check and the humans'
        models are always evaluated in double.
    lane_change : {"rule", "sumo"}
        With SUMO: the humans change lanes by docs/design.md §2's rule (applied through TraCI) or by
        SUMO's own lane-change model. The built-in engine always uses the rule.
    sumo_api : {"auto", "libsumo", "traci"}
        How to talk to SUMO; "auto" prefers the in-process libsumo.
    """

    seed: int = 0
    noise: NoiseConfig | None = None
    influence: bool = True
    baseline: str = "hold"
    horizon_s: float | None = None
    generated: str = "c"
    qp: str = "clarabel"
    engine: str = "builtin"
    precision: str | None = None
    lane_change: str = "rule"
    sumo_api: str = "auto"
