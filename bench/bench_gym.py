"""µs per environment step of ``cbfgen/Influence-v0`` on M1: the batched vector environment
(:class:`cbfgen.gym.InfluenceVectorEnv`, one run loop for all sub-environments, the filter QPs of
a topology in one ``m1_control_batch`` call) against Gymnasium's ``SyncVectorEnv`` of the same
number of single environments, in one run, with the same random actions.

Usage: ``python bench/bench_gym.py [--envs N] [--steps K] [--rounds R] [--qp c|clarabel]``.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import gymnasium
import numpy as np

import cbfgen.gym  # noqa: F401  (registers cbfgen/Influence-v0)

M1 = str(Path(__file__).resolve().parent.parent / "objectives" / "m1.py")


def per_env_step(mode: str, n: int, steps: int, qp: str, actions: np.ndarray) -> float:
    """µs per sub-environment step of ``steps`` steps of ``n`` sub-environments (after reset)."""
    envs = gymnasium.make_vec("cbfgen/Influence-v0", num_envs=n, vectorization_mode=mode, objective=M1,
                              horizon_s=steps * 0.01, qp=qp)
    envs.reset(seed=0)
    tic = time.perf_counter()
    for k in range(steps):
        envs.step(actions[k])
    elapsed = time.perf_counter() - tic
    envs.close()
    return elapsed / (steps * n) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--qp", choices=("c", "clarabel"), default="c")
    args = parser.parse_args()
    actions = np.random.default_rng(0).uniform(-4.0, 2.0, (args.steps, args.envs, 2))
    results = {mode: [] for mode in ("vector_entry_point", "sync")}
    for _ in range(args.rounds):  # interleaved, so that both see the same machine load
        for mode in results:
            results[mode].append(per_env_step(mode, args.envs, args.steps, args.qp, actions))
    batched, sync = (statistics.median(results[m]) for m in ("vector_entry_point", "sync"))
    print(f"M1, {args.envs} sub-environments, {args.steps} steps, qp={args.qp}, median of {args.rounds}:")
    print(f"  InfluenceVectorEnv (batched core): {batched:8.1f} µs per env-step")
    print(f"  SyncVectorEnv of InfluenceEnv:     {sync:8.1f} µs per env-step  ({sync / batched:.1f}x)")


if __name__ == "__main__":
    main()
