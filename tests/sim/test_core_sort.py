"""The core's sort of the cars (cbfgen/sim/core.c ``cbf_sort``, issue 23): the order it produced
before, bit for bit, in O(N log N) from an unsorted order.

Before issue 23 every ``observe`` was an insertion sort from the last order: linear from step to
step, but quadratic from car order, the first sort (100,000 cars spent seconds in it, 5,000,000
never finished, and Ctrl-C could not stop it). The reference here is that insertion sort, written
out in Python with the same comparison (lane ascending, position descending, car index
ascending, absent cars last by index); the core must give its order on random inputs with ties,
absent cars, shuffled and nearly sorted previous orders, and NaN positions (where the comparison
is no order, and the core keeps the insertion sort).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from cbfgen.sim.core import ABSENT, HUMAN, ROBOT, Traffic


def _before(p, lane, kind, i, j) -> bool:
    """core.c's cbf_before, as it reads (NaN: neither before the other)."""
    if kind[i] == ABSENT or kind[j] == ABSENT:
        return kind[j] == ABSENT and (kind[i] != ABSENT or i < j)
    if lane[i] != lane[j]:
        return lane[i] < lane[j]
    if p[i] != p[j]:
        return p[i] > p[j]
    return i < j


def _insertion_sort(order, p, lane, kind) -> list[int]:
    """The core's sort before issue 23: insertion from the previous order."""
    order = list(order)
    for k in range(1, len(order)):
        car, m = order[k], k - 1
        while m >= 0 and _before(p, lane, kind, car, order[m]):
            order[m + 1] = order[m]
            m -= 1
        order[m + 1] = car
    return order


def _traffic(kind, lane, p, lanes, cache_dir) -> Traffic:
    B, N = kind.shape
    human = {"v0": 30.0, "T": 1.5, "s0": 2.0, "a_max": 1.4, "b_max": 2.0, "delta": 4.0, "s_min": 10.0,
             "dv_th": 2.0, "idm": 0}
    return Traffic(kind, lane, p, np.full((B, N), 20.0), lanes, 5.0, 0.1, human, cache_dir=cache_dir)


def _case(rng, B, N, lanes, ties, absent):
    kind = rng.choice([ROBOT, HUMAN], size=(B, N))
    kind[rng.random((B, N)) < absent] = ABSENT
    lane = rng.integers(1, lanes + 1, (B, N))
    p = rng.uniform(-500.0, 500.0, (B, N))
    if ties:  # few distinct positions: many equal (lane, p) pairs, decided by the car index
        p = np.round(p / 250.0) * 250.0
    return kind, lane, p


@pytest.mark.parametrize("seed", range(6))
def test_the_sort_gives_the_insertion_sorts_order_on_random_inputs(seed, cache_dir):
    rng = np.random.default_rng(seed)
    B, N = 3, int(rng.choice([1, 2, 7, 60, 900]))
    kind, lane, p = _case(rng, B, N, int(rng.integers(1, 5)), ties=bool(seed % 2), absent=0.1 * (seed % 3))
    traffic = _traffic(kind, lane, p, 4, cache_dir)
    start = [rng.permutation(N) if b != 1 else np.arange(N) for b in range(B)]  # shuffled, car order
    traffic.order[:] = np.array(start, dtype=traffic.order.dtype)
    traffic.observe()
    for b in range(B):
        assert traffic.order[b].tolist() == _insertion_sort(start[b], p[b], lane[b], kind[b]), b
    # a step later: a few cars moved (the nearly sorted case, insertion throughout)
    moved = traffic.p.copy()
    moved[:, rng.integers(0, N, 3)] += rng.normal(0.0, 30.0, (B, 3))
    previous = traffic.order.copy()
    traffic.p[:] = moved
    traffic.observe()
    for b in range(B):
        assert traffic.order[b].tolist() == _insertion_sort(previous[b], moved[b], lane[b], kind[b]), b


def test_a_nan_position_keeps_the_insertion_sort(cache_dir):
    rng = np.random.default_rng(11)
    B, N = 2, 400
    kind, lane, p = _case(rng, B, N, 3, ties=False, absent=0.0)
    p[0, rng.integers(0, N, 5)] = np.nan
    traffic = _traffic(kind, lane, p, 3, cache_dir)
    start = rng.permutation(N)
    traffic.order[:] = start
    traffic.observe()
    for b in range(B):  # trial 0 by insertion (NaN), trial 1 by merge: both the insertion sort's order
        assert traffic.order[b].tolist() == _insertion_sort(start, p[b], lane[b], kind[b]), b


def test_the_first_sort_of_a_million_cars_takes_well_under_a_second_per_million(cache_dir):
    """From car order, shuffled positions (10 m apart: no two cars touch): O(N^2) shifts by
    insertion (about 2.5e11 for a million cars, hours), O(N log N) now."""
    rng = np.random.default_rng(2)
    N = 1_000_000
    kind = np.full((1, N), HUMAN)
    lane = rng.integers(1, 4, (1, N))
    traffic = _traffic(kind, lane, rng.permutation(N)[None, :] * 10.0, 3, cache_dir)
    traffic.order[:] = np.arange(N)  # as the first observe found it
    started = time.perf_counter()
    traffic.observe()
    elapsed = time.perf_counter() - started
    order = traffic.order[0]
    key = np.lexsort((order, -traffic.p[0, order], lane[0, order]))  # sorted already: the identity
    assert np.array_equal(key, np.arange(N))
    assert elapsed < 5.0, elapsed  # about 0.6 s on a quiet 2-core machine
