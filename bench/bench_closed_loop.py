"""Per-step cost of the M1 closed loop (set-up + QP + dynamics), against baselines in one run.

Loops, all on scenario M1 from its initial state, the robots solving the CBF QP every step
(the objective is kept, never handed over), the humans on IDM, Δt = 0.01 s, except the first:

* ``cbfgen simulate objectives/m1.py as shipped``: the command a user runs (default options,
  the file's own spec: the QP until the objective is met, then IDM; H2 changes lanes), the
  figure issue 10's target is about (per step against the researcher's loop);
* ``cbfgen simulate``: the whole built-in simulator (also lane-change rule, leaders, collision
  check, logging) with the generated C and the persistent Clarabel QP; also with ``--qp c``;
* ``cbfgen core``: the same controller (generated C bound to preallocated buffers + the
  persistent Clarabel QP) and the same dynamics, without the simulator's bookkeeping;
* ``researcher``: what one would write first: SymPy ``lambdify`` of the same A, b, and a new
  Clarabel solver with fresh scipy matrices every step;
* ``paper``: the paper's own loop design: hand-written IDM partials for A^{M1}, b^{M1} and a
  cvxopt QP set up every step;
* ``cbfgen core with the generated C controller``: the same loop with ``<name>_control``
  (set-up and a dual active-set QP in C, issue 5) instead of Clarabel;
* ``bare Clarabel``: only the Clarabel calls of the core loop on the same QPs (the floor for
  any loop that solves them with Clarabel from Python).

Usage: ``python bench/bench_closed_loop.py [--steps N] [--rounds R] [--quick]``.
"""
from __future__ import annotations

import argparse
import runpy
import statistics
import time
from pathlib import Path

import clarabel
import numpy as np
import sympy
from scipy import sparse

from cbfgen.derive import derive
from cbfgen.model import SimulationSpec
from cbfgen.sim import RunOptions, simulate
from cbfgen.sim.controller import CbfController
from cbfgen.sim.qp import SLACK_WEIGHT, CbfQp
from cbfgen.sim.world import World

REPO = Path(__file__).resolve().parent.parent
DT = 0.01


def m1_scenario():
    sc = runpy.run_path(str(REPO / "objectives" / "m1.py"))["sc"]
    # Keep enforcing the objective (no hand-over) and no lane change, so every step solves a QP.
    sc.simulation = SimulationSpec(horizon_s=sc.simulation.horizon_s, targets={}, incentive=False,
                                   after="continue")
    return sc


def idm_step(world: World, leaders, acc_robots):
    """The humans' IDM and the motion, by the simulator core (no lane changes here)."""
    f = world.human_accelerations()
    world.acc[:] = 0.0
    world.acc[world.human_idx] = f[world.human_idx]
    world.acc[world.kind == 0] = acc_robots
    world.traffic.integrate()
    world.traffic.observe()


# -- loops ---------------------------------------------------------------------------------
def loop_simulate(sc, steps):
    started = time.perf_counter()
    result = simulate(sc, RunOptions(horizon_s=steps * DT), progress=False)
    return time.perf_counter() - started, result.p[-1]


def loop_simulate_c(sc, steps):
    started = time.perf_counter()
    result = simulate(sc, RunOptions(horizon_s=steps * DT, qp="c"), progress=False)
    return time.perf_counter() - started, result.p[-1]


def loop_shipped(sc, steps):
    """``cbfgen simulate objectives/m1.py`` as a user runs it: the file's own spec (the QP until
    the objective is met, then the robots hand over to IDM; H2's lane change), default options."""
    shipped = runpy.run_path(str(REPO / "objectives" / "m1.py"))["sc"]
    started = time.perf_counter()
    simulate(shipped, RunOptions(horizon_s=steps * DT), progress=False)
    return time.perf_counter() - started, None


def loop_core(sc, steps, qp="clarabel"):
    world = World.from_objective(sc.build())
    controller = CbfController(sc, qp=qp)
    leaders = world.leaders()
    controller.update_topology(world, leaders)
    robots = np.flatnonzero(world.kind == 0)
    started = time.perf_counter()
    for _ in range(steps):
        controller.load_state(world)
        result = controller.control(world.v[robots], None)
        idm_step(world, leaders, result.u)
    return time.perf_counter() - started, world.p.copy()


