"""Every numeric option checked once, before anything runs (issue 23, cbfgen/cli/checks.py).

The crashes the issue found, each now one line on stderr naming the option (or the estimate),
exit 2, no traceback and nothing written; the table covers every ``int`` and ``float`` option of
every command; the API refuses the same values (a negative seed, a run whose trajectory cannot
fit); and a traffic run whose horizon is not a multiple of ``--record-every`` keeps its last
sample.
"""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.cli.app import command_parsers
from cbfgen.cli.checks import COMMAND_OPTIONS, OPTIONS, RELATIONS, Number, option_flags, option_rule
from cbfgen.errors import ObjectiveError
from cbfgen.traffic import TrafficSpec

from support.cli import assert_one_line_error, cli_env, snapshot
from support.cli_process import run_cbfgen
from support.paths import REPO

M1 = str(REPO / "objectives" / "m1.py")
HARMONIZE = str(REPO / "objectives" / "harmonize.py")


def _refused(tmp_path, args, keyword):
    """``cbfgen ARGS --out OUT``: exit 2, one line containing ``keyword``, OUT not created."""
    out = tmp_path / "out"
    proc = run_cbfgen([*args, "--out", out], cwd=tmp_path, env=cli_env(), timeout=120)
    line = assert_one_line_error(proc, None, keyword)
    assert proc.stdout == "" and snapshot(out) is None, "nothing may be written"
    return line


@pytest.mark.parametrize("args, keyword", [
    (["simulate", M1, "--seed", "-1"], "--seed must be a whole number from 0 to 2147483647, got -1"),
    (["traffic", HARMONIZE, "--seed", "-1"], "--seed must be a whole number from 0 to 2147483647, got -1"),
    (["reproduce", "aggressive", "--seed", "-1", "--trials", "2"], "--seed must be a whole number from 0"),
    (["traffic", HARMONIZE, "--horizon", "0.05"], "--record-every 0.1 s is longer than --horizon 0.05 s"),
    (["simulate", M1, "--horizon", "1e9"], "the trajectory would need 18 TiB"),
    (["simulate", M1, "--horizon", "1e8"], "use a shorter --horizon"),
    (["traffic", HARMONIZE, "--cars", "1000000", "--horizon", "1e6"], "use a shorter --horizon, a larger "
                                                                     "--record-every or fewer --cars"),
    (["traffic", HARMONIZE, "--dt", "-0.01"], "--dt must be positive and at most 1e+09 s, got -0.01"),
    (["traffic", HARMONIZE, "--dt", "0.5", "--horizon", "0.2", "--record-every", "0.1"],
     "--dt 0.5 s is longer than --horizon 0.2 s"),
    (["reproduce", "traffic", "--seed", "2147483000", "--seeds", "1000"], "past the largest seed 2147483647"),
    (["traffic", HARMONIZE, "--robot-share", "nan"], "--robot-share must be in [0, 1], got nan"),
    (["simulate", M1, "--horizon", "inf"], "--horizon must be positive and at most 1e+09 s, got inf"),
    (["simulate", M1, "--animation-width", "100000"], "--animation-width must be a whole number from 160 to 3840"),
])
def test_the_issues_crashes_are_one_line_before_anything_runs(tmp_path, args, keyword):
    _refused(tmp_path, args, keyword)


def test_every_numeric_option_of_every_command_has_a_rule():
    """A new ``int`` or ``float`` option without a row in OPTIONS (or COMMAND_OPTIONS) fails here."""
    missing = []
    for name, parser in command_parsers().items():
        flags = option_flags(parser)
        for action in parser._actions:  # noqa: SLF001
            if action.type in (int, float) and option_rule(name, flags[action.dest]) is None:
                missing.append(f"cbfgen {name} {flags[action.dest]}")
            rule = option_rule(name, flags.get(action.dest, ""))
            if rule is not None and action.option_strings:
                assert (action.type is int) == rule.integer, f"cbfgen {name} {flags[action.dest]}: int vs rule"
    assert not missing, f"options without a rule in cbfgen/cli/checks.py OPTIONS: {missing}"
    every = {flag for p in command_parsers().values() for flag in option_flags(p).values()}
    stale = sorted(set(OPTIONS) - every) + sorted(f for _, f in COMMAND_OPTIONS if f not in every)
    stale += sorted(f for rows in RELATIONS.values() for flags, _ in rows for f in flags if f not in every)
    assert not stale, f"rules for options no command has: {stale}"


@pytest.mark.parametrize("rule, good, bad", [
    (Number(integer=True, low=0, high=10), [0, 10], [-1, 11, 1.0, True, None, "3"]),
    (Number(low=0, low_open=True, high=1.0), [1e-300, 1.0], [0.0, -1e-300, 1.0000001, float("nan"), float("inf")]),
    (Number(low=0, high=1), [0.0, 1.0, 0, 1], [float("-inf"), -0.5, 1.5]),
])
def test_a_rule_takes_what_it_says_and_nothing_else(rule, good, bad):
    assert [rule.problem(v) for v in good] == [False] * len(good)
    assert [rule.problem(v) for v in bad] == [True] * len(bad)


def test_the_api_refuses_a_negative_seed_and_a_trajectory_that_cannot_fit():
    from dataclasses import replace

    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.sim import RunOptions, simulate

    (scenario,) = load_objective_file(M1).scenarios
    with pytest.raises(ObjectiveError, match="the seed must be a whole number >= 0, got -1"):
        simulate(scenario, replace(RunOptions(), seed=-1))
    with pytest.raises(ObjectiveError, match=r"the trajectory would need [\d.]+ TiB .*use a shorter --horizon"):
        simulate(scenario, replace(RunOptions(), horizon_s=1e9))
    with pytest.raises(ObjectiveError, match="--seed must be a whole number >= 0, got -2"):
        TrafficSpec(cars=30, seed=-2).validate()
    with pytest.raises(ObjectiveError, match="the trajectory would need"):
        TrafficSpec(cars=10**6, horizon_s=1e7, record_every_s=0.01).validate()


def test_a_horizon_between_samples_keeps_every_sample_recorded():
    """15 steps recorded every 10: the samples at k = 0 and k = 10 (before issue 23 the second was
    dropped, and a horizon shorter than the interval kept none: IndexError in final_speed)."""
    from cbfgen.traffic import run_traffic

    result = run_traffic(TrafficSpec(cars=12, lanes=1, horizon_s=0.15, dt=0.01, record_every_s=0.1, seed=3))
    assert np.allclose(result.t, [0.0, 0.1])
    assert result.v.shape == (2, 12)
    assert np.isfinite(result.summary["final_speed"]["mean"])


def test_the_studies_api_refuses_a_negative_seed_before_any_worker():
    """Before issue 23, a _RemoteTraceback from a worker's SeedSequence."""
    from cbfgen.studies.aggressive import AggressiveConfig, run_study
    from cbfgen.studies.flow import run_flow_study

    with pytest.raises(ObjectiveError, match="seed must be at least 0, got -1"):
        run_study(AggressiveConfig(trials=2, seed=-1), jobs=2)
    with pytest.raises(ObjectiveError, match="seed must be at least 0, got -3"):
        run_flow_study(2, -3, 2)


@pytest.mark.parametrize("value", ["inf", "nan", "-1"])
def test_the_sweeps_lists_refuse_what_is_not_a_finite_non_negative_number(tmp_path, value):
    _refused(tmp_path, ["reproduce", "sweep", "--sigmas", f"0,{value}"], "--sigmas and --scales must be finite")
