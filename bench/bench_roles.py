"""µs per step of role matching and of the batched role controller (objectives/harmonize.py) at
N cars on 3 lanes, a third of them robots, against same-run baselines: the matcher against a
per-robot Python search over the leader array, and one ``control_batch_theta`` call per shape
against one ``<name>_control`` call per instance (the per-instance path, same X and θ rows).

Usage: ``python bench/bench_roles.py [--cars 100 300 1000] [--rounds R]``.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from cbfgen.authoring.loader import load_objective_file
from cbfgen.roles.control import RoleControl
from cbfgen.roles.matching import match_roles
from cbfgen.sim.core import HUMAN, ROBOT, Traffic

REPO = Path(__file__).resolve().parent.parent


def traffic(n: int, rng: np.random.Generator) -> Traffic:
    """n cars on 3 lanes at 35 m spacing, a third robots, normal IDM humans at U(28, 38) v0."""
    kind = np.where(rng.random((1, n)) < 1 / 3, ROBOT, HUMAN)
    lane = (np.arange(n) % 3 + 1)[None, :]
    p = -(np.arange(n) // 3)[None, :] * 35.0 + rng.uniform(-2.0, 2.0, (1, n))
    params = dict(v0=rng.uniform(28.0, 38.0, (1, n)), T=1.5, s0=2.0, a_max=1.4, b_max=2.0, delta=4.0,
                  s_min=7.0, dv_th=3.0, idm=True)
    t = Traffic(kind, lane, p, rng.uniform(25.0, 30.0, (1, n)), 3, 5.0, 0.01, params)
    t.observe()
    return t


def python_match(leader: np.ndarray, kind: np.ndarray) -> list:
    """The baseline matcher: a Python loop over the robots of every trial."""
    out = []
    for b in range(leader.shape[0]):
        follower = {int(j): i for i, j in enumerate(leader[b]) if j >= 0}
        for r in np.flatnonzero(kind[b] == ROBOT):
            h = follower.get(int(r), -1)
            if h >= 0 and kind[b, h] == HUMAN:
                out.append((b, int(r), h, int(leader[b, r])))
    return out


def timed(fn, rounds: int) -> float:
    """Median µs of ``rounds`` calls of fn."""
    times = []
    for _ in range(rounds):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    return statistics.median(times) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, nargs="+", default=[100, 300, 1000])
    parser.add_argument("--rounds", type=int, default=200)
    args = parser.parse_args()
    (harmonize,) = load_objective_file(str(REPO / "objectives" / "harmonize.py")).scenarios
    rng = np.random.default_rng(0)
    print(f"{'cars':>6} {'instances':>9} {'match':>9} {'py match':>9} {'step':>9} {'batched':>9} {'per inst':>9}  (µs)")
    for n in args.cars:
        t = traffic(n, rng)
        control = RoleControl([harmonize])
        u_nom = np.zeros(t.kind.shape)
        step = control.step(t, u_nom=u_nom)  # compiles the shapes
        groups = [(g, control.layout(g.objective, g.shape).compiled, *control.rows(g, t)) for g in step.match.groups]

        def batched():
            for g, compiled, X, theta in groups:
                compiled.control_batch(X, theta, np.zeros((len(g), 1)))

        def per_instance():
            for g, compiled, X, theta in groups:
                for k in range(len(g)):
                    compiled.control(X[k], theta[k], np.zeros(1))

        row = [timed(lambda: match_roles(t.leader, t.kind, [harmonize]), args.rounds),
               timed(lambda: python_match(t.leader, t.kind), args.rounds),
               timed(lambda: control.step(t, u_nom=u_nom), args.rounds),
               timed(batched, args.rounds), timed(per_instance, max(1, args.rounds // 10))]
        print(f"{n:>6} {step.match.count():>9} " + " ".join(f"{x:>9.0f}" for x in row))


if __name__ == "__main__":
    main()
