"""An independent numpy IDM with its partial derivatives written out by hand (not by SymPy).

Used as the expectation for the derivation tests: the paper's A^{M1}, b^{M1} and the rules of
docs/design.md §3 are rebuilt from these formulas.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ELL = 5.0


@dataclass
class IDMParams:
    v0: float
    T: float
    s0: float
    a: float  # a_max
    b: float  # b_max


def idm(p, v, pl, vl, P: IDMParams, ell=ELL):
    """f and its partials (df/dp, df/dv, df/dpl, df/dvl) with a leader."""
    s = pl - p - ell
    root = 2.0 * np.sqrt(P.a * P.b)
    s_star = P.s0 + v * P.T + v * (v - vl) / root
    f = P.a * (1.0 - (v / P.v0) ** 4 - (s_star / s) ** 2)
    df_ds = 2.0 * P.a * s_star**2 / s**3
    df_dsstar = -2.0 * P.a * s_star / s**2
    dsstar_dv = P.T + (2.0 * v - vl) / root
    dsstar_dvl = -v / root
    df_dp = -df_ds
    df_dpl = df_ds
    df_dv = -4.0 * P.a * v**3 / P.v0**4 + df_dsstar * dsstar_dv
    df_dvl = df_dsstar * dsstar_dvl
    return f, df_dp, df_dv, df_dpl, df_dvl


def idm_free(v, P: IDMParams):
    """f without a leader (free road)."""
    return P.a * (1.0 - (v / P.v0) ** 4)


def idm_standard(p, v, pl, vl, P: IDMParams, ell=ELL):
    """IDM's standard form, s* = s0 + max(0, z): f and its partials as :func:`idm`, by piece —
    :func:`idm`'s where z = v T + v (v − vl) / (2 √(ab)) ≥ 0, and where z < 0 those of
    f = a (1 − (v/v0)⁴ − (s0/s)²), written out: ∂f/∂p = −2a s0²/s³ = −∂f/∂pl, ∂f/∂v = −4a v³/v0⁴,
    ∂f/∂vl = 0."""
    s = pl - p - ell
    z = v * P.T + v * (v - vl) / (2.0 * np.sqrt(P.a * P.b))
    clipped = (P.a * (1.0 - (v / P.v0) ** 4 - (P.s0 / s) ** 2), -2.0 * P.a * P.s0**2 / s**3,
               -4.0 * P.a * v**3 / P.v0**4, 2.0 * P.a * P.s0**2 / s**3, 0.0 * v)
    return tuple(np.where(z >= 0, full, cut) for full, cut in zip(idm(p, v, pl, vl, P, ell), clipped))
