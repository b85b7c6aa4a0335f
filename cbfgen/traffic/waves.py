"""The wave metrics of a ``cbfgen traffic`` run (issue 20, docs/traffic.md "Wave metrics"), after the
warm-up, accumulated step by step (one pass of the simulator core's C over the cars a step,
``cbf_wave_step``; nothing kept per car and step).

:class:`WaveStats` is given, for every measured step, the state after it — speeds ``v``, the
accelerations ``a`` applied in it, the humans' intended (noise-free model) accelerations ``f``,
the positions and leaders (from which it takes the bumper gaps) — and makes the ``waves`` entry
of ``summary.json``:

- ``speed_std``: the standard deviation of the speeds over every car and measured sample;
  ``speed_std_across_cars``: the mean over the samples of the across-car standard deviation;
- ``mean_speed``, ``min_speed``; ``stopped_share``: the share of car-samples slower than
  :data:`STOPPED_BELOW_M_S`; ``throughput_veh_per_h``: density × speed on the ring (Σ v / M), all
  lanes, averaged over the samples;
- ``hard_brakes_per_vkm``: onsets of braking harder than :data:`HARD_BRAKE_M_S2` (a car's applied
  a < −2 m/s² in a step after one with a ≥ −2 m/s²; a car already braking hard when the
  measurement starts is an onset) per vehicle-km travelled (Σ v Δt, all cars);
- ``energy_per_vkm`` (kJ per vehicle-km): the positive tractive power of :func:`tractive_power`
  integrated over the steps, all cars, per vehicle-km;
- ``human_jerk``: the humans' mean |jerk| (m/s³) of their intended acceleration, |f_k − f_{k−1}|/Δt,
  and ``human_jerk_applied`` of their applied one (with the acceleration noise);
- ``min_gap`` (m): the smallest bumper gap of any car to its leader; ``collisions``: the
  collisions that began after the warm-up;
- ``dissipation_s``: how long after the robots engage (the end of the warm-up) the across-car
  standard deviation falls below :data:`DISSIPATED_BELOW_M_S` for good (every later sample below
  it), or None when the last sample is not below it.
"""
from __future__ import annotations

import numpy as np

from cbfgen.sim.core import core_library

__all__ = ["WaveStats", "tractive_power", "HARD_BRAKE_M_S2", "STOPPED_BELOW_M_S", "DISSIPATED_BELOW_M_S",
           "VEHICLE_MASS_KG", "FRONTAL_AREA_M2", "ROLLING_RESISTANCE", "DRAG_COEFFICIENT", "AIR_DENSITY_KG_M3",
           "GRAVITY_M_S2"]

#: A hard brake is an applied acceleration below this (m/s²).
HARD_BRAKE_M_S2 = -2.0
#: A car slower than this (m/s) counts as stopped.
STOPPED_BELOW_M_S = 0.5
#: The waves count as dissipated once the across-car speed sd stays below this (m/s).
DISSIPATED_BELOW_M_S = 0.5
#: The power model's vehicle (Flow's ``PowerDemandModel``, flow/energy_models/power_demand.py, the
#: open benchmark's energy model): mass (kg), frontal area (m²), rolling resistance and
#: aerodynamic drag coefficients, air density (kg/m³) and gravity (m/s²).
VEHICLE_MASS_KG = 2041.0
FRONTAL_AREA_M2 = 3.2
ROLLING_RESISTANCE = 0.0027
DRAG_COEFFICIENT = 0.4
AIR_DENSITY_KG_M3 = 1.225
GRAVITY_M_S2 = 9.807


def tractive_power(v, a) -> np.ndarray:
    """The power at the wheels (W) on a level road: P = m a v + m g C_r v + ½ ρ A C_d v³
    (Flow's power-demand model, the coefficients of this module).

    Parameters
    ----------
    v, a : array_like
        Speed (m/s) and acceleration (m/s²).

    Returns
    -------
    ndarray
        P (W); negative while braking (:class:`WaveStats` integrates only P > 0: no recuperation).
    """
    v, a = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(a, dtype=float))
    shape = v.shape
    v, a = np.ascontiguousarray(v.ravel()), np.ascontiguousarray(a.ravel())
    out = np.empty(v.size)
    core_library().cbf_tractive_power(v.size, v.ctypes.data, a.ctypes.data, _POWER.ctypes.data, out.ctypes.data)
    return out.reshape(shape)


