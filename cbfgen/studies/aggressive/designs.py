"""Controller designs for the aggressive-behaviour study (docs/design.md §7 asks which ones do or do not
reduce the human's jerk, and why).

:func:`aggressive_scenario` builds the objective of ``objectives/aggressive.py`` in code, with
the design choices as arguments; with the defaults it is that objective exactly (the test
compares their digests). The variants change one thing each.

:data:`NOISE_DESIGNS` are the designs of issue 12 that attack the way the noise of the measured
acceleration reaches u (what the controller sees, :mod:`.estimators`, a margin grown with σ_a,
or a cost on H1's predicted jerk); :func:`noise_design` looks one up by name. Their settings were
chosen on seeds ≥ 1000 (``docs/studies-aggressive.md``) and fixed before the confirmation at seed 0.
"""
from __future__ import annotations

from dataclasses import dataclass

from cbfgen.authoring.dsl import IDM, Scenario
from cbfgen.studies.aggressive.estimators import EstimatorSpec

__all__ = ["Design", "DESIGNS", "aggressive_scenario", "NoiseDesign", "NOISE_DESIGNS", "noise_design",
           "DesignUnavailable"]


@dataclass(frozen=True)
class Design:
    name: str
    description: str
    cost: str = "effort"  # "effort": ‖u‖²; "nominal": ‖u − u_IDM‖²
    pole_scale: float = 1.0  # every pole multiplied by this
    jerk_bound: bool = True  # the |ḟ_H1| ≤ j_max rows (b = 0)
    j_max: float = 1.0  # m/s³
    s_min: float = 10.0  # m, H1's gap bound
    jerk_weight: float = 0.0  # w of the cost term w·(ḟ_H1)² (0: no cost term, the paper's ‖u‖² alone)


DESIGNS = (
    Design("paper", "the objective as in objectives/aggressive.py: ‖u‖², poles 1, 2, 3, jerk within ±1"),
    Design("nominal_cost", "cost ‖u − u_IDM‖² toward R1's normal IDM (the control's driver)", cost="nominal"),
    Design("slow_poles", "every pole halved (a gentler approach to the bounds)", pole_scale=0.5),
    Design("fast_poles", "every pole doubled", pole_scale=2.0),
    Design("no_jerk_bound", "without the jerk rows", jerk_bound=False),
    Design("tight_jerk_bound", "jerk within ±0.5 m/s³", j_max=0.5),
    Design("nominal_no_jerk", "nominal cost and no jerk rows", cost="nominal", jerk_bound=False),
)


def aggressive_scenario(design: Design = DESIGNS[0], dt: float = 0.1) -> Scenario:
    """B1 → R1 → H1 with H1 aggressive, and R1's objective in the given design."""
    sc = Scenario("aggressive", lanes=1, dt=dt, cost=design.cost)
    B1 = sc.background("B1", lane=1, p=20.0, v=30.0)
    R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
    H1 = sc.human("H1", lane=1, p=-20.0, v=30.0, model=IDM.aggressive())
    s_min = sc.param("s_min", design.s_min)
    v_max = sc.param("v_max", 30.0)
    a_min = sc.param("a_min", -2.0)
    a_max = sc.param("a_max", 1.4)
    j_max = sc.param("j_max", design.j_max)
    gap_R1 = sc.param("gap_R1", 10.0)
    k = design.pole_scale

    def poles(*values):
        return [k * v for v in values]

    sc.require("gap", R1.p - H1.p - sc.ell - s_min, poles=poles(1.0, 2.0, 3.0))
    sc.require("speed", v_max - H1.v, poles=poles(1.0, 2.0))
    sc.require("accel_min", H1.f - a_min, poles=poles(1.0))
    sc.require("accel_max", a_max - H1.f, poles=poles(1.0))
    if design.jerk_bound:
        sc.require("jerk_min", H1.jerk + j_max)
        sc.require("jerk_max", j_max - H1.jerk)
    sc.require("own_gap", B1.p - R1.p - sc.ell - gap_R1, poles=poles(1.0, 2.0, 3.0))
    if design.jerk_weight > 0:  # only then: every other design's objective (and digest) stays the same
        sc.minimize(H1.jerk, weight=design.jerk_weight, name="jerk_H1")  # ḟ_H1 by the direct-influence rule
    sc.simulate(horizon=60.0, after="continue")
    return sc


