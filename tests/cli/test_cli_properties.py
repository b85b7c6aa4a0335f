"""Property-based: hostile values for every numeric option of every command (issue 23).

Hypothesis draws, for ``cbfgen simulate``, ``traffic`` and ``reproduce``, one to three of the
command's numeric options (read off the real parser, so an option added tomorrow is drawn too)
with values no option takes: negative numbers, NaN, ±inf, ±1e308, numbers of thousands of
digits, non-numbers, empty and blank strings, very long strings, control characters, and
combinations that contradict each other (``--record-every`` past ``--horizon``, ``--dt`` past
``--horizon``, ``--seed`` near the largest seed with many ``--seeds``). Each command must exit
with status 2, print exactly one line on stderr that names one of the options drawn, print no
traceback and nothing on stdout, and write nothing under ``--out``.

The commands run in processes forked from the CLI zygote (tests/support/cli_process.py), about
30 ms each. CI runs ``CI_EXAMPLES`` examples derandomised (a fixed seed: a failure reproduces);
``CBFGEN_HYPOTHESIS_EXAMPLES=2000`` runs more, randomised, as tests/authoring/test_properties.py.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from cbfgen.cli.app import command_parsers
from cbfgen.cli.checks import option_flags

from support.cli import cli_env
from support.cli_process import run_cbfgen
from support.paths import REPO

CI_EXAMPLES = 60
EXAMPLES = int(os.environ.get("CBFGEN_HYPOTHESIS_EXAMPLES", CI_EXAMPLES))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES == CI_EXAMPLES, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: the command and the positional arguments it needs
COMMANDS = {"simulate": [str(REPO / "objectives" / "m1.py")], "traffic": [str(REPO / "objectives" / "harmonize.py")],
            "reproduce": ["aggressive"]}


def _numeric_options(command: str) -> list[tuple[str, type]]:
    parser = command_parsers()[command]
    flags = option_flags(parser)
    return sorted({(flags[a.dest], a.type) for a in parser._actions if a.type in (int, float)})  # noqa: SLF001


OPTIONS = {command: _numeric_options(command) for command in COMMANDS}

#: values no numeric option takes
FIXED = ["-1", "-0.5", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e308", "-1e308", "1e999", "", " ", "abc",
         "1e", "0x10", "1_000x", "--", "-", "\n", "\t1", "1\n2", "\x00", "9" * 5000, "x" * 20000, "1" * 400,
         "-" + "1" * 400, "é", "１", "None", "[]"]


@st.composite
def hostile(draw, kind: type) -> str:
    """One value the option of type ``kind`` must refuse."""
    choice = draw(st.integers(0, 4))
    if choice == 0:
        return draw(st.sampled_from(FIXED))
    if choice == 1:
        return str(draw(st.integers(max_value=-1)))
    if choice == 2:
        value = draw(st.floats(max_value=-1e-300, allow_nan=False) | st.sampled_from([float("nan"), float("inf"),
                                                                                       float("-inf")]))
        return repr(value)
    if choice == 3 and kind is int:
        return repr(draw(st.floats(min_value=0.5, max_value=1e6).filter(lambda x: x != int(x))))  # not whole
    text = draw(st.text(min_size=0, max_size=60))

    def number(t):
        try:
            return float(t) >= 0 and float(t) == float(t) and abs(float(t)) < 1e300
        except ValueError:
            return False
    return text if not number(text) else "not-a-number"


@st.composite
def contradictions(draw) -> tuple[str, list[tuple[str, str]]]:
    """Options that are each fine and together make no sense."""
    case = draw(st.integers(0, 2))
    if case == 0:
        horizon = draw(st.floats(0.011, 10.0))
        return "traffic", [("--horizon", repr(horizon)), ("--record-every", repr(horizon * draw(st.floats(1.01, 1e3))))]
    if case == 1:
        horizon = draw(st.floats(0.011, 10.0))
        return "traffic", [("--horizon", repr(horizon)), ("--record-every", repr(horizon)),
                           ("--dt", repr(horizon * draw(st.floats(1.01, 1e3))))]
    seeds = draw(st.integers(2, 1000))
    return "reproduce", [("--seed", str(2**31 - draw(st.integers(1, seeds - 1)))), ("--seeds", str(seeds))]


@st.composite
def command_lines(draw) -> tuple[str, list[tuple[str, str]]]:
    if draw(st.integers(0, 5)) == 0:
        return draw(contradictions())
    command = draw(st.sampled_from(sorted(COMMANDS)))
    options = draw(st.lists(st.sampled_from(OPTIONS[command]), min_size=1, max_size=3, unique_by=lambda o: o[0]))
    return command, [(flag, draw(hostile(kind))) for flag, kind in options]


@SETTINGS
@given(command_lines())
def test_every_hostile_value_is_one_line_naming_the_option_and_writes_nothing(line):
    command, options = line
    folder = Path(tempfile.mkdtemp(prefix="cbfgen-hostile-"))
    try:
        out = folder / "out"
        args = [command, *COMMANDS[command], *(x for pair in options for x in pair), "--out", str(out)]
        note(f"cbfgen {' '.join(repr(a) if len(a) < 80 else repr(a[:60]) + '...' for a in args)}")
        proc = run_cbfgen(args, cwd=folder, env=cli_env(), timeout=120)
        note(f"exit {proc.returncode}; stderr {proc.stderr[-600:]!r}")
        assert "Traceback" not in proc.stderr + proc.stdout
        assert proc.returncode == 2
        lines = proc.stderr.splitlines()
        assert len(lines) == 1 and lines[0].strip()
        assert any(flag in lines[0] for flag, _ in options), "the message must name the option"
        assert proc.stdout == ""
        assert sorted(p.name for p in folder.iterdir()) == [], "nothing may be written"
    finally:
        shutil.rmtree(folder, ignore_errors=True)
