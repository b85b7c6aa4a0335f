"""Two ``cbfgen reproduce`` output folders side by side: how far apart the per-trial numbers are,
and whether every conclusion is the same (issue 10: "print the largest per-trial difference from
the Clarabel path and state whether every conclusion in report.md is the same").

For every per-trial CSV both folders have it finds the largest absolute difference over all trials
of every numeric column; for every study JSON both have, the paired tests side by side (the mean
difference, t and p) and whether the conclusion is the same: the sign of the effect and p < 0.05
on both sides. The scenario tables are compared row by row, without what a run reports about its
own cost (wall times).
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

from cbfgen.errors import ObjectiveError
from cbfgen.output.fields import COST_FIELDS

__all__ = ["TRIAL_CSVS", "STUDY_JSONS", "Comparison", "TestPair", "compare_folders", "csv_differences",
           "paired_tests"]

#: The per-trial tables of the studies, relative to an output folder.
TRIAL_CSVS = ("flow/flow_trials.csv", "aggressive_safe/aggressive_trials.csv",
              "aggressive_safe/aggressive_trials_dt0.01.csv", "aggressive_paper/aggressive_trials.csv",
              "aggressive_paper/aggressive_trials_dt0.01.csv")
#: The studies' summaries with their paired tests.
STUDY_JSONS = ("flow/flow.json", "aggressive_safe/aggressive.json", "aggressive_paper/aggressive.json")
#: The scenario table.
SCENARIO_TABLE = "scenarios/scenarios.json"
#: The significance level of "the same conclusion".
ALPHA = 0.05


@dataclass(frozen=True)
class TestPair:
    """One paired test of a study in both folders."""

    study: str
    name: str
    a: dict
    b: dict

    @property
    def same(self) -> bool:
        """The same sign of the effect and the same side of p < 0.05."""
        return ((self.a["mean_diff"] > 0) == (self.b["mean_diff"] > 0)
                and (self.a["p"] < ALPHA) == (self.b["p"] < ALPHA))


@dataclass
class Comparison:
    """What :func:`compare_folders` found.

    Attributes
    ----------
    csv : dict
        Per-trial CSV → column → the largest absolute difference (``inf``: row counts or
        non-numbers differ).
    tests : list of TestPair
    scenarios : list of bool or None
        Per scenario-table row, whether the two are equal on the fields both have (None: no
        table in both).
    one_sided : list of str
        The scenario table's fields that only one folder has ("B: influence.precision"): a field
        a newer cbfgen added is no difference of result, but is named.
    """

    csv: dict[str, dict[str, float]] = field(default_factory=dict)
    tests: list[TestPair] = field(default_factory=list)
    scenarios: list[bool] | None = None
    one_sided: list[str] = field(default_factory=list)

    @property
    def conclusions_same(self) -> bool | None:
        """Whether every paired test and scenario row agrees (None: neither was in both folders)."""
        if not self.tests and self.scenarios is None:
            return None
        return all(t.same for t in self.tests) and (self.scenarios is None or all(self.scenarios))

    def lines(self) -> list[str]:
        """The report, a line per CSV, per test, for the scenario table, and a verdict."""
        out = []
        for name, worst in self.csv.items():
            column, value = max(worst.items(), key=lambda kv: kv[1]) if worst else ("-", 0.0)
            out.append(f"{name}: largest per-trial difference {value:.3g} (column {column})")
        for t in self.tests:
            a, b = t.a, t.b
            out.append(f"{t.study} {t.name}: {a['mean_diff']:+.4g} (t = {a['t']:.2f}, p = {a['p']:.2g}) vs "
                       f"{b['mean_diff']:+.4g} (t = {b['t']:.2f}, p = {b['p']:.2g}) -> "
                       f"{'same conclusion' if t.same else 'DIFFERENT conclusion'}")
        if self.scenarios is not None:
            only = f" (fields in one folder only, not compared: {', '.join(self.one_sided)})" if self.one_sided else ""
            out.append(f"{SCENARIO_TABLE}: {sum(self.scenarios)}/{len(self.scenarios)} rows equal{only}")
        differ = sum(not t.same for t in self.tests) + (0 if self.scenarios is None else self.scenarios.count(False))
        if not self.tests and self.scenarios is None:
            out.append("no conclusions to compare (no study JSON or scenario table in both folders)")
        else:
            out.append("every conclusion is the same" if not differ else f"{differ} conclusion(s) differ")
        return out

    def as_json(self) -> dict:
        return {"csv": self.csv, "scenarios": self.scenarios, "one_sided_fields": self.one_sided,
                "conclusions_same": self.conclusions_same,
                "tests": [{"study": t.study, "test": t.name, "a": t.a, "b": t.b, "same": t.same} for t in self.tests]}


def csv_differences(a: Path, b: Path) -> dict[str, float]:
    """Column → the largest absolute difference between two per-trial CSVs, row by row."""
    with a.open(newline="") as fa, b.open(newline="") as fb:
        rows_a, rows_b = list(csv.DictReader(fa)), list(csv.DictReader(fb))
    if len(rows_a) != len(rows_b):
        return {"rows": float("inf")}
    worst: dict[str, float] = {}
    for ra, rb in zip(rows_a, rows_b):
        for key in ra:
            try:
                d = abs(float(ra[key]) - float(rb.get(key, "")))
            except ValueError:
                d = 0.0 if ra[key] == rb.get(key) else float("inf")
            worst[key] = max(worst.get(key, 0.0), d)
    return worst


def paired_tests(summary: dict, prefix: str = "") -> dict[str, dict]:
    """Every paired test of a study summary (a dict with t, p and mean_diff), by a dotted name."""
    found = {}
    for key, value in summary.items():
        if isinstance(value, dict) and {"t", "p", "mean_diff"} <= value.keys():
            found[prefix + key] = value
        if isinstance(value, dict):
            found.update(paired_tests(value, f"{prefix}{key}."))
    return found


def _untimed(value):
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in COST_FIELDS}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _shared(x, y, path: str, one_sided: set[str]):
    """x and y restricted to the dict keys both have (recursively); the others into ``one_sided``."""
    if isinstance(x, dict) and isinstance(y, dict):
        for side, mine, other in (("A", x, y), ("B", y, x)):
            one_sided.update(f"{side}: {path}{k}" for k in mine.keys() - other.keys())
        keys = sorted(x.keys() & y.keys())
        pairs = [_shared(x[k], y[k], f"{path}{k}.", one_sided) for k in keys]
        return dict(zip(keys, (p[0] for p in pairs))), dict(zip(keys, (p[1] for p in pairs)))
    if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
        pairs = [_shared(u, v, path, one_sided) for u, v in zip(x, y)]
        return [p[0] for p in pairs], [p[1] for p in pairs]
    return x, y


def compare_folders(a: Path, b: Path) -> Comparison:
    """Compare two ``cbfgen reproduce`` output folders (see the module docstring).

    Raises
    ------
    ObjectiveError
        If either is not a folder, or they hold no study output in common.
    """
    a, b = Path(a), Path(b)
    for folder in (a, b):
        if not folder.is_dir():
            raise ObjectiveError(f"{folder}: no such folder (give two output folders of cbfgen reproduce)")
    found = Comparison()
    for name in TRIAL_CSVS:
        if (a / name).is_file() and (b / name).is_file():
            found.csv[name] = csv_differences(a / name, b / name)
    for name in STUDY_JSONS:
        if (a / name).is_file() and (b / name).is_file():
            tests_a = paired_tests(json.loads((a / name).read_text()))
            tests_b = paired_tests(json.loads((b / name).read_text()))
            found.tests += [TestPair(name, test, tests_a[test], tests_b[test])
                            for test in sorted(tests_a.keys() & tests_b.keys())]
    if (a / SCENARIO_TABLE).is_file() and (b / SCENARIO_TABLE).is_file():
        rows_a, rows_b = (json.loads((f / SCENARIO_TABLE).read_text()) for f in (a, b))
        one_sided: set[str] = set()
        found.scenarios = []
        for x, y in zip(rows_a, rows_b):
            x, y = _shared(_untimed(x), _untimed(y), "", one_sided)
            found.scenarios.append(x == y)
        found.one_sided = sorted(one_sided)
        if len(rows_a) != len(rows_b):
            found.scenarios.append(False)
    if not found.csv and not found.tests and found.scenarios is None:
        raise ObjectiveError(f"{a} and {b} hold no study output in common (flow/, aggressive_*/, scenarios/ "
                             "of cbfgen reproduce)")
    return found
