"""Where the trials of a study run: local processes, or a Dask distributed cluster.

Each trial is a pure function of its task (its seeds come from the study seed and the trial
index), so the results are the same whatever runs them and in whatever order they finish;
both executors return them in task order.
"""
from __future__ import annotations

import numbers
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Callable, Iterator, Sequence

from cbfgen.errors import ObjectiveError

__all__ = ["map_trials", "batches", "check_count", "check_trials", "check_batch", "check_qp", "check_positive",
           "EXECUTORS", "QP_SOLVERS", "MAX_BATCH"]

EXECUTORS = ("local", "dask")
#: Who solves the robots' QP in a study: the generated C controller (the studies' default, equal
#: to Clarabel to 1e-6 per solve), or Clarabel (docs/design.md §4's reference).
QP_SOLVERS = {"c": "the generated C controller (dual active-set QP)", "clarabel": "Clarabel (docs/design.md §4)"}
#: The largest batch an even split makes (trials in lockstep in one process).
MAX_BATCH = 50


def check_count(value, name: str, least: int, unit: str = "") -> int:
    """``value`` as an ``int`` if it is a whole number of at least ``least``.

    The one rule for the counts of a study (trials, seeds, batch sizes), used by the Python API
    and by ``cbfgen reproduce`` alike (which passes the option's name, e.g. ``"--trials"``).

    Parameters
    ----------
    value : int
        The count to check.
    name : str
        What it is called where the user wrote it (``"trials"``, ``"--trials"``).
    least : int
        The smallest count that makes sense.
    unit : str, optional
        Words after the bound in the message (``" for a paired test"``, ``" trial"``).

    Raises
    ------
    ObjectiveError
        (a ``ValueError``) If ``value`` is not a whole number or is below ``least``; the message
        names it and the bound, in one line.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
        shown = int(value) if isinstance(value, numbers.Integral) and not isinstance(value, bool) else repr(value)
        raise ObjectiveError(f"{name} must be at least {least}{unit}, got {shown}")
    return int(value)


def check_trials(trials, name: str = "trials") -> int:
    """``trials`` if a paired test can be run on them (at least 2), else :class:`ObjectiveError`
    (see :func:`check_count`)."""
    return check_count(trials, name, 2, " for a paired test")


def check_batch(batch, name: str = "batch", hint: str = " (or None: the trials split evenly over the jobs)"):
    """``batch`` if it is None (the default split) or at least 1 trial, else
    :class:`ObjectiveError` (see :func:`check_count`; ``hint`` ends its message)."""
    if batch is None:
        return None
    try:
        return check_count(batch, name, 1, " trial")
    except ObjectiveError as error:
        raise ObjectiveError(error.message + hint) from None


def check_positive(value, name: str) -> float:
    """``value`` as a ``float`` if it is a finite number above 0 (a horizon, in s), else
    :class:`ObjectiveError` naming it (``"horizon_s"``, ``"--horizon"``) in one line."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 < value < float("inf"):
        raise ObjectiveError(f"{name} must be positive, got {value!r}")
    return float(value)


def check_qp(qp: str) -> str:
    """``qp`` if it is a key of :data:`QP_SOLVERS`, else :class:`ObjectiveError` (a
    ``ValueError``), one line like the other checks."""
    if qp not in QP_SOLVERS:
        raise ObjectiveError(f"qp must be one of {sorted(QP_SOLVERS)}, got {qp!r}")
    return qp


def batches(trials: int, jobs: int, batch: int | None, largest: int | None = None) -> list[range]:
    """Trial indices split into batches: ``batch`` trials each, or (None) an even split over the
    jobs of at most ``largest`` (default :data:`MAX_BATCH`) each. The results do not depend on
    the split.

    Raises
    ------
    ObjectiveError
        If ``batch`` is neither None nor at least 1 (:func:`check_batch`).
    """
    batch = check_batch(batch)
    size = batch if batch is not None else max(1, min(largest or MAX_BATCH, -(-trials // max(jobs, 1))))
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
            try:
                for future in as_completed(futures):
                    if progress:
                        progress(weight(future.result()))
                return client.gather(futures)
            except BaseException:  # Ctrl-C (KeyboardInterrupt), SIGTERM (SystemExit): nothing left running
                client.cancel(futures, force=True)
                raise
    if jobs > 1:
        pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_signals)
        try:
            with _sigint_deferred():  # the first submit forks every worker
                ordered = pool.map(fn, tasks)
            for result in ordered:
                results.append(result)
                if progress:
                    progress(weight(result))
        except BaseException:  # Ctrl-C, SIGTERM or a trial's error: stop now, not after every queued task
            _stop(pool)
            raise
        pool.shutdown(wait=True)
        return results
    for task in tasks:
        results.append(fn(task))
        if progress:
            progress(weight(results[-1]))
    return results


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Take a Ctrl-C that comes while the pool forks its workers as a note, and act on it after.

    A SIGINT that lands inside ``os.fork`` raised KeyboardInterrupt in an at-fork handler
    (logging's ``_releaseLock``), where Python prints "Exception ignored" and drops it: the Ctrl-C
    was lost and the command ran every trial to the end (exit 0; seen in CI). Blocking SIGINT in
    this thread is not enough: the kernel gives it to another thread (numpy's BLAS threads), and
    Python raises it in the main thread all the same. So the handler itself only records it here,
    and the signal is raised again, to the usual handler, once the workers exist.
    """
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread can set a signal handler (and take SIGINT) in Python
        return
    came = []
    usual = signal.signal(signal.SIGINT, lambda signum, frame: came.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, usual)
        if came:
            signal.raise_signal(signal.SIGINT)  # to the usual handler: KeyboardInterrupt, here


def _worker_signals() -> None:
    """In a local worker: Ctrl-C is the parent's to handle (a terminal sends SIGINT to the whole
    process group; the parent stops the workers, :func:`_stop`), and SIGTERM ends the worker
    (not the command line's handler it inherited, which would raise SystemExit into a trial)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers at once (SIGTERM, then waited for: no
    orphan processes), instead of ``shutdown(wait=True)``, which runs every queued task first."""
    processes = list((pool._processes or {}).values())  # noqa: SLF001 - the executor has no public handle
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
        if process.is_alive():
            process.kill()
            process.join()
