"""Chain influence (docs/design.md §3.3, ``influence="chain"``) against finite differences.

The expectation is independent of the compiler: each model is written out here again (IDM in
both forms, an optimal-velocity and a full-velocity-difference user model), and g = ψ^(b) +
Σ α_j ψ^(j) is computed by nested central differences of ψ along the modelled dynamics
(ṗ = v; v̇ = u for the robot, held constant, and v̇ = f for every human) in 80-digit arithmetic,
so that even the fifth derivative is exact to far below double precision. The compiled row must
give A u − b = g for any u. The state handed to the compiled code has every human's measured
acceleration a equal to its model f (the modelled dynamics), which is what the direct rule's λ
reads.
"""
from __future__ import annotations

import mpmath
import numpy as np
import pytest
import sympy

import cbfgen
from cbfgen import DerivationError, RoleScenario, Scenario, UserModel
from cbfgen.derive import alpha_from_poles, derive

ELL = 5.0
DIGITS, STEP = 80, mpmath.mpf("1e-12")
NORMAL = dict(v0=35.0, T=1.5, s0=2.0, a=1.4, b=2.0)  # IDM.normal()
OVM = dict(k=0.6, v_max=33.0, s_c=20.0)
FVDM = dict(k=0.6, v_max=33.0, s_c=20.0, lam=0.4)


# -- the models, again, in any arithmetic -------------------------------------------------------
def idm(form: str):
    def f(p, v, pl, vl):
        P = NORMAL
        s = pl - p - ELL
        z = v * P["T"] + v * (v - vl) / (2 * mpmath.sqrt(P["a"] * P["b"]))
        s_star = P["s0"] + (z if form == "paper" or z >= 0 else 0)
        return P["a"] * (1 - (v / P["v0"]) ** 4 - (s_star / s) ** 2)
    return f


def ovm_value(p, v, pl, vl, P=OVM):
    s = pl - p - ELL
    return P["k"] * (P["v_max"] * (mpmath.tanh(s / P["s_c"] - 1) + mpmath.tanh(1)) / (1 + mpmath.tanh(1)) - v)


def fvdm_value(p, v, pl, vl):
    return ovm_value(p, v, pl, vl, FVDM) + FVDM["lam"] * (vl - v)


def ovm_spelled(me, P):
    s = me.leader.p - me.p - ELL
    return P.k * (P.v_max * (sympy.tanh(s / P.s_c - 1) + sympy.tanh(1)) / (1 + sympy.tanh(1)) - me.v)


def fvdm_spelled(me, P):
    return ovm_spelled(me, P) + P.lam * (me.leader.v - me.v)


MODELS = {  # name: (cbfgen model, the same model written here)
    "idm": (lambda: cbfgen.IDM.normal(), idm("paper")),
    "idm_standard": (lambda: cbfgen.IDM.normal(form="standard"), idm("standard")),
    "ovm": (lambda: UserModel(ovm_spelled, params=OVM, name="ovm"), ovm_value),
    "fvdm": (lambda: UserModel(fvdm_spelled, params=FVDM, name="fvdm"), fvdm_value),
}


# -- ψ along the modelled dynamics ------------------------------------------------------------
def rates(x: dict, u: float, models: dict, leaders: dict) -> dict:
    """ẋ of one lane R → H1 → H2 → …: ṗ = v, v̇_R = u, v̇_H = f_H (its leader's p and v)."""
    out = {}
    for car in leaders:
        out[f"p_{car}"] = x[f"v_{car}"]
        lead = leaders[car]
        out[f"v_{car}"] = u if lead is None else models[car](x[f"p_{car}"], x[f"v_{car}"], x[f"p_{lead}"],
                                                            x[f"v_{lead}"])
    return out


