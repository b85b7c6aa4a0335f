"""The wave ring's options of ``cbfgen traffic`` (issue 20, docs/traffic.md): the humans' IDM set,
the start, the perturbation, the robots' nominal controller, and their checks.

Every check is a one-line :class:`~cbfgen.errors.ObjectiveError` naming the option;
:func:`check_ring_options` is the whole set, called by :meth:`TrafficSpec.validate`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from cbfgen.errors import ObjectiveError
from cbfgen.model import CAR_LENGTH_M, IDM, IDM_PARAMS, IDM_SETS, Limits
from cbfgen.sim.controllers import NOMINAL_CONTROLLERS

__all__ = ["HUMAN_KEYS", "STARTS", "Perturbation", "human_model", "parse_perturbation", "check_ring_options",
           "controller_name"]

#: The keys ``--humans SET,k=v`` may override: IDM's five parameters and δ.
HUMAN_KEYS = (*IDM_PARAMS, "delta")
#: ``--start``'s values.
STARTS = ("equilibrium", "uniform")


def _bad(message: str):
    raise ObjectiveError(message)


def human_model(text: str, form: str = "standard") -> IDM:
    """The humans' IDM of ``--humans SET[,k=v,...]``: the named set of
    :data:`cbfgen.model.IDM_SETS` with the overrides, in IDM ``form``.

    Raises
    ------
    ObjectiveError
        One line naming ``--humans``: an unknown set or key, a value that is not a number or is
        outside its range (v0, T, a_max, b_max > 0, s0 ≥ 0, δ a whole number ≥ 1), a key given twice.
    """
    parts = [p.strip() for p in str(text).split(",")]
    name, overrides = parts[0], parts[1:]
    if name not in IDM_SETS:
        _bad(f"--humans: unknown parameter set {name!r} (known: {', '.join(IDM_SETS)}; "
             "overrides as --humans flow,T=1.2)")
    base = IDM_SETS[name](form=form)
    values = {k: getattr(base, k) for k in HUMAN_KEYS}
    seen = set()
    for item in overrides:
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or key not in HUMAN_KEYS:
            _bad(f"--humans: {item!r} is not k=v with k one of {', '.join(HUMAN_KEYS)}")
        if key in seen:
            _bad(f"--humans: {key} is given twice")
        seen.add(key)
        try:
            value = float(raw)
        except ValueError:
            _bad(f"--humans: {key}={raw.strip()!r} is not a number")
        low_ok = value >= 0.0 if key == "s0" else value > 0.0
        if not (math.isfinite(value) and low_ok):
            _bad(f"--humans: {key} must be {'>= 0' if key == 's0' else '> 0'} and finite, got {raw.strip()}")
        if key == "delta" and (value != int(value) or value < 1):
            _bad(f"--humans: delta must be a whole number >= 1, got {raw.strip()}")
        values[key] = int(value) if key == "delta" else value
    return IDM(**values, form=form)


@dataclass(frozen=True)
class Perturbation:
    """``--perturb CAR,T,DECEL,DURATION``: car ``car`` brakes at ``decel`` m/s² (a positive
    magnitude) from ``t`` s for ``duration`` s, in place of its own acceleration."""

    car: int
    t: float
    decel: float
    duration: float

    def active(self, t: float) -> bool:
        """Whether the step starting at ``t`` is in the perturbation (t ≤ · < t + duration)."""
        return self.t - 1e-9 <= t < self.t + self.duration - 1e-9


def parse_perturbation(value) -> Perturbation | None:
    """A :class:`Perturbation` from ``"CAR,T,DECEL,DURATION"``, a 4-sequence or a Perturbation
    (None stays None); only its form is checked here (:func:`check_ring_options` the ranges)."""
    if value is None or isinstance(value, Perturbation):
        return value
    parts = value.split(",") if isinstance(value, str) else list(value)
    if len(parts) != 4:
        _bad(f"--perturb takes CAR,T,DECEL,DURATION (four numbers), got {value!r}")
    try:
        car = float(parts[0])
        t, decel, duration = (float(x) for x in parts[1:])
    except (TypeError, ValueError):
        _bad(f"--perturb takes CAR,T,DECEL,DURATION (four numbers), got {value!r}")
    if not (math.isfinite(car) and car == int(car)):
        _bad(f"--perturb: CAR must be a car index, got {parts[0]}")
    return Perturbation(int(car), t, decel, duration)


def controller_name(controller) -> str:
    """The name a summary gives the robots' nominal controller: its option value, or the
    callable's name."""
    if isinstance(controller, str):
        return controller
    return getattr(controller, "__name__", type(controller).__name__)


