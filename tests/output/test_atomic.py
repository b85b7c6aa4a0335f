"""Crash-safe writes (cbfgen/output/atomic.py, issue 11): a folder is swapped in whole, a failed
write leaves it as it was, the leftovers of killed writers are undone by the next write, and
concurrent writers of one folder never show a partial one (by renameat2's exchange, and by the
fallback of two renames on a platform without it). The commands killed mid-write are in
tests/cli/test_crash_safety.py.
"""
from __future__ import annotations

import errno
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import cbfgen.output.atomic as atomic
from cbfgen.output.atomic import atomic_write_text, clean_leftovers, write_folder

from support.crash import dead_pid, leftover_name, tree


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
