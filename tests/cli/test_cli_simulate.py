"""`cbfgen simulate` and `cbfgen reproduce scenarios` as a user runs them."""
from __future__ import annotations

import json
import textwrap

import pytest

from support.cli_process import run_cbfgen
from support.paths import REPO


def run(*args, cwd):
    return run_cbfgen(args, cwd=cwd)  # python -m cbfgen.cli ARGS, forked from a zygote (support/cli_process.py)


def one_line_error(proc):
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_simulate_writes_trajectory_summary_and_figures(tmp_path):
    out = tmp_path / "s2"
    proc = run("simulate", REPO / "objectives" / "m1.py", "--out", out, "--horizon", "2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("m1: ")
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["t", "p_R1", "v_R1", "a_R1", "lane_R1"]
    assert header[-3:] == ["psi_front", "psi_back", "mode"]
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 201
    summary = json.loads((out / "summary.json").read_text())
    for key in ("objective_met", "met_at_s", "lane_changes", "collisions", "infeasible_steps", "steps", "wall_s"):
        assert key in summary
    assert summary["steps"] == 200
    for figure in ("topview.png", "positions.png", "velocities.png", "snapshots.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG"


def test_simulate_no_influence_and_default_folder(tmp_path):
    proc = run("simulate", REPO / "objectives" / "s2.py", "--no-influence", "--horizon", "1",
               "--no-plots", "--seed", "5", "--noise", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "out" / "s2" / "summary.json").read_text())
    assert summary["influence"] is False and summary["noise"] is True and summary["seed"] == 5
    assert not (tmp_path / "out" / "s2" / "topview.png").exists()


@pytest.mark.parametrize("horizon", ["0", "-3"])
def test_non_positive_horizon(tmp_path, horizon):
    line = one_line_error(run("simulate", REPO / "objectives" / "s1.py", "--horizon", horizon,
                              "--out", tmp_path / "o", cwd=tmp_path))
    assert "horizon" in line and not (tmp_path / "o").exists()


def test_unwritable_output_folder(tmp_path):
    (tmp_path / "file").write_text("x")
    line = one_line_error(run("simulate", REPO / "objectives" / "s1.py", "--out", tmp_path / "file" / "o",
                              "--horizon", "1", cwd=tmp_path))
    assert "cannot write" in line


BAD = {
    "no_spec": ("""
        from cbfgen import Scenario
        sc = Scenario("bad")
        R = sc.robot("R", lane=1, p=0.0, v=20.0)
        H = sc.human("H", lane=1, p=-30.0, v=20.0)
        sc.require("gap", R.p - H.p - 40.0, poles=[1, 2, 3])
        """, "sc.simulate", 2),
    "no_initial_position": ("""
        from cbfgen import Scenario
        sc = Scenario("bad")
        R = sc.robot("R", lane=1, order=1)
        H = sc.human("H", lane=1, order=2, v=20.0)
        sc.require("gap", R.p - H.p - 40.0, poles=[1, 2, 3])
        sc.simulate(horizon=5.0)
        """, "no initial position", 3),
    "target_not_a_lane": ("""
        from cbfgen import Scenario
        sc = Scenario("bad", lanes=2)
        R = sc.robot("R", lane=1, p=0.0, v=20.0)
        H = sc.human("H", lane=1, p=-30.0, v=20.0)
        sc.require("gap", R.p - H.p - 40.0, poles=[1, 2, 3])
        sc.simulate(horizon=5.0, targets={H: 3})
        """, "does not exist", 6),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenarios_give_one_line(case, tmp_path):
    source, keyword, line = BAD[case]
    (tmp_path / "bad.py").write_text(textwrap.dedent(source).lstrip())
    message = one_line_error(run("simulate", "bad.py", "--out", "o", cwd=tmp_path))
    assert message.startswith(f"bad.py:{line}:") and keyword in message
    assert not (tmp_path / "o").exists()


def test_reproduce_scenarios_writes_the_table(tmp_path):
    proc = run("reproduce", "scenarios", "--out", tmp_path / "out", "--horizon", "6", "--no-plots",
               "--objectives", REPO / "objectives", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "9/9 scenarios as required" in proc.stdout
    table = (tmp_path / "out" / "scenarios" / "scenarios.md").read_text()
    assert table.count("| yes |") == 9
    assert (tmp_path / "out" / "scenarios" / "sm3_no_influence" / "summary.json").exists()


def test_reproduce_aggressive_writes_json_csv_and_figures(tmp_path):
    proc = run("reproduce", "aggressive", "--trials", "2", "--jobs", "1", "--out", tmp_path / "out",
               "--no-plots", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "out" / "aggressive_safe"
    summary = json.loads((folder / "aggressive.json").read_text())
    for key in ("trials", "protocol", "redrawn", "collisions", "jerk", "jerk_intended", "dt_0.01"):
        assert key in summary
    assert summary["trials"] == 2 and summary["protocol"] == "safe"
    for key in ("influence_mean", "control_mean", "t", "p", "ci95"):
        assert key in summary["jerk"]
    header = (folder / "aggressive_trials.csv").read_text().splitlines()[0]
    assert header == ("trial,seed,jerk_influence,jerk_control,jerk_intended_influence,"
                      "jerk_intended_control,collisions_influence,collisions_control")
    assert "aggressive (safe, dt=0.1): 2 pairs" in proc.stdout
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Aggressive-behaviour mitigation (paper §V-B), `safe` protocol" in report
    assert "t(100) = 2.368" in report and "2 pairs" in report
    bad = run("reproduce", "aggressive", "--trials", "1", "--out", tmp_path / "o2", cwd=tmp_path)
    assert bad.returncode == 2 and "--trials" in bad.stderr and not (tmp_path / "o2").exists()
    bad = run("reproduce", "aggressive", "--executor", "dask", "--out", tmp_path / "o3", cwd=tmp_path)
    assert bad.returncode == 2 and "--scheduler" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args, expected", [
    (["--horizon", "0.001"], "shorter than one step"),
    (["--sumo-api", "traci"], "--sumo-api traci needs --engine sumo"),
    (["--qp", "osqp"], "invalid choice: 'osqp'"),
])
def test_options_that_cannot_work_are_one_line(tmp_path, args, expected):
    line = one_line_error(run("simulate", REPO / "objectives" / "s1.py", *args, "--out", tmp_path / "o",
                              cwd=tmp_path))
    assert expected in line and not (tmp_path / "o").exists()


def test_an_output_folder_under_a_file_is_one_line(tmp_path):
    (tmp_path / "afile").write_text("")
    line = one_line_error(run("simulate", REPO / "objectives" / "s1.py", "--out", tmp_path / "afile" / "x",
                              cwd=tmp_path))
    assert line.endswith(f"{tmp_path / 'afile'} is a file, not a folder")


@pytest.mark.parametrize("what, args", [("flow", ["--noise"]), ("aggressive", ["--engine", "sumo"]),
                                        ("sumo", ["--horizon", "3"])])
def test_reproduce_never_ignores_an_option_silently(tmp_path, what, args):
    line = one_line_error(run("reproduce", what, *args, "--trials", "2", "--out", tmp_path / "o",
                              "--objectives", REPO / "objectives", cwd=tmp_path))
    assert args[0] in line and not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, expected", [(["all", "--trials", "1"], "--trials must be a whole number from 2 to"),
                                            (["flow", "--executor", "dask"], "needs --scheduler"),
                                            (["flow", "--scheduler", "tcp://127.0.0.1:8786"],
                                             "--scheduler applies only with --executor dask"),
                                            (["sumo", "--seeds", "0"], "--seeds must be a whole number from 1 to"),
                                            (["flow", "--batch", "0"], "--batch must be a whole number from 1 to"),
                                            (["aggressive", "--jobs", "-1"], "--jobs must be a whole number from 0"),
                                            (["sumo", "--qp", "c"], "--qp does not apply"),
                                            (["all", "--qp", "gurobi"], "invalid choice: 'gurobi'"),
                                            (["flow", "--trials", "many"], "invalid int value")])
