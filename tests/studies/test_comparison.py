"""`cbfgen compare`: two reproduce output folders side by side (issue 10: the largest per-trial
difference between two paths, and whether every conclusion is the same)."""
from __future__ import annotations

import json

import pytest

from cbfgen.errors import ObjectiveError
from cbfgen.studies.comparison import compare_folders

from support.cli_process import run_cbfgen


def run(*args, cwd):
    return run_cbfgen(args, cwd=cwd)  # python -m cbfgen.cli ARGS, forked from a zygote (support/cli_process.py)


def _study(folder, csv_rows, tests, scenarios=None):
    (folder / "aggressive_safe").mkdir(parents=True)
    header = "trial,jerk,label\n"
    (folder / "aggressive_safe" / "aggressive_trials.csv").write_text(
        header + "".join(f"{k},{jerk!r},{label}\n" for k, (jerk, label) in enumerate(csv_rows)))
    (folder / "aggressive_safe" / "aggressive.json").write_text(json.dumps({"trials": 3, **tests}))
    if scenarios is not None:
        (folder / "scenarios").mkdir()
        (folder / "scenarios" / "scenarios.json").write_text(json.dumps(scenarios))


def _test(mean_diff, t, p):
    return {"mean_diff": mean_diff, "t": t, "p": p, "ci95": [0.0, 1.0]}


def test_differences_and_conclusions_are_found_as_written(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _study(a, [(1.0, "x"), (2.0, "y"), (3.0, "z")],
           {"jerk": _test(0.5, 3.0, 0.004), "dt_0.01": {"jerk": _test(0.2, 1.0, 0.3)}, "robot": _test(-1.0, -5, 1e-6)},
           scenarios=[{"scenario": "s1", "met": True, "wall_s": 1.0}, {"scenario": "m1", "met": True}])
    _study(b, [(1.0, "x"), (2.25, "y"), (2.5, "z")],
           {"jerk": _test(0.4, 2.5, 0.02), "dt_0.01": {"jerk": _test(0.2, 2.5, 0.02)}, "robot": _test(1.0, 5, 1e-6)},
           scenarios=[{"scenario": "s1", "met": True, "wall_s": 9.0}, {"scenario": "m1", "met": False}])
    found = compare_folders(a, b)
    assert found.csv["aggressive_safe/aggressive_trials.csv"] == {"trial": 0.0, "jerk": 0.5, "label": 0.0}
    same = {t.name: t.same for t in found.tests}
    # significant both sides, same sign: same; p crosses 0.05: different; the sign flips: different
    assert same == {"jerk": True, "dt_0.01.jerk": False, "robot": False}
    assert found.scenarios == [True, False]  # wall times do not count
    lines = found.lines()
    assert lines[0] == "aggressive_safe/aggressive_trials.csv: largest per-trial difference 0.5 (column jerk)"
    assert "aggressive_safe/aggressive.json dt_0.01.jerk: +0.2 (t = 1.00, p = 0.3) vs +0.2 (t = 2.50, p = 0.02) " \
           "-> DIFFERENT conclusion" in lines
    assert lines[-2:] == ["scenarios/scenarios.json: 1/2 rows equal", "3 conclusion(s) differ"]
    assert not found.conclusions_same


def test_a_field_that_one_folder_lacks_is_named_not_counted(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _study(a, [(1.0, "x")], {}, scenarios=[{"scenario": "s1", "run": {"met": True}},
                                           {"scenario": "m1", "run": {"met": True}}])
    _study(b, [(1.0, "x")], {}, scenarios=[{"scenario": "s1", "run": {"met": True, "precision": "double"}},
                                           {"scenario": "m1", "run": {"met": False, "precision": "double"}}])
    found = compare_folders(a, b)
    # a newer cbfgen's extra field is no difference; a shared field that differs still is
    assert found.scenarios == [True, False]
    assert found.one_sided == ["B: run.precision"]
    assert found.lines()[-2] == ("scenarios/scenarios.json: 1/2 rows equal (fields in one folder only, not "
                                 "compared: B: run.precision)")


def test_a_text_column_that_differs_is_an_infinite_difference(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _study(a, [(1.0, "x")], {})
    _study(b, [(1.0, "w")], {})
    found = compare_folders(a, b)
    assert found.csv["aggressive_safe/aggressive_trials.csv"]["label"] == float("inf")
    # no paired test and no scenario table: nothing is claimed about the conclusions
    assert found.conclusions_same is None
    assert found.lines()[-1] == "no conclusions to compare (no study JSON or scenario table in both folders)"


def test_bad_folders_are_one_line_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ObjectiveError, match="no such folder"):
        compare_folders(tmp_path / "missing", tmp_path / "empty")
    with pytest.raises(ObjectiveError, match="hold no study output in common"):
        compare_folders(tmp_path / "empty", tmp_path / "empty")
    proc = run("compare", tmp_path / "missing", tmp_path / "empty", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [f"{tmp_path / 'missing'}: no such folder (give two output folders "
                                                "of cbfgen reproduce)"]


def test_the_c_qp_against_clarabel_on_a_real_study(tmp_path):
    """Two real `cbfgen reproduce aggressive` runs, the default C QP and Clarabel: the C QP
    equals Clarabel to about 1e-6 per solve, so the per-trial numbers stay close and every
    conclusion is the same; --json writes the same report."""
    for qp in ("c", "clarabel"):
        done = run("reproduce", "aggressive", "--trials", "3", "--horizon", "3", "--jobs", "1", "--no-plots",
                   "--qp", qp, "--out", tmp_path / qp, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
    proc = run("compare", tmp_path / "c", tmp_path / "clarabel", "--json", tmp_path / "c.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == "every conclusion is the same"
    report = json.loads((tmp_path / "c.json").read_text())
    assert report["conclusions_same"] is True and report["tests"] and report["csv"]
    for worst in report["csv"].values():
        assert max(worst.values()) < 1e-3
