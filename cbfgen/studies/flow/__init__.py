"""Traffic-flow optimisation (paper §V-A, docs/design.md §7): the study.

The study is :mod:`.study`; this package gathers its public names."""
from cbfgen.studies.flow.study import (
    CSV_COLUMNS,
    DT_S,
    ELL,
    LANES,
    PAPER,
    FlowCar,
    FlowTrial,
    assign_lanes,
    draw_trial,
    equilibrium_gap,
    flow_figure,
    flow_trials_csv,
    run_counterfactual,
    run_flow_study,
    run_flow_trials,
    run_influence,
)

__all__ = ["FlowCar", "FlowTrial", "draw_trial", "assign_lanes", "equilibrium_gap", "run_counterfactual",
           "run_influence", "run_flow_trials", "run_flow_study", "flow_trials_csv", "flow_figure", "CSV_COLUMNS",
           "PAPER", "DT_S", "ELL", "LANES"]