def test_reproduce_checks_its_options_before_running_anything(tmp_path, args, expected):
    proc = run("reproduce", *args, "--out", tmp_path / "o", *_objectives(args[0]), cwd=tmp_path)
    assert expected in one_line_error(proc)
    assert proc.stdout == "" and not (tmp_path / "o").exists()  # no scenario ran, nothing written


def _objectives(what):
    """``--objectives`` for the targets that read it (the others refuse it)."""
    return ["--objectives", REPO / "objectives"] if what in ("scenarios", "all", "sumo", "engines", "traffic") else []


# issue 10: an option a target does not take is refused, whatever its value (0 included), and
# one that makes no sense is refused before anything runs or is written
@pytest.mark.parametrize("args, expected", [
    (["scenarios", "--trials", "0"], "--trials does not apply to `cbfgen reproduce scenarios`"),
    (["scenarios", "--trials", "20"], "--trials does not apply to `cbfgen reproduce scenarios`"),
    (["scenarios", "--batch", "0"], "--batch does not apply to `cbfgen reproduce scenarios`"),
    (["scenarios", "--batch", "5"], "--batch does not apply to `cbfgen reproduce scenarios`"),
    (["scenarios", "--cars", "10"], "--cars does not apply to `cbfgen reproduce scenarios`, only to `traffic`"),
    (["scenarios", "--executor", "local"], "--executor does not apply to `cbfgen reproduce scenarios`"),
    (["scenarios", "--sigmas", "0.1"], "--sigmas applies to `cbfgen reproduce sweep` only"),
    (["traffic", "--batch", "0"], "--batch does not apply to `cbfgen reproduce traffic`"),
    (["traffic", "--trials", "5"], "--trials does not apply to `cbfgen reproduce traffic`"),
    (["traffic", "--qp", "c"], "--qp does not apply to `cbfgen reproduce traffic`"),
    (["traffic", "--qp", "clarabel"], "--qp does not apply to `cbfgen reproduce traffic`"),
    (["traffic", "--no-plots"], "--no-plots does not apply to `cbfgen reproduce traffic`"),
    (["traffic", "--protocol", "safe"], "--protocol does not apply to `cbfgen reproduce traffic`"),
    (["sumo", "--trials", "0"], "--trials does not apply to `cbfgen reproduce sumo`"),
    (["sumo", "--batch", "3"], "--batch does not apply to `cbfgen reproduce sumo`"),
    (["sumo", "--executor", "local"], "--executor does not apply to `cbfgen reproduce sumo`"),
    (["engines", "--seed", "3"], "--seed does not apply to `cbfgen reproduce engines`"),
    (["engines", "--seeds", "3"], "--seeds does not apply to `cbfgen reproduce engines`"),
    (["flow", "--designs"], "--designs does not apply to `cbfgen reproduce flow`, only to `aggressive` and `all`"),
    (["flow", "--protocol", "paper"], "--protocol does not apply to `cbfgen reproduce flow`"),
    (["flow", "--seeds", "3"], "--seeds does not apply to `cbfgen reproduce flow`"),
    (["flow", "--objectives", "objectives"], "--objectives does not apply to `cbfgen reproduce flow`"),
    (["aggressive", "--cars", "12"], "--cars does not apply to `cbfgen reproduce aggressive`"),
    (["all", "--protocol", "paper"], "--protocol does not apply to `cbfgen reproduce all`: it runs the aggressive "
                                     "study under both protocols"),
    (["sweep", "--scheduler", "tcp://127.0.0.1:8786"], "--scheduler does not apply to `cbfgen reproduce sweep`"),
    (["sweep", "--seeds", "3"], "--seeds does not apply to `cbfgen reproduce sweep`"),
    # values that make no sense, for targets that take the option
    (["all", "--trials", "0"], "--trials must be a whole number from 2 to 10000000 (a paired test needs 2), got 0"),
    (["sweep", "--trials", "1"], "--trials must be a whole number from 2 to 10000000 (a paired test needs 2), got 1"),
    (["aggressive", "--batch", "-1"], "--batch must be a whole number from 1 to 10000000, got -1"),
    (["all", "--batch", "0"], "--batch must be a whole number from 1 to 10000000, got 0"),
    (["traffic", "--seeds", "1"], "--seeds must be at least 2 for a paired test, got 1"),
    (["traffic", "--cars", "0"], "--cars must be a whole number from 1 to 1000000, got 0"),
    (["traffic", "--horizon", "-1"], "--horizon must be positive and at most 1e+09 s, got -1"),
    (["flow", "--horizon", "0"], "--horizon must be positive and at most 1e+09 s, got 0"),
    (["scenarios", "--jobs", "-2"], "--jobs must be a whole number from 0 to 4096 (0: all cores), got -2"),
    (["engines", "--jobs", "-1"], "--jobs must be a whole number from 0 to 4096 (0: all cores), got -1"),
])
def test_reproduce_refuses_options_its_target_does_not_take_or_that_make_no_sense(tmp_path, args, expected):
    out = tmp_path / "o"
    proc = run("reproduce", *args, "--out", out, *_objectives(args[0]), cwd=tmp_path)
    assert expected in one_line_error(proc)
    assert proc.stdout == "" and not out.exists()  # nothing ran, nothing written


