"""``cbfgen compare A B``: two ``cbfgen reproduce`` output folders side by side
(:mod:`cbfgen.studies.comparison`), for instance the studies' default C QP against Clarabel.

Kept out of :mod:`cbfgen.cli`, as :mod:`cbfgen.cli.traffic` is; it imports nothing of the
command line but the error type.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from cbfgen.errors import ObjectiveError

__all__ = ["add_compare_parser", "compare_command"]

DESCRIPTION = """\
Compare two output folders of cbfgen reproduce: for every per-trial CSV both hold, the largest
difference over all trials (and its column); for every paired test of flow.json and
aggressive.json, both results and whether the conclusion is the same (the sign of the effect
and p < 0.05 on both sides); the scenario tables row by row, without wall times. The last line
says whether every conclusion is the same. It reports: the exit status is 0 either way (2 for
bad input)."""

EPILOG = """\
example (the studies' default C QP against Clarabel, docs/design.md §4's reference):
  cbfgen reproduce --out out_c
  cbfgen reproduce --qp clarabel --no-plots --out out_clarabel
  cbfgen compare out_c out_clarabel"""


def add_compare_parser(sub) -> None:
    """Add the ``compare`` subcommand to the subparsers ``sub``."""
    p = sub.add_parser("compare", help="two reproduce output folders side by side: per-trial differences, "
                                       "conclusions", description=DESCRIPTION, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", metavar="A", help="an output folder of cbfgen reproduce")
    p.add_argument("b", metavar="B", help="another one")
    p.add_argument("--json", metavar="FILE", help="also write the comparison as JSON to FILE")
    p.set_defaults(handler=compare_command)


def compare_command(args: argparse.Namespace) -> int:
    """``cbfgen compare``: see ``cbfgen compare --help``."""
    from cbfgen.output.atomic import atomic_write_text
    from cbfgen.studies.comparison import compare_folders

    if args.json is not None and not Path(args.json).parent.is_dir():
        raise ObjectiveError(f"{args.json}: its folder does not exist")
    found = compare_folders(Path(args.a), Path(args.b))
    print("\n".join(found.lines()))
    if args.json is not None:
        atomic_write_text(Path(args.json), json.dumps(found.as_json(), indent=2, default=str) + "\n")
    return 0
