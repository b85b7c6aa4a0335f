"""Crash safety (issue 11): a ``cbfgen compile`` or ``cbfgen reproduce`` killed with SIGKILL at a
random moment leaves every output folder as it was or complete, the compile cache never holds
an entry that loads wrong, and concurrent writers of one folder both end with a complete folder.

The commands run in subprocesses of this tree that are killed after seeded random delays spread
over a reference run's duration, and also while they write (just after the temporary sibling
of one of their outputs has appeared: first the second of the three folders a compile writes). ``CBFGEN_CRASH_POINTS`` (default 2) sets the number of timed kill points
of ``cbfgen compile`` (and half as many of the other kinds); more give more confidence at a
proportional cost, e.g. ``CBFGEN_CRASH_POINTS=20`` (several minutes).
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import GENERATED, REPO, random_states

import cbfgen.output.atomic as atomic
from cbfgen.output.atomic import atomic_write_text, clean_leftovers, temporary_sibling, write_folder

POINTS = int(os.environ.get("CBFGEN_CRASH_POINTS", "2"))
FILES = ["objectives/s1.py", "objectives/m1.py", "objectives/m3.py"]  # three folders, ~3 s a compile
NAMES = ["s1", "m1", "m3"]


# -- helpers ---------------------------------------------------------------------------------
def tree(path: Path) -> dict[str, bytes] | None:
    """Every file under ``path`` (relative name -> content); a file is {"": content}; None if absent."""
    if not os.path.lexists(path):
        return None
    if path.is_file():
        return {"": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def env(cache: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "CBFGEN_CACHE": str(cache)}


def dead_pid() -> int:
    """The id of a process that has ended."""
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(child.stdout)


def leftover_name(path: Path, kind: str, pid: int) -> Path:
    """A temporary sibling of ``path`` as the process ``pid`` of this host would have named it."""
    name = temporary_sibling(path, kind).name.replace(f"-{os.getpid()}-", f"-{pid}-")
    return path.parent / name


def run_and_kill(cmd: list[str], environ: dict, delay: float | None = None, watch: Path | None = None,
                 writing: str = "", after_write: float = 0.0, timeout: float = 300.0) -> bool:
    """Run ``cmd`` and SIGKILL it after ``delay`` seconds, or (``watch``) ``after_write`` seconds
    after the temporary sibling of ``writing`` (``.<writing>.tmp-*``) appears in the folder
    ``watch``. Returns whether it was killed; a run that ended first must have succeeded."""
    proc = subprocess.Popen(cmd, cwd=REPO, env=environ, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    start = time.monotonic()
    while proc.poll() is None and time.monotonic() - start < timeout:
        if watch is not None:
            with contextlib.suppress(FileNotFoundError):
                if any(name.startswith(f".{writing}.tmp-") for name in os.listdir(watch)):
                    time.sleep(after_write)
                    break
            time.sleep(0.001)
        elif time.monotonic() - start >= delay:
            break
        else:
            time.sleep(0.005)
    killed = proc.poll() is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)
    _, err = proc.communicate()
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)  # the compilers it had started, if any
    if not killed:
        assert proc.returncode == 0, err.decode()
    return killed


def assert_old_or_complete(out: Path, names: list[str], old: dict, ref: dict, others: dict) -> dict:
    """Each of ``names`` under ``out`` is exactly as before (``old``, None: absent) or exactly the
    reference; ``others`` are untouched; anything else is a leftover of a killed writer."""
    seen = {}
    for name in names:
        now = tree(out / name)
        assert now == old.get(name) or now == ref[name], f"{out / name} is neither as it was nor complete"
        seen[name] = "old" if now == old.get(name) else "new"
    for name, content in others.items():
        assert tree(out / name) == content
    for entry in os.listdir(out):
        if entry not in names and entry not in others:
            assert any(entry.startswith(f".{n}.tmp-") or entry.startswith(f".{n}.old-") for n in names), \
                f"unexpected {out / entry}"
    return seen


# -- the atomic writes themselves --------------------------------------------------------------
@pytest.fixture(params=["exchange", "two renames"])
def swap(request, monkeypatch):
    """Both ways a folder is swapped in: renameat2(RENAME_EXCHANGE), and the fallback of a
    platform without it (the old folder renamed aside first)."""
    if request.param == "exchange":
        if atomic._rename2(Path("/nonexistent-a"), Path("/nonexistent-b"), 2) == errno.ENOSYS:
            pytest.skip("no renameat2 here")
    else:
        monkeypatch.setattr(atomic, "_rename2", lambda *_: errno.ENOSYS)
    return request.param


def test_a_folder_is_replaced_whole_with_nothing_left_beside_it(tmp_path, swap):
    target = tmp_path / "out" / "m1"
    write_folder(target, {"a.txt": "old\n", "stale.txt": "gone after the rewrite\n", "sub/b.txt": "old\n"})
    previous = os.umask(0o022)
    try:
        write_folder(target, {"a.txt": "new\n", "sub/b.txt": "new\n", "c.bin": b"\x00\x01"})
        atomic_write_text(tmp_path / "out" / "report.md", "# report\n")
    finally:
        os.umask(previous)
    assert tree(target) == {"a.txt": b"new\n", "c.bin": b"\x00\x01", "sub/b.txt": b"new\n"}
    assert sorted(os.listdir(tmp_path / "out")) == ["m1", "report.md"]
    # The umask's permissions, not those of a private temporary file or folder.
    assert (target.stat().st_mode & 0o777, (target / "a.txt").stat().st_mode & 0o777) == (0o755, 0o644)
    assert (tmp_path / "out" / "report.md").stat().st_mode & 0o777 == 0o644


def test_an_existing_folder_is_kept_when_not_replacing(tmp_path, swap):
    target = tmp_path / "entry"
    write_folder(target, {"x": "first\n"}, replace=False)
    write_folder(target, {"x": "second\n"}, replace=False)  # the first complete writer wins
    assert tree(target) == {"x": b"first\n"} and os.listdir(tmp_path) == ["entry"]


def test_a_failed_write_leaves_the_folder_as_it_was(tmp_path, swap):
    target = tmp_path / "m1"
    write_folder(target, {"a.txt": "old\n"})
    with pytest.raises(RuntimeError), atomic.atomic_folder(target) as staging:
        (staging / "a.txt").write_text("half")
        raise RuntimeError("the writer fails midway")
    assert tree(target) == {"a.txt": b"old\n"} and os.listdir(tmp_path) == ["m1"]


def test_leftovers_of_killed_writers_are_undone_by_the_next_write(tmp_path):
    target = tmp_path / "m1"
    dead, live = dead_pid(), os.getppid()  # the parent of this test is running
    # A writer killed in the one-rename window: no m1, the old folder aside, the new one half-made.
    old = leftover_name(target, "old", dead)
    old.mkdir()
    (old / "a.txt").write_text("old\n")
    half = leftover_name(target, "tmp", dead)
    half.mkdir()
    (half / "a.txt").write_text("ne")
    unfinished_file = leftover_name(tmp_path / "report.md", "tmp", dead)
    unfinished_file.write_text("# rep")
    concurrent = leftover_name(target, "tmp", live)  # a writer still at work: not to be touched
    concurrent.mkdir()
    clean_leftovers(target)
    assert tree(target) == {"a.txt": b"old\n"}  # as it was
    assert sorted(os.listdir(tmp_path)) == sorted(["m1", concurrent.name, unfinished_file.name])
    atomic_write_text(tmp_path / "report.md", "# report\n")
    write_folder(target, {"a.txt": "new\n"})
    assert sorted(os.listdir(tmp_path)) == sorted(["m1", "report.md", concurrent.name])
    assert tree(target) == {"a.txt": b"new\n"}


def _read_whole(folder: Path) -> bytes | str | None | bool:
    """The one version ``folder`` holds, False if it is partly written, "absent", or None if
    there is no verdict (swapped while being read: its old version may be being removed)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except FileNotFoundError:
        return "absent"
    try:
        names, contents = sorted(os.listdir(fd)), set()
        for name in names:
            try:
                with open(os.open(name, os.O_RDONLY, dir_fd=fd), "rb") as f:
                    contents.add(f.read())
            except FileNotFoundError:
                contents.add(None)
        if os.stat(folder).st_ino != os.fstat(fd).st_ino:
            return None
        return contents.pop() if names == ["a", "b", "c"] and len(contents) == 1 else False
    except FileNotFoundError:
        return None
    finally:
        os.close(fd)


