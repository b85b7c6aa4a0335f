"""Aggressive-behaviour mitigation (paper §V-B, docs/design.md §7).

The study is :mod:`.study`; this package gathers its public names."""
from cbfgen.studies.aggressive.study import (
    PAPER,
    AggressiveConfig,
    TrialResult,
    control_key,
    draw_initial_state,
    noise_floor,
    run_study,
    run_trial,
    run_trials,
    run_trials_shared,
)

__all__ = ["AggressiveConfig", "TrialResult", "draw_initial_state", "run_trial", "run_trials", "run_study", "PAPER",
           "noise_floor", "run_trials_shared", "control_key"]
