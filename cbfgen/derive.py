"""The derivation of DESIGN §3, and nothing else.

For each constraint ψ ≥ 0 of an objective:

1. its *order* c is the highest level of a state it contains (p 0, v 1, f 2, jerk 3), and it is
   differentiated b = 3 − c times (or as the constraint says);
2. the total derivative D follows the dynamics: D p = v; D v = u (robot), f (human), 0
   (background); D f and D u are kept as placeholders ḟ and u̇ — and D of those is an error,
   never a guess;
3. g = ψ^(b) + Σ_{j<b} α_j ψ^(j), with α from the poles: (s+p_1)…(s+p_b) = s^b + α_{b−1}s^{b−1} + … + α_0;
4. the placeholders are replaced by the paper's rules: u̇_j = (u_j − a_j)/Δt (discrete rule for
   robots); ḟ_i = λ + Σ ∂f_i/∂v_Rj u_j when f_i depends on a robot's state (direct influence),
   else ḟ_i = (f_i − a_i)/Δt (discrete rule for humans);
5. g must be affine in u: A = ∂g/∂u, b = −g|_{u=0}.

A cost term e of ``sc.minimize`` (DESIGN §4) goes through the same steps, as a constraint whose
ψ is e: the same order, D, α and rules, the same errors (naming it a cost term), and the same
affine extraction, read as e = cᵀu + d with c = A and d = −b.

Expressions keep f_i and ∂f_i/∂(·) as symbols, as the paper writes them (that is what
``derivation.md`` shows); :meth:`Derivation.concrete` substitutes the models for code generation.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import reduce
from operator import mul

import sympy

from cbfgen.errors import DerivationError
from cbfgen.model import CarSymbols, Kind, real_symbol
from cbfgen.model.expressions import sympy_number
from cbfgen.model.objective import Constraint, Objective

__all__ = ["derive", "Derivation", "DerivedConstraint", "JerkRule", "alpha_from_poles", "order_of"]

#: Level of each kind of symbol in the order of ψ (DESIGN §3).
POSITION, VELOCITY, ACCELERATION, JERK = 0, 1, 2, 3


def alpha_from_poles(poles: tuple[float, ...]) -> tuple[sympy.Expr, ...]:
    """[α0 … α_{b−1}] with (s+p_1)…(s+p_b) = s^b + α_{b−1} s^{b−1} + … + α_0."""
    s = sympy.Symbol("s")
    poly = sympy.Poly(reduce(mul, (s + sympy_number(p) for p in poles), sympy.Integer(1)), s)
    coeffs = list(reversed(poly.all_coeffs()))  # α0, α1, …, 1
    return tuple(sympy_number(float(c)) for c in coeffs[:-1])


@dataclass(frozen=True)
class JerkRule:
    """How a human's jerk ḟ_i was replaced: ``direct`` (λ + Σ ∂f/∂v_R u) or ``discrete``."""

    human: str
    rule: str  # "direct" | "discrete"
    robots: tuple[str, ...]  # the robots whose state f_i depends on (direct only)
    expr: sympy.Expr  # the replacement, with ∂f/∂(·) placeholders
    lam: sympy.Expr | None  # λ: the part without u (direct only)


@dataclass(frozen=True)
class DerivedConstraint:
    """One constraint carried through the derivation."""

    constraint: Constraint
    level: int  # c
    b: int
    alpha: tuple[sympy.Expr, ...]
    derivatives: tuple[sympy.Expr, ...]  # ψ^(0) … ψ^(b), with ḟ and u̇ placeholders
    jerk_rules: tuple[JerkRule, ...]
    robot_rules: tuple[str, ...]  # robots whose u̇ was replaced by the discrete rule
    g: sympy.Expr  # after the rules
    A: tuple[sympy.Expr, ...]  # ∂g/∂u per control
    b_entry: sympy.Expr

    @property
    def name(self) -> str:
        return self.constraint.name


