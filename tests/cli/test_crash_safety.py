"""Crash safety (issue 11): a ``cbfgen compile`` or ``cbfgen reproduce`` killed with SIGKILL at a
random moment leaves every output folder as it was or complete and the compile cache sound, and
two compiles into one folder both end with a complete folder.

The commands run in subprocesses of this tree that are killed after seeded random delays spread
over a reference run's duration, and also while they write (just after the temporary sibling
of one of their outputs has appeared: first the second of the three folders a compile writes).
``CBFGEN_CRASH_POINTS`` (default 2) sets the number of timed kill points of ``cbfgen compile``
(and half as many of the other kinds); more give more confidence at a proportional cost, e.g.
``CBFGEN_CRASH_POINTS=20`` (several minutes). The atomic writes themselves are tested in
tests/output/test_atomic.py, damaged cache entries in tests/build/test_damaged_cache.py.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cbfgen.output.atomic import atomic_write_text, write_folder

from support.crash import assert_old_or_complete, cache_is_sound, env, run_and_kill, tree
from support.paths import REPO

pytestmark = pytest.mark.xdist_group("compile_reference")  # its module-scoped fixture runs once, on one worker

POINTS = int(os.environ.get("CBFGEN_CRASH_POINTS", "2"))
FILES = ["objectives/s1.py", "objectives/m1.py", "objectives/m3.py"]  # three folders, ~3 s a compile
NAMES = ["s1", "m1", "m3"]


# -- cbfgen compile killed ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def compile_reference(tmp_path_factory):
    """A complete ``cbfgen compile`` of FILES: its duration and folders."""
    base = tmp_path_factory.mktemp("compile-ref")
    start = time.monotonic()
    subprocess.run([sys.executable, "-m", "cbfgen.cli", "compile", *FILES, "-o", str(base / "ref")], cwd=REPO,
                   env=env(base / "cache"), check=True, capture_output=True)
    return time.monotonic() - start, {n: tree(base / "ref" / n) for n in NAMES}


def _old_compile_out(out: Path) -> tuple[dict, dict]:
    """OUT before the run: s1 and m1 from an older version, no m3, and a folder of the user's."""
    old = {"s1": {"s1.h": "/* old */\n", "stale.txt": "old\n"}, "m1": {"m1.c": "/* old */\n"}}
    for name, files in old.items():
        write_folder(out / name, files)
    (out / "mine").mkdir()
    (out / "mine" / "notes.txt").write_text("not cbfgen's\n")
    return {n: tree(out / n) for n in old}, {"mine": tree(out / "mine")}


def test_compile_killed_at_random_moments_leaves_each_folder_old_or_complete(tmp_path, compile_reference):
    duration, ref = compile_reference
    rng = np.random.default_rng(20261111)
    cmd = [sys.executable, "-m", "cbfgen.cli", "compile", *FILES, "-o"]
    kills = [{"delay": duration * (i + rng.uniform()) / POINTS} for i in range(POINTS)]  # over the run
    kills += [{"writing": NAMES[(i + 1) % len(NAMES)], "after_write": rng.uniform(0.0, 0.02)}  # while writing
              for i in range(-(-POINTS // 2))]
    seen = []
    for i, kill in enumerate(kills):
        out = tmp_path / f"out{i}"
        old, others = _old_compile_out(out)
        run_and_kill(cmd + [str(out)], env(tmp_path / "cache"), watch=None if "delay" in kill else out, **kill)
        seen.append(assert_old_or_complete(out, NAMES, old, ref, others))
    print("states after the kills:", seen)
    # The next run succeeds, removes what the killed one left, and writes the complete folders.
    out = tmp_path / f"out{len(kills) - 1}"
    subprocess.run(cmd + [str(out)], cwd=REPO, env=env(tmp_path / "cache"), check=True, capture_output=True)
    assert {n: tree(out / n) for n in NAMES} == ref
    assert sorted(os.listdir(out)) == sorted(NAMES + ["mine"])
    check = subprocess.run(cmd[:-1] + ["--check", "-o", str(out)], cwd=REPO, env=env(tmp_path / "cache"),
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stderr


def test_two_compiles_into_one_folder_both_end_complete(tmp_path, compile_reference):
    _, ref = compile_reference
    out = tmp_path / "out"
    _, others = _old_compile_out(out)
    cmd = [sys.executable, "-m", "cbfgen.cli", "compile", *FILES, "-o", str(out)]
    procs = [subprocess.Popen(cmd, cwd=REPO, env=env(tmp_path / f"cache{k}"), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in range(2)]
    results = [p.communicate() for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in results]
    assert {n: tree(out / n) for n in NAMES} == ref
    assert tree(out / "mine") == others["mine"]
    assert sorted(os.listdir(out)) == sorted(NAMES + ["mine"])


# -- cbfgen reproduce killed -------------------------------------------------------------------
def test_reproduce_killed_at_random_moments_leaves_each_output_old_or_complete(tmp_path):
    cmd = [sys.executable, "-m", "cbfgen.cli", "reproduce", "aggressive", "--trials", "2", "--horizon", "10",
           "--no-plots", "--jobs", "1", "--out"]
    start = time.monotonic()
    subprocess.run(cmd + [str(tmp_path / "ref")], cwd=REPO, env=env(tmp_path / "ref-cache"), check=True,
                   capture_output=True)
    duration = time.monotonic() - start
    names = ["aggressive_safe", "report.md"]
    ref = {n: tree(tmp_path / "ref" / n) for n in names}
    rng = np.random.default_rng(20261112)
    points = -(-POINTS // 2)
    # Over the whole run, each with a cold cache (so the kills also hit the cache being written),
    # then while writing the outputs, with a copy of the reference's cache (to get there sooner).
    kills = [({"delay": duration * (i + rng.uniform()) / points}, tmp_path / f"cache{i}") for i in range(points)]
    for i in range(points):
        shutil.copytree(tmp_path / "ref-cache", tmp_path / f"warm{i}")
        kills.append(({"writing": names[i % 2], "after_write": rng.uniform(0.0, 0.02)}, tmp_path / f"warm{i}"))
    for i, (kill, cache) in enumerate(kills):
        out = tmp_path / f"out{i}"
        write_folder(out / "aggressive_safe", {"aggressive.json": "{}\n", "old.csv": "old\n"})
        atomic_write_text(out / "report.md", "# an old report\n")
        (out / "flow").mkdir()
        (out / "flow" / "flow.json").write_text("{}\n")  # another study's results: untouched
        old = {n: tree(out / n) for n in names}
        run_and_kill(cmd + [str(out)], env(cache), watch=None if "delay" in kill else out, **kill)
        assert_old_or_complete(out, names, old, ref, {"flow": {"flow.json": b"{}\n"}})
        if cache.exists():
            cache_is_sound(cache)
    # The next run, on the output of the last kill and the cache of the last cold one, succeeds
    # and is complete and clean.
    out, cache = tmp_path / f"out{len(kills) - 1}", kills[points - 1][1]
    subprocess.run(cmd + [str(out)], cwd=REPO, env=env(cache), check=True, capture_output=True)
    assert {n: tree(out / n) for n in names} == ref
    assert sorted(os.listdir(out)) == ["aggressive_safe", "flow", "report.md"]
    cache_is_sound(cache)
    assert not [e for e in os.listdir(cache) if e.startswith(".")], "leftovers in the cache"