def _clarabel_fresh(A, b, lo, hi):
    """A new solver with new scipy matrices: the hard QP, else the relaxed one."""
    nu, nc = A.shape[1], A.shape[0]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    P = sparse.csc_matrix(2.0 * np.eye(nu))
    G = sparse.csc_matrix(np.vstack([-A, np.eye(nu), -np.eye(nu)]))
    h = np.concatenate([-b, hi, -lo])
    sol = clarabel.DefaultSolver(P, np.zeros(nu), G, h, [clarabel.NonnegativeConeT(G.shape[0])], settings).solve()
    if sol.status == clarabel.SolverStatus.Solved:
        return np.clip(np.asarray(sol.x), lo, hi)
    P = sparse.csc_matrix(np.diag(np.r_[np.full(nu, 2.0), np.full(nc, 2.0 * SLACK_WEIGHT)]))
    G = sparse.csc_matrix(np.block([[-A, -np.eye(nc)], [np.zeros((nc, nu)), -np.eye(nc)],
                                    [np.eye(nu), np.zeros((nu, nc))], [-np.eye(nu), np.zeros((nu, nc))]]))
    h = np.concatenate([-b, np.zeros(nc), hi, -lo])
    sol = clarabel.DefaultSolver(P, np.zeros(nu + nc), G, h, [clarabel.NonnegativeConeT(G.shape[0])], settings).solve()
    return np.clip(np.asarray(sol.x)[:nu], lo, hi)


def loop_researcher(sc, steps):
    objective = sc.build()
    d = derive(objective)
    args = [objective.state_symbols(), objective.param_symbols()]
    A_fn = sympy.lambdify(args, sympy.Matrix(d.A_matrix()), "numpy")
    b_fn = sympy.lambdify(args, sympy.Matrix(d.b_vector()), "numpy")
    theta = np.array([p.default for p in objective.params])
    world = World.from_objective(objective)
    leaders = world.leaders()
    robots = np.flatnonzero(world.kind == 0)
    box = CbfQp(2, 2, objective.limits, DT)  # only for its box() helper
    started = time.perf_counter()
    for _ in range(steps):
        x = np.column_stack([world.p, world.v, world.a]).ravel()
        A = np.asarray(A_fn(x, theta), dtype=float)
        b = np.asarray(b_fn(x, theta), dtype=float).ravel()
        lo, hi = box.box(world.v[robots])
        idm_step(world, leaders, _clarabel_fresh(A, b, lo, hi))
    return time.perf_counter() - started, world.p.copy()


def _paper_A_b(world: World, theta_idm, s_min=10.0, alpha=(6.0, 11.0, 6.0)):
    """A^{M1}, b^{M1} from the paper's Example Derivation, IDM partials written by hand."""
    p, v, a = world.p, world.v, world.a
    R1, H1, R2, H2 = 0, 1, 2, 3
    v0, T, s0, am, bm = theta_idm

    def partials(h, r):
        s = p[r] - p[h] - 5.0
        root = 2.0 * np.sqrt(am * bm)
        ss = s0 + v[h] * T + v[h] * (v[h] - v[r]) / root
        f = am * (1 - (v[h] / v0) ** 4 - (ss / s) ** 2)
        dfds, dfdss = 2 * am * ss**2 / s**3, -2 * am * ss / s**2
        dfdv = -4 * am * v[h] ** 3 / v0**4 + dfdss * (T + (2 * v[h] - v[r]) / root)
        return f, -dfds, dfdv, dfds, dfdss * (-v[h] / root)

    f1, d1p, d1v, d1pr, d1vr = partials(H1, R1)
    f2, d2p, d2v, d2pr, d2vr = partials(H2, R2)
    lam11 = d1p * v[H1] + d1v * a[H1] + d1pr * v[R1]
    lam22 = d2p * v[H2] + d2v * a[H2] + d2pr * v[R2]
    a2, a1, a0 = alpha
    A = np.array([[a2 + 1 / DT, -d2vr], [-d1vr, d2vr]])
    bF = a[R1] / DT + lam22 + a2 * f2 - a1 * (v[R1] - v[H2]) - a0 * (p[R1] - p[H2] - s_min)
    bB = lam11 - lam22 - a2 * (f2 - f1) - a1 * (v[H2] - v[H1]) - a0 * (p[H2] - p[H1] - s_min)
    return A, np.array([bF, bB])


def loop_paper(sc, steps):
    from cvxopt import matrix, solvers

    solvers.options["show_progress"] = False
    objective = sc.build()
    world = World.from_objective(objective)
    leaders = world.leaders()
    robots = np.flatnonzero(world.kind == 0)
    box = CbfQp(2, 2, objective.limits, DT)
    theta_idm = (35.0, 1.5, 2.0, 1.4, 2.0)
    started = time.perf_counter()
    for _ in range(steps):
        A, b = _paper_A_b(world, theta_idm)
        lo, hi = box.box(world.v[robots])
        G = np.vstack([-A, np.eye(2), -np.eye(2)])
        h = np.concatenate([-b, hi, -lo])
        try:
            u = np.array(solvers.qp(matrix(2.0 * np.eye(2)), matrix(np.zeros(2)), matrix(G), matrix(h))["x"]).ravel()
        except ValueError:  # cvxopt raises on a singular KKT system of an infeasible problem
            u = None
        if u is None or not np.isfinite(u).all() or (A @ u - b < -1e-6).any():
            u = _clarabel_fresh(A, b, lo, hi)  # relaxed, so the loop runs through
        idm_step(world, leaders, np.clip(u, lo, hi))
    return time.perf_counter() - started, world.p.copy()