@dataclass
class Derivation:
    """The result of :func:`derive` for a whole objective."""

    objective: Objective
    constraints: tuple[DerivedConstraint, ...]
    partials: dict[sympy.Symbol, sympy.Expr] = field(default_factory=dict)
    partial_latex: dict[sympy.Symbol, str] = field(default_factory=dict)
    #: The cost terms, derived as constraints (e = g): c = ∂e/∂u is their ``A``, d = −``b_entry``.
    costs: tuple[DerivedConstraint, ...] = ()

    def concrete(self, expr: sympy.Expr) -> sympy.Expr:
        """Substitute ∂f/∂(·) and then every f_i by the models: an expression of x and θ only."""
        expr = expr.xreplace(self.partials)
        return expr.xreplace({real_symbol(f"f_{h}"): m.expr for h, m in self.objective.models.items()})

    def A_matrix(self) -> list[list[sympy.Expr]]:
        """A (NC × NU) as expressions of x and θ."""
        return [[self.concrete(a) for a in dc.A] for dc in self.constraints]

    def b_vector(self) -> list[sympy.Expr]:
        return [self.concrete(dc.b_entry) for dc in self.constraints]

    def cost_matrix(self) -> list[list[sympy.Expr]]:
        """c (NK × NU): row k is ∂e_k/∂u of cost term k, as expressions of x and θ."""
        return [[self.concrete(a) for a in dc.A] for dc in self.costs]

    def cost_offsets(self) -> list[sympy.Expr]:
        """d (NK): e_k at u = 0, so that e_k = c_kᵀu + d_k."""
        return [self.concrete(-dc.b_entry) for dc in self.costs]

    def psi_values(self) -> list[sympy.Expr]:
        """ψ_i as expressions of x and θ. A jerk in ψ is evaluated by the discrete rule
        (f_i − a_i)/Δt, which needs no u: the jerk the human shows if it applies f now."""
        dt = sympy.Float(self.objective.dt)
        jerks = {real_symbol(f"j_{h}"): (real_symbol(f"f_{h}") - real_symbol(f"a_{h}")) / dt
                 for h in self.objective.models}
        return [self.concrete(dc.constraint.psi.xreplace(jerks)) for dc in self.constraints]

    def guarded_gaps(self, costs: bool = False) -> list[tuple[str, sympy.Expr]]:
        """Bumper gaps that the models used by the outputs divide by: (human, gap) pairs; those
        of the constraints (A, b, ψ), or with ``costs`` those of the cost terms (c, d)."""
        used: set[str] = set()
        derived = self.costs if costs else self.constraints
        exprs = [e for dc in derived for e in (*dc.A, dc.b_entry, dc.constraint.psi)]
        names = {s.name for e in exprs for s in e.free_symbols}
        for h in self.objective.models:
            if f"f_{h}" in names or f"j_{h}" in names or any(n.startswith(f"_df_{h}_") for n in names):
                used.add(h)
        return [(h, m.gap) for h, m in self.objective.models.items() if h in used and m.gap is not None]


