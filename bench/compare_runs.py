"""Compare two `cbfgen reproduce` output folders: per-trial CSVs, the scenario table, conclusions.

For every per-trial CSV both folders have (flow/flow_trials.csv, aggressive_*/aggressive_trials*.csv)
it prints the largest absolute difference over all trials of every numeric column, and for every
study JSON the paired tests side by side: the mean difference, t and p, and whether the conclusion
is the same (the sign of the effect and p < 0.05 on both sides). The scenario tables
(scenarios/scenarios.json) are compared row by row.

Usage: ``python bench/compare_runs.py A B [--json FILE]`` (exit 0; it reports, it does not judge).
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

CSVS = ("flow/flow_trials.csv", "aggressive_safe/aggressive_trials.csv", "aggressive_safe/aggressive_trials_dt0.01.csv",
        "aggressive_paper/aggressive_trials.csv", "aggressive_paper/aggressive_trials_dt0.01.csv")


def csv_differences(a: Path, b: Path) -> dict[str, float]:
    rows_a, rows_b = list(csv.DictReader(a.open())), list(csv.DictReader(b.open()))
    if len(rows_a) != len(rows_b):
        return {"rows": float("inf")}
    worst: dict[str, float] = {}
    for ra, rb in zip(rows_a, rows_b):
        for key in ra:
            try:
                d = abs(float(ra[key]) - float(rb[key]))
            except ValueError:
                d = 0.0 if ra[key] == rb[key] else float("inf")
            worst[key] = max(worst.get(key, 0.0), d)
    return worst


def _tests(summary: dict, prefix: str = "") -> dict[str, dict]:
    """Every paired test of a study summary (dicts with t, p and mean_diff), by a dotted name."""
    found = {}
    for key, value in summary.items():
        if isinstance(value, dict) and {"t", "p", "mean_diff"} <= value.keys():
            found[prefix + key] = value
        if isinstance(value, dict):
            found.update(_tests(value, f"{prefix}{key}."))
    return found


def conclusions(a: dict, b: dict) -> list[tuple]:
    rows = []
    tests_a, tests_b = _tests(a), _tests(b)
    for name in sorted(tests_a.keys() & tests_b.keys()):
        x, y = tests_a[name], tests_b[name]
        same = (x["mean_diff"] > 0) == (y["mean_diff"] > 0) and (x["p"] < 0.05) == (y["p"] < 0.05)
        rows.append((name, x["mean_diff"], x["t"], x["p"], y["mean_diff"], y["t"], y["p"], same))
    return rows


#: What a run reports about its own cost, not its result.
TIMING = ("wall_s", "controller_s", "engine_s", "trials_in_batch")


def _untimed(value):
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in TIMING}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    report = {"csv": {}, "tests": {}, "scenarios": None}
    for name in CSVS:
        if (args.a / name).is_file() and (args.b / name).is_file():
            worst = csv_differences(args.a / name, args.b / name)
            report["csv"][name] = worst
            top = max(worst.items(), key=lambda kv: kv[1]) if worst else ("-", 0.0)
            print(f"{name}: largest per-trial difference {top[1]:.3g} (column {top[0]})")
    for name in ("flow/flow.json", "aggressive_safe/aggressive.json", "aggressive_paper/aggressive.json"):
        if (args.a / name).is_file() and (args.b / name).is_file():
            rows = conclusions(json.loads((args.a / name).read_text()), json.loads((args.b / name).read_text()))
            report["tests"][name] = rows
            for test, da, ta, pa, db, tb, pb, same in rows:
                print(f"{name} {test}: {da:+.4g} (t = {ta:.2f}, p = {pa:.2g}) vs {db:+.4g} (t = {tb:.2f}, p = {pb:.2g})"
                      f" -> {'same conclusion' if same else 'DIFFERENT conclusion'}")
    sa, sb = args.a / "scenarios/scenarios.json", args.b / "scenarios/scenarios.json"
    if sa.is_file() and sb.is_file():
        ra, rb = json.loads(sa.read_text()), json.loads(sb.read_text())
        same = [_untimed(x) == _untimed(y) for x, y in zip(ra, rb)]
        report["scenarios"] = same
        print(f"scenarios.json: {sum(same)}/{len(same)} rows equal")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=str))


if __name__ == "__main__":
    main()
