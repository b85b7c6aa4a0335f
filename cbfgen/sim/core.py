"""The simulator core: the state of B trials of N cars and docs/design.md §2's tick, run in C.

:class:`Traffic` holds every array of the world as (trials, cars) numpy arrays and one
``cbf_world`` struct of pointers to them (declared once, in ``core.h``; the ctypes side is
generated from it); the per-car loops of a step (leaders, IDM, lane changes, motion, collisions)
are the C functions of ``core.c``, built once into cbfgen's cache.
A step is a handful of calls whatever the number of trials, so Monte-Carlo trials run in
lockstep at the cost of one. Single runs are B = 1 (:class:`cbfgen.sim.world.World`).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import signal
import threading
from pathlib import Path

import numpy as np

from cbfgen.build import build_shared_library, cache_root
from cbfgen.model import HUMAN_PARAMS
from cbfgen.sim.core_struct import structures

__all__ = ["Traffic", "idm_acceleration", "ROBOT", "HUMAN", "BACKGROUND", "ABSENT", "core_library",
           "IDM_NONE", "IDM_PAPER", "IDM_STANDARD", "IDM_NONNEGATIVE", "IDM_FORM_CODES", "CORE_IDM_FORMS",
           "NO_FREE_ROAD",
           "CORE_HEADER", "CORE_STRUCTS"]

ROBOT, HUMAN, BACKGROUND, ABSENT = 0, 1, 2, -1
#: From this many cars (trials × cars) on, the long core calls watch for Ctrl-C (Traffic._watched).
WATCHED_CARS = 100_000

#: A car's ``idm`` flag (core.c's CBF_IDM_*): not driven by the core's IDM, or driven by it in
#: docs/design.md §2's (the paper's) form or in IDM's standard form (s* = s0 + max(0, v T + v Δv/root)).
#: IDM_NONNEGATIVE is the paper's s* floored at 0, s* = max(0, s0 + v T + v Δv/root): a form of the
#: core's alone (no model declares it, nothing derives it), for a cap that must not brake behind
#: a leader pulling away (the flow planner's guard).
IDM_NONE, IDM_PAPER, IDM_STANDARD, IDM_NONNEGATIVE = 0, 1, 2, 3
#: The flag of each :data:`cbfgen.model.IDM_FORMS` entry.
IDM_FORM_CODES = {"paper": IDM_PAPER, "standard": IDM_STANDARD}
#: The forms the core's IDM evaluates (``form=`` of :func:`idm_acceleration` and the IDM jobs).
CORE_IDM_FORMS = {**IDM_FORM_CODES, "nonnegative": IDM_NONNEGATIVE}
#: A desired speed v0 that leaves only IDM's interaction term: v/v0 = 0 exactly, so the core's IDM
#: is a_max (1 − (s*/s)²) behind a leader and a_max without one (for a cap that must not depend
#: on a desired speed, such as the flow planner's guard).
NO_FREE_ROAD = float("inf")
_SOURCE = Path(__file__).with_name("core.c")
#: The structs of core.c, declared once, in this header; their ctypes Structures are generated
#: from it (:mod:`cbfgen.sim.core_struct`), so the two sides cannot drift apart.
CORE_HEADER = Path(__file__).with_name("core.h")
_lib = None

_dbl = ctypes.POINTER(ctypes.c_double)
_int = ctypes.POINTER(ctypes.c_int)
#: The ctypes Structure of every struct of core.h, by its C name.
CORE_STRUCTS = structures(CORE_HEADER)
_World, _IdmJob = CORE_STRUCTS["cbf_world"], CORE_STRUCTS["cbf_idm_job"]


def core_library(cache_dir=None) -> ctypes.CDLL:
    """core.c built with cbfgen's C flags into ``<cache>/simcore-<hash>/`` (once) and loaded."""
    global _lib
    if _lib is not None:
        return _lib
    # The cache key covers both files the build reads (core.c includes core.h).
    digest = hashlib.sha256()
    for path in (_SOURCE, CORE_HEADER):
        data = path.read_bytes()
        digest.update(f"{path.name}\0{len(data)}\0".encode())
        digest.update(data)
    folder = cache_root(cache_dir) / f"simcore-{digest.hexdigest()[:16]}"
    if not (folder / "libcore.so").exists():
        folder.mkdir(parents=True, exist_ok=True)
        for path in (CORE_HEADER, _SOURCE):  # the header first: core.c is never there without it
            staging = folder / f".{path.name}.{os.getpid()}"
            shutil.copyfile(path, staging)
            staging.replace(folder / path.name)
    lib = ctypes.CDLL(str(build_shared_library(folder, "core")))
    ref = ctypes.POINTER(_World)
    for name, args, res in (("cbf_observe", [ref], ctypes.c_int), ("cbf_human_idm", [ref], None),
                            ("cbf_decide", [ref, ctypes.c_double], ctypes.c_int),
                            ("cbf_apply", [ref, ctypes.c_double], ctypes.c_int),
                            ("cbf_integrate", [ref], ctypes.c_int),
                            ("cbf_state_vector", [ref, _dbl], None),
                            ("cbf_compose", [ref, ctypes.c_int, ctypes.c_void_p], None),
                            ("cbf_record", [ref, ctypes.c_int], None),
                            ("cbf_idm_cars", [ref, ctypes.POINTER(_IdmJob)], None),
                            ("cbf_tick_decide", [ref, ctypes.c_double, ctypes.c_int], ctypes.c_int),
                            ("cbf_tick_step", [ref, ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_int,
                                               ctypes.c_int, _int], None),
                            ("cbf_check", [ref, ctypes.c_int], ctypes.c_int),
                            ("cbf_watch_interrupts", [ctypes.c_int], ctypes.c_int),
                            ("cbf_idm_array", [ctypes.c_int, _dbl, _dbl, _dbl, _dbl, _dbl, _dbl, ctypes.c_double,
                                               _dbl, _dbl, ctypes.c_int, _dbl], None),
                            ("cbf_tractive_power", [ctypes.c_int] + [ctypes.c_void_p] * 4, None),
                            # addresses as ints (c_void_p): called every step, no array conversion
                            ("cbf_wave_step", [ctypes.c_int] * 2 + [ctypes.c_void_p] * 5
                             + [ctypes.c_int, ctypes.c_void_p] + [ctypes.c_double] * 3 + [ctypes.c_void_p] * 2
                             + [ctypes.c_int] * 2 + [ctypes.c_void_p] * 4, None)):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    _lib = lib
    return lib