class _Deriver:
    """Holds the symbol tables of one objective while its constraints are derived."""

    def __init__(self, objective: Objective):
        self.obj = objective
        self.dt = sympy.Float(objective.dt)
        self.cars: dict[str, CarSymbols] = objective.car_symbols()
        self.level: dict[sympy.Symbol, int] = {}
        self.rate: dict[sympy.Symbol, sympy.Expr | None] = {}
        self.udot: dict[str, sympy.Symbol] = {}
        for name, s in self.cars.items():
            self.level[s.p], self.rate[s.p] = POSITION, s.v
            velocity_rate = {Kind.ROBOT: s.u, Kind.HUMAN: s.f, Kind.BACKGROUND: sympy.Integer(0)}
            self.level[s.v], self.rate[s.v] = VELOCITY, velocity_rate[s.kind]
            if s.kind is Kind.ROBOT:
                du = real_symbol(f"_du_{name}")
                self.udot[name] = du
                self.level[s.u], self.rate[s.u] = ACCELERATION, du
                self.level[du], self.rate[du] = JERK, None
            if s.kind is Kind.HUMAN:
                self.level[s.f], self.rate[s.f] = ACCELERATION, s.j
                self.level[s.j], self.rate[s.j] = JERK, None
        self.partials: dict[sympy.Symbol, sympy.Expr] = {}
        self.partial_latex: dict[sympy.Symbol, str] = {}
        self.jerk_rules = {h: self._jerk_rule(h) for h in objective.models}

    # -- D ---------------------------------------------------------------------------------
    def D(self, expr: sympy.Expr, label: str, where) -> sympy.Expr:
        """The total time derivative along the dynamics, with ḟ and u̇ as placeholders."""
        total = sympy.Integer(0)
        for sym in sorted(expr.free_symbols, key=lambda s: s.name):
            if sym not in self.rate:
                continue  # a parameter: constant in time
            rate = self.rate[sym]
            if rate is None:
                raise DerivationError(
                    f"{label} needs a derivative past the jerk level (D of "
                    f"{_pretty(sym)}): lower order= or write ψ at a lower level",
                    where,
                )
            total += sympy.diff(expr, sym) * rate
        return total

    def order_of(self, c: Constraint, what: str = "constraint") -> int:
        levels = [self.level[s] for s in c.psi.free_symbols if s in self.level]
        if not levels:
            raise DerivationError(
                f"{what} {c.name!r} contains no car state: {_subject(what)} must involve a position, "
                "speed, acceleration f or jerk",
                c.where,
            )
        return max(levels)

    # -- the rules -------------------------------------------------------------------------
    def _partial(self, human: str, wrt: sympy.Symbol, value: sympy.Expr) -> sympy.Symbol:
        sym = real_symbol(f"_df_{human}_d{wrt.name}")
        self.partials[sym] = value
        self.partial_latex[sym] = (
            rf"\frac{{\partial f_{{{human}}}}}{{\partial {sympy.latex(wrt)}}}"
        )
        return sym

    def _jerk_rule(self, human: str) -> JerkRule:
        model = self.obj.models[human]
        depends = model.expr.free_symbols
        robots = tuple(
            n for n, s in self.cars.items()
            if s.kind is Kind.ROBOT and (s.p in depends or s.v in depends)
        )
        me = self.cars[human]
        if not robots:  # discrete rule for humans not directly influenced by any robot
            return JerkRule(human, "discrete", (), (me.f - me.a) / self.dt, None)
        # Direct influence: the chain rule over every car f_i depends on, with v̇ = u for
        # robots, the measured a for humans and 0 for background cars.
        lam, with_u = sympy.Integer(0), sympy.Integer(0)
        for name, s in self.cars.items():
            for state, rate in ((s.p, s.v), (s.v, {Kind.ROBOT: s.u, Kind.HUMAN: s.a}.get(s.kind))):
                if state not in depends or rate is None:
                    continue
                value = sympy.diff(model.expr, state)
                if value == 0:
                    continue
                term = self._partial(human, state, value) * rate
                if s.kind is Kind.ROBOT and state == s.v:
                    with_u += term
                else:
                    lam += term
        return JerkRule(human, "direct", robots, lam + with_u, lam)

    # -- one constraint --------------------------------------------------------------------
    def derive(self, c: Constraint, what: str = "constraint") -> DerivedConstraint:
        """One constraint through steps 1–5; ``what`` names it in errors ("cost term" for the
        expression of a cost term, which is derived exactly as a constraint's ψ)."""
        level = self.order_of(c, what)
        b = c.order if c.order is not None else max(JERK - level, 0)
        alpha = self._alpha(c, b, what)
        derivatives = [c.psi]
        for _ in range(b):
            derivatives.append(self.D(derivatives[-1], f"{what} {c.name!r}", c.where))
        g = derivatives[b] + sum((a * d for a, d in zip(alpha, derivatives[:b])), sympy.Integer(0))
        names = {s.name for s in g.free_symbols}
        jerk_rules = tuple(r for h, r in self.jerk_rules.items() if f"j_{h}" in names)
        robot_rules = tuple(r for r, du in self.udot.items() if du.name in names)
        replace = {real_symbol(f"j_{r.human}"): r.expr for r in jerk_rules}
        replace.update({self.udot[r]: (self.cars[r].u - self.cars[r].a) / self.dt for r in robot_rules})
        g = sympy.expand(g.xreplace(replace))
        controls = self.obj.control_symbols()
        A = tuple(sympy.diff(g, u) for u in controls)
        self._check_affine(c, A, controls, what)
        b_entry = -g.xreplace({u: 0 for u in controls})
        return DerivedConstraint(c, level, b, alpha, tuple(derivatives), jerk_rules, robot_rules,
                                 g, A, b_entry)

    def _alpha(self, c: Constraint, b: int, what: str) -> tuple[sympy.Expr, ...]:
        given = c.poles if c.poles is not None else c.alpha
        label = "poles" if c.poles is not None else "alpha"
        if b == 0:
            if given:
                raise DerivationError(
                    f"{what} {c.name!r} is used as it is (b = 0): remove its {label}", c.where
                )
            return ()
        if given is None:
            raise DerivationError(
                f"{what} {c.name!r} is differentiated b = {b} times: give poles= ({b} "
                f"positive numbers) or alpha= ({b} coefficients)",
                c.where,
            )
        if len(given) != b:
            raise DerivationError(
                f"{what} {c.name!r} is differentiated b = {b} times, so it needs {b} {label}, "
                f"got {len(given)}",
                c.where,
            )
        return alpha_from_poles(c.poles) if c.poles is not None else tuple(sympy_number(a) for a in c.alpha)

    def _check_affine(self, c: Constraint, A, controls, what: str) -> None:
        concrete = [a.xreplace(self.partials) for a in A]
        subject, row = _subject(what), "CBF row" if what == "constraint" else "derived expression"
        for u, a in zip(controls, concrete):
            inside = a.free_symbols & set(controls)
            if inside:
                raise DerivationError(
                    f"{what} {c.name!r} is not affine in the robot controls after "
                    f"differentiation: ∂g/∂{u.name} still depends on "
                    f"{', '.join(sorted(s.name for s in inside))}; rewrite {subject} so that it is "
                    "linear in the robots' states at the level the controls enter",
                    c.where,
                )
        if all(_is_zero(a) for a in concrete):
            raise DerivationError(
                f"no robot can influence {what} {c.name!r}: its {row} does not depend on any robot "
                f"control ({subject} involves no robot and no human whose model depends on one)",
                c.where,
            )


