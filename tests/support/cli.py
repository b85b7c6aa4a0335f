"""The command line as a user meets it: ``cbfgen compile`` in a subprocess, and the contract for a
bad objective file (cbfgen/cli/app.py): exactly one line ``FILE:LINE: what is wrong and what to
do`` on stderr, exit status 2, no Python traceback, and nothing written to OUT -- not even an
empty ``OUT/<name>`` folder.

A bad-file case is a small objective file whose offending statement carries the comment
``# <-- error``, so that the expected line number is read from the source itself
(:class:`Case`); :func:`compile_cases` compiles a table of them, in parallel, each in its own
folder, and :func:`check_bad_file` checks one against the contract.
"""
from __future__ import annotations

import os
import subprocess
import textwrap
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from support.cli_process import run_cbfgen

MARK = "# <-- error"
EXIT_USAGE = 2

HEADER = "import sympy\nfrom cbfgen import IDM, Scenario\n"


def with_header(body: str) -> str:
    """An objective file: HEADER and then ``body`` (dedented)."""
    return HEADER + textwrap.dedent(body).lstrip("\n")


def marked_line(text: str, mark: str = MARK) -> int:
    """The line number of the one line of ``text`` that carries ``mark``."""
    lines = [i for i, line in enumerate(text.splitlines(), start=1) if mark in line]
    assert len(lines) == 1, "a case must mark exactly one line"
    return lines[0]


@dataclass(frozen=True)
class Case:
    id: str
    body: str  # the objective file, after HEADER
    keyword: str  # a word of the problem that the message must contain (case-insensitive)
    line: int | None = None  # expected line when no line is marked (e.g. "defines no objective")
    raw: bool = False  # body is the whole file (no HEADER)

    @property
    def source(self) -> str:
        return textwrap.dedent(self.body).lstrip("\n") if self.raw else with_header(self.body)

    @property
    def expected_line(self) -> int:
        return self.line if self.line is not None else marked_line(self.source)


def cli_env() -> dict[str, str]:
    """The environment of a command-line run: this process's, without PYTHONWARNINGS."""
    env = dict(os.environ)
    env.pop("PYTHONWARNINGS", None)
    return env


def run_compile(files: list[str], out: str, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m cbfgen.cli compile FILES -o OUT`` in ``cwd`` (a process of its own, forked from
    a zygote that has cbfgen imported: tests/support/cli_process.py)."""
    return run_cbfgen(["compile", *files, "-o", out], cwd=cwd, env=cli_env(), timeout=120)


def snapshot(folder: Path) -> dict[str, bytes] | None:
    """Every entry under ``folder`` (directories as None contents), or None if it is absent."""
    if not folder.exists():
        return None
    return {
        str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
        for p in sorted(folder.rglob("*"))
    }


def assert_one_line_error(proc: subprocess.CompletedProcess, prefix: str | None, keyword: str) -> str:
    """Exit 2, stderr exactly one non-empty line (starting with ``prefix``), no traceback."""
    tail = "\n".join(proc.stderr.splitlines()[-6:])  # a traceback's last lines say enough
    report = f"\n--- exit {proc.returncode}\n--- stdout:\n{proc.stdout}\n--- stderr (end):\n{tail}"
    traceback_printed = "Traceback" in proc.stdout or "Traceback" in proc.stderr
    assert not traceback_printed, f"a Python traceback was printed{report}"
    assert proc.returncode == EXIT_USAGE, report
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].strip(), f"stderr must be exactly one line{report}"
    line = lines[0]
    if prefix is not None:
        assert line.startswith(prefix), f"expected stderr to start with {prefix!r}{report}"
        assert line[len(prefix):].strip(), f"the message after {prefix!r} is empty{report}"
    assert keyword.lower() in line.lower(), f"expected {keyword!r} in the message{report}"
    return line


def compile_cases(cases: list[Case], root: Path) -> dict[str, tuple[Path, dict | None, subprocess.CompletedProcess]]:
    """Every case compiled once, in parallel, each in its own folder under ``root``:
    case id -> (its folder, OUT before the run, the finished process)."""
    def one(case: Case):
        folder = root / case.id
        folder.mkdir()
        (folder / "bad.py").write_text(case.source)
        before = snapshot(folder / "out")
        proc = run_compile(["bad.py"], "out", folder)
        return case.id, (folder, before, proc)

    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        return dict(pool.map(one, cases))


def check_bad_file(case: Case, results: dict) -> None:
    """The contract for one compiled case of :func:`compile_cases`."""
    folder, before, proc = results[case.id]
    assert_one_line_error(proc, f"bad.py:{case.expected_line}:", case.keyword)
    assert snapshot(folder / "out") == before, "OUT must be left as it was"
    assert not (folder / "out").exists(), "OUT must not even be created"