def test_concurrent_writers_of_one_folder_never_show_a_partial_one(tmp_path, swap):
    target = tmp_path / "m1"
    write_folder(target, {n: "start\n" for n in "abc"})
    errors = []

    def writer(k: int) -> None:
        try:
            for i in range(25):
                write_folder(target, {n: f"writer {k} version {i}\n" * 200 for n in "abc"})
        except BaseException as exc:  # reported by the assertion below
            errors.append(exc)

    reads = []
    if swap == "exchange":  # separate processes, as two cbfgen commands would be
        script = ("import importlib.util, sys; from pathlib import Path\n"  # cbfgen/output/atomic.py alone: no SymPy
                  "spec = importlib.util.spec_from_file_location('atomic', sys.argv[3])\n"
                  "atomic = importlib.util.module_from_spec(spec); spec.loader.exec_module(atomic)\n"
                  "for i in range(25): atomic.write_folder(Path(sys.argv[1]), "
                  "{n: f'writer {sys.argv[2]} version {i}\\n' * 200 for n in 'abc'})")
        procs = [subprocess.Popen([sys.executable, "-c", script, str(target), str(k), atomic.__file__])
                 for k in range(2)]
        while any(p.poll() is None for p in procs):
            reads.append(_read_whole(target))
            time.sleep(0.0002)
        assert [p.returncode for p in procs] == [0, 0]
    else:  # the fallback is patched into this process: threads
        threads = [threading.Thread(target=writer, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            reads.append(_read_whole(target))
            time.sleep(0.0002)
        for t in threads:
            t.join()
    assert not errors, errors
    assert False not in reads, "a reader saw a partly written folder"
    if swap == "exchange":  # no window at all: the folder is always there
        assert "absent" not in reads, "a reader found no folder"
    versions = {r for r in reads if isinstance(r, bytes)}
    assert len(versions) >= 5, f"only {len(versions)} versions read whole: too few to show anything"
    last = _read_whole(target)
    assert last in (("writer 0 version 24\n" * 200).encode(), ("writer 1 version 24\n" * 200).encode())
    assert os.listdir(tmp_path) == ["m1"]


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
def _cache_is_sound(cache: Path) -> None:
    """Every entry of the cache is complete (its checksums hold) and every library in it loads;
    anything else is a leftover of a killed writer beside an entry."""
    from cbfgen.build.cache import _entry_intact

    for entry in cache.iterdir():
        if entry.name.startswith("."):
            assert ".tmp-" in entry.name or ".old-" in entry.name, f"unexpected {entry}"
            continue
        if not entry.name.startswith("simcore-"):
            assert _entry_intact(entry), f"{entry} is damaged"
        for lib in entry.glob("*.so"):
            if not lib.name.startswith("."):
                subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(lib)!r})"], check=True)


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
            _cache_is_sound(cache)
    # The next run, on the output of the last kill and the cache of the last cold one, succeeds
    # and is complete and clean.
    out, cache = tmp_path / f"out{len(kills) - 1}", kills[points - 1][1]
    subprocess.run(cmd + [str(out)], cwd=REPO, env=env(cache), check=True, capture_output=True)
    assert {n: tree(out / n) for n in names} == ref
    assert sorted(os.listdir(out)) == ["aggressive_safe", "flow", "report.md"]
    _cache_is_sound(cache)
    assert not [e for e in os.listdir(cache) if e.startswith(".")], "leftovers in the cache"


