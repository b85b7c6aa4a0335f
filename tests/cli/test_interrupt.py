"""Ctrl-C stops a command within a second (issue 23): a real SIGINT to a running ``cbfgen
traffic`` of a large ring and to ``cbfgen reproduce aggressive --jobs 2``; exit 130, "interrupted"
on stderr, no output files and no process of the command left behind.

These start fresh interpreters (``python -m cbfgen.cli``), not the zygote's forks
(tests/support/cli_process.py): the test needs the command's pid, and an interrupted command
ends with ``os._exit`` (the interpreter's teardown of millions of cars takes seconds), which a
zygote child cannot report. In the core, the first sort of a large road is one long C call, which
a SIGINT stops too (``Traffic.observe``).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from support.cli import cli_env
from support.paths import REPO

HARMONIZE = str(REPO / "objectives" / "harmonize.py")
#: "within one second", with room for a loaded 2-core machine (measured 0.07-0.4 s)
LATENCY_S = 1.5


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def _interrupt(args, tmp_path, ready, to_group=False):
    """Start ``cbfgen ARGS``, wait until ``ready(proc)`` (at most 120 s), send SIGINT; (process,
    stdout, stderr, seconds from the signal to its exit)."""
    # SIGINT at its default in the child: a pytest-xdist worker ignores it, and an ignored SIGINT is
    # inherited through exec (Python then keeps ignoring it, as a shell's background job should)
    proc = subprocess.Popen([sys.executable, "-m", "cbfgen.cli", *args], cwd=tmp_path, env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not ready(proc):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the command never got going"
            time.sleep(0.05)
        sent = time.monotonic()
        (os.killpg if to_group else os.kill)(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the group
        out, err = proc.communicate(timeout=60)
        return proc, out, err, time.monotonic() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _nothing_left(proc, out: Path, grace_s: float = 5.0):
    deadline = time.monotonic() + grace_s
    while True:  # every process of the command's session has exited (no orphan workers)
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "a process of the command is still running"
        time.sleep(0.05)
    # nothing written, not even the empty output folder the command made before it ran
    assert not out.exists(), sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))


def test_ctrl_c_stops_a_large_ring_within_a_second(tmp_path):
    started = time.monotonic()
    proc, out, err, latency = _interrupt(
        ["traffic", HARMONIZE, "--cars", "1000000", "--robot-share", "0", "--horizon", "30", "--record-every", "5",
         "--no-plots", "--out", "ring"], tmp_path, lambda p: time.monotonic() - started > 6.0)
    assert proc.returncode == 130, err
    assert err.splitlines() == ["interrupted"] and out == ""
    assert latency < LATENCY_S, latency
    _nothing_left(proc, tmp_path / "ring")
    assert not (tmp_path / "ring").exists()


@pytest.mark.parametrize("to_group", [False, True], ids=["pid", "group"])
def test_ctrl_c_stops_reproduce_and_its_workers_within_a_second(tmp_path, to_group):
    """--jobs 2: two worker processes running trials; before issue 23 the parent waited for every
    queued trial (about 8 s here), and a Ctrl-C to the group printed the workers' tracebacks."""
    seen = {}

    def running(proc):  # both workers exist, and have had time to start a trial
        if len(_children(proc.pid)) >= 2:
            seen.setdefault("at", time.monotonic())
        return "at" in seen and time.monotonic() - seen["at"] > 1.0

    proc, out, err, latency = _interrupt(["reproduce", "aggressive", "--trials", "200", "--jobs", "2", "--no-plots",
                                          "--out", "out"], tmp_path, running, to_group)
    assert proc.returncode == 130, err
    assert err.splitlines() == ["interrupted"] and out == ""
    assert latency < LATENCY_S, latency
    _nothing_left(proc, tmp_path / "out")


#: a Ctrl-C that lands while the pool forks its workers: sent from inside the fork (an at-fork hook)
_CTRL_C_IN_FORK = """
import os, signal
from cbfgen.studies.executor import map_trials
os.register_at_fork(before=lambda: os.kill(os.getpid(), signal.SIGINT))
try:
    map_trials(abs, [-1, -2, -3, -4], jobs=2)
except KeyboardInterrupt:
    print("interrupted")
else:
    print("ran to the end")
"""