def along(g, n: int, u: float, models: dict, leaders: dict):
    """x ↦ dⁿ/dtⁿ g(x(t)) by n nested central differences along the dynamics."""
    if n == 0:
        return g
    inner = along(g, n - 1, u, models, leaders)

    def derivative(x):
        r = rates(x, u, models, leaders)
        fwd = {k: x[k] + STEP * r[k] for k in x}
        bwd = {k: x[k] - STEP * r[k] for k in x}
        return (inner(fwd) - inner(bwd)) / (2 * STEP)
    return derivative


def expected_g(psi, poles, x, u, models, leaders) -> float:
    alpha = [float(a) for a in alpha_from_poles(tuple(poles))] + [1.0]
    with mpmath.workdps(DIGITS):
        xm = {k: mpmath.mpf(v) for k, v in x.items()}
        total = sum(a * along(psi, j, mpmath.mpf(u), models, leaders)(xm) for j, a in enumerate(alpha))
        return float(total)


def lane(sc: Scenario, model_name: str, humans: int, v0: float = 20.0):
    """R1 → H1 → … → H<humans> in lane 1, 30 m apart (centres); their handles."""
    R = sc.robot("R1", lane=1, p=0.0, v=v0)
    make = MODELS[model_name][0]
    return R, [sc.human(f"H{i}", lane=1, p=-30.0 * i, v=v0, model=make()) for i in range(1, humans + 1)]


def random_state(rng, humans: int, models: dict, leaders: dict) -> dict:
    x = {"p_R1": 0.0, "v_R1": rng.uniform(12, 28), "a_R1": rng.uniform(-2, 1)}
    for i in range(1, humans + 1):
        lead = leaders[f"H{i}"]
        x[f"p_H{i}"] = x[f"p_{lead}"] - ELL - rng.uniform(15, 45)
        x[f"v_H{i}"] = rng.uniform(12, 28)
    for i in range(1, humans + 1):  # the modelled dynamics: measured a = f
        lead = leaders[f"H{i}"]
        x[f"a_H{i}"] = float(models[f"H{i}"](x[f"p_H{i}"], x[f"v_H{i}"], x[f"p_{lead}"], x[f"v_{lead}"]))
    return x


def check_rows(compiled, rows, humans, model_name, rng, states=8):
    """Every row (ψ as a function of the state dict, its poles) against finite differences."""
    f = MODELS[model_name][1]
    models = {f"H{i}": f for i in range(1, humans + 1)}
    leaders = {"R1": None, **{f"H{i}": "R1" if i == 1 else f"H{i - 1}" for i in range(1, humans + 1)}}
    order = compiled.manifest["state"]
    for _ in range(states):
        x = random_state(rng, humans, models, leaders)
        A, b = compiled.qp_setup(np.array([x[n] for n in order]))
        for u in (-3.0, 0.0, 1.5):
            for row, (psi, poles) in enumerate(rows):
                g = expected_g(psi, poles, {k: v for k, v in x.items() if not k.startswith("a_")}, u, models,
                               leaders)
                assert A[row, 0] * u - b[row] == pytest.approx(g, rel=1e-7, abs=1e-7), (row, x, u)


# -- the chain rule, row by row ----------------------------------------------------------------
@pytest.mark.parametrize("model_name", ["idm", "idm_standard", "fvdm"])
def test_second_human_behind_the_robot(model_name, cache_dir, rng):
    """R1 → H1 → H2, a speed cap on H2: ḟ_H2 by the chain rule (no u), u in ψ⁽³⁾, so b = 3 (not
    3 − c = 2); and a gap H1–H2, where ḟ_H2 is now the chain rule instead of the discrete one."""
    sc = Scenario(f"chain2_{model_name}", dt=0.01, influence="chain")
    R, (H1, H2) = lane(sc, model_name, 2)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0, 3.0])
    sc.require("gap", H1.p - H2.p - 10.0, poles=[1.0, 2.0, 3.0])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    assert [c["order"] for c in compiled.manifest["constraints"]] == [3, 3]
    assert compiled.manifest["influence"] == "chain"
    (cap, gap) = derive(sc.build()).constraints
    assert {r.human: r.rule for r in cap.jerk_rules} == {"H1": "direct", "H2": "chain"}
    assert cap.reach == 3 and cap.path == ("H2", "H1", "R1")
    rows = [(lambda x: 22.0 - x["v_H2"], [1.0, 2.0, 3.0]),
            (lambda x: x["p_H1"] - x["p_H2"] - 10.0, [1.0, 2.0, 3.0])]
    check_rows(compiled, rows, 2, model_name, rng)


