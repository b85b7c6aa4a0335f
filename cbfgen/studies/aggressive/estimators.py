"""What the aggressive study's controller sees of the human's acceleration (issue 12).

The direct-influence rule's λ (docs/design.md §3) contains the human's *measured* acceleration a_H — the
one applied in the last step, which carries that step's N(0, σ_a) noise. A binding CBF row
divides λ by the robot's small authority ∂f/∂v_R, so the noise of a_H goes into u amplified.
The estimators here replace a_H in the controller's state vector (only there: the simulated
world, its log and ψ keep the true values) by an estimate of the acceleration the human will
apply next:

- ``measured``: the raw measurement (the paper's controller; no hook at all);
- ``model``: the controller's own model f_H at the measured state (its IDM with the parameters it
  believes: the nominal set, or the true ones for the oracle); the flow planner does the same;
- ``ema``: an exponential filter â ← α a + (1 − α) â;
- ``kalman``: a two-state Kalman filter on (v_H, a_H): v' = v + (a + ε) Δt with ε the step's
  N(0, σ_a²) noise, a' = a + white jerk of spectral density q², measuring v (SD ``r_v``).

None of them draws a random number: given the same measurements they give the same estimates.
:class:`ControllerView` is the :class:`cbfgen.sim.batch.BatchRun` observer that applies one to the
controllers' state and, for the oracle, gives every controller its trial's true parameters of the
human.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbfgen.model import IDM_PARAMS
from cbfgen.sim.core import idm_acceleration

__all__ = ["ESTIMATORS", "EstimatorSpec", "ExponentialFilter", "KalmanFilter", "ControllerView", "IDM_PARAMS"]

ESTIMATORS = ("measured", "model", "ema", "kalman")


@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator of the human's acceleration and its settings.

    Attributes
    ----------
    kind : one of :data:`ESTIMATORS`
    alpha : float
        ``ema``: the weight of the new measurement, in (0, 1].
    q : float
        ``kalman``: the SD of the white jerk driving a (m/s³ per √s).
    r_v : float
        ``kalman``: the SD of the speed measurement (m/s).
    """

    kind: str = "measured"
    alpha: float = 1.0
    q: float = 1.0
    r_v: float = 0.01

    def __post_init__(self):
        if self.kind not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.kind!r}: use one of {', '.join(ESTIMATORS)}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"the filter weight alpha must be in (0, 1], got {self.alpha}")
        if self.q <= 0 or self.r_v <= 0:
            raise ValueError("the Kalman filter's q and r_v must be positive")


