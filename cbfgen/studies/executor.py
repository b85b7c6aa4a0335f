"""Where the trials of a study run: local processes, or a Dask distributed cluster.

Each trial is a pure function of its task (its seeds come from the study seed and the trial
index), so the results are the same whatever runs them and in whatever order they finish;
both executors return them in task order.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Sequence

__all__ = ["map_trials", "batches", "EXECUTORS", "QP_SOLVERS", "MAX_BATCH"]

EXECUTORS = ("local", "dask")
#: Who solves the robots' QP in a study: the generated C controller (the studies' default, equal
#: to Clarabel to 1e-6 per solve), or Clarabel (DESIGN §4's reference).
QP_SOLVERS = {"c": "the generated C controller (dual active-set QP)", "clarabel": "Clarabel (DESIGN §4)"}
#: The largest batch an even split makes (trials in lockstep in one process).
MAX_BATCH = 50


def batches(trials: int, jobs: int, batch: int | None, largest: int | None = None) -> list[range]:
    """Trial indices split into batches: ``batch`` trials each, or (None) an even split over the
    jobs of at most ``largest`` (default :data:`MAX_BATCH`) each. The results do not depend on
    the split."""
    size = batch or max(1, min(largest or MAX_BATCH, -(-trials // max(jobs, 1))))
    return [range(k, min(k + size, trials)) for k in range(0, trials, size)]



def map_trials(fn: Callable, tasks: Sequence, jobs: int = 1, executor: str = "local",
               scheduler: str | None = None, progress: Callable[[int], None] | None = None,
               weight: Callable[[object], int] = lambda result: 1) -> list:
    """``[fn(t) for t in tasks]``, in parallel.

    Parameters
    ----------
    progress : callable, optional
        Called with ``weight(result)`` as each task completes (in task order locally).
    weight : callable, optional
        How much progress a task's result is (default 1; a batch of trials: its length).
    executor : {"local", "dask"}
        ``local``: ``jobs`` processes on this machine (in-process when ``jobs`` is 1).
        ``dask``: the Dask distributed scheduler at ``scheduler`` (e.g. ``tcp://host:8786``);
        its workers need cbfgen installed.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    results = []
    if executor == "dask":
        from distributed import Client, as_completed

        if not scheduler:
            raise ValueError("the dask executor needs the scheduler's address (--scheduler)")
        with Client(scheduler) as client:
            futures = client.map(fn, list(tasks), pure=False)
            for future in as_completed(futures):
                if progress:
                    progress(weight(future.result()))
            return client.gather(futures)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for result in pool.map(fn, tasks):
                results.append(result)
                if progress:
                    progress(weight(result))
        return results
    for task in tasks:
        results.append(fn(task))
        if progress:
            progress(weight(results[-1]))
    return results