def test_a_ctrl_c_during_the_pools_fork_is_not_lost():
    """Seen in CI: a SIGINT inside ``os.fork`` raised KeyboardInterrupt in logging's at-fork handler,
    where Python drops it, and ``reproduce`` ran all its trials and exited 0. It is held over the
    fork now and raised after it."""
    proc = subprocess.run([sys.executable, "-c", _CTRL_C_IN_FORK], env=cli_env(), capture_output=True, text=True,
                          timeout=60, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stdout.split() == ["interrupted"], (proc.stdout, proc.stderr)
    assert "Exception ignored" not in proc.stderr, proc.stderr


def test_ctrl_c_stops_a_sumo_run_and_its_sumo_process(tmp_path):
    """With TraCI, SUMO is a process of the command's: after Ctrl-C it is ended, not left to notice
    the closed socket on its own (which took up to 3 s)."""
    seen = {}

    def running(proc):  # SUMO started, and the run has stepped a while
        if _children(proc.pid):
            seen.setdefault("at", time.monotonic())
        return "at" in seen and time.monotonic() - seen["at"] > 1.0

    proc, out, err, latency = _interrupt(["simulate", str(REPO / "objectives" / "m1.py"), "--engine", "sumo",
                                          "--sumo-api", "traci", "--horizon", "3000", "--no-plots", "--out", "sm"],
                                         tmp_path, running)
    assert proc.returncode == 130, err
    assert err.splitlines() == ["interrupted"]
    assert latency < LATENCY_S, latency
    _nothing_left(proc, tmp_path / "sm", grace_s=0.5)
    assert not (tmp_path / "sm").exists()


def test_ctrl_c_inside_the_cores_first_sort(cache_dir):
    """The first sort of 2,000,000 cars is one C call of about a second; a SIGINT a quarter into it
    raises KeyboardInterrupt long before the call would have ended (it stops between two passes of
    the merge sort), and the cars are left in a valid order that the next observe sorts."""
    from cbfgen.sim.core import HUMAN, Traffic

    rng = np.random.default_rng(4)
    N = 2_000_000
    human = {"v0": 30.0, "T": 1.5, "s0": 2.0, "a_max": 1.4, "b_max": 2.0, "delta": 4.0, "s_min": 10.0,
             "dv_th": 2.0, "idm": 0}
    lane = rng.integers(1, 4, (1, N))
    traffic = Traffic(np.full((1, N), HUMAN), lane, rng.permutation(N)[None, :] * 10.0, np.full((1, N), 20.0), 3,
                      5.0, 0.1, human, cache_dir=cache_dir)
    traffic.order[:] = np.arange(N)
    started = time.perf_counter()
    traffic.observe()
    full = time.perf_counter() - started
    traffic.order[:] = np.arange(N)
    # Python's own Ctrl-C handler, which the core watches for (a pytest-xdist worker replaces it)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        timer = threading.Timer(full / 4, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        started = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            traffic.observe()
        stopped = time.perf_counter() - started
        timer.join()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert stopped < 0.75 * full, (stopped, full)  # not after the whole call
    assert sorted(traffic.order[0].tolist()) == list(range(N))  # every car once
    traffic.observe()
    order = traffic.order[0]
    assert np.array_equal(np.lexsort((order, -traffic.p[0, order], lane[0, order])), np.arange(N))


def test_ctrl_c_stops_a_highway_env_run(tmp_path):
    """highway-env steps in this process (a Python loop of its own per step): Ctrl-C ends it too.

    S1 at dt = 2 ms, so the run lasts well past the signal (17 s on a quiet machine; at S1's own
    10 ms it took 5 s, and a signal that came as the interpreter exited killed it, exit -2)."""
    pytest.importorskip("highway_env", reason="highway-env is not installed (bash scripts/setup.sh installs it)")
    objective = tmp_path / "s1_fine.py"
    objective.write_text((REPO / "objectives" / "s1.py").read_text().replace("dt=0.01", "dt=0.002"))
    started = time.monotonic()

    def running(proc):  # compiled, imported and stepping (it prints nothing before the end)
        return time.monotonic() - started > 5.0

    # 280 s: the longest horizon whose cars stay on highway-env's 10 km road at 35 m/s
    proc, out, err, latency = _interrupt(["simulate", str(objective), "--engine", "highway-env", "--horizon", "280",
                                          "--no-plots", "--out", "hw"], tmp_path, running)
    assert proc.returncode == 130, err
    assert err.splitlines() == ["interrupted"]
    assert latency < LATENCY_S, latency
    _nothing_left(proc, tmp_path / "hw")


def test_ctrl_c_cancels_the_trials_on_a_dask_cluster(tmp_path):
    """--executor dask: the command's Ctrl-C cancels its futures, so the cluster (here a local one
    of this test's, one worker process) is left with no task of the study."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  worker_class=distributed.Nanny) as cluster, distributed.Client(cluster) as client:
        def tasks() -> int:
            return client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))

        def running(proc):  # the study's trials are on the cluster
            return tasks() > 0

        proc, out, err, latency = _interrupt(["reproduce", "aggressive", "--trials", "400", "--executor", "dask",
                                              "--scheduler", cluster.scheduler_address, "--no-plots", "--out", "out"],
                                             tmp_path, running)
        assert proc.returncode == 130, err
        assert err.splitlines() == ["interrupted"]
        assert latency < LATENCY_S, latency
        _nothing_left(proc, tmp_path / "out")
        deadline = time.monotonic() + 10
        while tasks() and time.monotonic() < deadline:  # the scheduler forgets cancelled futures
            time.sleep(0.1)
        assert tasks() == 0, "the study's tasks are still on the cluster"