def _subject(what: str) -> str:
    """How an error names the expression: ψ of a constraint, the expression of a cost term."""
    return "ψ" if what == "constraint" else "the expression"


def _is_zero(expr: sympy.Expr) -> bool:
    """Identically zero? Structural zero first; otherwise evaluate at a few fixed generic points
    (cheap), and only if it vanishes at all of them ask SymPy's simplify to be sure."""
    if expr == 0:
        return True
    symbols = sorted(expr.free_symbols, key=lambda s: s.name)
    for k in range(3):
        point = {s: sympy.Float(1.3 + 0.37 * i + 0.91 * k) for i, s in enumerate(symbols)}
        value = expr.xreplace(point).evalf()
        if not value.is_number or abs(complex(value)) > 1e-12:
            return False
    return sympy.simplify(expr) == 0


def _pretty(sym: sympy.Symbol) -> str:
    name = sym.name
    if name.startswith("_du_"):
        return f"u̇_{name[4:]} (the derivative of a robot's acceleration)"
    if name.startswith("j_"):
        return f"j_{name[2:]} (a human's jerk)"
    return name


def order_of(objective: Objective, constraint: Constraint) -> int:
    """The order c of ψ: the highest level of a state it contains."""
    return _Deriver(objective).order_of(constraint)


def derive(objective: Objective) -> Derivation:
    """Carry every constraint of ``objective`` through DESIGN §3.

    Raises
    ------
    DerivationError
        With the constraint's name and source line, for a ψ with no state, one needing
        derivatives past the jerk level, wrong poles/α, a g not affine in u, or a g no robot
        can influence.
    """
    deriver = _Deriver(objective)
    constraints = tuple(deriver.derive(c) for c in objective.constraints)
    costs = tuple(deriver.derive(k.term, "cost term") for k in objective.costs)
    return Derivation(objective, constraints, deriver.partials, deriver.partial_latex, costs)
