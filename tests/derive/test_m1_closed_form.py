"""M1 against the paper's Example Derivation, written out in closed form.

A^{M1} = [[α2^F + 1/Δt, −∂f2/∂v_R2], [−∂f1/∂v_R1, ∂f2/∂v_R2]],
β^F = a_R1/Δt + λ22 + α2^F f2 − α1^F ψ̇_F − α0^F ψ_F,
β^B = λ11 − λ22 − α2^B ψ̈_B − α1^B ψ̇_B − α0^B ψ_B,
λ_ij = ∂f_i/∂p_Hi v_Hi + ∂f_i/∂v_Hi a_Hi + ∂f_i/∂p_Rj v_Rj.
The partials come from tests/idm_closed_form.py, not from the compiler.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from cbfgen.build import CompiledObjective

from support.idm_closed_form import IDMParams, idm
from support.paths import GENERATED
from support.states import random_states, random_theta

DT = 0.01
ALPHA2, ALPHA1, ALPHA0 = 6.0, 11.0, 6.0  # (s+1)(s+2)(s+3) = s³ + 6s² + 11s + 6


def paper_m1(x: np.ndarray, theta: np.ndarray):
    names = json.loads((GENERATED / "m1" / "manifest.json").read_text())
    S = {n: x[i] for i, n in enumerate(names["state"])}
    T = {p["name"]: theta[i] for i, p in enumerate(names["params"])}

    def params(h):
        return IDMParams(T[f"v0_{h}"], T[f"T_{h}"], T[f"s0_{h}"], T[f"a_max_{h}"], T[f"b_max_{h}"])

    f1, df1_dp, df1_dv, df1_dpR, df1_dvR = idm(S["p_H1"], S["v_H1"], S["p_R1"], S["v_R1"], params("H1"))
    f2, df2_dp, df2_dv, df2_dpR, df2_dvR = idm(S["p_H2"], S["v_H2"], S["p_R2"], S["v_R2"], params("H2"))
    lam11 = df1_dp * S["v_H1"] + df1_dv * S["a_H1"] + df1_dpR * S["v_R1"]
    lam22 = df2_dp * S["v_H2"] + df2_dv * S["a_H2"] + df2_dpR * S["v_R2"]
    s_min = T["s_min"]
    psi_F = S["p_R1"] - S["p_H2"] - s_min
    dpsi_F = S["v_R1"] - S["v_H2"]
    psi_B = S["p_H2"] - S["p_H1"] - s_min
    dpsi_B = S["v_H2"] - S["v_H1"]
    ddpsi_B = f2 - f1
    A = np.array([[ALPHA2 + 1.0 / DT, -df2_dvR], [-df1_dvR, df2_dvR]])
    beta_F = S["a_R1"] / DT + lam22 + ALPHA2 * f2 - ALPHA1 * dpsi_F - ALPHA0 * psi_F
    beta_B = lam11 - lam22 - ALPHA2 * ddpsi_B - ALPHA1 * dpsi_B - ALPHA0 * psi_B
    return A, np.array([beta_F, beta_B]), np.array([psi_F, psi_B])


@pytest.mark.parametrize("backend", ["python", "c"])
def test_m1_equals_the_papers_example_derivation(backend, generated_copy, rng):
    compiled = CompiledObjective(generated_copy("m1"), backend)
    X = random_states(compiled.manifest, 500, rng)
    for k, x in enumerate(X):
        theta = compiled.theta_default if k % 2 else random_theta(compiled.manifest, rng)
        A, b = compiled.qp_setup(x, theta)
        A_ref, b_ref, psi_ref = paper_m1(x, theta)
        np.testing.assert_allclose(A, A_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b, b_ref, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(compiled.psi(x, theta), psi_ref, rtol=1e-12, atol=1e-12)


def test_m1_batch_equals_closed_form(generated_copy, rng):
    compiled = CompiledObjective(generated_copy("m1"), "python")
    X = random_states(compiled.manifest, 2000, rng)
    A, b = compiled.qp_setup_batch(X)
    for k in range(0, 2000, 97):
        A_ref, b_ref, _ = paper_m1(X[k], compiled.theta_default)
        np.testing.assert_allclose(A[k], A_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b[k], b_ref, rtol=1e-9, atol=1e-7)
