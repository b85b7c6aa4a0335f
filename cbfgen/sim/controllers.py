"""The robots' published nominal controllers for the wave ring (docs/design.md §4.6): FollowerStopper
and PI with saturation, both of Stern et al. 2018 (*Dissipation of stop-and-go waves via control of
autonomous vehicles: field experiments*), vectorised over the robots.

Both laws command a *speed*. The simulator's robots take an acceleration, so the command becomes

    u = clip((v_cmd − v) / τ, lo, hi),   τ = :data:`SPEED_TAU_STEPS` · Δt,

with [lo, hi] the robots' box of docs/design.md §4 (:meth:`cbfgen.model.Limits.acceleration_bounds`:
the acceleration limits and v_min ≤ v + u Δt ≤ v_max). τ = Δt is what the open benchmark's own
implementation of both laws does (Flow's ``FollowerStopper`` and ``PISaturation`` return
(v_cmd − v)/Δt): the command is reached in one step wherever the box allows, so the law is the
published speed law and not a slower filter of it; the box (−4 … 2 m/s² by default) is what limits
the response.

Every controller is a callable ``controller(t, gap, v, v_lead) -> u`` on (R,) arrays: ``gap`` the
bumper gap to the leader (m; ``inf`` for a robot without one), ``v`` and ``v_lead`` the speeds
(m/s; a robot without a leader is given its own speed). A controller may also have
``record(v)``, called once per step with the robots' speeds whether or not it drives them (PI
with saturation keeps its running mean speed that way). A user's callable of the same signature
drives the robots the same way (``TrafficSpec(robot_controller=fn)``).
"""
from __future__ import annotations

import numpy as np

from cbfgen.model import Limits

__all__ = ["FollowerStopper", "PISaturation", "follower_stopper_speed", "speed_to_acceleration",
           "FS_DX0_M", "FS_DECEL", "PI_WINDOW_S", "PI_GAP_LOW_M", "PI_GAP_HIGH_M", "PI_V_CATCH",
           "PI_GAMMA_M", "PI_SAFE_GAP_MIN_M", "PI_SAFE_GAP_GAIN_S", "SPEED_TAU_STEPS", "NOMINAL_CONTROLLERS"]

#: FollowerStopper's three distances at zero closing speed, Δx_k⁰ (m).
FS_DX0_M = (4.5, 5.25, 6.0)
#: FollowerStopper's decelerations d_k (m/s²) in Δx_k = Δx_k⁰ + Δv₋²/(2 d_k).
FS_DECEL = (1.5, 1.0, 0.5)
#: PI with saturation: the window of the robot's own mean speed U (s).
PI_WINDOW_S = 38.0
#: PI with saturation: the gaps g_l and g_u (m) between which the catch-up speed is phased in.
PI_GAP_LOW_M, PI_GAP_HIGH_M = 7.0, 30.0
#: PI with saturation: the catch-up speed v_catch (m/s).
PI_V_CATCH = 1.0
#: PI with saturation: γ (m), the width of the blend from following the leader to the target.
PI_GAMMA_M = 2.0
#: PI with saturation: the safe gap Δx_s = max(gain · (v_lead − v), minimum) (s, m).
PI_SAFE_GAP_GAIN_S, PI_SAFE_GAP_MIN_M = 2.0, 4.0
#: τ = SPEED_TAU_STEPS · Δt: the commanded speed becomes an acceleration (v_cmd − v)/τ (module
#: docstring).
SPEED_TAU_STEPS = 1.0
#: The names of ``--robot-controller``.
NOMINAL_CONTROLLERS = ("idm", "followerstopper", "pi-saturation")


def speed_to_acceleration(v_cmd, v, dt: float, limits: Limits = Limits()) -> np.ndarray:
    """The acceleration that tracks the commanded speed: (v_cmd − v)/τ within the robots' box.

    Parameters
    ----------
    v_cmd, v : array_like
        Commanded and current speeds (m/s).
    dt : float
        The time step (s); τ = :data:`SPEED_TAU_STEPS` · dt.
    limits : Limits
        The robots' limits (docs/design.md §4's box).

    Returns
    -------
    ndarray
        u (m/s²).
    """
    v = np.asarray(v, dtype=float)
    lo, hi = limits.acceleration_bounds(v, dt)
    return np.clip((np.asarray(v_cmd, dtype=float) - v) / (SPEED_TAU_STEPS * dt), lo, hi)


