"""The cars of a ``cbfgen traffic`` run: N cars on a ring road of K lanes, a share of them robots.

Every draw comes from one ``numpy.random.Generator(seed)``, in a fixed order that does not depend
on the robot share, so that runs at different shares (``--compare``, the counterfactual
``--robot-share 0``) are on the same draws — the same lanes, order, desired speeds and noise —
and differ only in which cars are robots:

1. lanes: a random permutation of the cars dealt round-robin over the lanes (lane sizes differ
   by at most one), each lane's cars in the order of the permutation;
2. robots: a second permutation, its first round(F N) cars are the robots;
3. desired speeds U(25, 40) m/s and lane-change thresholds Δv_th U(2, 5) m/s for every car
   (docs/design.md §7);
4. with noise, docs/design.md §7's N(0, σ) on s0, v0, a_max, b_max, T of every car
   (:func:`cbfgen.sim.noise.draw_human_params`; the robots keep the nominal values);
5. each lane's phase: where on the ring its first car stands, U(0, M).

Humans drive the normal IDM at their desired speed (true parameters noisy with ``noise``;
the nominal ones are what a controller is told), with the lane-change space threshold
s_min = s0 + ℓ (docs/design.md §7). Robots drive the normal IDM at their desired speed capped at the
robots' v_max where no role objective controls them. The start is docs/design.md §7's "lane speed = the
slowest car" on a ring: every car of a lane at the lane's slowest desired speed and at its own
equilibrium gap; when the lane is too short for those gaps, the speed at which the equilibrium
gaps fill the lane exactly (bisection), and when it is longer, the surplus shared equally.

The wave ring's options (issue 20, :mod:`.ring`): ``humans`` gives every car the nominal IDM of a
named set (v0 included; the desired speeds are still drawn, so the later draws do not move), and
``start="uniform"`` spaces each lane's cars evenly (gap M/n − ℓ) at ``start_speed``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbfgen.errors import ObjectiveError
from cbfgen.model import CAR_LENGTH_M, IDM, IDM_FORMS, IDM_PARAMS, Limits, equilibrium_gap
from cbfgen.output.memory import physical_memory, size_text, too_big
from cbfgen.sim.config import NoiseConfig
from cbfgen.sim.core import HUMAN, ROBOT
from cbfgen.sim.noise import draw_human_params
from cbfgen.traffic.ring import check_ring_options, human_model

#: What a car costs in memory besides its records: the core's (B, N) arrays and the draws.
PER_CAR_BYTES = 600.0

__all__ = ["TrafficSpec", "TrafficDraw", "draw_traffic", "equilibrium_gaps", "CARS_PER_KM_PER_LANE"]

#: The default density: the ring is long enough for about this many cars per km per lane.
CARS_PER_KM_PER_LANE = 25.0
NORMAL = IDM.normal()


@dataclass(frozen=True)
class TrafficSpec:
    """What ``cbfgen traffic`` runs (its command-line options).

    Attributes
    ----------
    cars, lanes : int
    robot_share : float
        In [0, 1]; round(share × cars) cars are robots.
    length_m : float or None
        The ring's length; None: ``cars / (25 per km × lanes)`` km.
    horizon_s, dt : float
    seed : int
    noise : bool
        docs/design.md §7's noise on the humans' IDM parameters and accelerations.
    idm_form : {"standard", "paper"}
        The form of IDM every car drives (robots without an instance too).
    record_every_s : float
        Interval of the recorded trajectory (the simulation steps every ``dt``).
    humans : str or None
        ``--humans SET[,k=v,...]``: every human drives this IDM set (v0 included), the robots'
        IDM too; None: the normal set at the drawn desired speeds (the default).
    start : {"equilibrium", "uniform"}
        The start (docs/traffic.md): equilibrium gaps at each lane's slowest desired speed, or
        evenly spaced at ``start_speed``.
    start_speed : float or None
        The uniform start's speed (m/s; None: 0).
    accel_noise : float or None
        σ (m/s²) of N(0, σ²) on every human's acceleration every step; None: docs/design.md §7's
        0.2 with ``noise``, none without.
    perturb : str, tuple or Perturbation, optional
        ``CAR,T,DECEL,DURATION``: car CAR brakes at DECEL m/s² from T for DURATION s.
    warmup_s : float
        Seconds excluded from the wave statistics; the robots' controller (nominal and objective)
        engages at its end and they drive the humans' IDM before.
    robot_controller : {"idm", "followerstopper", "pi-saturation"} or callable
        The robots' nominal controller (:mod:`cbfgen.sim.controllers`); a callable
        ``fn(t, gap, v, v_lead) -> u`` on (R,) arrays.
    fs_speed : float or None
        FollowerStopper's desired speed U (m/s); None: the ring's uniform equilibrium speed.
    """

    cars: int
    lanes: int = 3
    robot_share: float = 0.0
    length_m: float | None = None
    horizon_s: float = 60.0
    dt: float = 0.01
    seed: int = 0
    noise: bool = False
    idm_form: str = "standard"
    record_every_s: float = 0.1
    humans: str | None = None
    start: str = "equilibrium"
    start_speed: float | None = None
    accel_noise: float | None = None
    perturb: object = None
    warmup_s: float = 0.0
    robot_controller: object = "idm"
    fs_speed: float | None = None

    @property
    def ring_m(self) -> float:
        if self.length_m is not None:
            return float(self.length_m)
        return 1000.0 * self.cars / (CARS_PER_KM_PER_LANE * self.lanes)

    @property
    def robots(self) -> int:
        return int(round(self.robot_share * self.cars))

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    @property
    def human_model(self) -> IDM | None:
        """The humans' IDM of ``humans`` (None: the normal set at the drawn desired speeds)."""
        return None if self.humans is None else human_model(self.humans, self.idm_form)

    @property
    def accel_sd(self) -> float:
        """σ of the humans' acceleration noise (0: none)."""
        if self.accel_noise is not None:
            return float(self.accel_noise)
        return NoiseConfig().accel if self.noise else 0.0

    @property
    def warmup_steps(self) -> int:
        """The steps of the warm-up: step k is measured, and the robots engaged, from k = warmup_steps."""
        return int(round(self.warmup_s / self.dt))

    def bytes_needed(self) -> float:
        """The bytes of the run's records (:class:`cbfgen.traffic.log.RunLog`: p and v as float32, the
        lane and whether controlled, every ``record_every_s``; two int64 counts a step) and of its
        cars (:data:`PER_CAR_BYTES` each), as a float (``horizon_s / dt`` may be past any int)."""
        steps = self.horizon_s / self.dt
        samples = self.horizon_s / self.record_every_s + 1
        # + the core's and the draws' arrays: about 50 doubles a car (state, parameters, order,
        # leaders, scratch, the draws), measured: 2,000,000 cars peak at 1.1 GB
        return float(samples) * self.cars * (4 + 4 + 1 + 1) + 16.0 * steps + PER_CAR_BYTES * self.cars

    def validate(self) -> None:
        """One-line :class:`ObjectiveError` for options that cannot make a traffic."""
        def bad(message):
            raise ObjectiveError(message)

        if isinstance(self.lanes, bool) or int(self.lanes) != self.lanes or self.lanes < 1:
            bad(f"--lanes must be a whole number >= 1, got {self.lanes}")
        if int(self.cars) != self.cars or self.cars < 1:
            bad(f"--cars must be a whole number >= 1, got {self.cars}")
        if not (np.isfinite(self.robot_share) and 0.0 <= self.robot_share <= 1.0):
            bad(f"--robot-share must be in [0, 1], got {self.robot_share}")
        if not (np.isfinite(self.ring_m) and self.ring_m > 0):
            bad(f"--length must be positive, got {self.ring_m}")
        for name, value in (("--horizon", self.horizon_s), ("--dt", self.dt)):
            if not (np.isfinite(value) and value > 0):
                bad(f"{name} must be positive, got {value}")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            bad(f"--seed must be a whole number >= 0, got {self.seed}")
        if not (np.isfinite(self.record_every_s) and self.record_every_s > 0):
            bad(f"--record-every must be positive, got {self.record_every_s}")
        if self.record_every_s > self.horizon_s:
            bad(f"--record-every {self.record_every_s:g} s is longer than --horizon {self.horizon_s:g} s: "
                "nothing would be recorded after the start")
        need = self.bytes_needed()
        if too_big(need):
            bad(f"the trajectory would need {size_text(need)}, more than this machine's "
                f"{size_text(physical_memory())}; use a shorter --horizon, a larger --record-every or fewer --cars")
        if self.steps < 1:
            bad(f"--horizon {self.horizon_s:g} s is shorter than one step (dt = {self.dt:g} s)")
        if self.idm_form not in IDM_FORMS:
            bad(f"--idm must be one of {', '.join(IDM_FORMS)}, got {self.idm_form!r}")
        check_ring_options(self)  # --humans, --start, --accel-noise, --perturb, --warmup, --robot-controller
        per_lane = -(-self.cars // self.lanes)
        s0 = (self.human_model or NORMAL).s0
        need = per_lane * (CAR_LENGTH_M + s0)
        if need > self.ring_m:
            lanes = f"{self.lanes} lane{'' if self.lanes == 1 else 's'}"
            bad(f"{self.cars} cars on {lanes} put {per_lane} cars in a lane, which need "
                f"{need:g} m at the minimum gap s0 = {s0:g} m (car length {CAR_LENGTH_M:g} m); "
                f"the ring is {self.ring_m:g} m: use a longer --length, more --lanes or fewer --cars")


@dataclass
class TrafficDraw:
    """The drawn cars, (N,) arrays in car order.

    Attributes
    ----------
    kind, lane : int arrays (the core's ROBOT / HUMAN codes; lanes 1 … K)
    p, v : float arrays
        Start positions in [0, ring) and speeds.
    desired : float array
        The desired speeds drawn (before noise).
    true, nominal : dict of float arrays
        The humans' true parameters (``v0, T, s0, a_max, b_max, delta, s_min, dv_th``) and the
        nominal ones (no noise); every car has entries, the robots' unused by the core.
    robot_v0 : float array
        The robots' desired speeds (capped at v_max), per robot.
    """

    kind: np.ndarray
    lane: np.ndarray
    p: np.ndarray
    v: np.ndarray
    desired: np.ndarray
    true: dict
    nominal: dict
    robot_v0: np.ndarray


#: Bumper gaps at which IDM drivers keep speed v behind a leader at the same speed (both forms
#: agree there): :func:`cbfgen.model.equilibrium_gap` on arrays, under this module's old name.
equilibrium_gaps = equilibrium_gap


def _lane_start(gaps_at, slowest: float, length: float, n: int) -> tuple[float, np.ndarray]:
    """The lane's speed and its cars' gaps on a ring of ``length``: equilibrium at the slowest
    desired speed, or at the speed where the gaps fill the ring (bisection), the surplus shared."""
    room = length - n * CAR_LENGTH_M
    gaps = gaps_at(slowest)
    if gaps.sum() <= room:
        return slowest, gaps + (room - gaps.sum()) / n
    lo, hi = 0.0, slowest
    if gaps_at(lo).sum() > room:
        raise ObjectiveError(f"the drawn jam gaps of {n} cars do not fit on a {length:g} m lane: "
                             "use a longer --length or fewer --cars")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gaps_at(mid).sum() <= room else (lo, mid)
    gaps = gaps_at(lo)
    return lo, gaps + (room - gaps.sum()) / n


def draw_traffic(spec: TrafficSpec) -> TrafficDraw:
    """The cars of ``spec``, every draw from ``Generator(spec.seed)`` in the order of the module
    docstring (the same whatever the robot share)."""
    spec.validate()
    rng = np.random.default_rng(spec.seed)
    n, K, ring = int(spec.cars), int(spec.lanes), spec.ring_m
    order = rng.permutation(n)
    lane = np.empty(n, dtype=np.intc)
    lane[order] = np.arange(n) % K + 1
    kind = np.full(n, HUMAN, dtype=np.intc)
    kind[rng.permutation(n)[:spec.robots]] = ROBOT
    desired = rng.uniform(25.0, 40.0, n)
    dv_th = rng.uniform(2.0, 5.0, n)
    model = spec.human_model
    if model is None:  # the normal set at the drawn desired speeds
        nominal = {"v0": desired.copy(), "T": np.full(n, NORMAL.T), "s0": np.full(n, NORMAL.s0),
                   "a_max": np.full(n, NORMAL.a_max), "b_max": np.full(n, NORMAL.b_max),
                   "delta": np.full(n, float(NORMAL.delta)), "dv_th": dv_th}
    else:  # --humans: every car's nominal IDM is the set's (the desired speeds are drawn all the same)
        nominal = {k: np.full(n, float(getattr(model, k))) for k in (*IDM_PARAMS, "delta")}
        nominal["dv_th"] = dv_th
    true = {k: v.copy() for k, v in nominal.items()}
    if spec.noise:
        draw_human_params(true, np.arange(n), NoiseConfig(), rng)  # every car, for the same draws
        robots = kind == ROBOT
        for name in IDM_PARAMS:
            true[name][robots] = nominal[name][robots]
    for params in (true, nominal):
        params["s_min"] = params["s0"] + CAR_LENGTH_M  # docs/design.md §7: s0 as a bumper gap
    phase = rng.uniform(0.0, ring, K)
    robot_desired = desired if model is None else nominal["v0"]
    robot_v0 = np.minimum(robot_desired[kind == ROBOT], Limits().v_max)
    v0_driven = np.where(kind == ROBOT, np.minimum(robot_desired, Limits().v_max), true["v0"])
    p, v = np.empty(n), np.empty(n)
    for lane_no in range(1, K + 1):
        cars = order[np.arange(lane_no - 1, n, K)]  # front to back
        if cars.size == 0:
            continue
        T, s0 = true["T"][cars], true["s0"][cars]

        def gaps_at(speed, cars=cars, T=T, s0=s0):
            return equilibrium_gap(speed, v0_driven[cars], T, s0)

        if spec.start == "uniform":  # evenly spaced at the given speed (Sugiyama et al. 2008: at rest)
            speed = 0.0 if spec.start_speed is None else float(spec.start_speed)
            gaps = np.full(cars.size, ring / cars.size - CAR_LENGTH_M)
        else:
            speed, gaps = _lane_start(gaps_at, float(v0_driven[cars].min()), ring, cars.size)
        # car m stands behind car m - 1 at its own gap; the first car's gap is to the last (the seam)
        offsets = np.concatenate([[0.0], np.cumsum(CAR_LENGTH_M + gaps[1:])])
        p[cars] = np.mod(phase[lane_no - 1] - offsets, ring)
        v[cars] = speed
    p = np.where(p >= ring, 0.0, p)  # mod of a tiny negative number rounds to ring
    return TrafficDraw(kind, lane, p, v, desired, true, nominal, robot_v0)