#: P = v (c₀ a + c₁ + c₂ v²): the coefficients of :func:`tractive_power` (the core's ``cbf_wheel_power``).
_POWER = np.array([VEHICLE_MASS_KG, VEHICLE_MASS_KG * GRAVITY_M_S2 * ROLLING_RESISTANCE,
                   0.5 * AIR_DENSITY_KG_M3 * FRONTAL_AREA_M2 * DRAG_COEFFICIENT])
#: The thresholds the core is given: hard brake, stopped.
_LIMITS = np.array([HARD_BRAKE_M_S2, STOPPED_BELOW_M_S])
#: The slots of the core's accumulator (``cbf_wave_step``'s ``CBF_W_*``, in its order).
_SLOTS = ("samples", "car_samples", "sum", "sumsq", "across", "min_speed", "stopped", "min_gap", "onsets",
          "distance_m", "energy_j", "jerk", "jerk_applied", "jerk_terms")


class WaveStats:
    """The wave metrics of B trials in lockstep (module docstring); B = 1 for one run.

    Parameters
    ----------
    humans : int array
        The humans' car indices: (H,) for one trial, (B, H) for B trials (within each trial).
    dt : float
        The time step (s).
    ring_m : float
        The ring's length (m); a leader's position is taken modulo it (across the seam). 0: no ring.
    ell : float
        The car length (m): the bumper gap is p_lead − p − ell.
    engaged_s : float
        When the robots' controllers engaged (the end of the warm-up), the origin of
        ``dissipation_s``.
    a_before, f_before : array, optional
        The applied accelerations of all cars ((N,) or (B, N)) and the intended ones of the humans
        ((H,) or (B, H)) in the step before the first measured one (the onsets and jerks of the
        first measured step); None: that step has no jerk and a hard brake in it is an onset.
    """

    def __init__(self, humans: np.ndarray, dt: float, ring_m: float, ell: float, engaged_s: float = 0.0,
                 a_before: np.ndarray | None = None, f_before: np.ndarray | None = None):
        self.humans = np.ascontiguousarray(np.atleast_2d(humans), dtype=np.intc)
        self.B = B = self.humans.shape[0]
        self.dt, self.ring, self.ell, self.engaged = float(dt), float(ring_m), float(ell), float(engaged_s)
        self._acc = np.zeros((B, len(_SLOTS)))
        self._acc[:, _SLOTS.index("min_speed")] = self._acc[:, _SLOTS.index("min_gap")] = np.inf
        self.t: list[float] = []
        self._sd: list[np.ndarray] = []  # each step's across-car sd of every trial, (B,)
        # the step before, which the core overwrites with each step's (None: not given)
        self._a_prev = None if a_before is None else np.array(np.atleast_2d(a_before), dtype=float)
        self._f_prev = (np.zeros(self.humans.shape) if f_before is None
                        else np.array(np.atleast_2d(f_before), dtype=float))
        self._have_a, self._have_f = a_before is not None, f_before is not None
        self._lib = core_library()
        self._bound: tuple | None = None

    def add(self, t: float, v: np.ndarray, a: np.ndarray, f: np.ndarray, p: np.ndarray,
            leader: np.ndarray) -> None:
        """One measured step: the state at ``t`` after it, ``v`` ((N,) or (B, N)), the applied
        ``a`` of the step, the intended ``f`` of the step (only the humans' are read), the
        positions ``p`` and the leaders (−1 for none). (A run whose rows live in the same arrays
        every step binds them once instead: :meth:`bind`, :meth:`step`.)"""
        rows = [np.ascontiguousarray(np.atleast_2d(x), dtype=float) for x in (v, a, f, p)]
        rows.append(np.ascontiguousarray(np.atleast_2d(leader), dtype=np.intc))
        self.bind(*rows)
        self.step(t)

    def bind(self, v: np.ndarray, a: np.ndarray, f: np.ndarray, p: np.ndarray, leader: np.ndarray) -> None:
        """Read every :meth:`step` from these (B, N) arrays (contiguous; float64, ``leader`` int32):
        a run's rows, which its engine overwrites in place each step."""
        shape = (self.B, v.shape[-1])
        for x, dtype in ((v, np.float64), (a, np.float64), (f, np.float64), (p, np.float64), (leader, np.intc)):
            if x.dtype != dtype or not x.flags.c_contiguous or x.shape != shape:
                raise ValueError(f"WaveStats.bind needs contiguous {shape} {np.dtype(dtype).name} arrays")
        self._bound = (v, a, f, p, leader)  # kept alive: the core is given their addresses
        if self._a_prev is None:
            self._a_prev, self._have_a = np.empty(shape), False
        self._sd_out = np.empty(self.B)
        self._args = (self.B, shape[1], *(x.ctypes.data for x in self._bound), self.humans.shape[1],
                      self.humans.ctypes.data, self.ring, self.ell, self.dt, _POWER.ctypes.data, _LIMITS.ctypes.data)
        self._state = (self._a_prev.ctypes.data, self._f_prev.ctypes.data, self._acc.ctypes.data,
                       self._sd_out.ctypes.data)

    def step(self, t: float) -> None:
        """One measured step from the bound arrays (:meth:`add`), at ``t`` after it.

        One call of the core's ``cbf_wave_step``, one pass over the cars of every trial (the
        addresses were taken once, in :meth:`bind`): the numpy version, some twenty passes over
        blocks of steps, cost a traffic run of 300 cars a quarter of its step (BENCHMARKS §14)."""
        self._lib.cbf_wave_step(*self._args, self._have_a, self._have_f, *self._state)
        self._sd.append(self._sd_out.copy())
        self.t.append(t)
        self._have_a = self._have_f = True

    @property
    def bound(self) -> bool:
        """Whether :meth:`bind` has been given the rows."""
        return self._bound is not None

    @property
    def sd(self) -> np.ndarray:
        """The across-car speed sd of every measured step, (steps, B)."""
        return np.array(self._sd).reshape(len(self._sd), self.B)

    def total(self, name: str, b: int = 0):
        """Trial b's total ``name`` (``samples``, ``min_gap``, … :data:`_SLOTS`)."""
        value = self._acc[b, _SLOTS.index(name)]
        return float(value) if name in ("sum", "sumsq", "across", "min_speed", "min_gap", "distance_m",
                                        "energy_j", "jerk", "jerk_applied") else int(value)

    def __getattr__(self, name: str):
        """Trial 0's totals by name (``samples``, ``min_gap``, … :data:`_SLOTS`)."""
        if name in _SLOTS:
            return self.total(name)
        raise AttributeError(name)

    def dissipation(self, b: int = 0) -> float | None:
        """Seconds after the robots engaged until trial b's across-car sd stays below the threshold."""
        sd = self.sd[:, b] if self._sd else np.zeros(0)
        if not sd.size or sd[-1] >= DISSIPATED_BELOW_M_S:
            return None
        above = np.flatnonzero(sd >= DISSIPATED_BELOW_M_S)
        since = self.engaged if not above.size else self.t[above[-1] + 1]
        return max(0.0, since - self.engaged)

    def summary(self, collisions: int, b: int = 0) -> dict:
        """Trial b's ``waves`` entry (``collisions``: those that began after the warm-up)."""
        total = self.total
        samples, n = total("samples", b), max(1, total("car_samples", b))
        mean = total("sum", b) / n
        vkm = total("distance_m", b) / 1000.0
        dissipation = self.dissipation(b)
        jerk_terms, min_gap = total("jerk_terms", b), total("min_gap", b)
        return {
            "speed_std": _r(np.sqrt(max(0.0, total("sumsq", b) / n - mean * mean))),
            "speed_std_across_cars": _r(total("across", b) / max(1, samples)),
            "mean_speed": _r(mean), "min_speed": _r(total("min_speed", b) + 0.0) if samples else None,
            "stopped_share": _r(total("stopped", b) / n),
            "throughput_veh_per_h": _r(total("sum", b) / self.ring * 3600.0 / max(1, samples)) if self.ring > 0
            else None,
            "hard_brakes_per_vkm": _r(total("onsets", b) / vkm) if vkm > 0 else None,
            "hard_brake_onsets": total("onsets", b),
            "energy_per_vkm": _r(total("energy_j", b) / 1000.0 / vkm) if vkm > 0 else None,
            "human_jerk": _r(total("jerk", b) / jerk_terms) if jerk_terms else None,
            "human_jerk_applied": _r(total("jerk_applied", b) / jerk_terms) if jerk_terms else None,
            "min_gap": _r(min_gap) if np.isfinite(min_gap) else None,
            "collisions": int(collisions),
            "dissipation_s": None if dissipation is None else _r(dissipation),
            "vehicle_km": _r(vkm),
            "samples": samples,
            "thresholds": {"hard_brake_m_s2": HARD_BRAKE_M_S2, "stopped_below_m_s": STOPPED_BELOW_M_S,
                           "dissipated_below_m_s": DISSIPATED_BELOW_M_S},
        }


def _r(x: float) -> float:
    return round(float(x), 6) + 0.0  # no -0.0
