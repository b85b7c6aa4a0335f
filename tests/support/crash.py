"""Crash safety: commands of this tree run in subprocesses and killed with SIGKILL, and what a
folder, an output or a compile-cache entry must look like afterwards (as it was, or complete)."""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from cbfgen.output.atomic import temporary_sibling

from support.paths import REPO


def tree(path: Path) -> dict[str, bytes] | None:
    """Every file under ``path`` (relative name -> content); a file is {"": content}; None if absent."""
    if not os.path.lexists(path):
        return None
    if path.is_file():
        return {"": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def env(cache: Path) -> dict[str, str]:
    """This environment, running this tree's cbfgen with the compile cache ``cache``."""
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


def entry_intact(entry: Path) -> bool:
    """Whether a compile-cache entry has every file its ``checksums.json`` lists, with that SHA-256,
    and lists its manifest (the entry format of cbfgen/build/cache.py, checked independently)."""
    try:
        sums = json.loads((entry / "checksums.json").read_text())
        return "manifest.json" in sums and all(
            hashlib.sha256((entry / name).read_bytes()).hexdigest() == digest for name, digest in sums.items())
    except (OSError, ValueError, AttributeError, TypeError):
        return False


def cache_is_sound(cache: Path) -> None:
    """Every entry of the cache is complete (its checksums hold) and every library in it loads;
    anything else is a leftover of a killed writer beside an entry."""
    for entry in cache.iterdir():
        if entry.name.startswith("."):
            assert ".tmp-" in entry.name or ".old-" in entry.name, f"unexpected {entry}"
            continue
        if not entry.name.startswith("simcore-"):
            assert entry_intact(entry), f"{entry} is damaged"
        for lib in entry.glob("*.so"):
            if not lib.name.startswith("."):
                subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(lib)!r})"], check=True)