class DesignUnavailable(ValueError):
    """A named design whose implementation is not on this branch (the run records the reason)."""


@dataclass(frozen=True)
class NoiseDesign:
    """A design of issue 12: the paper's objective, with what the controller sees of H1's
    acceleration (``estimator``), and/or H1's gap bound grown with the noise:
    s_min = 10 m + ``margin_s2`` · σ_a (a margin of ``margin_s2`` seconds² per m/s² of noise),
    and/or the cost term ``jerk_weight`` · (ḟ_H1)² (``sc.minimize(H1.jerk, weight=w)``).

    ``needs`` names a feature the design needs that this branch lacks: running it raises
    :class:`DesignUnavailable` with that reason (the sweep records it and goes on).
    """

    name: str
    description: str
    estimator: EstimatorSpec = EstimatorSpec()
    margin_s2: float = 0.0
    jerk_weight: float = 0.0
    needs: str | None = None

    def objective_design(self, sigma_a: float) -> Design:
        """The objective of this design at the noise σ_a (the paper's unless it has a margin or
        a jerk cost)."""
        if self.needs:
            raise DesignUnavailable(f"design {self.name!r} needs {self.needs}")
        if self.margin_s2 == 0.0 and self.jerk_weight == 0.0:
            return DESIGNS[0]
        return Design(self.name, self.description, s_min=10.0 + self.margin_s2 * sigma_a,
                      jerk_weight=self.jerk_weight)


#: Issue 12's designs. The settings (α, q, the margin, w) were chosen by scripts/select_noise_designs.py
#: (seed 1000, 60 pairs, σ_a = 0.1 and 0.2; the candidates and their numbers are in
#: docs/studies-aggressive.md) before the seed-0 run, and not changed after it.
NOISE_DESIGNS = (
    NoiseDesign("measured", "the paper's controller: λ uses H1's measured (noisy) acceleration"),
    NoiseDesign("est_model", "λ uses the controller's own model f_H at the measured state instead of a_H",
                EstimatorSpec("model")),
    NoiseDesign("est_ema", "λ uses an exponential filter of a_H (weight α = 0.1)", EstimatorSpec("ema", alpha=0.1)),
    NoiseDesign("est_kalman", "λ uses a Kalman filter on (v_H, a_H) (white jerk q = 0.3 m/s³/√s, r_v = 0.01 m/s)",
                EstimatorSpec("kalman", q=0.3)),
    NoiseDesign("robust_margin", "H1's gap bound grown with the noise: s_min = 10 m + 25 s² · σ_a", margin_s2=25.0),
    # Design (2) of issue 12: w·(ḟ_H1)² added to R1's cost, ḟ_H1 by the direct-influence rule.
    # w = 0.3 is the smallest weight of the grid 0.3, 1, 3, 10, and every larger one did worse.
    NoiseDesign("jerk_cost", "cost ‖u‖² + w·(ḟ_H1)², w = 0.3 (sc.minimize(H1.jerk, weight=w))", jerk_weight=0.3),
)


def noise_design(name: "str | NoiseDesign") -> NoiseDesign:
    """The design of :data:`NOISE_DESIGNS` called ``name`` (ValueError naming the known ones);
    a :class:`NoiseDesign` itself is returned as it is (the candidates of a settings search)."""
    if isinstance(name, NoiseDesign):
        return name
    for design in NOISE_DESIGNS:
        if design.name == name:
            return design
    raise ValueError(f"unknown design {name!r}: use one of {', '.join(d.name for d in NOISE_DESIGNS)}")
