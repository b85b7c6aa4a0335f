"""Compare two `cbfgen reproduce` output folders: the same as ``cbfgen compare A B [--json FILE]``
(:mod:`cbfgen.studies.comparison`), kept so that the commands recorded in BENCHMARKS.md still run.

Usage: ``python bench/compare_runs.py A B [--json FILE]``.
"""
from __future__ import annotations

import sys

from cbfgen.cli import main

if __name__ == "__main__":
    sys.exit(main(["compare", *sys.argv[1:]]))
