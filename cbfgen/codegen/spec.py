"""What to generate, independent of the language: the spec the backends print.

A :class:`CodeSpec` holds the ABI (names and order of x, θ, u, constraints, humans) and, per
generated function, one :class:`Block`: the inputs it reads, one deterministic CSE pass over all
of its outputs (temporaries ``_tmp0``, ``_tmp1``, …, after ``_kink0``, … where a model has a
kink: :func:`_selectors`) and the gaps it must check first.

Every objective gets ``human_accel`` (each human's model f_i); one with constraints also gets
``qp_setup`` and ``psi`` and the controller. An objective without constraints (the models-only
variant, :meth:`cbfgen.model.objective.Objective.models_only`) gets ``human_accel`` alone, so that
the models of a topology whose constraints do not derive can still be evaluated. One with cost
terms (``sc.minimize``) also gets ``cost_terms`` (c and d of e = cᵀu + d per term), which its
controller uses; without them nothing of it is emitted, so the code is what it was before.

The C ABI (every exported function's name, arguments with their C types and return type, the
``<name>_info`` struct and the controller's workspace) is described once, by :func:`c_abi`:
the header and source templates print the prototypes from it and :mod:`cbfgen.build` builds its
:mod:`ctypes` bindings from it.

Every real number of the ABI has the type ``<NAME>_REAL``, a macro of the header that is
``double`` or ``float``: the spec's :attr:`CodeSpec.precision` (``"double"``, the default, or
``"single"``), chosen when the code is generated (the literals, the libm calls and the solver's
tolerances follow it, so it is not a switch of the compiled file).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import sympy

from cbfgen.derive import Derivation
from cbfgen.model import SLACK_WEIGHT, real_symbol

__all__ = ["Block", "CodeSpec", "build_spec", "CArg", "CFunction", "CField", "CAbi", "WorkArray", "c_abi",
           "workspace", "solver_sizes", "PRECISIONS", "check_precision"]

#: The precisions the code can be generated in: C ``double`` (the default) or ``float``.
PRECISIONS = ("double", "single")


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else ValueError naming them."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be 'double' or 'single', got {precision!r}")
    return precision


@dataclass(frozen=True)
class Block:
    """One function body: inputs → guards → temporaries → outputs."""

    inputs: tuple[tuple[str, str, int], ...]  # (name, "x" | "theta", index), only those read
    guards: tuple[tuple[str, sympy.Expr], ...]  # (human, bumper gap) that must be > 0
    temporaries: tuple[tuple[sympy.Symbol, sympy.Expr], ...]
    outputs: tuple[tuple[str, int, sympy.Expr], ...]  # (array, flat index, expression)
    total_ops: int


@dataclass(frozen=True)
class CArg:
    """One argument of an exported C function."""

    name: str
    ctype: str  # e.g. "const M1_REAL *", "int", "<name>_info *"

    @property
    def declaration(self) -> str:
        """``const M1_REAL *x``, ``int n``."""
        return f"{self.ctype}{self.name}" if self.ctype.endswith("*") else f"{self.ctype} {self.name}"


@dataclass(frozen=True)
class CFunction:
    """One exported C function, ``<name>_<short>``."""

    short: str  # the name without the objective's prefix
    returns: str
    args: tuple[CArg, ...]


@dataclass(frozen=True)
class CField:
    """One field of ``<name>_info``: a scalar (``length`` 0) or an array of ``length`` entries,
    declared with the C size expression ``length_c``."""

    name: str
    ctype: str  # "int" or "real" (<NAME>_REAL)
    length: int = 0
    length_c: str = ""


@dataclass(frozen=True)
class CAbi:
    """The exported C interface of one objective."""

    name: str
    functions: tuple[CFunction, ...]
    info: tuple[CField, ...]  # empty without a controller
    work: tuple["WorkArray", ...]  # <name>_control_work's workspace, empty without a controller
    precision: str = "double"  # what <NAME>_REAL is: "double" (C double) or "single" (C float)

    @property
    def real(self) -> str:
        """The header's macro for the real type, ``<NAME>_REAL``."""
        return f"{self.name.upper()}_REAL"

    @property
    def real_bytes(self) -> int:
        """sizeof(<NAME>_REAL) on IEEE targets: 8 (double) or 4 (float)."""
        return 8 if self.precision == "double" else 4

    def work_size(self, ctype: str) -> int:
        """Entries of the workspace of one type: ``"real"`` (work, <NAME>_REAL; ``"double"`` is
        the old name of it) or ``"int"`` (iwork)."""
        ctype = "real" if ctype == "double" else ctype
        return sum(a.count for a in self.work if a.ctype == ctype)

    def work_arrays(self, owner: str) -> tuple["WorkArray", ...]:
        """The arrays of the ``"control"`` or the ``"solver"`` part."""
        return tuple(a for a in self.work if a.owner == owner)

    def function(self, short: str) -> CFunction:
        """The function ``<name>_<short>``."""
        return next(f for f in self.functions if f.short == short)