class ExponentialFilter:
    """â_k = α a_k + (1 − α) â_{k−1}, â_0 = a_0, for B trials at once."""

    def __init__(self, alpha: float):
        self.alpha, self.state = float(alpha), None

    def __call__(self, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        self.state = a.copy() if self.state is None else self.alpha * a + (1.0 - self.alpha) * self.state
        return self.state


class KalmanFilter:
    """A Kalman filter on (v, a) of one car, B independent trials at once.

    Model: v_{k+1} = v_k + (a_k + ε_k) Δt, a_{k+1} = a_k + w_k, with ε ~ N(0, σ_a²) the applied
    noise of each step and w the integral of white jerk of spectral density q² (process
    covariance q² [[Δt³/3, Δt²/2], [Δt²/2, Δt]] + diag(σ_a² Δt², 0)); a is the acceleration the
    car *intends* (the one that will persist), ε what the step added to it. It measures v alone
    (SD ``r_v``): the measured acceleration is (v_k − v_{k−1})/Δt exactly, so measuring both would
    count one piece of information twice. The 2×2 algebra is written out; the tests check it
    against a textbook loop with ``numpy.linalg``.
    """

    def __init__(self, dt: float, q: float, r_v: float, sigma_a: float):
        self.dt = float(dt)
        self.Q = q * q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
        self.Q[0, 0] += (sigma_a * dt) ** 2
        self.r = r_v * r_v
        self.prior_a = max(sigma_a, 0.1) ** 2  # the first estimate of a: the measurement, this uncertain
        self.m = self.P = None

    def __call__(self, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Update with the measured v of each trial (a: the measured acceleration, which only
        starts the filter); the estimated a."""
        v, a = np.asarray(v, dtype=float), np.asarray(a, dtype=float)
        if self.m is None:
            self.m = np.stack([v, a], axis=-1)
            self.P = np.broadcast_to(np.diag([self.r, self.prior_a]), v.shape + (2, 2)).copy()
            return self.m[..., 1].copy()
        dt, (q00, q01), (_, q11) = self.dt, self.Q[0], self.Q[1]
        m, P = self.m, self.P
        # predict: m ← F m, P ← F P Fᵀ + Q with F = [[1, Δt], [0, 1]]
        mv, ma = m[..., 0] + dt * m[..., 1], m[..., 1]
        p00 = P[..., 0, 0] + 2 * dt * P[..., 0, 1] + dt * dt * P[..., 1, 1] + q00
        p01 = P[..., 0, 1] + dt * P[..., 1, 1] + q01
        p11 = P[..., 1, 1] + q11
        # update with H = [1, 0]: S = p00 + r, K = (p00, p01) / S, P ← (I − K H) P
        k0, k1 = p00 / (p00 + self.r), p01 / (p00 + self.r)
        residual = v - mv
        m = np.stack([mv + k0 * residual, ma + k1 * residual], axis=-1)
        n00, n01, n11 = (1 - k0) * p00, (1 - k0) * p01, p11 - k1 * p01
        self.m, self.P = m, np.stack([np.stack([n00, n01], -1), np.stack([n01, n11], -1)], -2)
        return m[..., 1].copy()


class ControllerView:
    """A :class:`cbfgen.sim.batch.BatchRun` observer: what the controllers of a batch see.

    Parameters
    ----------
    car : str
        The human whose acceleration is estimated and whose parameters the oracle knows.
    estimator : EstimatorSpec
    sigma_a : float
        The acceleration noise SD the Kalman filter assumes (the run's).
    oracle : bool
        Give each controller its trial's true (drawn) IDM parameters of ``car`` instead of the
        nominal ones.

    After a run, :attr:`true_params` holds each trial's true parameters of ``car``
    (name → (B,) array), which the study's noise-floor computation needs.
    """

    def __init__(self, car: str, estimator: EstimatorSpec = EstimatorSpec(), sigma_a: float = 0.2,
                 oracle: bool = False):
        self.car, self.estimator, self.sigma_a, self.oracle = car, estimator, float(sigma_a), oracle
        self.true_params: dict[str, np.ndarray] | None = None

    def __call__(self, run):
        """Called at the run's start; returns the per-step hook, or None (nothing to change)."""
        worlds, controllers = run.worlds, run.controllers
        i = worlds[0].names.index(self.car)
        self.true_params = {k: np.array([w.params[k][i] for w in worlds]) for k in (*IDM_PARAMS, "delta")}
        names = [p.name for p in run.objective.params]
        column = {k: names.index(f"{k}_{self.car}") for k in IDM_PARAMS if f"{k}_{self.car}" in names}
        if self.oracle:
            if len(column) != len(IDM_PARAMS):
                raise ValueError(f"the oracle needs the objective's IDM parameters of {self.car}")
            for b, controller in enumerate(controllers):
                for k, j in column.items():
                    controller.theta[j] = self.true_params[k][b]
        kind = self.estimator.kind
        if kind == "measured":
            return None
        X, traffic, col_v, col_a = run.X, run.traffic, 3 * i + 1, 3 * i + 2
        if kind == "model":
            theta = np.array([c.theta for c in controllers])
            believed = [theta[:, column[k]] for k in IDM_PARAMS]
            delta = float(self.true_params["delta"][0])  # δ = 4 is not a parameter of the objective (nor drawn)
            ell, rows = run.objective.ell, np.arange(run.B)

            def model(k: int) -> None:
                leader = traffic.leader[:, i]
                has = leader >= 0
                lead = np.where(has, leader, i)
                gap = np.where(has, X[rows, 3 * lead] - X[:, 3 * i] - ell, np.nan)
                X[:, col_a] = idm_acceleration(X[:, col_v], *believed, delta, gap, X[rows, 3 * lead + 1])

            return model
        if kind == "ema":
            ema = ExponentialFilter(self.estimator.alpha)

            def exponential(k: int) -> None:
                X[:, col_a] = ema(X[:, col_a])

            return exponential
        kalman = KalmanFilter(run.dt, self.estimator.q, self.estimator.r_v, self.sigma_a)

        def filtered(k: int) -> None:
            X[:, col_a] = kalman(X[:, col_v], X[:, col_a])

        return filtered