def loop_bare_clarabel(sc, steps):
    """Only the Clarabel calls of the core loop: the same QPs (recorded from it), each solved as
    the controller does — hard, and relaxed when the hard one fails — without set-up, glue or
    dynamics. The floor for any loop that solves these QPs with Clarabel from Python."""
    key = ("qps", steps)
    if key not in _RECORDED:
        objective = sc.build()
        qp = CbfQp(2, 2, objective.limits, DT)
        controller = CbfController(sc)
        world = World.from_objective(objective)
        leaders = world.leaders()
        controller.update_topology(world, leaders)
        recorded = []
        for _ in range(steps):
            controller.load_state(world)
            controller._setup()
            A, b = controller._A2.copy(), controller.b.copy()
            lo, hi = qp.box(world.v[[0, 2]])
            recorded.append((A, b, lo, hi))
            idm_step(world, leaders, qp.solve(A, b, world.v[[0, 2]], finite=True).u)
        _RECORDED[key] = (qp, [_prepared(qp, *r) for r in recorded])
    qp, prepared = _RECORDED[key]
    hard, relaxed = qp._hard.solver, qp._relaxed.solver
    started = time.perf_counter()
    for hard_data, hard_h, relaxed_data, relaxed_h in prepared:
        hard.update(A=hard_data, b=hard_h)
        if hard.solve().status != clarabel.SolverStatus.Solved:
            relaxed.update(A=relaxed_data, b=relaxed_h)
            relaxed.solve()
    return time.perf_counter() - started, None


_RECORDED: dict = {}


def _prepared(qp, A, b, lo, hi):
    """The data arrays the controller's update() would pass for this QP."""
    out = []
    for problem in (qp._hard, qp._relaxed):
        data = problem.g_data.copy()
        data[problem.a_index] = -A
        h = problem.h.copy()
        h[:2] = -b
        h[problem.base:problem.base + 2], h[problem.base + 2:problem.base + 4] = hi, -lo
        out += [data, h]
    return out


def loop_core_c(sc, steps):
    return loop_core(sc, steps, qp="c")


LOOPS = [("cbfgen simulate objectives/m1.py as shipped", loop_shipped),
         ("cbfgen simulate (whole simulator)", loop_simulate),
         ("cbfgen simulate --qp c (whole simulator)", loop_simulate_c),
         ("cbfgen core (set-up + QP + dynamics)", loop_core),
         ("cbfgen core with the generated C controller", loop_core_c),
         ("researcher (lambdify + new Clarabel per step)", loop_researcher),
         ("paper design (hand partials + cvxopt per step)", loop_paper),
         ("bare Clarabel update + solve", loop_bare_clarabel)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="steps per loop (default 3000 = 30 s)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 300 steps, 2 rounds")
    args = parser.parse_args()
    steps, rounds = (300, 2) if args.quick else (args.steps, args.rounds)
    sc = m1_scenario()
    for _, loop in LOOPS:  # warm-up: compile caches, imports
        loop(sc, 50)
    per_step = {name: [] for name, _ in LOOPS}
    finals = {}
    for r in range(rounds):
        for name, loop in LOOPS[r % len(LOOPS):] + LOOPS[:r % len(LOOPS)]:
            wall, final = loop(sc, steps)
            per_step[name].append(wall / steps * 1e6)
            finals[name] = final
    core = finals["cbfgen core (set-up + QP + dynamics)"]
    print(f"M1 closed loop, {steps} steps of {DT} s, {rounds} interleaved rounds; µs per step, median (min)")
    bare = statistics.median(per_step["bare Clarabel update + solve"])
    for name, values in per_step.items():
        med = statistics.median(values)
        drift = ("" if finals[name] is None
                 else f"   final positions vs core: max |Δp| = {np.abs(finals[name] - core).max():.2e} m")
        print(f"  {name:50s} {med:8.1f} ({min(values):7.1f})   x{med / bare:5.2f} of bare Clarabel{drift}")
    relaxed = simulate(sc, RunOptions(horizon_s=steps * DT), progress=False).summary["infeasible_steps"]
    print(f"  (the hard QP was infeasible, and the relaxed one solved too, in {relaxed} of {steps} steps)")
    core_med = statistics.median(per_step["cbfgen core (set-up + QP + dynamics)"])
    naive = statistics.median(per_step["researcher (lambdify + new Clarabel per step)"])
    for name in ("cbfgen simulate objectives/m1.py as shipped", "cbfgen simulate (whole simulator)",
                 "cbfgen simulate --qp c (whole simulator)"):
        print(f"researcher / {name}: {naive / statistics.median(per_step[name]):.1f}x")
    print(f"target: <= 30 µs per step and <= 1.5x bare Clarabel: core {core_med:.1f} µs "
          f"({core_med / bare:.2f}x) -> {'met' if core_med <= 30 and core_med <= 1.5 * bare else 'NOT met'}")


if __name__ == "__main__":
    main()
