"""Chain influence: the robot slows the *second* human behind it below 25 m/s.

R1 → H1 → H2 in one lane, at 30 m/s and the normal IDM driver's equilibrium gaps. H2's model
depends on H1, not on the robot, so under the paper's rules (docs/design.md §3.3, direct influence) no
robot can influence a constraint on H2. With ``influence="chain"`` the compiler follows the chain
H2 → H1 → R1: ψ = v_max − v_H2 is differentiated until the robot's u appears, three times
(one more than 3 − c = 2), so it takes three poles. They are slow on purpose: u reaches ψ⁽³⁾
only through the product of two IDM sensitivities, ∂f_H2/∂v_H1 · ∂f_H1/∂v_R1 = 0.06 here, so
at the start (ψ = −5 m/s, ψ̇ = ψ̈ = 0) g ≥ 0 asks for u ≤ −α0 · 5 / 0.06: with these poles
(α0 = 0.024) about −2 m/s², within the robot's limits; the scenarios' 1, 2, 3 s⁻¹ (α0 = 6)
would ask for −500 m/s².

Without influence the robot holds 30 m/s and so do both humans: the cap is never met.
"""
from cbfgen import IDM, Scenario

sc = Scenario("chain_cap", lanes=1, dt=0.01, influence="chain")
R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
H1 = sc.human("H1", lane=1, p=-74.3, v=30.0, model=IDM.normal())  # IDM equilibrium gap
H2 = sc.human("H2", lane=1, p=-148.6, v=30.0, model=IDM.normal())  # and again

v_max = sc.param("v_max", 25.0)  # m/s

sc.require("speed", v_max - H2.v, poles=[0.2, 0.3, 0.4])
sc.simulate(horizon=60.0, after="continue")
