"""What to generate, independent of the language: the spec the backends print.

A :class:`CodeSpec` holds the ABI (names and order of x, θ, u, constraints, humans) and, per
generated function, one :class:`Block`: the inputs it reads, one deterministic CSE pass over all
of its outputs (temporaries ``_tmp0``, ``_tmp1``, …) and the gaps it must check first.

Every objective gets ``human_accel`` (each human's model f_i); one with constraints also gets
``qp_setup`` and ``psi`` and the controller. An objective without constraints (the models-only
variant, :meth:`cbfgen.objective.Objective.models_only`) gets ``human_accel`` alone, so that
the models of a topology whose constraints do not derive can still be evaluated.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy

from ..derive import Derivation
from ..model import SLACK_WEIGHT

__all__ = ["Block", "CodeSpec", "build_spec"]


@dataclass(frozen=True)
class Block:
    """One function body: inputs → guards → temporaries → outputs."""

    inputs: tuple[tuple[str, str, int], ...]  # (name, "x" | "theta", index), only those read
    guards: tuple[tuple[str, sympy.Expr], ...]  # (human, bumper gap) that must be > 0
    temporaries: tuple[tuple[sympy.Symbol, sympy.Expr], ...]
    outputs: tuple[tuple[str, int, sympy.Expr], ...]  # (array, flat index, expression)
    total_ops: int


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

    nx = property(lambda self: len(self.states))
    np_ = property(lambda self: len(self.params))
    nu = property(lambda self: len(self.controls))
    nc = property(lambda self: len(self.constraints))
    nh = property(lambda self: len(self.humans))
    #: Whether the QP set-up and the controller are generated (the objective has constraints).
    controller = property(lambda self: self.qp_setup is not None)


def _block(outputs: list[tuple[str, int, sympy.Expr]], guards, index: dict[str, tuple[str, int]]) -> Block:
    exprs = [e for _, _, e in outputs]
    temporaries, reduced = sympy.cse(
        exprs, symbols=sympy.numbered_symbols("_tmp"), optimizations="basic", order="canonical"
    )
    reduced_outputs = tuple((arr, i, e) for (arr, i, _), e in zip(outputs, reduced))
    used: set[str] = set()
    for e in [*(t for _, t in temporaries), *reduced, *(g for _, g in guards)]:
        used |= {s.name for s in e.free_symbols}
    inputs = tuple(
        (name, *index[name]) for name in sorted(used & index.keys(), key=lambda n: (index[n][0] == "theta", index[n][1]))
    )
    ops = sum(sympy.count_ops(t) for _, t in temporaries) + sum(sympy.count_ops(e) for e in reduced)
    return Block(inputs, tuple(guards), tuple(temporaries), reduced_outputs, int(ops))


def build_spec(derivation: Derivation) -> CodeSpec:
    """The spec of ``<name>_qp_setup`` (A row-major, then b), ``<name>_psi`` and
    ``<name>_human_accel`` (f, one entry per human); the first two only with constraints."""
    obj = derivation.objective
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
    )