def _args(text: str, name: str) -> tuple[CArg, ...]:
    """``"const REAL *x, int n"`` -> the arguments (``INFO`` stands for ``<name>_info``, ``REAL``
    for ``<NAME>_REAL``)."""
    args = []
    for part in text.split(","):
        part = re.sub(r"\bREAL\b", f"{name.upper()}_REAL", re.sub(r"\bINFO\b", f"{name}_info", part.strip()))
        star = part.rfind("*")
        ctype, arg = (part[:star + 1], part[star + 1:]) if star >= 0 else tuple(part.rsplit(" ", 1))
        args.append(CArg(arg.strip(), ctype if star >= 0 else ctype.strip()))
    return tuple(args)


def solver_sizes(nc: int, nu: int) -> tuple[int, int]:
    """(variables, constraints) of the larger, relaxed QP the controller solves: (u, sigma) and
    the CBF rows, the slacks and the box."""
    return nu + nc, 2 * nc + 2 * nu


@dataclass(frozen=True)
class WorkArray:
    """One array carved out of ``<name>_control_work``'s workspace."""

    owner: str  # "control" or "solver" (the QP solver, called with the rest of the workspace)
    ctype: str  # "real" (from work, <NAME>_REAL) or "int" (from iwork)
    name: str  # the local name in the template
    count: int
    offset: int  # entries of the same type before it


def workspace(nc: int, nu: int, nk: int = 0, precision: str = "double") -> tuple[WorkArray, ...]:
    """Every array of the controller and of its QP solver, in the order they are carved out of
    the caller's workspace; each function's arrays of one type are contiguous, the controller's
    first (the solver gets ``work + <controller's reals>``). With ``nk`` cost terms the
    controller also holds their c (K) and d (k0), the Cholesky factor L of the Hessian's u block
    and the solver's starting J0 = L⁻ᵀ (over the relaxed QP's variables). In single precision the
    solver also keeps each row's rounding level (tau)."""
    n, m = solver_sizes(nc, nu)
    cost = (("K", nk * nu), ("k0", nk), ("L", nu * nu), ("J0", n * n)) if nk else ()
    sizes = [
        ("control", "real", (("A", nc * nu), ("b", nc), ("lo", nu), ("hi", nu), ("C", m * n), ("c0", m),
                               ("y0", n), ("y", n), *cost)),
        ("control", "int", (("active", m + 1),)),
        ("solver", "real", (("J", n * n), ("R", n * n), ("d", n), ("z", n), ("r", n + 1), ("y_old", n),
                              ("s", m), ("u", m + 1), ("u_old", m + 1),
                              *((("tau", m),) if precision == "single" else ()))),
        ("solver", "int", (("A", m + 1), ("A_old", m + 1), ("iai", m), ("usable", m))),
    ]
    arrays, offsets = [], {"real": 0, "int": 0}
    for owner, ctype, entries in sizes:
        for array, count in entries:
            arrays.append(WorkArray(owner, ctype, array, count, offsets[ctype]))
            offsets[ctype] += count
    return tuple(arrays)


