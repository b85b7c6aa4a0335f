"""``cbfgen reproduce waves`` (issue 20 item 6) at a short horizon: the rows, their pairing by seed,
the paired tests against all human, independence from --jobs, and its bad input."""
from __future__ import annotations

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


@pytest.mark.parametrize("args, words", [
    (["--seeds", "1"], "--seeds"),
    (["--cars", "30"], "--cars does not apply to `cbfgen reproduce waves`"),
    (["--rings", "a,d"], "--rings: unknown ring 'd' in 'a,d' (give a comma list of a, b, c)"),
    (["--rings", ""], "--rings: unknown ring ''"),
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