def _ptr(array: np.ndarray):
    kind = _dbl if array.dtype == np.float64 else _int
    return array.ctypes.data_as(kind)


def idm_acceleration(v, v0, T, s0, a_max, b_max, delta=4, gap=None, v_lead=None, form="paper") -> np.ndarray:
    """docs/design.md §2's IDM for arrays of cars (the core's formula), in the ``form`` of
    :class:`cbfgen.model.IDM` ("paper" or "standard", or the core's "nonnegative":
    :data:`CORE_IDM_FORMS`); ``gap=None`` or NaN entries mean no leader. Parameters broadcast
    against ``v``; ``v0=NO_FREE_ROAD`` drops the free-road term."""
    code = CORE_IDM_FORMS[form]  # KeyError for an unknown form
    v = np.ascontiguousarray(v, dtype=float)
    shape = v.shape
    gap = np.full(shape, np.nan) if gap is None else gap
    v_lead = np.zeros(shape) if v_lead is None else v_lead
    args = [np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), shape)) for x in
            (v, v0, T, s0, a_max, 2.0 * np.sqrt(np.asarray(a_max, dtype=float) * np.asarray(b_max, dtype=float)))]
    gap, v_lead = (np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), shape)) for x in (gap, v_lead))
    out = np.empty(shape)
    core_library().cbf_idm_array(v.size, *(_ptr(x) for x in args), float(delta), _ptr(gap), _ptr(v_lead),
                                 code, _ptr(out))
    return out