def c_abi(name: str, nc: int, nu: int, controller: bool, nk: int = 0, precision: str = "double") -> CAbi:
    """The C ABI of objective ``name`` with ``nc`` constraints, ``nu`` controls and ``nk`` cost
    terms (``<name>_cost_terms`` exists only when nk > 0), its reals ``<NAME>_REAL`` of
    ``precision``.

    Only these sizes and the precision enter, so a loader can rebuild it from ``manifest.json``
    alone.
    """
    signatures = [
        ("human_accel", "const REAL *x, const REAL *theta, REAL *f"),
        ("human_accel_batch", "int n, const REAL *x, const REAL *theta, REAL *f, int *status"),
        ("topology_matches", "const int *leaders"),
    ]
    info: tuple[CField, ...] = ()
    work: tuple[WorkArray, ...] = ()
    if controller:
        signatures = [
            ("qp_setup", "const REAL *x, const REAL *theta, REAL *A, REAL *b"),
            ("qp_setup_batch", "int n, const REAL *x, const REAL *theta, REAL *A, REAL *b, int *status"),
            ("psi", "const REAL *x, const REAL *theta, REAL *psi"),
            *([("cost_terms", "const REAL *x, const REAL *theta, REAL *cost_c, REAL *cost_d")]
              if nk else []),
            *signatures,
            ("control", "const REAL *x, const REAL *theta, const REAL *u_nom, REAL *u, INFO *info"),
            ("control_work", "const REAL *x, const REAL *theta, const REAL *u_nom, REAL *u, "
                             "INFO *info, REAL *work, int *iwork"),
            ("control_batch", "int n, const REAL *x, const REAL *theta, const REAL *u_nom, REAL *u, "
                              "int *status"),
            ("control_batch_theta", "int n, const REAL *x, const REAL *theta, const REAL *u_nom, "
                                    "REAL *u, int *status"),
        ]
        prefix = name.upper()
        info = (CField("iterations", "int"), CField("n_active", "int"),
                CField("active", "int", nc + 2 * nu, f"{prefix}_NC + 2 * {prefix}_NU"),
                CField("max_slack", "real"))
        work = workspace(nc, nu, nk, precision)
    functions = tuple(CFunction(short, "int", _args(text, name)) for short, text in signatures)
    return CAbi(name, functions, info, work, check_precision(precision))


@dataclass(frozen=True)
class CodeSpec:
    """The generated objective's interface and bodies."""

    name: str
    prefix: str  # upper-case name for macros
    dt: float
    states: tuple[str, ...]
    params: tuple[tuple[str, float], ...]
    controls: tuple[str, ...]
    constraints: tuple[str, ...]
    humans: tuple[str, ...]  # entries of f, in declaration order
    qp_setup: Block | None  # None: models only (no constraints)
    psi: Block | None
    human_accel: Block
    limits: tuple[float, float, float, float]  # a_min, a_max, v_min, v_max of the robots
    speed_index: tuple[int, ...]  # where each robot's speed is in x
    slack_weight: float
    cars: tuple[str, ...]  # every car, in declaration order (the car indices of the header)
    leaders: tuple[int, ...]  # per car: the index of the leader the objective assumed, or -1
    costs: tuple[str, ...] = ()  # the cost terms (rows of c, entries of d)
    cost_weights: tuple[float, ...] = ()
    cost: Block | None = None  # c (NK × NU) and d (NK); None without cost terms
    precision: str = "double"  # of every real: C double, or float ("single")

    nx = property(lambda self: len(self.states))
    np_ = property(lambda self: len(self.params))
    nu = property(lambda self: len(self.controls))
    nc = property(lambda self: len(self.constraints))
    nh = property(lambda self: len(self.humans))
    nk = property(lambda self: len(self.costs))
    #: Whether the QP set-up and the controller are generated (the objective has constraints).
    controller = property(lambda self: self.qp_setup is not None)

    @property
    def abi(self) -> CAbi:
        """The exported C interface (:func:`c_abi`)."""
        return c_abi(self.name, self.nc, self.nu, self.controller, self.nk, self.precision)


def _selectors(exprs: list[sympy.Expr]) -> tuple[list[sympy.Expr], list[tuple[sympy.Symbol, sympy.Expr]],
                                               dict]:
    """Every Piecewise condition ``z ≥ 0`` (a model's kink) as a temporary ``_kinkN = z``.

    A model with a kink (IDM's standard form) makes every output that involves it a Piecewise of
    the pieces' expressions, all under the same condition. Left to CSE, that comparison would be
    shared as a temporary itself (a ``double`` holding a truth value, in C); instead each distinct
    condition is replaced by a placeholder atom, its ``z`` becomes the first temporaries, and
    :func:`_block` writes ``_kinkN >= 0`` back after CSE. Returns the expressions with
    placeholders, the ``(_kinkN, z)`` temporaries and {placeholder: condition on ``_kinkN``}.
    """
    conditions = sorted({c for e in exprs for pw in e.atoms(sympy.Piecewise) for _, c in pw.args
                         if c != sympy.true}, key=sympy.default_sort_key)
    placeholders, kinks, back = {}, [], {}
    for n, cond in enumerate(conditions):
        if not isinstance(cond, sympy.core.relational.Relational):
            raise ValueError(f"a Piecewise condition must be a comparison, got {cond}")
        kink = real_symbol(f"_kink{n}")
        placeholders[cond] = sympy.Symbol(f"_piece{n}")  # no assumptions: never a real input
        kinks.append((kink, cond.lhs - cond.rhs))
        back[placeholders[cond]] = type(cond)(kink, 0)
    return [e.xreplace(placeholders) for e in exprs], kinks, back