def test_reproduce_help_still_shows_the_defaults(tmp_path):
    proc = run("reproduce", "--help", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())
    for shown in ("trials of a case study (default 100)", "cars of the traffic study (default 90)",
                  "from --seed on (default 20)", "a Dask cluster (default local)", "aggressive study (default safe;",
                  "harmonize.py (default: objectives of the working directory if there is one, else the copy "
                  "installed with cbfgen)", "random generator (default 0)", "psi (default c)"):
        assert shown in text, shown


def test_scenarios_on_two_processes_write_the_same_files(tmp_path):
    from dataclasses import replace

    from cbfgen.sim import RunOptions
    from cbfgen.studies.scenarios import reproduce_scenarios

    options = replace(RunOptions(), horizon_s=4.0)

    def table(jobs):
        out = tmp_path / f"jobs{jobs}"
        out.mkdir()
        rows = reproduce_scenarios(REPO / "objectives", out, options, plots=False, names=("s1", "sm3", "m1"),
                                   log=lambda line: None, jobs=jobs)
        files = {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
        return [r["scenario"] for r in rows], files

    names, one = table(1)
    assert names == ["s1", "sm3", "m1"]
    _, two = table(2)
    assert set(two) == set(one)
    timing = ("wall_s", "controller_s", "engine_s")  # the only fields that may differ: measured time

    def untimed(value):
        if isinstance(value, dict):
            return {k: untimed(v) for k, v in value.items() if k not in timing}
        return [untimed(v) for v in value] if isinstance(value, list) else value

    for name, data in one.items():
        if name.endswith(".json"):
            assert untimed(json.loads(two[name])) == untimed(json.loads(data)), name
        else:
            assert two[name] == data, name


def test_an_objective_error_keeps_its_location_across_processes():
    import pickle

    from cbfgen.errors import ObjectiveError, SourceLocation
    from cbfgen.sim.run import SimulationError

    for cls in (ObjectiveError, SimulationError):
        error = pickle.loads(pickle.dumps(cls("H1 has a non-finite acceleration", SourceLocation("m.py", 7))))
        assert type(error) is cls and str(error) == "m.py:7: H1 has a non-finite acceleration"
    from cbfgen.errors import ModelError

    error = pickle.loads(pickle.dumps(ModelError("the model of H2 failed", SourceLocation("m.py", 9), "H2", "ovm")))
    assert (type(error), str(error), error.car, error.model) == (ModelError, "m.py:9: the model of H2 failed", "H2",
                                                                  "ovm")
