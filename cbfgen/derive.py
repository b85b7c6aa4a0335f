"""The derivation of docs/design.md §3, and nothing else.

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

With ``influence="chain"`` (docs/design.md §3.3) a human whose model reaches a robot only through other
modelled humans (or through a robot's position) gets the chain rule instead: ḟ_i is the chain
rule over every car f_i depends on with v̇_k = f_k for the humans. That ḟ_i has no u, but it has a derivative
along the dynamics (the f_k have their own rules, each ∂f_i/∂(·) its own chain rule), so ψ is
differentiated b = max(3 − c, ρ) times, ρ being the number of derivatives after which a robot's u
first appears (:meth:`_Deriver.reach`).

A cost term e of ``sc.minimize`` (docs/design.md §4) goes through the same steps, as a constraint whose
ψ is e: the same order, D, α and rules, the same errors (naming it a cost term), and the same
affine extraction, read as e = cᵀu + d with c = A and d = −b.

Expressions keep f_i and ∂f_i/∂(·) as symbols, as the paper writes them (that is what
``derivation.md`` shows); :meth:`Derivation.concrete` substitutes the models for code generation.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import reduce
from operator import mul
from typing import Callable

import sympy

from cbfgen.errors import DerivationError, UninfluencedError
from cbfgen.model import CarSymbols, Kind, real_symbol
from cbfgen.model.expressions import sympy_number
from cbfgen.model.objective import Constraint, Objective

__all__ = ["derive", "Derivation", "DerivedConstraint", "JerkRule", "alpha_from_poles", "order_of"]

#: Level of each kind of symbol in the order of ψ (docs/design.md §3).
POSITION, VELOCITY, ACCELERATION, JERK = 0, 1, 2, 3
#: v̇ of each kind of car in a chain rule, as an attribute of its :class:`CarSymbols` (a background
#: car's is 0, so it has none). The direct rule gives the humans their measured acceleration, as
#: the paper's λ does; the chain rule gives them their model f, which, unlike a measurement, has a
#: derivative along the dynamics — the next derivative of ψ needs it.
DIRECT_RATES = {Kind.ROBOT: "u", Kind.HUMAN: "a"}
CHAIN_RATES = {Kind.ROBOT: "u", Kind.HUMAN: "f"}


def alpha_from_poles(poles: tuple[float, ...]) -> tuple[sympy.Expr, ...]:
    """[α0 … α_{b−1}] with (s+p_1)…(s+p_b) = s^b + α_{b−1} s^{b−1} + … + α_0."""
    s = sympy.Symbol("s")
    poly = sympy.Poly(reduce(mul, (s + sympy_number(p) for p in poles), sympy.Integer(1)), s)
    coeffs = list(reversed(poly.all_coeffs()))  # α0, α1, …, 1
    return tuple(sympy_number(float(c)) for c in coeffs[:-1])


@dataclass(frozen=True)
class JerkRule:
    """How a human's jerk ḟ_i was replaced: ``direct`` (λ + Σ ∂f/∂v_R u), ``chain`` (the chain
    rule with v̇ = f for humans, no u) or ``discrete``."""

    human: str
    rule: str  # "direct" | "chain" | "discrete"
    robots: tuple[str, ...]  # the robots whose state f_i depends on (direct), or that end its chain
    expr: sympy.Expr  # the replacement, with ∂f/∂(·) placeholders
    lam: sympy.Expr | None  # λ: the part without u (direct only)
    #: chain only: the humans from f_i's leader-in-influence to the one a robot acts on directly,
    #: e.g. ("H1",) for R → H1 → H2 (H2's model depends on H1, H1's on R).
    via: tuple[str, ...] = ()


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
    #: chain influence only: ρ, the derivatives after which some robot's u first appears in ψ's
    #: (None: never, under the rules), and the cars it comes through (human … robot).
    reach: int | None = None
    path: tuple[str, ...] = ()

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
        self.chain = objective.influence == "chain"
        self.cars: dict[str, CarSymbols] = objective.car_symbols()
        self.level: dict[sympy.Symbol, int] = {}
        self.owner: dict[sympy.Symbol, str] = {}  # state symbol -> its car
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
            for sym in (s.p, s.v, s.f, s.j):
                if sym is not None:
                    self.owner[sym] = name
        self.partials: dict[sympy.Symbol, sympy.Expr] = {}
        self.partial_latex: dict[sympy.Symbol, str] = {}
        # Rates computed when D first meets the symbol (chain influence only): a chain human's
        # jerk, and each ∂f/∂(·) of a chain human, which are functions of the state too.
        self._pending: dict[sympy.Symbol, Callable[[], sympy.Expr]] = {}
        self.influence = self._influence()
        self.jerk_rules = {h: self._jerk_rule(h) for h in objective.models}
        for h, r in self.jerk_rules.items():
            if r.rule == "chain":  # ḟ has no u, but a derivative: D of its chain rule
                j = self.cars[h].j
                del self.rate[j]
                self._pending[j] = lambda expr=r.expr, h=h: self.D(expr, f"the chain rule of {h}", None)

    # -- D ---------------------------------------------------------------------------------
    def D(self, expr: sympy.Expr, label: str, where, hint: str = "") -> sympy.Expr:
        """The total time derivative along the dynamics, with ḟ and u̇ as placeholders (and,
        under chain influence, the chain humans' ḟ and ∂f/∂(·) differentiated by their rules)."""
        total = sympy.Integer(0)
        for sym in sorted(expr.free_symbols, key=lambda s: s.name):
            if sym in self._pending:
                self.rate[sym] = self._pending.pop(sym)()
            if sym not in self.rate:
                continue  # a parameter: constant in time
            rate = self.rate[sym]
            if rate is None:
                raise DerivationError(
                    f"{label} needs a derivative past the jerk level (D of "
                    f"{_pretty(sym)}): lower order= or write ψ at a lower level{hint}",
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

    def reach(self, c: Constraint) -> tuple[int | None, tuple[str, ...]]:
        """ρ, the number of derivatives after which a robot's u first appears in ψ under the
        chain-influence rules, and the cars it comes through (ψ's car first, the robot last);
        (None, ()) if it never does.

        A robot's speed reaches u in 1 derivative and its position in 2; a reached human's f in
        the number of :meth:`_influence` (1 under the direct rule), its speed in one more, its
        position in two more, and its jerk ḟ in one fewer."""
        best: tuple[int, tuple[str, ...]] | None = None
        for sym in sorted(c.psi.free_symbols, key=lambda s: s.name):
            car = self.owner.get(sym)
            if car is None:
                continue
            if self.cars[car].kind is Kind.ROBOT:
                steps, path = ACCELERATION - self.level[sym], (car,)
            elif car in self.influence:
                f_steps, after = self.influence[car]
                steps, path = f_steps + ACCELERATION - self.level[sym], (car, *after)
            else:
                continue
            if best is None or steps < best[0]:
                best = (steps, path)
        return best if best is not None else (None, ())

    # -- the rules -------------------------------------------------------------------------
    def _influence(self) -> dict[str, tuple[int, tuple[str, ...]]]:
        """The humans a robot's influence reaches, each with the number of derivatives of f_i
        after which a robot's u appears and the cars it comes through (the robot last).

        Direct influence: f_i depends on a robot's state; (1, (R,)) when on its speed (ḟ_i has
        u). Under chain influence, also through the states f_i depends on: a robot's position
        p_R (u after 2 derivatives of f_i), a reached human k's speed (1 + k's number) or
        position (2 + k's number), by the shortest way (the first in declaration order among
        equals). A human whose model reads a robot's position but no robot's speed is thus
        (2, (R,)) under chain influence, with the chain rule, and direct influence (whose ḟ has
        no u) otherwise."""
        depends = {h: m.expr.free_symbols for h, m in self.obj.models.items()}
        found: dict[str, tuple[int, tuple[str, ...]]] = {}
        for h in depends:
            robot = next((n for n, s in self.cars.items() if s.kind is Kind.ROBOT
                          and (s.v in depends[h] or (not self.chain and s.p in depends[h]))), None)
            if robot is not None:
                found[h] = (1, (robot,))
        changed = self.chain
        while changed:  # shortest ways by relaxation: the graph is a handful of cars
            changed = False
            for h in depends:
                for k, s in self.cars.items():
                    if k == h or (s.kind is Kind.HUMAN and k not in found) or s.kind is Kind.BACKGROUND:
                        continue
                    base, after = (0, ()) if s.kind is Kind.ROBOT else found[k]
                    for state, steps in ((s.v, base + 1), (s.p, base + 2)):
                        if state in depends[h] and (h not in found or steps < found[h][0]):
                            found[h], changed = (steps, (k, *after)), True
        return found

    def _partial(self, human: str, wrt: tuple[sympy.Symbol, ...], value: sympy.Expr) -> sympy.Symbol:
        """The placeholder of ∂^n f_human/∂wrt (one symbol whatever the order of ``wrt``: the
        partials of a smooth model commute), with its value and LaTeX recorded."""
        key = tuple(sorted(wrt, key=lambda w: w.name))
        sym = _partial_symbol(human, key)
        if sym in self.partials:
            return sym
        self.partials[sym] = value
        counts = {w: key.count(w) for w in key}
        below = " ".join(rf"\partial {sympy.latex(w)}" + (f"^{{{n}}}" if n > 1 else "") for w, n in counts.items())
        above = rf"\partial f_{{{human}}}" if len(key) == 1 else rf"\partial^{{{len(key)}}} f_{{{human}}}"
        self.partial_latex[sym] = rf"\frac{{{above}}}{{{below}}}"
        if self.chain:  # a function of the state like f itself, so it has its own chain rule
            self._pending[sym] = lambda: sum(self._chain_rule(human, key, CHAIN_RATES), sympy.Integer(0))
        return sym

    def _chain_rule(self, human: str, wrt: tuple[sympy.Symbol, ...],
                    rates: dict[Kind, str]) -> tuple[sympy.Expr, sympy.Expr]:
        """D of F = ∂^n f_human/∂wrt (f_human itself for ``wrt = ()``) by the chain rule over every
        car k that F depends on, Σ_k ∂F/∂p_k v_k + ∂F/∂v_k v̇_k, with v̇_k = the attribute
        ``rates[kind]`` of k's symbols (a background car has none: v̇ = 0) and every nonzero
        ∂F/∂(·) kept as a placeholder. Returns (the part without u, the part with u)."""
        F = self.partials[_partial_symbol(human, wrt)] if wrt else self.obj.models[human].expr
        depends = F.free_symbols
        lam, with_u = sympy.Integer(0), sympy.Integer(0)
        for s in self.cars.values():
            velocity_rate = getattr(s, rates[s.kind]) if s.kind in rates else None
            for state, rate in ((s.p, s.v), (s.v, velocity_rate)):
                if state not in depends or rate is None:
                    continue
                value = sympy.diff(F, state)
                if value == 0:
                    continue
                term = self._partial(human, (*wrt, state), value) * rate
                if s.kind is Kind.ROBOT and state == s.v:
                    with_u += term
                else:
                    lam += term
        return lam, with_u

    def _jerk_rule(self, human: str) -> JerkRule:
        me = self.cars[human]
        if human not in self.influence:  # discrete rule for humans not influenced by any robot
            return JerkRule(human, "discrete", (), (me.f - me.a) / self.dt, None)
        steps, path = self.influence[human]
        if steps > 1:
            # Chain influence: the chain rule with v̇ = f for humans. It has no u (f_i reads no
            # robot's speed); the derivatives after it bring u in through the chain.
            lam, _ = self._chain_rule(human, (), CHAIN_RATES)
            return JerkRule(human, "chain", (path[-1],), lam, None, via=path[:-1])
        # Direct influence: the chain rule over every car f_i depends on, with v̇ = u for
        # robots, the measured a for humans and 0 for background cars.
        depends = self.obj.models[human].expr.free_symbols
        robots = tuple(n for n, s in self.cars.items()
                       if s.kind is Kind.ROBOT and (s.p in depends or s.v in depends))
        lam, with_u = self._chain_rule(human, (), DIRECT_RATES)
        return JerkRule(human, "direct", robots, lam + with_u, lam)

    # -- one constraint --------------------------------------------------------------------
    def derive(self, c: Constraint, what: str = "constraint") -> DerivedConstraint:
        """One constraint through steps 1–5; ``what`` names it in errors ("cost term" for the
        expression of a cost term, which is derived exactly as a constraint's ψ)."""
        level = self.order_of(c, what)
        b = c.order if c.order is not None else max(JERK - level, 0)
        reach, path, hint = None, (), ""
        if self.chain:
            reach, path = self.reach(c)
            if c.order is None and reach is not None and reach > b:  # until u appears
                b = reach
                hint = (f" (influence='chain' differentiates it b = {b} times, until u appears through "
                        f"{' → '.join(path)}; the rules give no derivative of that)")
        alpha = self._alpha(c, b, what)
        derivatives = [c.psi]
        for _ in range(b):
            derivatives.append(self.D(derivatives[-1], f"{what} {c.name!r}", c.where, hint))
        g = derivatives[b] + sum((a * d for a, d in zip(alpha, derivatives[:b])), sympy.Integer(0))
        names = {s.name for s in g.free_symbols}
        jerk_rules = tuple(r for h, r in self.jerk_rules.items() if f"j_{h}" in names)
        robot_rules = tuple(r for r, du in self.udot.items() if du.name in names)
        replace = {real_symbol(f"j_{r.human}"): r.expr for r in jerk_rules}
        replace.update({self.udot[r]: (self.cars[r].u - self.cars[r].a) / self.dt for r in robot_rules})
        g = sympy.expand(g.xreplace(replace))
        controls = self.obj.control_symbols()
        A = tuple(sympy.diff(g, u) for u in controls)
        self._check_affine(c, A, controls, what, b, reach, path)
        b_entry = -g.xreplace({u: 0 for u in controls})
        return DerivedConstraint(c, level, b, alpha, tuple(derivatives), jerk_rules, robot_rules,
                                 g, A, b_entry, reach, path)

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

    def _check_affine(self, c: Constraint, A, controls, what: str, b: int, reach: int | None,
                      path: tuple[str, ...]) -> None:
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
            if reach is not None and reach > b:  # chain influence, order= stopped short of u
                raise UninfluencedError(
                    f"no robot can influence {what} {c.name!r} in b = {b} derivatives: with "
                    f"influence='chain' a robot's control first appears in derivative {reach} of "
                    f"{_subject(what)} (through {' → '.join(path)}); remove order= (or give "
                    f"order={reach}) with {reach} poles",
                    c.where,
                )
            raise UninfluencedError(
                f"no robot can influence {what} {c.name!r}: its {row} does not depend on any robot "
                f"control ({subject} involves no robot and no human whose model depends on one)",
                c.where,
            )


def _partial_symbol(human: str, key: tuple[sympy.Symbol, ...]) -> sympy.Symbol:
    """``_df_H2_dp_H1`` for ∂f_H2/∂p_H1, ``_df_H2_dp_H1_dv_H1`` for ∂²f_H2/∂p_H1∂v_H1 (``key`` sorted)."""
    return real_symbol(f"_df_{human}_" + "_".join(f"d{w.name}" for w in key))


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
    """Carry every constraint of ``objective`` through docs/design.md §3.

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
