"""``cbfgen reproduce waves`` (issue 20 item 6) at a short horizon: the rows, their pairing by seed,
the paired tests against all human, independence from --jobs, and its bad input; waves.md and
report.md's waves section rendered from a constructed summary."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cbfgen.cli import main
from cbfgen.studies.waves_study import CONTROLLERS_A, CSV_COLUMNS, SHARES_B, run_waves_study, waves_csv

from support.paths import REPO

OBJECTIVES = str(REPO / "objectives")
SHORT = dict(horizon_s=12.0, warmup_s=6.0, rings=("a", "b"))


@pytest.fixture(scope="module")
def study():
    return run_waves_study(OBJECTIVES, 2, seed=3, **SHORT)


def test_every_controller_and_share_runs_every_seed(study):
    rows, summary = study
    assert len(rows) == 2 * len(CONTROLLERS_A) + 2 * len(SHARES_B)
    assert summary["better_published"] in ("followerstopper", "pi-saturation")
    a = [r for r in rows if r["ring"] == "a"]
    assert sorted({r["seed"] for r in a}) == [3, 4]
    assert {r["controller"] for r in a} == {c[0].replace("better", summary["better_published"]) for c in CONTROLLERS_A}
    assert sorted({r["share"] for r in rows if r["ring"] == "b"}) == [round(s, 6) for s in SHARES_B]
    header = waves_csv(rows).splitlines()[0].split(",")
    assert header == ["ring", "share", "controller", "objective", "seed", "speed_std", "speed_std_across_cars",
                      "mean_speed", "min_speed", "hard_brakes_per_vkm", "energy_per_vkm", "human_jerk", "min_gap",
                      "collisions", "dissipation_s"] == list(CSV_COLUMNS)


def test_the_summary_has_the_rings_as_run_and_followerstoppers_u(study):
    """waves.md reads its settings off the summary: the quick check's horizon and warm-up, and the U
    FollowerStopper drove at (ring (a)'s uniform equilibrium speed, 3.45 m/s with the flow set)."""
    rows, summary = study
    assert summary["ring_a"]["horizon_s"] == 12.0 and summary["ring_a"]["warmup_s"] == 6.0
    assert summary["ring_a"]["cars"] == 22 and summary["ring_b"]["cars"] == 300 and summary["ring_b"]["warmup_s"] == 6.0
    u = summary["followerstopper_u"]
    assert round(u["a"], 2) == 3.45
    assert ("b" in u) == (summary["better_published"] == "followerstopper")
    assert all(r["fs_speed"] is None for r in rows if r["nominal"] != "followerstopper" or r["share"] == 0)


def test_the_paired_tests_pair_by_seed(study):
    rows, summary = study
    by = {(r["controller"], r["seed"]): r["speed_std"] for r in rows if r["ring"] == "a"}
    for entry in summary["rings"]["a"][1:]:
        diffs = [by[(entry["controller"], s)] - by[("all human", s)] for s in (3, 4)]
        assert entry["against_all_human"]["speed_std"]["mean_diff"] == pytest.approx(np.mean(diffs), abs=1e-12)


def test_the_study_does_not_depend_on_the_jobs(study):
    rows, _ = study
    again, _ = run_waves_study(OBJECTIVES, 2, seed=3, jobs=2, **SHORT)
    assert waves_csv(again) == waves_csv(rows)


def test_more_seeds_than_a_batch_holds_run_in_several_batches_with_the_same_rows(study, monkeypatch):
    """--seeds past MAX_BATCH splits each controller's seeds into batches (any --seeds fits in
    memory); a trial's numbers do not depend on its batch."""
    import cbfgen.studies.waves_study as waves_study

    monkeypatch.setattr(waves_study, "MAX_BATCH", 1)  # every seed its own batch
    rows, _ = study
    again, _ = run_waves_study(OBJECTIVES, 2, seed=3, **SHORT)
    assert waves_csv(again) == waves_csv(rows)


@pytest.mark.parametrize("args, words", [
    (["--seeds", "1"], "--seeds"),
    (["--cars", "30"], "--cars does not apply to `cbfgen reproduce waves`"),
    (["--rings", "a,d"], "--rings: unknown ring 'd' (give a comma list of a, b, c, e.g. --rings a,b)"),
    (["--rings", ""], "--rings: unknown ring ''"),
    (["--rings", "nan"], "--rings: unknown ring 'nan'"),
    (["--rings", "x" * 5000], "--rings: unknown ring '" + "x" * 20 + "…' (give"),
])
def test_bad_input_is_one_line(args, words, tmp_path, capsys):
    code = main(["reproduce", "waves", "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_the_report_says_whether_the_published_cut_replicates():
    """waves.md's answers: a published controller's cut against Stern et al. 2018's 50-80 %."""
    from cbfgen.studies.waves_report import waves_answers

    def entry(controller, cut):
        return {"controller": controller, "dissipated": 0, "against_all_human": {"speed_std": {
            "mean_diff": -cut * 3.0, "mean_b": 3.0, "ci95": [-cut * 3.0 - 0.1, -cut * 3.0 + 0.1], "p": 1e-3}}}

    summary = {"seeds": list(range(20)), "rings": {"a": [
        {"controller": "all human", "means": {"speed_std": 3.0, "min_speed": 0.0}, "dissipated": 0},
        entry("pi-saturation", 0.15), entry("followerstopper", 0.6), entry("wave_brake over idm", 0.02)]}}
    lines = waves_answers(summary)
    assert "15 % of the all-human sd removed" in lines[1] and "**not replicated**" in lines[1]
    assert "60 % of the all-human sd removed" in lines[2] and "replicated." in lines[2]
    assert "Stern" not in lines[3]  # an objective has no published figure


def test_rings_chooses_the_rings_and_applies_to_the_waves_study_only(tmp_path, capsys):
    rows, summary = run_waves_study(OBJECTIVES, 2, seed=3, horizon_s=12.0, warmup_s=6.0, rings=("b",))
    assert {r["ring"] for r in rows} == {"b"} and set(summary["rings"]) == {"b"}
    assert len(rows) == 2 * len(SHARES_B)
    code = main(["reproduce", "traffic", "--rings", "a", "--out", str(tmp_path / "o")])
    assert code == 2 and "--rings" in capsys.readouterr().err and not (tmp_path / "o").exists()


def _entry(controller, share, means, collisions=0, dissipated=0, against=None):
    """One controller's entry of waves.json's ``rings`` (``against``: the speed sd's paired test)."""
    full = dict(speed_std=0.0, speed_std_across_cars=0.0, mean_speed=0.0, min_speed=0.0, hard_brakes_per_vkm=0.0,
                energy_per_vkm=0.0, human_jerk=0.0, min_gap=0.0, collisions=0)
    entry = {"controller": controller, "share": share, "objective": "", "means": {**full, **means},
             "dissipated": dissipated, "collisions": collisions,
             "speed_sd_over_time": {"t": [6.0, 7.0, 8.0], "mean_sd": [1.0, 0.8, 0.6]}}
    if against:
        entry["against_all_human"] = {"speed_std": against}
    return entry


def _summary() -> dict:
    """A waves.json with settings unlike the study's (so a hard-coded header would show) and numbers
    whose formatted forms the tests below spell out by hand."""
    ring_a = dict(cars=30, lanes=1, length_m=300.0, humans="flow", start="uniform", accel_noise=0.3, dt=0.1,
                  horizon_s=120.0, warmup_s=60.0)
    return {
        "seeds": list(range(5, 25)), "better_published": "followerstopper", "development_seeds": [100, 101, 102],
        "development_speed_std": {"followerstopper": 1.23456, "pi-saturation": 2.5}, "best_objective": "wave_brake",
        "ring_a": ring_a, "ring_b": {**ring_a, "cars": 150, "lanes": 2, "length_m": 500.0}, "shares_b": [0.0, 0.1],
        "followerstopper_u": {"a": 3.454066, "b": 3.449524},
        "rings": {
            "a": [_entry("all human", 0.0, dict(speed_std=3.0, speed_std_across_cars=2.9876, mean_speed=2.3412,
                                                  hard_brakes_per_vkm=46.66, energy_per_vkm=1007.6, human_jerk=0.19234,
                                                  min_gap=1.7)),
                  _entry("followerstopper", 1 / 22, dict(speed_std=2.4, speed_std_across_cars=2.31234, mean_speed=2.5,
                                                         min_speed=0.1234, hard_brakes_per_vkm=17.04,
                                                         energy_per_vkm=650.7, human_jerk=0.2, min_gap=1.7216),
                         collisions=2, dissipated=3,
                         against={"mean_diff": -0.6, "mean_b": 3.0, "ci95": [-0.7, -0.5], "p": 1.234e-5})],
            "b": [_entry("all human", 0.0, dict(speed_std=3.3)),
                  _entry("followerstopper", 0.1, dict(speed_std=1.8, min_gap=-2.014), collisions=38,
                         against={"mean_diff": -1.5, "mean_b": 3.3, "ci95": [-1.75, -1.25], "p": 0.0031})]}}


#: The rows and lines of _summary()'s waves section, formatted by hand.
FOLLOWERSTOPPER_A = ("| followerstopper | 4.5 % | 2.400 | 2.312 | 2.50 | 0.12 | 17.0 | 651 | 0.200 | 1.72 | 2 | 3/20 | "
                     "-0.600 m/s [-0.700, -0.500] (-20.0 %), p = 1.2e-05 |")
ALL_HUMAN_A = "| all human | 0.0 % | 3.000 | 2.988 | 2.34 | 0.00 | 46.7 | 1008 | 0.192 | 1.70 | 0 | 0/20 | — |"
FOLLOWERSTOPPER_B = ("| followerstopper | 10.0 % | 1.800 | 0.000 | 0.00 | 0.00 | 0.0 | 0 | 0.000 | -2.01 | 38 | 0/20 | "
                     "-1.500 m/s [-1.750, -1.250] (-45.5 %), p = 0.0031 |")
SETTINGS = ("Seeds 5–24, paired by seed. The better published controller, chosen on development seeds 100–102 by the "
            "lower mean speed sd on ring (a): **followerstopper** (FollowerStopper 1.235 m/s, PI with saturation "
            "2.500 m/s). Ring (a): 30 cars, 300 m, the flow set, uniform start at rest, acceleration noise 0.3 m/s², "
            "Δt = 0.1 s, 120 s of which the first 60 s are a warm-up (the robot drives IDM until then; every "
            "statistic is over 60–120 s). FollowerStopper's U: the ring's uniform equilibrium speed (3.45 m/s; on "
            "ring (b) 3.45 m/s). Ring (b): 150 cars on 2 lanes, 500 m, lane changes.\n")


def test_waves_md_is_the_template_of_the_summary():
    """waves.md: its banner, the settings read off ring_a / ring_b, one table per ring with the
    summary's numbers, and the answers as bullets under "What the data say"."""
    from cbfgen.studies.waves_report import waves_markdown

    text = waves_markdown(_summary())
    lines = text.splitlines()
    assert lines[0].startswith("<!-- Generated by cbfgen") and "report/waves.md.j2" in lines[0]
    assert "# Stop-and-go waves (`cbfgen reproduce waves`, issue 20)" in lines
    assert "\n" + SETTINGS + "\n## (a) the single-lane ring\n" in text
    assert "Ring (c)" not in text  # no ring (c) in the summary
    assert ALL_HUMAN_A in lines and FOLLOWERSTOPPER_A in lines and FOLLOWERSTOPPER_B in lines
    assert lines.index(ALL_HUMAN_A) + 1 == lines.index(FOLLOWERSTOPPER_A)
    assert "## (b) the 2-lane ring of 150 cars" in lines
    answers = text.split("## What the data say\n\n")[1].splitlines()
    assert answers[0] == "- The all-human ring forms waves: speed sd 3.00 m/s, minimum speed 0.00 m/s."
    assert answers[1].startswith("- followerstopper: speed sd -0.600 m/s [-0.700, -0.500] (-20.0 %), p = 1.2e-05; "
                                 "it does not dissipate them (3 of 20 seeds")
    assert answers[2] == ("- Ring (b), 10 % robots on followerstopper: speed sd -1.500 m/s [-1.750, -1.250] "
                          "(-45.5 %), p = 0.0031, 38 collisions.")


def test_the_report_has_the_waves_section_when_waves_json_is_there(tmp_path):
    """report.md of a folder with only waves/waves.json: the waves section (the settings, the tables
    under ### headings, the answers, the pointers to the files) and no other study's section."""
    from cbfgen.studies.report import write_report

    (tmp_path / "waves").mkdir()
    (tmp_path / "waves" / "waves.json").write_text(json.dumps(_summary()))
    text = write_report(tmp_path).read_text()
    lines = text.splitlines()
    assert "## Beyond the paper: stop-and-go waves" in lines
    assert SETTINGS in text and ALL_HUMAN_A in lines and FOLLOWERSTOPPER_A in lines and FOLLOWERSTOPPER_B in lines
    assert "### (a) the single-lane ring" in lines and "### What the data say" in lines
    assert "- The all-human ring forms waves: speed sd 3.00 m/s, minimum speed 0.00 m/s." in lines
    assert "`waves/waves.md`" in text and "`waves/waves.csv`" in text and "`waves/space_time_a.png`" in text
    assert "`waves/speed_sd_a.png`, `waves/speed_sd_b.png`" in text and "speed_sd_c" not in text
    assert [line for line in lines if line.startswith("## ")] == ["## Beyond the paper: stop-and-go waves"]


def test_a_report_without_waves_json_has_no_waves_section(tmp_path):
    from cbfgen.studies.report import write_report

    (tmp_path / "waves").mkdir()  # a folder without its JSON (a run that never finished)
    text = write_report(tmp_path).read_text()
    assert "stop-and-go" not in text.lower() and "waves/" not in text and "What the data say" not in text


def test_reproduce_waves_writes_waves_md_and_the_report(tmp_path, capsys, monkeypatch):
    """``cbfgen reproduce waves`` with the study replaced by _summary(): waves.md is the summary's
    template, report.md has the section, and the answers are printed without their bullets."""
    import cbfgen.studies.waves_study as study
    import cbfgen.traffic

    summary = _summary()
    trajectory = {"t": [0.0, 0.5], "p": [[0.0, 150.0], [1.0, 151.0]], "v": [[0.0, 0.0], [2.0, 2.0]],
                  "kind": [0, 1], "ring_m": 300.0}
    rows = [{"ring": ring, "share": e["share"], "controller": e["controller"], "objective": "", "seed": s,
             **{m: 1.0 for m in study.METRICS}, **({"trajectory": trajectory} if ring == "a" and s == 5 else {})}
            for ring, entries in summary["rings"].items() for e in entries for s in summary["seeds"]]
    monkeypatch.setattr(study, "run_waves_study", lambda *args, **kwargs: (rows, summary))
    monkeypatch.setattr(cbfgen.traffic, "check_engine", lambda *args, **kwargs: None)  # ring (c) is not run
    out = tmp_path / "out"
    assert main(["reproduce", "waves", "--out", str(out), "--seeds", "2", "--jobs", "1"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert "The all-human ring forms waves: speed sd 3.00 m/s, minimum speed 0.00 m/s." in printed
    assert not any(line.startswith("- ") for line in printed)
    waves_md = (out / "waves" / "waves.md").read_text()
    assert FOLLOWERSTOPPER_A in waves_md.splitlines() and SETTINGS in waves_md
    assert {p.name for p in (out / "waves").iterdir()} >= {"waves.csv", "waves.json", "space_time_a.png",
                                                          "speed_sd_a.png", "speed_sd_b.png"}
    report = (out / "report.md").read_text()
    assert "## Beyond the paper: stop-and-go waves" in report and FOLLOWERSTOPPER_B in report.splitlines()
