"""Crash-safe writes: every file and folder cbfgen writes is either as it was or complete.

All of cbfgen's outputs go through this module: ``cbfgen compile``'s ``OUT/<name>/``, the folders
and ``report.md`` of ``cbfgen reproduce``, a run's folder, and the entries of the compile cache.
A process killed at any moment (SIGKILL included) never leaves a half-written file or folder at
its name, and two processes writing the same folder at once both end with a complete folder.

Files
    The content goes to a temporary sibling ``.<name>.tmp-<host>-<pid>-<random>`` on the same
    filesystem, is flushed and fsynced, and is renamed onto ``<name>`` with :func:`os.replace`
    (atomic on POSIX); the parent folder is then fsynced so that the rename survives a power
    loss.

Folders
    The files are written into a temporary sibling folder of the same form (each file and the
    folder fsynced), which is then swapped in:

    * On Linux, ``renameat2(RENAME_EXCHANGE)`` exchanges the new and the old folder in one atomic
      step; the old one, now under the temporary name, is removed afterwards. A reader, or a
      crash, sees the old folder or the new one and nothing in between.
    * Where that call is missing (not Linux, or a filesystem without it) the old folder is first
      renamed aside to ``.<name>.old-<host>-<pid>-<random>`` and the new one renamed onto
      ``<name>``. A crash in the one window between these two renames leaves no ``<name>``,
      and the complete old folder under the ``.old-`` name; the next write of ``<name>`` puts
      it back first (see below), so the folder is again as it was.

    Concurrent writers of one folder each swap in their own complete folder; the last rename
    wins, and both end with a complete folder.

Leftovers
    A killed writer can leave its temporary sibling (an incomplete new file or folder, never at
    ``<name>``, or, after an exchange, the old folder waiting to be removed) and, in the window
    above, an ``.old-`` folder. Every write of ``<name>`` first calls :func:`clean_leftovers`:
    it restores an ``.old-`` folder if ``<name>`` is missing and removes the siblings of
    ``<name>`` left by processes of this host that are no longer running. Those of a running
    process (a concurrent writer) and of other hosts are left alone.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import secrets
import shutil
import socket
import zlib
from pathlib import Path
from typing import Iterator, Mapping

__all__ = ["atomic_write_text", "atomic_write_bytes", "atomic_folder", "write_folder",
           "temporary_sibling", "clean_leftovers", "fsync_file", "fsync_folder"]

_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2
_AT_FDCWD = -100
_HOST = format(zlib.crc32(socket.gethostname().encode()), "08x")


def _tag() -> str:
    return f"{_HOST}-{os.getpid()}-{secrets.token_hex(4)}"


def temporary_sibling(path: Path, kind: str = "tmp") -> Path:
    """A fresh name beside ``path``: ``.<name>.<kind>-<host>-<pid>-<random>``.

    Parameters
    ----------
    path : pathlib.Path
        The file or folder about to be written.
    kind : {"tmp", "old"}
        ``tmp`` for what is being written, ``old`` for an old folder moved aside.
    """
    path = Path(path)
    return path.parent / f".{path.name}.{kind}-{_tag()}"


def fsync_file(path: Path) -> None:
    """Flush a file's content to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_folder(path: Path) -> None:
    """Flush a folder's entries (names, renames) to disk, where the platform allows it."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # Windows cannot open a folder
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. another user's process
        return True
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def clean_leftovers(path: Path) -> None:
    """Tidy up after writers of ``path`` that were killed.

    If ``path`` is missing and an old folder was moved aside (the one-rename window of a
    platform without an atomic exchange), the newest such folder is renamed back. Then every
    temporary or old sibling of ``path`` left by a process of this host that is no longer
    running is removed.

    Parameters
    ----------
    path : pathlib.Path
        The file or folder about to be written.
    """
    path = Path(path)
    try:
        entries = list(os.scandir(path.parent))
    except FileNotFoundError:
        return
    stale: dict[str, list[Path]] = {"tmp": [], "old": []}
    for entry in entries:
        for kind in stale:
            prefix = f".{path.name}.{kind}-"
            if not entry.name.startswith(prefix):
                continue
            host, _, rest = entry.name[len(prefix):].partition("-")
            pid = rest.partition("-")[0]
            if host == _HOST and pid.isdigit() and not _alive(int(pid)):
                stale[kind].append(Path(entry.path))
    if stale["old"] and not os.path.lexists(path):
        newest = max(stale["old"], key=lambda p: p.stat().st_mtime_ns)
        with contextlib.suppress(OSError):  # another process may be restoring it too
            os.rename(newest, path)
    for leftover in stale["tmp"] + stale["old"]:
        if leftover != path:
            _remove(leftover)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that it is either as it was or complete.

    Parameters
    ----------
    path : pathlib.Path
        The file; its parent folder is created if missing.
    data : bytes
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(path)
    staging = temporary_sibling(path)
    try:
        with open(staging, "xb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(staging, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            staging.unlink()
        raise
    fsync_folder(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` so that it is either as it was or complete."""
    atomic_write_bytes(path, text.encode("utf-8"))