def _block(outputs: list[tuple[str, int, sympy.Expr]], guards, index: dict[str, tuple[str, int]]) -> Block:
    exprs, kinks, back = _selectors([e for _, _, e in outputs])
    temporaries, reduced = sympy.cse(
        exprs, symbols=sympy.numbered_symbols("_tmp"), optimizations="basic", order="canonical"
    )
    temporaries = kinks + [(t, e.xreplace(back)) for t, e in temporaries]
    reduced = [e.xreplace(back) for e in reduced]
    reduced_outputs = tuple((arr, i, e) for (arr, i, _), e in zip(outputs, reduced))
    used: set[str] = set()
    for e in [*(t for _, t in temporaries), *reduced, *(g for _, g in guards)]:
        used |= {s.name for s in e.free_symbols}
    inputs = tuple(
        (name, *index[name])
        for name in sorted(used & index.keys(), key=lambda n: (index[n][0] == "theta", index[n][1]))
    )
    ops = sum(sympy.count_ops(t) for _, t in temporaries) + sum(sympy.count_ops(e) for e in reduced)
    return Block(inputs, tuple(guards), tuple(temporaries), reduced_outputs, int(ops))


def build_spec(derivation: Derivation, precision: str | None = None) -> CodeSpec:
    """The spec of ``<name>_qp_setup`` (A row-major, then b), ``<name>_psi`` and
    ``<name>_human_accel`` (f, one entry per human); the first two only with constraints.
    ``precision`` (default: the objective's own, ``Objective.precision``) is that of every real."""
    obj = derivation.objective
    precision = check_precision(precision or getattr(obj, "precision", "double"))
    states = tuple(s.name for s in obj.state_symbols())
    params = tuple((p.name, p.default) for p in obj.params)
    controls = tuple(u.name for u in obj.control_symbols())
    index = {n: ("x", i) for i, n in enumerate(states)}
    index.update({n: ("theta", i) for i, (n, _) in enumerate(params)})
    nu = len(controls)
    A = derivation.A_matrix()
    outputs = [("A", r * nu + c, A[r][c]) for r in range(len(A)) for c in range(nu)]
    outputs += [("b", r, e) for r, e in enumerate(derivation.b_vector())]
    humans = tuple(c.name for c in obj.humans())
    # Every model is evaluated, so every gap a model divides by is checked (HumanModel.gap).
    accel = _block([("f", i, obj.models[h].expr) for i, h in enumerate(humans)],
                   [(h, obj.models[h].gap) for h in humans if obj.models[h].gap is not None], index)
    guards = derivation.guarded_gaps()
    psi_outputs = [("psi", r, e) for r, e in enumerate(derivation.psi_values())]
    cost_outputs = [("cost_c", r * nu + c, e) for r, row in enumerate(derivation.cost_matrix())
                    for c, e in enumerate(row)]
    cost_outputs += [("cost_d", r, e) for r, e in enumerate(derivation.cost_offsets())]
    psi_guards = [(h, g) for h, g in guards if any(
        s.name.startswith(("f_", "j_")) for c in obj.constraints for s in c.psi.free_symbols
        if s.name[2:] == h)]
    return CodeSpec(
        name=obj.name,
        prefix=obj.name.upper(),
        dt=obj.dt,
        states=states,
        params=params,
        controls=controls,
        constraints=tuple(c.name for c in obj.constraints),
        humans=humans,
        qp_setup=_block(outputs, guards, index) if obj.constraints else None,
        psi=_block(psi_outputs, psi_guards, index) if obj.constraints else None,
        human_accel=accel,
        limits=(obj.limits.a_min, obj.limits.a_max, obj.limits.v_min, obj.limits.v_max),
        speed_index=tuple(states.index(f"v_{c.name}") for c in obj.robots()),
        slack_weight=SLACK_WEIGHT,
        cars=tuple(c.name for c in obj.cars),
        leaders=tuple(-1 if obj.leaders[c.name] is None else [k.name for k in obj.cars].index(obj.leaders[c.name])
                      for c in obj.cars),
        costs=tuple(k.name for k in obj.costs),
        cost_weights=tuple(k.weight for k in obj.costs),
        cost=_block(cost_outputs, derivation.guarded_gaps(costs=True), index) if obj.costs and obj.constraints
        else None,
        precision=precision,
    )