def follower_stopper_speed(gap, v, v_lead, U) -> np.ndarray:
    """FollowerStopper's commanded speed (Stern et al. 2018).

    Δv₋ = min(v_lead − v, 0); Δx_k = Δx_k⁰ + Δv₋²/(2 d_k) (:data:`FS_DX0_M`, :data:`FS_DECEL`);
    ṽ = min(max(v_lead, 0), U); the command is 0 for Δx ≤ Δx₁, ṽ (Δx − Δx₁)/(Δx₂ − Δx₁) up to
    Δx₂, ṽ + (U − ṽ)(Δx − Δx₂)/(Δx₃ − Δx₂) up to Δx₃ and U beyond.

    Parameters
    ----------
    gap, v, v_lead : array_like
        Bumper gap Δx (m; ``inf``: no leader), own and leader's speeds (m/s).
    U : float or array_like
        The desired speed (m/s).

    Returns
    -------
    ndarray
        v_cmd (m/s).
    """
    gap, v, v_lead = (np.asarray(x, dtype=float) for x in (gap, v, v_lead))
    U = np.broadcast_to(np.asarray(U, dtype=float), gap.shape)
    closing = np.minimum(v_lead - v, 0.0)
    dx1, dx2, dx3 = (x0 + closing ** 2 / (2.0 * d) for x0, d in zip(FS_DX0_M, FS_DECEL))
    v_tilde = np.minimum(np.maximum(v_lead, 0.0), U)
    with np.errstate(invalid="ignore", divide="ignore"):
        ramp1 = v_tilde * (gap - dx1) / (dx2 - dx1)
        ramp2 = v_tilde + (U - v_tilde) * (gap - dx2) / (dx3 - dx2)
    return np.select([gap <= dx1, gap <= dx2, gap <= dx3], [np.zeros_like(gap), ramp1, ramp2], U)


class FollowerStopper:
    """FollowerStopper at desired speed ``U`` (m/s) as a controller (module docstring).

    Parameters
    ----------
    U : float or array_like
        The desired speed (m/s): one for every robot, or one per robot ((R,): a lockstep batch
        whose trials' rings have equilibrium speeds of their own).
    dt : float
        The time step (s).
    limits : Limits
        The robots' box.
    """

    def __init__(self, U, dt: float, limits: Limits = Limits()):
        self.U = float(U) if np.ndim(U) == 0 else np.asarray(U, dtype=float)
        self.dt, self.limits = float(dt), limits

    def command(self, t: float, gap, v, v_lead) -> np.ndarray:
        """The commanded speed v_cmd (m/s)."""
        return follower_stopper_speed(gap, v, v_lead, self.U)

    def __call__(self, t: float, gap, v, v_lead) -> np.ndarray:
        return speed_to_acceleration(self.command(t, gap, v, v_lead), v, self.dt, self.limits)


class PISaturation:
    """PI with saturation (Stern et al. 2018) as a controller (module docstring).

    U is the robot's own mean speed over the last :data:`PI_WINDOW_S` (of the speeds
    :meth:`record` was given; fewer at the start of a run), and

    - v_target = U + v_catch · clip((Δx − g_l)/(g_u − g_l), 0, 1);
    - Δx_s = max(2 (v_lead − v), 4 m), α = clip((Δx − Δx_s)/γ, 0, 1), β = 1 − α/2;
    - v_cmd ← β (α v_target + (1 − α) v_lead) + (1 − β) v_cmd,prev,

    with v_cmd,prev the robot's own speed at the first command.

    Parameters
    ----------
    robots : int
        R, the number of robots.
    dt : float
        The time step (s); the window holds round(:data:`PI_WINDOW_S`/dt) speeds.
    limits : Limits
        The robots' box.
    """

    def __init__(self, robots: int, dt: float, limits: Limits = Limits()):
        self.dt, self.limits = float(dt), limits
        self.window = max(1, int(round(PI_WINDOW_S / self.dt)))
        self._speeds = np.zeros((self.window, int(robots)))
        self._sum = np.zeros(int(robots))
        self._count = 0
        self.v_cmd: np.ndarray | None = None

    def record(self, v) -> None:
        """Add the robots' speeds of this step to the running window."""
        slot = self._count % self.window
        v = np.asarray(v, dtype=float)
        self._sum += v - self._speeds[slot]
        self._speeds[slot] = v
        self._count += 1

    @property
    def mean_speed(self) -> np.ndarray:
        """U: the mean of the recorded speeds in the window (m/s)."""
        return self._sum / max(1, min(self._count, self.window))

    def command(self, t: float, gap, v, v_lead) -> np.ndarray:
        """The commanded speed v_cmd (m/s), updating v_cmd,prev."""
        gap, v, v_lead = (np.asarray(x, dtype=float) for x in (gap, v, v_lead))
        if self._count == 0:
            self.record(v)
        if self.v_cmd is None:
            self.v_cmd = v.copy()
        with np.errstate(invalid="ignore"):
            phase = np.clip((gap - PI_GAP_LOW_M) / (PI_GAP_HIGH_M - PI_GAP_LOW_M), 0.0, 1.0)
            target = self.mean_speed + PI_V_CATCH * phase
            safe = np.maximum(PI_SAFE_GAP_GAIN_S * (v_lead - v), PI_SAFE_GAP_MIN_M)
            alpha = np.clip((gap - safe) / PI_GAMMA_M, 0.0, 1.0)
        beta = 1.0 - alpha / 2.0
        self.v_cmd = beta * (alpha * target + (1.0 - alpha) * v_lead) + (1.0 - beta) * self.v_cmd
        return self.v_cmd

    def __call__(self, t: float, gap, v, v_lead) -> np.ndarray:
        return speed_to_acceleration(self.command(t, gap, v, v_lead), v, self.dt, self.limits)
