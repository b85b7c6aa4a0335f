"""Property-based: random scenarios and random smooth ψ compile to rows that match docs/design.md §3.

Hypothesis draws a layout (1–3 lanes; 1–4 robots, 1–4 humans with IDM, 0–4 background cars)
and one or two ψ built from the cars' p, v, f, jerk and parameters with +, ×, powers, sqrt,
exp and tanh (as a tree of our own, so that ψ is evaluated here without SymPy or cbfgen). Each
scenario must either

* compile, and every row of the generated Python module agree with an independent evaluation:
  ``A u − b`` must equal ``g(x, u) = ψ^(b) + Σ α_j ψ^(j)``, where ψ^(j) is the j-th derivative in
  t of ψ along a trajectory that follows docs/design.md §3 (ṗ = v; v̇ = u, f or 0; u̇ = (u − a)/Δt;
  ḟ by the direct-influence rule, computed here as the derivative of our own IDM along
  ṗ = v, v̇ = u | a | 0, or by the discrete rule (f − a)/Δt), taken numerically with mpmath
  at 40 digits, and α are the coefficients of ∏(s + p_i) from numpy; or
* be refused with an :class:`ObjectiveError` whose one-line message matches a known reason.

Nothing else may be raised. CI runs ``CI_EXAMPLES`` examples derandomised (one fixed seed, so a
failure reproduces); ``CBFGEN_HYPOTHESIS_EXAMPLES=5000`` runs more, randomised. Hypothesis
prints the failing example; the objective's ψ is printed too (``note``).
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass

import mpmath
import numpy as np
import sympy
from hypothesis import HealthCheck, assume, event, given, note, settings
from hypothesis import strategies as st

import cbfgen
from cbfgen import IDM, ObjectiveError, Scenario, UserModel
from cbfgen.authoring.dsl import CarHandle

CI_EXAMPLES = 150
EXAMPLES = int(os.environ.get("CBFGEN_HYPOTHESIS_EXAMPLES", CI_EXAMPLES))
SETTINGS = settings(
    max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES == CI_EXAMPLES, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
ELL, DT = 5.0, 0.01

#: What a refusal may say: the rules of docs/design.md §3 that a random ψ can break.
REASONS = (
    r"no robot can influence constraint",
    r"is not affine in the robot controls",
    r"needs a derivative past the jerk level",
    r"is differentiated b = \d+ times, so it needs \d+ poles",
    r"is used as it is \(b = 0\)",
    r"the expression is infinite or undefined",
)

# -- ψ as a tree: ("p", car) ("v", car) ("f", human) ("j", human) ("param", i) ("const", c)
#    ("add", a, b) ("mul", a, b) ("pow", a, k) ("sqrt", a) ("exp", a) ("tanh", a) ("inv", a)


@dataclass(frozen=True)
class Layout:
    lanes: int
    cars: tuple[tuple[str, str, int, float], ...]  # (name, kind R/H/B, lane, p)
    models: tuple[tuple[str, str], ...]  # (human, "normal" | "aggressive" | "follower")

    def names(self, kind: str) -> list[str]:
        return [n for n, k, _, _ in self.cars if k == kind]


@st.composite
def layouts(draw) -> Layout:
    lanes = draw(st.integers(1, 3))
    counts = {"R": draw(st.integers(1, 4)), "H": draw(st.integers(1, 4)), "B": draw(st.integers(0, 4))}
    named = [(f"{kind}{i}", kind, draw(st.integers(1, lanes))) for kind, n in counts.items()
             for i in range(1, n + 1)]
    cars, rank = [], {}
    for j in draw(st.permutations(range(len(named)))):  # the order of the cars, front first
        name, kind, lane = named[j]
        rank[lane] = rank.get(lane, -1) + 1
        cars.append((name, kind, lane, -12.0 * rank[lane]))  # 12 m apart: no overlap
    # IDM is the expensive model to derive and compile (its jerk-level rows are large), so most
    # humans follow the cheap linear model and a third drive IDM, to keep CI in its budget.
    kinds = st.sampled_from(["follower", "follower", "follower", "follower", "normal", "aggressive"])
    models = tuple((n, draw(kinds)) for n, k, *_ in cars if k == "H")
    return Layout(lanes, tuple(cars), models)


def trees(layout: Layout, n_params: int):
    # Robots' states are drawn less often: a product of them (v_R², v_R·u) is rarely affine in u.
    others = layout.names("H") + layout.names("B")
    cars = st.sampled_from(others * 3 + layout.names("R"))
    humans = layout.names("H")
    leaves = [st.tuples(st.just("p"), cars), st.tuples(st.just("v"), cars),
              st.tuples(st.just("f"), st.sampled_from(humans)), st.tuples(st.just("j"), st.sampled_from(humans)),
              st.tuples(st.just("const"), st.sampled_from([0.5, 1.5, -2.0, 3.0]))]
    if n_params:
        leaves.append(st.tuples(st.just("param"), st.integers(0, n_params - 1)))

    def extend(inner):
        return st.one_of(
            st.tuples(st.just("add"), inner, inner), st.tuples(st.just("mul"), inner, inner),
            st.tuples(st.just("pow"), inner, st.sampled_from([2, 3])),
            st.tuples(st.sampled_from(["sqrt", "exp", "tanh", "inv"]), inner),
        )

    return st.recursive(st.one_of(leaves), extend, max_leaves=4)


@st.composite
def problems(draw):
    layout = draw(layouts())
    n_params = draw(st.integers(0, 2))
    psis = draw(st.lists(trees(layout, n_params), min_size=1, max_size=2))
    # Most ψ get a term that a robot influences at the jerk level (a robot's p or v below it, the
    # f or jerk of a human led by a robot at it), so that most compile; the rest test refusals.
    lead = leaders(layout)
    led = [h for h in layout.names("H") if lead[h] in layout.names("R")]
    anchored = []
    for tree in psis:
        c = level_of(tree)
        options = [("p", r) for r in layout.names("R") if c <= 1] + [("v", r) for r in layout.names("R") if c <= 2]
        options += [(k, h) for h in led for k in ("f", "j") if "pvfj".index(k) >= c]
        anchored.append(("add", draw(st.sampled_from(options)), tree) if options and draw(st.integers(0, 5)) else tree)
    # None: the default order 3 - c; otherwise a number that may or may not be derivable.
    orders = [draw(st.sampled_from([None] * 6 + [0, 1, 2, 3])) for _ in anchored]
    return layout, n_params, anchored, orders


# Leaves are scaled to O(1) so that exp and powers of them stay finite (positions: tens of m).
SCALE = {"p": 50.0, "v": 30.0, "f": 2.0, "j": 2.0}


def to_sympy(tree, sc: Scenario, handles, params):
    op = tree[0]
    if op in SCALE:
        return getattr(handles[tree[1]], {"p": "p", "v": "v", "f": "f", "j": "jerk"}[op]) / SCALE[op]
    if op == "param":
        return params[tree[1]]
    if op == "const":
        return sympy.Float(tree[1])
    args = [to_sympy(t, sc, handles, params) for t in tree[1:] if isinstance(t, tuple)]
    if op == "add":
        return args[0] + args[1]
    if op == "mul":
        return args[0] * args[1]
    if op == "pow":
        return args[0] ** tree[2]
    if op == "sqrt":
        return sympy.sqrt(1 + args[0] ** 2)
    if op == "exp":
        return sympy.exp(args[0] / 4)
    if op == "tanh":
        return sympy.tanh(args[0])
    if op == "inv":
        return 1 / (1 + args[0] ** 2)
    raise AssertionError(op)


def evaluate(tree, w: dict):
    """ψ at the values w (mpmath numbers) of ``p_X``, ``v_X``, ``f_X``, ``j_X`` and ``theta``."""
    op = tree[0]
    if op in SCALE:
        return w[f"{op}_{tree[1]}"] / SCALE[op]
    if op == "param":
        return w["theta"][tree[1]]
    if op == "const":
        return mpmath.mpf(tree[1])
    a = evaluate(tree[1], w)
    if op == "add":
        return a + evaluate(tree[2], w)
    if op == "mul":
        return a * evaluate(tree[2], w)
    if op == "pow":
        return a ** tree[2]
    return {"sqrt": lambda: mpmath.sqrt(1 + a * a), "exp": lambda: mpmath.exp(a / 4),
            "tanh": lambda: mpmath.tanh(a), "inv": lambda: 1 / (1 + a * a)}[op]()


def level_of(tree) -> int:
    if tree[0] in SCALE:
        return "pvfj".index(tree[0])
    return max((level_of(t) for t in tree[1:] if isinstance(t, tuple)), default=-1)


# -- the model and the rules, our own -------------------------------------------------------

def leaders(layout: Layout) -> dict[str, str | None]:
    out = {}
    for name, _, lane, p in layout.cars:
        ahead = [(q, n) for n, _, ln, q in layout.cars if ln == lane and q > p]
        out[name] = min(ahead)[1] if ahead else None
    return out


def follower(me: CarHandle, P):
    """A linear car-follower (a user model): k (v_L − v) + 0.1 (s − 20); 0.3 (30 − v) alone."""
    lead = me.leader
    if lead is None:
        return 0.3 * (30.0 - me.v)
    return P.k * (lead.v - me.v) + 0.1 * (lead.p - me.p - ELL - 20.0)


def follower_value(v, p, v_lead, p_lead, k):
    if p_lead is None:
        return mpmath.mpf("0.3") * (30 - v)
    return k * (v_lead - v) + mpmath.mpf("0.1") * (p_lead - p - ELL - 20)


def idm(v, p, v_lead, p_lead, prm):
    """docs/design.md §2: a_max (1 − (v/v0)^4 − (s*/s)²) with s* = s0 + vT + vΔv / (2√(a_max b_max))."""
    v0, T, s0, a_max, b_max = prm
    free = a_max * (1 - (v / v0) ** 4)
    if p_lead is None:
        return free
    s = p_lead - p - ELL
    s_star = s0 + v * T + v * (v - v_lead) / (2 * mpmath.sqrt(a_max * b_max))
    return free - a_max * (s_star / s) ** 2


class Reference:
    """g(x, u) of every constraint, by docs/design.md §3, with mpmath."""

    def __init__(self, layout: Layout, compiled, psis, n_params):
        self.layout, self.psis = layout, psis
        self.kind = {n: k for n, k, *_ in layout.cars}
        self.lead = leaders(layout)
        self.models = dict(layout.models)
        self.state = compiled.manifest["state"]
        self.params = [p["name"] for p in compiled.manifest["params"]]
        self.n_user = n_params
        self.poles = [c["poles"] or [] for c in compiled.manifest["constraints"]]
        self.orders = [c["order"] for c in compiled.manifest["constraints"]]

    def _f(self, h, P, V, theta):
        ld = self.lead[h]
        leader = (None, None) if ld is None else (V[ld], P[ld])
        if self.models[h] == "follower":
            return follower_value(V[h], P[h], *leader, theta[self.params.index(f"k_{h}")])
        prm = [theta[self.params.index(f"{k}_{h}")] for k in ("v0", "T", "s0", "a_max", "b_max")]
        return idm(V[h], P[h], *leader, prm)

    def g(self, x, u, theta):
        mpmath.mp.dps = 40
        x = {n: mpmath.mpf(float(v)) for n, v in zip(self.state, x)}
        theta = [mpmath.mpf(float(t)) for t in theta]
        robots = self.layout.names("R")
        U = {r: mpmath.mpf(float(ui)) for r, ui in zip(robots, u)}
        P = {n: x[f"p_{n}"] for n in self.kind}
        V = {n: x[f"v_{n}"] for n in self.kind}
        A = {n: x[f"a_{n}"] for n in self.kind}
        F, Fdot = {}, {}
        for h in self.layout.names("H"):
            F[h] = self._f(h, P, V, theta)
            ld = self.lead[h]
            if ld is not None and self.kind[ld] == "R":  # direct: d/ds f along ṗ = v, v̇ = u | a | 0
                rate = {n: U[n] if k == "R" else A[n] if k == "H" else 0 for n, k in self.kind.items()}
                Fdot[h] = mpmath.diff(lambda s: self._f(
                    h, {n: P[n] + V[n] * s for n in P}, {n: V[n] + rate[n] * s for n in V}, theta), 0)
            else:  # discrete
                Fdot[h] = (F[h] - A[h]) / DT
        # The trajectory along which ψ is differentiated (polynomial in t, derivatives as §3).
        acc = {n: U[n] if k == "R" else F[n] if k == "H" else 0 for n, k in self.kind.items()}
        jerk = {n: (U[n] - A[n]) / DT if k == "R" else Fdot[n] if k == "H" else 0 for n, k in self.kind.items()}

        def w(t):
            out = {"theta": theta}
            for n in self.kind:
                out[f"p_{n}"] = P[n] + V[n] * t + acc[n] * t ** 2 / 2 + jerk[n] * t ** 3 / 6
                out[f"v_{n}"] = V[n] + acc[n] * t + jerk[n] * t ** 2 / 2
                if self.kind[n] == "H":
                    out[f"f_{n}"] = F[n] + Fdot[n] * t
                    out[f"j_{n}"] = Fdot[n]
            return out

        rows, scales = [], []
        for tree, poles, b in zip(self.psis, self.poles, self.orders):
            derivs = list(mpmath.diffs(lambda t: evaluate(tree, w(t)), 0, b)) if b else [evaluate(tree, w(0))]
            coeffs = np.poly([-p for p in poles])[::-1] if b else [1.0]  # α_0 … α_{b−1}, 1
            terms = [mpmath.mpf(float(c)) * d for c, d in zip(coeffs, derivs)]
            rows.append(float(mpmath.fsum(terms)))
            scales.append(float(max(abs(t) for t in terms)))
        return np.array(rows), np.array(scales)

    def psi(self, x, theta):
        """ψ with a jerk by the discrete rule, as the generated psi says it takes it."""
        mpmath.mp.dps = 40
        xs = {n: mpmath.mpf(float(v)) for n, v in zip(self.state, x)}
        theta = [mpmath.mpf(float(t)) for t in theta]
        P = {n: xs[f"p_{n}"] for n in self.kind}
        V = {n: xs[f"v_{n}"] for n in self.kind}
        w = {"theta": theta, **{f"p_{n}": P[n] for n in P}, **{f"v_{n}": V[n] for n in V}}
        for h in self.layout.names("H"):
            f = self._f(h, P, V, theta)
            w[f"f_{h}"], w[f"j_{h}"] = f, (f - xs[f"a_{h}"]) / DT
        return np.array([float(evaluate(tree, w)) for tree in self.psis])


def states(layout: Layout, compiled, n: int, rng) -> np.ndarray:
    """n states with the declared order in every lane and bumper gaps of 2–40 m."""
    index = {s: i for i, s in enumerate(compiled.manifest["state"])}
    X = np.empty((n, len(index)))
    for lane in range(1, layout.lanes + 1):
        ranked = sorted((c for c in layout.cars if c[2] == lane), key=lambda c: -c[3])
        p = rng.uniform(-20, 20, n)
        for name, *_ in ranked:
            X[:, index[f"p_{name}"]] = p
            X[:, index[f"v_{name}"]] = rng.uniform(5, 35, n)
            X[:, index[f"a_{name}"]] = rng.uniform(-3, 2, n)
            p = p - ELL - rng.uniform(2, 40, n)
    return X


def build(layout: Layout, n_params: int, psis, orders) -> Scenario:
    sc = Scenario("prop", lanes=layout.lanes, dt=DT)
    handles = {}
    for name, kind, lane, p in layout.cars:
        if kind == "R":
            handles[name] = sc.robot(name, lane=lane, p=p, v=20.0)
        elif kind == "H":
            model = {"normal": IDM.normal(), "aggressive": IDM.aggressive(),
                     "follower": UserModel(follower, params={"k": 0.5})}[dict(layout.models)[name]]
            handles[name] = sc.human(name, lane=lane, p=p, v=20.0, model=model)
        else:
            handles[name] = sc.background(name, lane=lane, p=p, v=20.0)
    params = [sc.param(f"k{i}", 0.5 + i) for i in range(n_params)]
    for i, (tree, order) in enumerate(zip(psis, orders)):
        c = level_of(tree)
        b = order if order is not None else max(3 - c, 0)
        poles = [1.0 + 0.5 * k for k in range(b)] or None
        sc.require(f"c{i}", to_sympy(tree, sc, handles, params), poles=poles, order=order)
    return sc


def source(layout: Layout, sc: Scenario) -> str:
    """The scenario as an objective file, to reproduce a failure with ``cbfgen compile``."""
    lines = ["import sympy", "from cbfgen import IDM, Scenario, UserModel", "",
             "def follower(me, P):", "    lead = me.leader",
             "    if lead is None:", "        return 0.3 * (30.0 - me.v)",
             f"    return P.k * (lead.v - me.v) + 0.1 * (lead.p - me.p - {ELL} - 20.0)", "",
             f"sc = Scenario('prop', lanes={layout.lanes}, dt={DT})"]
    models = dict(layout.models)
    for name, kind, lane, p in layout.cars:
        call = {"R": "robot", "H": "human", "B": "background"}[kind]
        model = {"normal": ", model=IDM.normal()", "aggressive": ", model=IDM.aggressive()",
                 "follower": ", model=UserModel(follower, params={'k': 0.5})"}.get(models.get(name), "")
        lines.append(f"sc.{call}({name!r}, lane={lane}, p={p}, v=20.0{model})")
    lines += [f"sc.param({p.name!r}, {p.default})" for p in sc._params]
    lines += [f"sc.require({r.name!r}, {sympy.sstr(r.psi, full_prec=True)!r}, poles={r.poles}, order={r.order})"
              for r in sc._requirements]
    return "\n".join(lines)


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_random_objectives_compile_to_the_rules_or_are_refused_with_a_reason(shared_cache, problem, seed):
    layout, n_params, psis, orders = problem
    assume(all(level_of(t) >= 0 for t in psis))  # a ψ of constants is another test's case
    note(f"layout: {layout}")
    try:
        sc = build(layout, n_params, psis, orders)
        note("objective file:\n" + source(layout, sc))
        compiled = cbfgen.compile(sc, backend="python", cache_dir=shared_cache)
    except ObjectiveError as exc:
        text = str(exc)
        assert "\n" not in text
        reason = next((r for r in REASONS if re.search(r, text)), None)
        assert reason is not None, f"unclassified refusal: {text}"
        event(f"refused: {reason}")
        return
    event(f"compiled (max level {max(level_of(t) for t in psis)})")
    rng = np.random.default_rng(seed)
    ref = Reference(layout, compiled, psis, n_params)
    X = states(layout, compiled, 4, rng)
    theta = compiled.theta_default * rng.uniform(0.8, 1.2, compiled.np)
    A, b, status = compiled.qp_setup_batch(X, theta, return_status=True)
    assert (status == 0).all(), status
    psi = compiled.psi_batch(X, theta)
    for k in range(len(X)):
        np.testing.assert_allclose(psi[k], ref.psi(X[k], theta), rtol=1e-11, atol=1e-11)
        for u in (np.zeros(compiled.nu), rng.uniform(-4, 2, compiled.nu)):
            expected, scale = ref.g(X[k], u, theta)
            got = A[k] @ u - b[k]
            # The generated rows are float64 sums of O(100) terms after CSE, each within a few
            # ulps; 1e-9 of the largest term of g (α_j ψ^(j), with 1/Δt = 100 factors inside)
            # leaves room for cancellation among terms ~1e4 times larger than g, while an error
            # in a rule (a missing term, a wrong α, a/f swapped) moves g by far more. mpmath's
            # derivatives at 40 digits are exact to that tolerance.
            assert np.all(np.abs(got - expected) <= 1e-9 * (1 + scale)), (k, u, got, expected, scale)