def test_third_human_behind_the_robot(cache_dir, rng):
    """R1 → H1 → H2 → H3 with IDM: a speed cap on H3 needs b = 4."""
    sc = Scenario("chain3", dt=0.01, influence="chain")
    R, (H1, H2, H3) = lane(sc, "idm", 3)
    sc.require("cap", 22.0 - H3.v, poles=[1.0, 1.5, 2.0, 2.5])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    (cap,) = derive(sc.build()).constraints
    assert cap.b == 4 and cap.path == ("H3", "H2", "H1", "R1")
    check_rows(compiled, [(lambda x: 22.0 - x["v_H3"], [1.0, 1.5, 2.0, 2.5])], 3, "idm", rng, states=4)


def test_optimal_velocity_reads_positions_only(cache_dir, rng):
    """An OVM driver reads its leader's position only, so even directly behind the robot its
    ḟ has no u (the direct rule refuses a speed cap on it); under chain influence each link
    adds two derivatives: a cap on H1 needs b = 3, on H2 b = 5."""
    direct = Scenario("ovm_direct", dt=0.01)
    R, (H1,) = lane(direct, "ovm", 1)
    direct.require("cap1", 22.0 - H1.v, poles=[1.0, 2.0])
    with pytest.raises(DerivationError, match="no robot can influence constraint 'cap1'"):
        derive(direct.build())

    sc = Scenario("ovm_chain", dt=0.01, influence="chain")
    R, (H1, H2) = lane(sc, "ovm", 2)
    sc.require("cap1", 22.0 - H1.v, poles=[1.0, 2.0, 3.0])
    sc.require("cap2", 22.0 - H2.v, poles=[1.0, 1.5, 2.0, 2.5, 3.0])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    assert [c["order"] for c in compiled.manifest["constraints"]] == [3, 5]
    rows = [(lambda x: 22.0 - x["v_H1"], [1.0, 2.0, 3.0]),
            (lambda x: 22.0 - x["v_H2"], [1.0, 1.5, 2.0, 2.5, 3.0])]
    check_rows(compiled, rows, 2, "ovm", rng, states=4)


def test_role_scenario_chain(cache_dir, rng):
    """The same rule for a role objective: the second human behind the anchor."""
    sc = RoleScenario("chain_roles", dt=0.01, influence="chain")
    R = sc.role("R1", robot=True, v=20.0)
    H1 = sc.role("H1", behind=R, kind="human", v=20.0)
    H2 = sc.role("H2", behind=H1, kind="human", v=20.0)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0, 3.0])
    compiled = cbfgen.compile(sc, cache_dir=cache_dir)
    assert compiled.manifest["constraints"][0]["order"] == 3
    check_rows(compiled, [(lambda x: 22.0 - x["v_H2"], [1.0, 2.0, 3.0])], 2, "idm", rng, states=4)


# -- what stays as it was, and what is refused ---------------------------------------------------
def test_direct_rows_are_unchanged_under_chain(cache_dir):
    """A row with no chain human in it derives to the same A and b either way, and the default
    objective's digest does not mention the rule."""
    def build(**kw):
        sc = Scenario("same_rows", dt=0.01, **kw)
        R = sc.robot("R1", lane=1, p=0.0, v=30.0)
        H1 = sc.human("H1", lane=1, p=-74.3, v=30.0)
        sc.require("speed", 25.0 - H1.v, poles=[1.0, 2.0])
        sc.require("gap", R.p - H1.p - 20.0, poles=[1.0, 2.0, 3.0])
        return sc.build()

    direct, chain, default = build(influence="direct"), build(influence="chain"), build()
    assert direct.digest() == default.digest() != chain.digest()
    assert "influence" not in default.describe()
    a, b = derive(direct), derive(chain)
    assert a.A_matrix() == b.A_matrix() and a.b_vector() == b.b_vector()
    assert [dc.b for dc in a.constraints] == [dc.b for dc in b.constraints] == [2, 3]