_renameat2 = None


def _libc_renameat2():
    global _renameat2
    if _renameat2 is None:
        try:
            fn = ctypes.CDLL(None, use_errno=True).renameat2
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            fn.restype = ctypes.c_int
            _renameat2 = fn
        except (AttributeError, OSError, TypeError):  # not glibc/Linux
            _renameat2 = False
    return _renameat2 or None


def _rename2(source: Path, target: Path, flags: int) -> int:
    """``renameat2``: 0 on success, else the errno (ENOSYS where the call does not exist)."""
    fn = _libc_renameat2()
    if fn is None:
        return errno.ENOSYS
    if fn(_AT_FDCWD, os.fsencode(source), _AT_FDCWD, os.fsencode(target), flags) == 0:
        return 0
    return ctypes.get_errno()


_UNSUPPORTED = (errno.ENOSYS, errno.EINVAL, getattr(errno, "ENOTSUP", errno.EINVAL), errno.EPERM)


def _install(staging: Path, target: Path, replace: bool) -> bool:
    """Put the complete folder ``staging`` at ``target``; True if it is there, False if
    ``replace`` is False and ``target`` already existed (``staging`` is then removed)."""
    for _ in range(1000):  # every pass makes progress unless other writers keep winning
        if not os.path.lexists(target):
            code = _rename2(staging, target, _RENAME_NOREPLACE)
            if code in _UNSUPPORTED:
                try:
                    os.rename(staging, target)  # fails on a non-empty folder made meanwhile
                    code = 0
                except OSError as exc:
                    code = exc.errno
            if code == 0:
                return True
            if code not in (errno.EEXIST, errno.ENOTEMPTY):
                raise OSError(code, os.strerror(code), str(target))
            continue  # someone else put a folder there first
        if not replace:
            shutil.rmtree(staging, ignore_errors=True)
            return False
        code = _rename2(staging, target, _RENAME_EXCHANGE)
        if code == 0:  # staging now holds the old folder (or whatever stood at target)
            _remove(staging)
            return True
        if code == errno.ENOENT:
            continue  # the target went away meanwhile (another writer's window)
        if code not in _UNSUPPORTED:
            raise OSError(code, os.strerror(code), str(target))
        old = temporary_sibling(target, "old")  # the one-rename window (module docstring)
        try:
            os.rename(target, old)
        except FileNotFoundError:
            continue
        try:
            os.rename(staging, target)
        except OSError as exc:
            if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):  # another writer's folder is there
                _remove(old)
                continue
            with contextlib.suppress(OSError):
                os.rename(old, target)
            raise
        _remove(old)
        return True
    raise OSError(errno.EBUSY, "too many concurrent writers", str(target))


def _sync_tree(folder: Path) -> None:
    for root, dirs, files in os.walk(folder):
        for name in files:
            fsync_file(Path(root) / name)
        fsync_folder(Path(root))


@contextlib.contextmanager
def atomic_folder(path: Path, replace: bool = True) -> Iterator[Path]:
    """Build a folder in a temporary sibling and swap it in whole when the block ends.

    Parameters
    ----------
    path : pathlib.Path
        The folder; its parent is created if missing.
    replace : bool, optional
        Replace an existing folder (default). With False an existing folder is kept and the
        new one discarded (the first complete writer wins: the compile cache).

    Yields
    ------
    pathlib.Path
        The empty temporary folder to write into. If the block raises, it is removed and
        ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(path)
    staging = temporary_sibling(path)
    os.mkdir(staging)
    try:
        yield staging
        _sync_tree(staging)
        _install(staging, path, replace)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    fsync_folder(path.parent)


def write_folder(path: Path, files: Mapping[str, str | bytes], replace: bool = True) -> None:
    """Write ``files`` (name → text or bytes) as the whole content of the folder ``path``,
    atomically (see :func:`atomic_folder`); names may contain ``/`` for subfolders."""
    with atomic_folder(path, replace=replace) as staging:
        for name, content in files.items():
            target = staging / name
            target.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                target.write_bytes(content)
            else:
                target.write_text(content, encoding="utf-8")
