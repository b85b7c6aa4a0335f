"""Every numeric option of ``cbfgen simulate``, ``traffic`` and ``reproduce`` with a few bad values,
and the contradictions and oversized runs of issue 23, through the real command line; and
docs/bad-inputs.md, the table of them (input -> message), generated from these runs so that it
cannot drift.

Each case must exit with status 2 and print exactly one line on stderr naming the option (or, for
a run that cannot fit, the estimate), no traceback, nothing on stdout, nothing under ``--out``.
The options are read off the parsers, so a new one is in the table the day it is added (and the
table must then be regenerated: ``CBFGEN_UPDATE_DOCS=1 pytest tests/cli/test_bad_input_table.py``,
then commit docs/bad-inputs.md). The property test (tests/cli/test_cli_properties.py) draws
values beyond these.
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from cbfgen.cli.app import command_parsers
from cbfgen.cli.checks import option_flags

from support.cli import cli_env
from support.cli_process import run_cbfgen
from support.paths import REPO

pytestmark = pytest.mark.xdist_group("bad_input_table")  # one fixture runs every case

TABLE = REPO / "docs" / "bad-inputs.md"
FILES = {"simulate": "objectives/m1.py", "traffic": "objectives/harmonize.py", "reproduce": "aggressive"}
#: the reproduce target of an option that `aggressive` does not take (which it refuses whatever the value)
TARGETS = {"--seeds": "traffic", "--cars": "traffic"}
VALUES = ("-1", "nan", "1e308", "abc")
#: (command, its positional argument, the options, what the message must contain)
SPECIAL = [
    ("traffic", "objectives/harmonize.py", ["--horizon", "0.05"], "--record-every"),
    ("traffic", "objectives/harmonize.py", ["--dt", "0.5", "--horizon", "0.2", "--record-every", "0.1"], "--dt"),
    ("traffic", "objectives/harmonize.py", ["--cars", "1000000", "--horizon", "1e6"], "the trajectory would need"),
    ("traffic", "objectives/harmonize.py", ["--robot-share", "1.5"], "--robot-share"),
    ("traffic", "objectives/harmonize.py", ["--cars", "300", "--lanes", "1", "--length", "1000"], "--length"),
    ("simulate", "objectives/m1.py", ["--horizon", "1e9"], "the trajectory would need"),
    ("reproduce", "traffic", ["--seed", "2147483000", "--seeds", "1000"], "--seeds"),
    ("reproduce", "aggressive", ["--trials", "1"], "--trials"),
    ("reproduce", "aggressive", ["--cars", "30"], "--cars"),
]


def _cases() -> list[tuple[str, str, list[str], str]]:
    cases = []
    for command in FILES:
        parser = command_parsers()[command]
        flags = option_flags(parser)
        for flag in sorted({flags[a.dest] for a in parser._actions if a.type in (int, float)}):  # noqa: SLF001
            where = TARGETS.get(flag, FILES[command]) if command == "reproduce" else FILES[command]
            cases.extend((command, where, [flag, value], flag) for value in VALUES)
    return cases + SPECIAL


CASES = _cases()


@pytest.fixture(scope="module")
def results():
    """Every case run once, two at a time: case index -> (process, files written)."""
    def one(case):
        command, where, args, _ = case
        folder = Path(tempfile.mkdtemp(prefix="cbfgen-bad-"))
        try:
            (folder / "objectives").symlink_to(REPO / "objectives")
            proc = run_cbfgen([command, where, *args, "--out", "out"], cwd=folder, env=cli_env(),
                              timeout=300)
            return proc, sorted(p.name for p in folder.iterdir() if p.name != "objectives")
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(one, CASES))


@pytest.mark.parametrize("index", range(len(CASES)), ids=[" ".join([c, w, *a])[:70] for c, w, a, _ in CASES])
def test_a_bad_value_is_one_line_naming_the_option(results, index):
    command, _, args, keyword = CASES[index]
    proc, written = results[index]
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr[-800:]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-800:])
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and keyword in lines[0], proc.stderr
    assert proc.stdout == "" and written == [], written


def _shown(text: str) -> str:
    """A cell: long values cut, pipes escaped, the machine's memory not shown (it varies)."""
    text = re.sub(r"this machine's [\d.]+ \w+", "this machine's memory", text)
    return text.replace("|", "\\|")


def render(results) -> str:
    rows = []
    for (command, where, args, _), (proc, _) in zip(CASES, results):
        rows.append(f"| `cbfgen {command} {where} {' '.join(args)}` | {_shown(proc.stderr.strip())} |")
    return "\n".join([
        "# Bad input and what cbfgen says",
        "",
        "Every numeric option of `cbfgen simulate`, `cbfgen traffic` and `cbfgen reproduce`, with a few values it",
        "refuses, and the combinations that make no sense (issue 23). Each exits with status 2 and prints this one",
        "line on stderr, before anything runs or is written. The rules live in one table,",
        "[`cbfgen/cli/checks.py`](../cbfgen/cli/checks.py) (what each option must be, and how options must relate);",
        "a run whose trajectory would not fit in memory is refused with the estimate.",
        "",
        "Generated by `tests/cli/test_bad_input_table.py` from the commands it runs (regenerate with",
        "`CBFGEN_UPDATE_DOCS=1 .venv/bin/python -m pytest tests/cli/test_bad_input_table.py`); the test fails while",
        "this page differs. Bad objective files are in [dsl.md](dsl.md#errors).",
        "",
        "| input | message |",
        "|---|---|",
        *rows,
        "",
    ])


def test_the_table_in_docs_is_what_the_commands_print(results):
    text = render(results)
    if os.environ.get("CBFGEN_UPDATE_DOCS"):
        TABLE.write_text(text)
    assert TABLE.is_file() and TABLE.read_text() == text, (
        "docs/bad-inputs.md differs from what the commands print: regenerate it with CBFGEN_UPDATE_DOCS=1 "
        ".venv/bin/python -m pytest tests/cli/test_bad_input_table.py, and commit it")
