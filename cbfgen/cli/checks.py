"""Every numeric option of every command, checked once, in one place, before anything runs
(issue 23).

:data:`OPTIONS` says, per option, what a value must be (an integer or a finite real, its bounds);
:data:`RELATIONS` how options of one command must relate (``--record-every`` ≤ ``--horizon``, …).
:func:`check_options` applies both to the parsed arguments, right after argparse and before the
command's handler runs, so a bad value is one line on stderr naming the option, exit 2, and nothing
written. argparse itself has already refused what is not a number at all (``--seed x``: "invalid
int value") in the same one-line form (:class:`cbfgen.cli.common.OneLineParser`).

A new numeric option needs one row in :data:`OPTIONS` (the option's long name, as on the command
line; a row of :data:`COMMAND_OPTIONS` when the same name means another thing in one command) and
nothing in its ``add_argument``; ``tests/cli/test_option_checks.py`` fails for an ``int`` or
``float`` option without a row.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Callable

from cbfgen.cli.common import OPTION_DEFAULTS
from cbfgen.errors import ObjectiveError

__all__ = ["Number", "OPTIONS", "COMMAND_OPTIONS", "RELATIONS", "MAX_SEED", "check_options", "option_rule",
           "option_flags"]

#: The largest seed: SUMO takes its seed as a C int, and ``--seed S --seeds N`` runs S … S+N-1.
MAX_SEED = 2**31 - 1


@dataclass(frozen=True)
class Number:
    """What the value of a numeric option must be.

    Attributes
    ----------
    integer : bool
        A whole number (argparse's ``type=int`` has parsed it) rather than a finite real.
    low, high : float, optional
        The bounds, inclusive unless ``low_open`` (then ``> low``).
    low_open : bool
    unit : str
        Shown after the bounds in the message (``" s"``, ``" m"``).
    why : str
        Shown after the rule: ``" (a paired test needs 2)"``.
    """

    integer: bool = False
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    unit: str = ""
    why: str = ""

    def describe(self) -> str:
        """What the value must be, as the message says it: ``"a whole number from 0 to 2147483647"``,
        ``"positive and at most 1e+09 s"``, ``"in [0, 1]"``."""
        low = None if self.low is None else _shown(self.low, self.integer)
        high = None if self.high is None else _shown(self.high, self.integer)
        if self.integer:
            text = f"a whole number from {low} to {high}" if None not in (low, high) else (
                f"a whole number >= {low}" if low is not None else f"a whole number at most {high}")
            return text + self.unit
        if self.low_open and self.low == 0:
            return "positive" + ("" if high is None else f" and at most {high}{self.unit}")
        if low is not None and high is not None:
            return f"in {'(' if self.low_open else '['}{low}, {high}]{self.unit}"
        if low is not None:
            return f"{'>' if self.low_open else '>='} {low}{self.unit}"
        return "a finite number" if high is None else f"at most {high}{self.unit}"

    def problem(self, value) -> bool:
        """Whether ``value`` breaks the rule (NaN and ±inf break every rule)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return True
        if self.integer and not isinstance(value, int):
            return True
        if not math.isfinite(value):
            return True
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return True
        return self.high is not None and value > self.high


_SEED = Number(integer=True, low=0, high=MAX_SEED)
_SECONDS = Number(low=0, low_open=True, high=1e9, unit=" s")  # past 1e9 s (32 years) nothing is a run

#: The rule of every numeric option, by its long name; the same name means the same thing in every
#: command that has it (exceptions in :data:`COMMAND_OPTIONS`).
OPTIONS: dict[str, Number] = {
    "--seed": _SEED,
    "--horizon": _SECONDS,
    "--dt": _SECONDS,  # (Δt = 2 s is a test's way to make IDM overshoot; --dt <= --horizon below)
    "--record-every": _SECONDS,
    "--cars": Number(integer=True, low=1, high=10**8),
    "--lanes": Number(integer=True, low=1, high=100),
    "--robot-share": Number(low=0, high=1),
    "--length": Number(low=0, low_open=True, high=1e9, unit=" m"),
    "--seeds": Number(integer=True, low=1, high=10**6),
    "--trials": Number(integer=True, low=2, high=10**7, why=" (a paired test needs 2)"),
    "--batch": Number(integer=True, low=1, high=10**7),
    "--jobs": Number(integer=True, low=0, high=4096, why=" (0: all cores)"),
    "--animation-fps": Number(low=1, high=60),
    "--animation-width": Number(integer=True, low=160, high=3840),
    "--animation-speed": Number(low=0, low_open=True, high=1e6),
    # the wave ring's (cbfgen traffic; the ring's own checks, cbfgen.traffic.ring, say the rest)
    "--accel-noise": Number(low=0, high=10, unit=" m/s²"),  # an SD of 10 m/s² is already no driver
    "--start-speed": Number(low=0, high=100, unit=" m/s"),
    "--fs-speed": Number(low=0, low_open=True, high=100, unit=" m/s"),
    "--warmup": Number(low=0, high=1e9, unit=" s"),
}

#: Exceptions to :data:`OPTIONS`: (command, option) -> rule.
COMMAND_OPTIONS: dict[tuple[str, str], Number] = {
    ("reproduce", "--cars"): Number(integer=True, low=1, high=10**6),
}


def option_rule(command: str, flag: str) -> Number | None:
    """The rule of option ``flag`` of ``command``, or None if it has none."""
    return COMMAND_OPTIONS.get((command, flag), OPTIONS.get(flag))


def _record_within_horizon(args) -> str | None:
    if args.record_every > args.horizon:
        return (f"--record-every {args.record_every:g} s is longer than --horizon {args.horizon:g} s: nothing "
                "would be recorded after the start")
    return None


def _dt_within_horizon(args) -> str | None:
    if args.dt > args.horizon:
        return f"--dt {args.dt:g} s is longer than --horizon {args.horizon:g} s: the run would not take one step"
    return None


def _warmup_within_horizon(args) -> str | None:
    if args.warmup >= args.horizon:
        return f"--warmup {args.warmup:g} s leaves nothing of the --horizon {args.horizon:g} s to measure"
    return None


def _seeds_within_range(args) -> str | None:
    first, count = args.seed, args.seeds
    if first + count - 1 > MAX_SEED:
        return (f"--seed {first} with --seeds {count} runs seeds up to {first + count - 1}, past the largest "
                f"seed {MAX_SEED}")
    return None


#: How the options of one command must relate, checked once each has passed its own rule:
#: command -> [(the options it reads, a check returning the message or None)].
RELATIONS: dict[str, list[tuple[tuple[str, ...], Callable]]] = {
    "traffic": [(("--record-every", "--horizon"), _record_within_horizon),
                (("--dt", "--horizon"), _dt_within_horizon),
                (("--warmup", "--horizon"), _warmup_within_horizon)],
    "reproduce": [(("--seed", "--seeds"), _seeds_within_range)],
}


def option_flags(parser: argparse.ArgumentParser) -> dict[str, str]:
    """The options of ``parser`` that take a value: dest -> long name (``"record_every"`` ->
    ``"--record-every"``)."""
    flags = {}
    for action in parser._actions:  # noqa: SLF001 - argparse keeps them here, and has no public accessor
        if action.option_strings and action.nargs != 0:
            flags[action.dest] = max(action.option_strings, key=len)
    return flags


def _shown(value, integer: bool = False) -> str:
    return str(int(value)) if integer or isinstance(value, int) else f"{value:g}"


def check_options(command: str, parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Raise :class:`ObjectiveError` for the first option of ``args`` that breaks its rule, then
    for the first broken relation; options left out (None) are not checked. A command's own
    check that must come first (``args.check_first``: ``cbfgen reproduce`` refuses an option its
    target does not take, whatever its value) runs before them.

    Parameters
    ----------
    command : str
        The command's name (``"traffic"``).
    parser : argparse.ArgumentParser
        The command's parser (its options' names).
    args : argparse.Namespace
        What it parsed.

    Raises
    ------
    ObjectiveError
        One line, naming the option: ``"--seed must be a whole number from 0 to 2147483647, got -1"``.
    """
    first = getattr(args, "check_first", None)  # reproduce: an option its target does not take, whatever its value
    if first is not None:
        first(args)
    for dest, flag in option_flags(parser).items():
        rule, value = option_rule(command, flag), getattr(args, dest, None)
        if rule is not None and value is not None and rule.problem(value):
            raise ObjectiveError(f"{flag} must be {rule.describe()}{rule.why}, got {_shown(value)}")
    dests = {flag: dest for dest, flag in option_flags(parser).items()}
    for flags, check in RELATIONS.get(command, []):
        # an option left out has its default (reproduce's parser defaults are None: OPTION_DEFAULTS)
        values = {dests[f]: getattr(args, dests[f], None) for f in flags}
        values = {d: OPTION_DEFAULTS.get(d) if v is None else v for d, v in values.items()}
        if any(v is None for v in values.values()):
            continue
        message = check(argparse.Namespace(**values))
        if message is not None:
            raise ObjectiveError(message)