# -- the compile cache: damaged entries are rebuilt, never loaded ----------------------------------
_LOAD = """
import json, sys
import numpy as np
from cbfgen.build import compile_objective
from cbfgen.authoring.loader import load_objective_file
cache, states = sys.argv[1], json.loads(sys.argv[2])
out = {}
for name in states:
    (objective,) = load_objective_file(f"objectives/{name}.py").objectives
    c = compile_objective(objective, backend="c", cache_dir=cache)
    A, b = c.qp_setup_batch(np.array(states[name]))
    out[name] = {"A": A.tolist(), "b": b.tolist(), "folder": str(c.folder)}
print(json.dumps(out))
"""


def _golden(name: str, X: np.ndarray):
    """A and b from the committed generated/<name>/<name>.py (independent of any cache)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"golden_{name}", GENERATED / name / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.qp_setup_batch(X)


def test_a_damaged_cache_entry_is_rebuilt_and_loads_right(tmp_path):
    rng = np.random.default_rng(20261113)
    names = ["s1", "m1"]
    states = {n: random_states(json.loads((GENERATED / n / "manifest.json").read_text()), 20, rng) for n in names}
    cache = tmp_path / "cache"

    def load() -> dict:
        run = subprocess.run([sys.executable, "-c", _LOAD, str(cache), json.dumps({n: X.tolist() for n, X in
                                                                                    states.items()})],
                             cwd=REPO, env=env(cache), capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        result = json.loads(run.stdout)
        for name in names:
            A, b = _golden(name, states[name])
            np.testing.assert_allclose(result[name]["A"], A, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(result[name]["b"], b, rtol=1e-12, atol=1e-9)
        return {n: Path(result[n]["folder"]) for n in names}

    folders = load()
    s1, m1 = folders["s1"], folders["m1"]
    damages = [
        # another objective's library (it loads, without m1's functions); a truncated library; a
        # truncated module and no checksums (an entry of before); what killed writers leave
        lambda: (shutil.copyfile(s1 / "libs1.so", m1 / "libm1.so"),
                 (s1 / "libs1.so").write_bytes((s1 / "libs1.so").read_bytes()[:300]),
                 (s1 / "s1.py").write_text((s1 / "s1.py").read_text()[:500]), (s1 / "checksums.json").unlink(),
                 leftover_name(m1, "tmp", dead_pid()).mkdir()),
        # garbage for a library and a manifest that is not JSON; a half-written C file whose library
        # is not built yet, and a killed build's temporary library
        lambda: ((s1 / "libs1.so").write_bytes(os.urandom(4096)), (s1 / "manifest.json").write_text("{"),
                 (m1 / "libm1.so").unlink(), (m1 / "m1.c").write_text((m1 / "m1.c").read_text()[:2000]),
                 leftover_name(m1 / "libm1.so", "tmp", dead_pid()).write_bytes(b"\x7fELF")),
    ]
    for damage in damages:
        damage()
        assert load() == folders
        _cache_is_sound(cache)
    assert sorted(os.listdir(cache)) == sorted(f.name for f in folders.values())
    assert not [p for p in m1.iterdir() if p.name.startswith(".")]