def check_ring_options(spec) -> None:
    """The checks of the wave ring's options of ``spec`` (a :class:`TrafficSpec`), one line each.

    The humans' set and its overrides; the robots' controller; the start and its speed (a
    ``uniform`` start must fit: the even gap M/n − ℓ of the fullest lane at least the humans' s0,
    its speed in [0, min(v0, the robots' v_max)]); ``--accel-noise`` ≥ 0; ``--warmup`` in
    [0, horizon); the perturbation's car on the ring, its window inside the run, its braking
    positive.
    """
    model = human_model(spec.humans, "standard") if spec.humans is not None else None
    c = spec.robot_controller
    if isinstance(c, str):
        if c not in NOMINAL_CONTROLLERS:
            _bad(f"--robot-controller must be one of {', '.join(NOMINAL_CONTROLLERS)}, got {c!r}")
    elif not callable(c):
        _bad(f"robot_controller must be one of {', '.join(NOMINAL_CONTROLLERS)} or a callable, got {c!r}")
    if spec.fs_speed is not None and not (math.isfinite(spec.fs_speed) and spec.fs_speed > 0):
        _bad(f"--fs-speed must be positive, got {spec.fs_speed}")
    if spec.start not in STARTS:
        _bad(f"--start must be one of {', '.join(STARTS)}, got {spec.start!r}")
    if spec.start_speed is not None:
        if spec.start != "uniform":
            _bad("--start-speed needs --start uniform (an equilibrium start chooses its own speed)")
        limit = min(Limits().v_max, model.v0 if model is not None else 25.0)
        if not (math.isfinite(spec.start_speed) and 0.0 <= spec.start_speed <= limit):
            _bad(f"--start-speed must be in [0, {limit:g}] m/s (the humans' lowest desired speed and the robots' "
                 f"v_max), got {spec.start_speed:g}")
    if spec.start == "uniform":
        per_lane = -(-int(spec.cars) // int(spec.lanes))
        s0 = model.s0 if model is not None else IDM.normal().s0
        gap = spec.ring_m / per_lane - CAR_LENGTH_M
        if gap < s0:
            _bad(f"--start uniform does not fit: {per_lane} cars in a lane of {spec.ring_m:g} m are "
                 f"{gap:.3g} m apart (bumper gap), below the humans' s0 = {s0:g} m")
    if spec.accel_noise is not None and not (math.isfinite(spec.accel_noise) and spec.accel_noise >= 0):
        _bad(f"--accel-noise must be >= 0 (a standard deviation in m/s²), got {spec.accel_noise}")
    if not (math.isfinite(spec.warmup_s) and spec.warmup_s >= 0):
        _bad(f"--warmup must be >= 0, got {spec.warmup_s}")
    if spec.warmup_s >= spec.horizon_s:
        _bad(f"--warmup {spec.warmup_s:g} s leaves nothing of the --horizon {spec.horizon_s:g} s to measure")
    p = parse_perturbation(spec.perturb)
    if p is not None:
        if not 0 <= p.car < spec.cars:
            _bad(f"--perturb: car {p.car} is not on the ring (cars 0 … {spec.cars - 1})")
        if not (math.isfinite(p.decel) and p.decel > 0):
            _bad(f"--perturb: DECEL must be a positive braking magnitude (m/s²), got {p.decel:g}")
        if not (math.isfinite(p.duration) and p.duration > 0):
            _bad(f"--perturb: DURATION must be positive, got {p.duration:g}")
        if not (math.isfinite(p.t) and 0.0 <= p.t and p.t + p.duration <= spec.horizon_s):
            _bad(f"--perturb: {p.t:g} s + {p.duration:g} s is outside the run (0 … {spec.horizon_s:g} s)")