class Traffic:
    """B trials of N cars in lockstep, with docs/design.md §2's rules.

    Parameters
    ----------
    kind : (B, N) int array
        ROBOT, HUMAN, BACKGROUND or ABSENT (a car slot that trial does not use).
    lane : (B, N) int array
        Lanes 1 … ``lanes`` (1 is the leftmost).
    p, v : (B, N) float arrays
        Initial positions (m, centres) and speeds (m/s).
    lanes : int
    ell, dt : float
        Car length (m) and time step (s).
    human : dict of (B, N) arrays
        The humans' true parameters ``v0, T, s0, a_max, b_max, delta, s_min, dv_th`` (any value
        where not a human); ``idm`` (B, N): the humans the core drives by IDM, by form
        (:data:`IDM_PAPER`, :data:`IDM_STANDARD`; a bool True is the paper's form), else
        :data:`IDM_NONE`.
    incentive : bool
        Whether humans need z^I to change lanes; without it only ``target`` humans move.
    target : (B, N) int array, optional
        Target lanes (0: none) for ``incentive=False``.
    lane_change_interval_s : float
        A human changes lanes at most once per this interval (s).
    ring : float
        0 (default): a straight road. > 0: a ring road of this length (m); positions must be in
        [0, ring) and stay there (a car through the seam re-enters at 0), the front-most car of
        a lane follows the rear-most one across the seam (gap p_lead + ring − p − ℓ), and the
        lane-change neighbours and collisions wrap too. A lone car in a lane has no leader.

    Attributes
    ----------
    p, v, a, lane, last_change : (B, N) arrays
        The state, updated in place by the step functions.
    leader : (B, N) int array
        Each car's leader (−1 none), valid after :meth:`observe`.
    f : (B, N) array
        The IDM humans' model accelerations, after :meth:`human_idm`.
    acc : (B, N) array
        The accelerations :meth:`integrate` applies (the caller fills them).
    """

    def __init__(self, kind, lane, p, v, lanes: int, ell: float, dt: float, human: dict,
                 incentive: bool = True, target=None, lane_change_interval_s: float = 2.0, cache_dir=None,
                 ring: float = 0.0):
        self._lib = core_library(cache_dir)
        i32 = np.intc
        self.kind = np.ascontiguousarray(kind, dtype=i32)
        self.B, self.N = self.kind.shape
        shape = (self.B, self.N)
        self.lanes, self.ell, self.dt = int(lanes), float(ell), float(dt)
        self.lane = np.ascontiguousarray(lane, dtype=i32).copy()
        self.p = np.ascontiguousarray(p, dtype=float).copy()
        self.v = np.ascontiguousarray(v, dtype=float).copy()
        self.ring = float(ring)
        if not (np.isfinite(self.ring) and self.ring >= 0.0):
            raise ValueError(f"a ring road's length must be finite and >= 0, got {ring}")
        if self.ring > 0.0:
            present = self.kind != ABSENT
            if np.any(present & ~((self.p >= 0.0) & (self.p < self.ring))):
                raise ValueError(f"on a ring of {self.ring:g} m every position must be in [0, {self.ring:g})")
        self.a = np.zeros(shape)
        self.last_change = np.full(shape, -np.inf)
        self.params = {k: np.ascontiguousarray(np.broadcast_to(human[k], shape), dtype=float).copy()
                       for k in HUMAN_PARAMS}
        self.idm = np.ascontiguousarray(np.broadcast_to(human["idm"], shape), dtype=i32).copy()
        self.target = np.zeros(shape, dtype=i32) if target is None else np.ascontiguousarray(target, dtype=i32)
        self.order = np.ascontiguousarray(np.tile(np.arange(self.N, dtype=i32), (self.B, 1)))
        self.lane_start = np.zeros((self.B, self.lanes + 2), dtype=i32)
        self.leader = np.full(shape, -2, dtype=i32)  # "unknown", so the first observe sets every leader
        self.topology = np.zeros(self.B, dtype=i32)
        self.f = np.full(shape, np.nan)
        self.acc = np.zeros(shape)
        self.proposal = np.zeros(shape, dtype=i32)
        self.changed = np.zeros(shape, dtype=i32)
        self.touching = np.zeros(shape, dtype=i32)
        self.n_touching = np.zeros(self.B, dtype=i32)
        self.new_pairs = np.zeros(shape, dtype=i32)
        self.n_new = np.zeros(self.B, dtype=i32)
        self._scratch = np.zeros(shape, dtype=i32)
        self._jobs: list = []  # idm_each_step's, computed by every tick_decide
        self._psi = None  # bind_psi's arrays
        self._tick_out = np.zeros(5, dtype=i32)
        self._tick_out_ptr = _ptr(self._tick_out)
        self.incentive = bool(incentive)
        self.lane_change_interval_s = float(lane_change_interval_s)
        self.prepare()
        self.observe()
        # Pairs touching at t = 0 count when the first step finds them touching (as every
        # pair that touches after a step it did not touch before).
        self.n_new[:] = 0
        self.n_touching[:] = 0

    def prepare(self) -> None:
        """(Re)bind the struct to the arrays; call after changing :attr:`params` (noise draws)."""
        P = self.params
        P["root"] = 2.0 * np.sqrt(P["a_max"] * P["b_max"])
        s = _World()
        s.B, s.N, s.lanes, s.ell, s.dt = self.B, self.N, self.lanes, self.ell, self.dt
        s.lc_interval, s.incentive = self.lane_change_interval_s, int(self.incentive)
        s.ring = self.ring
        for name, array in (("kind", self.kind), ("idm", self.idm), ("target", self.target), ("p", self.p),
                            ("v", self.v), ("a", self.a), ("last_change", self.last_change), ("lane", self.lane),
                            ("order", self.order), ("lane_start", self.lane_start), ("leader", self.leader),
                            ("topology", self.topology), ("f", self.f), ("acc", self.acc),
                            ("proposal", self.proposal), ("changed", self.changed), ("touching", self.touching),
                            ("n_touching", self.n_touching), ("new_pairs", self.new_pairs), ("n_new", self.n_new),
                            ("scratch", self._scratch), *((k, P[k]) for k in ("v0", "T", "s0", "a_max", "root",
                                                                              "delta", "s_min", "dv_th"))):
            setattr(s, name, _ptr(array))
        self._struct = s
        self._ref = ctypes.byref(s)
        if getattr(self, "_run", None) is not None:
            self.bind_run(*self._run)
        self._bind_jobs()
        self._bind_psi()

    # -- the tick ------------------------------------------------------------------------------
    def observe(self) -> int:
        """Sort, leaders, collisions after the state changed; the number of trials whose
        leaders changed (:attr:`topology` says which).

        The first sort of a large road is the core's one long call (a second for 5,000,000 cars
        from car order): on the main thread, with Python's own SIGINT handler, Ctrl-C stops it at
        once and raises KeyboardInterrupt (the cars are then in a valid order, not sorted: observe
        again before stepping)."""
        return self._watched(self._lib.cbf_observe, self._ref)

    def _watched(self, fn, *args) -> int:
        """``fn(*args)``, a core call that returns -1 when SIGINT stopped it (issue 23): on a road
        of 100,000 cars or more, on the main thread, with Python's own SIGINT handler, the core
        watches SIGINT during the call (cbf_watch_interrupts) and KeyboardInterrupt is raised
        when one came; otherwise a plain call (the signal is then Python's, after the call)."""
        if self.B * self.N < WATCHED_CARS or threading.current_thread() is not threading.main_thread() or \
                signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            return fn(*args)
        self._lib.cbf_watch_interrupts(1)
        try:
            result = fn(*args)
        finally:
            interrupted = self._lib.cbf_watch_interrupts(0)
        if interrupted or result < 0:
            raise KeyboardInterrupt
        return result

    def human_idm(self) -> np.ndarray:
        """:attr:`f` of the IDM humans at the current state."""
        self._lib.cbf_human_idm(self._ref)
        return self.f

    def decide(self, t: float) -> int:
        """The humans' lane-change decisions at t into :attr:`proposal`; their number."""
        return self._lib.cbf_decide(self._ref, t)

    def apply(self, t: float) -> int:
        """Apply :attr:`proposal` in car order, each re-checked; :attr:`changed` holds the lanes
        left. ``t`` is recorded as the time of the change."""
        return self._lib.cbf_apply(self._ref, t)

    def integrate(self) -> int:
        """Move every car by :attr:`acc` over one step (stopping rather than reversing); the
        number of cars whose state is then NaN or infinite."""
        return self._lib.cbf_integrate(self._ref)

    def state_vector(self, x: np.ndarray) -> None:
        """Fill ``x`` ((B, 3N) float64, C-contiguous) with p, v, a of every car in car order:
        the state vector of the generated code."""
        self._lib.cbf_state_vector(self._ref, _ptr(x))

    def idm_cars(self, cars: np.ndarray, v0, T, s0, a_max, b_max, delta: float = 4.0,
                 clip: tuple[float, float] = (-np.inf, np.inf), form: str = "paper") -> np.ndarray:
        """IDM of the cars ``cars`` ((B, M), −1 to skip) with (B, M) parameters, behind their
        leaders, clipped to ``clip`` (the robots' nominal driver within their limits), in the
        IDM ``form`` (a key of :data:`CORE_IDM_FORMS`)."""
        return self.bind_idm_cars(cars, v0, T, s0, a_max, b_max, delta, clip, form)()

    def bind_idm_cars(self, cars: np.ndarray, v0, T, s0, a_max, b_max, delta: float = 4.0,
                      clip: tuple[float, float] = (-np.inf, np.inf), form: str = "paper"):
        """:meth:`idm_cars` as a zero-argument callable that returns its (B, M) output array,
        the arguments converted once. ``v0`` may be a (B, M) float64 array that the caller
        changes in place between calls (a desired speed that changes during a run)."""
        job, keep = self._idm_job(cars, v0, T, s0, a_max, b_max, delta, clip, form)
        fn, ref, job_ref, out = self._lib.cbf_idm_cars, self._ref, ctypes.byref(job), keep[-1]

        def idm() -> np.ndarray:
            fn(ref, job_ref)
            return out

        idm.keep = (job, keep)  # alive as long as the callable
        return idm

    def idm_each_step(self, cars: np.ndarray, v0, T, s0, a_max, b_max, delta: float = 4.0,
                      clip: tuple[float, float] = (-np.inf, np.inf), form: str = "paper") -> np.ndarray:
        """The (B, M) array of :meth:`idm_cars` that every :meth:`tick_decide` refreshes on the
        state at its t (the robots' nominal drivers, at no cost per step from Python)."""
        job, keep = self._idm_job(cars, v0, T, s0, a_max, b_max, delta, clip, form)
        self._jobs.append((job, keep))
        self._bind_jobs()
        return keep[-1]

    def _idm_job(self, cars, v0, T, s0, a_max, b_max, delta, clip, form="paper"):
        code = CORE_IDM_FORMS[form]  # KeyError for an unknown form
        cars = np.ascontiguousarray(cars, dtype=np.intc)
        shape = cars.shape
        v0 = v0 if isinstance(v0, np.ndarray) and v0.shape == shape and v0.dtype == np.float64 \
            and v0.flags.c_contiguous else np.ascontiguousarray(np.broadcast_to(v0, shape), dtype=float)
        T, s0, a_max = (np.ascontiguousarray(np.broadcast_to(x, shape), dtype=float) for x in (T, s0, a_max))
        root = np.ascontiguousarray(np.broadcast_to(2.0 * np.sqrt(np.asarray(a_max) * np.asarray(b_max)), shape),
                                    dtype=float)
        out = np.full(shape, np.nan)
        keep = (cars, v0, T, s0, a_max, root, out)
        job = _IdmJob(shape[1], _ptr(cars), _ptr(v0), _ptr(T), _ptr(s0), _ptr(a_max), _ptr(root), float(delta),
                      float(clip[0]), float(clip[1]), _ptr(out), code)
        return job, keep

    def _bind_jobs(self) -> None:
        jobs = (_IdmJob * len(self._jobs))(*(job for job, _ in self._jobs)) if self._jobs else None
        self._job_array = jobs  # alive as long as the struct points at it
        self._struct.n_jobs = len(self._jobs)
        self._struct.jobs = ctypes.cast(jobs, ctypes.POINTER(_IdmJob)) if jobs is not None else None

    # -- a run's loop ---------------------------------------------------------------------------
    def bind_run(self, robots: np.ndarray, noise_cars: np.ndarray, x: np.ndarray, u: np.ndarray, log: dict) -> None:
        """Give the core a run's robots, noisy cars, state vector ((B, 3N)), the buffer of the
        robots' accelerations ((B, R)) and the logs (``p``, ``v``, ``a``, ``lane``, ``f``:
        (steps + 1, B, N) float64 arrays) for :meth:`compose` and :meth:`record`."""
        robots, noise_cars = (np.ascontiguousarray(a, dtype=np.intc) for a in (robots, noise_cars))
        self._run = (robots, noise_cars, x, u, log)  # alive as long as the struct points at them
        s = self._struct
        s.R, s.robots, s.W, s.noise_cars = robots.size, _ptr(robots), noise_cars.size, _ptr(noise_cars)
        s.x, s.u = _ptr(x), _ptr(u)
        for name in ("p", "v", "a", "lane", "f"):
            setattr(s, f"log_{name}", _ptr(log[name]))

    def compose(self, k: int, noise: int | None) -> None:
        """:attr:`acc` of step k: the humans' :attr:`f` (logged), the robots' u (the buffer
        bound by :meth:`bind_run`), 0 for background cars, plus the noise at address ``noise``
        ((B, W) float64, or None)."""
        self._lib.cbf_compose(self._ref, k, noise)

    def tick_decide(self, t: float, decide: bool) -> int:
        """Phase 1 of a step for the core's part, one call: :meth:`human_idm`, then (when
        ``decide``) :meth:`decide` at t; the number of lane-change proposals."""
        if self.B * self.N < WATCHED_CARS:  # a plain call: the wrapper is a tenth of a small world's step
            return self._lib.cbf_tick_decide(self._ref, t, decide)
        return self._watched(self._lib.cbf_tick_decide, self._ref, t, decide)

    def tick_step(self, k: int, noise: int | None, t_next: float, apply: bool) -> list[int]:
        """Phase 2 of step k on the built-in engine, one call: :meth:`compose`, :meth:`apply`
        at ``t_next`` (when ``apply``), :meth:`integrate`, :meth:`observe` and :meth:`record`
        of row k + 1, and :meth:`check` of it when ψ is bound and no leader changed. Returns
        [lane changes applied, non-finite cars, trials whose leaders changed, new touching
        pairs, :meth:`check`'s count or −1 when not checked]."""
        self._lib.cbf_tick_step(self._ref, k, noise, t_next, apply, self._psi is not None, self._tick_out_ptr)
        return self._tick_out.tolist()

    def bind_psi(self, nc: int, log_psi: np.ndarray, met: np.ndarray, holds: np.ndarray) -> None:
        """Let :meth:`check` evaluate ψ in the core: ``nc`` constraints, logged into ``log_psi``
        ((steps + 1, B, nc) float64), with the trials' ``met`` and ``holds`` flags ((B,) intc).
        Each trial's function is set by :meth:`set_psi` (before the first check)."""
        fn, theta = np.zeros(self.B, dtype=np.uintp), np.zeros(self.B, dtype=np.uintp)
        self._psi = (nc, fn, theta, log_psi, met, holds)
        self._bind_psi()

    def set_psi(self, b: int, function: int, theta: np.ndarray) -> None:
        """Trial b's ψ: the address of a generated ``<name>_psi`` and its θ array (kept alive
        by the caller)."""
        self._psi[1][b], self._psi[2][b] = function, theta.ctypes.data

    def check(self, k: int) -> int:
        """ψ of every trial at row k (recorded) into the log (NaN where it cannot be
        evaluated); the ``holds`` flags of :meth:`bind_psi` for the trials not yet met where
        every ψ ≥ 0. Their number."""
        return self._lib.cbf_check(self._ref, k)

    def _bind_psi(self) -> None:
        if self._psi is None:
            return
        nc, fn, theta, log_psi, met, holds = self._psi
        s, size_t = self._struct, ctypes.POINTER(ctypes.c_size_t)
        s.nc, s.psi_fn, s.psi_theta = nc, fn.ctypes.data_as(size_t), theta.ctypes.data_as(size_t)
        s.log_psi, s.met, s.holds = _ptr(log_psi), _ptr(met), _ptr(holds)

    def record(self, k: int) -> None:
        """Log the state as row k and fill the state vector."""
        self._lib.cbf_record(self._ref, k)

    @property
    def robots(self) -> np.ndarray:
        """The robots' car indices bound by :meth:`bind_run` (the order of the u buffer's columns)."""
        return self._run[0]

    @property
    def noise_cars(self) -> np.ndarray:
        """The noisy cars' indices bound by :meth:`bind_run` (the order of a noise row's columns)."""
        return self._run[1]

    @property
    def events(self) -> int:
        """New touching pairs, all trials, in the last :meth:`observe`."""
        return self._struct.events

    # -- reading the state --------------------------------------------------------------------
    def lane_members(self, b: int, lane: int) -> np.ndarray:
        """Trial b's cars in ``lane``, front to back (as of the last :meth:`observe`)."""
        start = self.lane_start[b]
        return self.order[b, start[lane]:start[lane + 1]]

    def new_collisions(self, b: int) -> list[tuple[int, int]]:
        """The pairs of trial b that started touching in the last :meth:`observe`, in order."""
        return [divmod(int(code), self.N) for code in self.new_pairs[b, :self.n_new[b]]]

    def touching_pairs(self, b: int) -> set[tuple[int, int]]:
        return {divmod(int(code), self.N) for code in self.touching[b, :self.n_touching[b]]}
