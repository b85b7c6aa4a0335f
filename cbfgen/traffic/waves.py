"""The wave metrics of a ``cbfgen traffic`` run (issue 20, docs/traffic.md "Wave metrics"), after the
warm-up, accumulated step by step (numpy over the cars, nothing kept per car and step).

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
    v, a = np.asarray(v, dtype=float), np.asarray(a, dtype=float)
    m = VEHICLE_MASS_KG
    # v (m a + m g C_r + ½ ρ A C_d v²), in place: a block of a traffic run is 10⁵ car-steps, and
    # numpy's v ** 3 calls pow() per element (it was a twentieth of a traffic step)
    power = m * a
    power += m * GRAVITY_M_S2 * ROLLING_RESISTANCE
    power += 0.5 * AIR_DENSITY_KG_M3 * FRONTAL_AREA_M2 * DRAG_COEFFICIENT * (v * v)
    power *= v
    return power


#: The most steps summed at a time (:meth:`WaveStats.add`).
BLOCK_STEPS = 256
#: A block holds about this many car-steps (at least 8 steps): its arrays stay in cache and its
#: temporaries (64 kB) below malloc's mmap threshold (128 kB), so that they do not fault fresh
#: pages each time (blocks of 256 steps of 300 cars took 2.5 times as long per step as blocks of 27).
BLOCK_CAR_STEPS = 8192


class WaveStats:
    """The wave metrics of one run (module docstring).

    Parameters
    ----------
    humans : int array
        The humans' car indices.
    dt : float
        The time step (s).
    ring_m : float
        The ring's length (m); a leader's position is taken modulo it (across the seam). 0: no ring.
    ell : float
        The car length (m): the bumper gap is p_lead − p − ell.
    engaged_s : float
        When the robots' controllers engaged (the end of the warm-up), the origin of
        ``dissipation_s``.
    a_before, f_before : (N,) array, optional
        The applied accelerations of all cars and the intended ones of the humans in the step
        before the first measured one (the onsets and jerks of the first measured step); None:
        that step has no jerk and a hard brake in it is an onset.
    """

    def __init__(self, humans: np.ndarray, dt: float, ring_m: float, ell: float, engaged_s: float = 0.0,
                 a_before: np.ndarray | None = None, f_before: np.ndarray | None = None):
        self.humans, self.dt, self.ring, self.engaged = np.asarray(humans, dtype=int), float(dt), float(ring_m), \
            float(engaged_s)
        self.ell = float(ell)
        self.samples = 0
        self.car_samples = 0
        self.sum = self.sumsq = self.across = 0.0
        self.min_speed = np.inf
        self.min_gap = np.inf
        self.stopped = 0
        self.onsets = 0
        self.distance_m = 0.0
        self.energy_j = 0.0
        self.jerk = self.jerk_applied = 0.0
        self.jerk_terms = 0
        self.flow = 0.0
        self.t: list[float] = []
        self.sd: list[float] = []
        self._a_prev = None if a_before is None else np.asarray(a_before, dtype=float).copy()
        self._f_prev = None if f_before is None else np.asarray(f_before, dtype=float).copy()
        self._block: list[np.ndarray] | None = None  # v, a, f, p, leader rows of the steps not yet summed
        self._block_t: np.ndarray | None = None
        self._rows = 0
        self._block_rows = BLOCK_STEPS

    def add(self, t: float, v: np.ndarray, a: np.ndarray, f: np.ndarray, p: np.ndarray,
            leader: np.ndarray) -> None:
        """One measured step: the state at ``t`` after it, ``v`` (N,), the applied ``a`` (N,) of
        the step, the intended ``f`` (N,; only the humans' are read) of the step, the positions
        ``p`` (N,) and the leaders (N,; −1 for none).

        The rows are copied into a block of steps (:data:`BLOCK_CAR_STEPS`) and summed a block at a
        time, the gaps included: one vectorised pass instead of some twenty numpy calls a step,
        which had cost ``cbfgen traffic`` two thirds of its step (BENCHMARKS §14)."""
        if self._block is None:
            self._block_rows = max(8, min(BLOCK_STEPS, BLOCK_CAR_STEPS // max(1, np.size(v))))
            self._block = [np.empty((self._block_rows, np.size(row)), dtype=np.asarray(row).dtype)
                           for row in (v, a, f, p, leader)]
            self._block_t = np.empty(self._block_rows)
        k, (V, A, F, P, L) = self._rows, self._block
        V[k], A[k], F[k], P[k], L[k] = v, a, f, p, leader
        self._block_t[k] = t
        self._rows = k + 1
        if self._rows == self._block_rows:
            self._flush()

    def _min_gap(self, P: np.ndarray, L: np.ndarray) -> float:
        """The smallest bumper gap of the block's rows (inf when no car has a leader).

        Only the minimum is kept, so no gap array is made: the gaps ahead ≥ 0 and, across the
        seam of a ring (ahead < 0, the leader one ring further), ahead + ring are minimised
        apart, with masked reductions (a ``where`` over the block took 9 µs a step, half a
        traffic step of 300 cars' new work)."""
        rows, cars = P.shape
        has = L >= 0
        index = np.where(has, L, np.arange(cars, dtype=L.dtype)) + (np.arange(rows) * cars)[:, None]
        ahead = np.take(P, index)
        ahead -= P
        if self.ring > 0:
            behind = ahead < 0.0
            across = np.min(ahead, where=has & behind, initial=np.inf) + self.ring
            ahead_min = np.min(ahead, where=has & ~behind, initial=np.inf)
            return float(min(across, ahead_min)) - self.ell
        return float(np.min(ahead, where=has, initial=np.inf)) - self.ell

    def _flush(self) -> None:
        """Add the block's rows to the totals (in step order) and empty it."""
        k, self._rows = self._rows, 0
        if not k:
            return
        V, A, F_all, P, L = (buffer[:k] for buffer in self._block)
        F = np.take(F_all, self.humans, axis=1)
        dt = self.dt
        self.samples += k
        self.car_samples += V.size
        row_sums = V.sum(axis=1)
        self.sum += float(row_sums.sum())
        self.sumsq += float(np.einsum("ij,ij->", V, V))
        sd = V.std(axis=1)
        self.across += float(sd.sum())
        self.t.extend(self._block_t[:k].tolist())
        self.sd.extend(sd.tolist())
        self.flow += float(row_sums.sum()) / self.ring * 3600.0
        self.min_speed = min(self.min_speed, float(V.min()))
        self.stopped += int(np.count_nonzero(V < STOPPED_BELOW_M_S))
        self.min_gap = min(self.min_gap, self._min_gap(P, L))
        hard = A < HARD_BRAKE_M_S2
        before = np.empty_like(hard)
        before[1:] = A[:-1] >= HARD_BRAKE_M_S2
        before[0] = True if self._a_prev is None else self._a_prev >= HARD_BRAKE_M_S2  # no step before: an onset
        self.onsets += int(np.count_nonzero(hard & before))
        self.distance_m += float(row_sums.sum()) * dt
        power = tractive_power(V, A)
        self.energy_j += float(np.maximum(power, 0.0, out=power).sum()) * dt
        if self.humans.size:
            A_h = np.take(A, self.humans, axis=1)
            jerk, applied = float(np.abs(np.diff(F, axis=0)).sum()), float(np.abs(np.diff(A_h, axis=0)).sum())
            first = 0 if self._a_prev is not None and self._f_prev is not None else 1
            if not first:  # the step before the block: the last of the previous block, or of the warm-up
                jerk += float(np.abs(F[0] - self._f_prev).sum())
                applied += float(np.abs(A_h[0] - self._a_prev[self.humans]).sum())
            self.jerk += jerk / dt
            self.jerk_applied += applied / dt
            self.jerk_terms += self.humans.size * (k - first)
        self._a_prev, self._f_prev = A[k - 1].copy(), F[k - 1].copy()

    def dissipation(self) -> float | None:
        """Seconds after the robots engaged until the across-car sd stays below the threshold."""
        self._flush()
        sd = np.asarray(self.sd)
        if not sd.size or sd[-1] >= DISSIPATED_BELOW_M_S:
            return None
        above = np.flatnonzero(sd >= DISSIPATED_BELOW_M_S)
        since = self.engaged if not above.size else self.t[above[-1] + 1]
        return max(0.0, since - self.engaged)

    def summary(self, collisions: int) -> dict:
        """The ``waves`` entry (``collisions``: those that began after the warm-up)."""
        self._flush()
        n = max(1, self.car_samples)
        mean = self.sum / n
        vkm = self.distance_m / 1000.0
        dissipation = self.dissipation()
        return {
            "speed_std": _r(np.sqrt(max(0.0, self.sumsq / n - mean * mean))),
            "speed_std_across_cars": _r(self.across / max(1, self.samples)),
            "mean_speed": _r(mean), "min_speed": _r(self.min_speed + 0.0) if self.samples else None,
            "stopped_share": _r(self.stopped / n),
            "throughput_veh_per_h": _r(self.flow / max(1, self.samples)),
            "hard_brakes_per_vkm": _r(self.onsets / vkm) if vkm > 0 else None,
            "hard_brake_onsets": int(self.onsets),
            "energy_per_vkm": _r(self.energy_j / 1000.0 / vkm) if vkm > 0 else None,
            "human_jerk": _r(self.jerk / self.jerk_terms) if self.jerk_terms else None,
            "human_jerk_applied": _r(self.jerk_applied / self.jerk_terms) if self.jerk_terms else None,
            "min_gap": _r(self.min_gap) if np.isfinite(self.min_gap) else None,
            "collisions": int(collisions),
            "dissipation_s": None if dissipation is None else _r(dissipation),
            "vehicle_km": _r(vkm),
            "samples": int(self.samples),
            "thresholds": {"hard_brake_m_s2": HARD_BRAKE_M_S2, "stopped_below_m_s": STOPPED_BELOW_M_S,
                           "dissipated_below_m_s": DISSIPATED_BELOW_M_S},
        }


def _r(x: float) -> float:
    return round(float(x), 6) + 0.0  # no -0.0