def test_direct_influence_still_refuses_the_second_human():
    sc = Scenario("chain_off", dt=0.01)
    R, (H1, H2) = lane(sc, "idm", 2)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0])
    with pytest.raises(DerivationError, match="no robot can influence constraint 'cap'") as err:
        derive(sc.build())
    assert err.value.where.line is not None


def test_chain_that_ends_before_a_robot_is_refused():
    """B → H1 → H2 in lane 1, the robot in lane 2: no chain reaches it, the same error as today."""
    sc = Scenario("chain_nowhere", lanes=2, dt=0.01, influence="chain")
    sc.robot("R1", lane=2, p=0.0, v=20.0)
    sc.background("B", lane=1, p=10.0, v=20.0)
    sc.human("H1", lane=1, p=-20.0, v=20.0)
    H2 = sc.human("H2", lane=1, p=-50.0, v=20.0)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0])
    with pytest.raises(DerivationError, match="no robot can influence constraint 'cap': its CBF row") as err:
        derive(sc.build())
    assert err.value.where.line is not None


def test_order_short_of_the_chain_says_where_u_appears():
    sc = Scenario("chain_short", dt=0.01, influence="chain")
    R, (H1, H2) = lane(sc, "idm", 2)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0], order=2)
    with pytest.raises(DerivationError, match=r"first appears in derivative 3 .*H2 → H1 → R1.*order=3"):
        derive(sc.build())


def test_poles_must_match_the_chain_order():
    sc = Scenario("chain_poles", dt=0.01, influence="chain")
    R, (H1, H2) = lane(sc, "idm", 2)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0])
    with pytest.raises(DerivationError, match="differentiated b = 3 times, so it needs 3 poles"):
        derive(sc.build())


def test_deeper_than_the_rules_is_an_error():
    """ψ = v_H2 − v_X, X a human no robot reaches: b = 3 for H2's chain, but X's jerk has only
    the discrete rule, which has no derivative: an error at the constraint's line, not a guess."""
    sc = Scenario("chain_deep", lanes=2, dt=0.01, influence="chain")
    R, (H1, H2) = lane(sc, "idm", 2)
    sc.background("B", lane=2, p=0.0, v=20.0)
    X = sc.human("X", lane=2, p=-30.0, v=20.0)
    sc.require("match", H2.v - X.v + 5.0, poles=[1.0, 2.0, 3.0])
    with pytest.raises(DerivationError, match=r"past the jerk level \(D of j_X.*influence='chain'.*b = 3") as err:
        derive(sc.build())
    assert err.value.where.line is not None


def test_influence_must_be_known():
    with pytest.raises(cbfgen.ObjectiveError, match="influence must be 'direct' or 'chain'"):
        Scenario("bad_influence", influence="transitive")


def test_derivation_md_says_which_rule_and_why_b(cache_dir):
    sc = Scenario("chain_md", dt=0.01, influence="chain")
    R, (H1, H2) = lane(sc, "idm", 2)
    sc.require("cap", 22.0 - H2.v, poles=[1.0, 2.0, 3.0])
    text = cbfgen.compile(sc, cache_dir=cache_dir).folder.joinpath("derivation.md").read_text()
    assert "Chain-influence rule for H2 (its model depends on H1, whose model depends on R1):" in text
    assert "Direct-influence rule for H1 (its model depends on R1):" in text
    assert r"b = \max(3 - c, \rho) = \max(2, 3) = 3" in text
    assert r"\frac{\partial^{2} f_{H2}}{\partial p_{H1} \partial v_{H1}}" in text
