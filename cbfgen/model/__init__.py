"""The model of the situation (docs/design.md §2): cars and their kinds, state symbols, the humans'
behaviour models, lanes and leaders, the robots' limits, and the resolved objective.

:mod:`.symbols` (a car's kind and state symbols), :mod:`.behaviour` (IDM, user models),
:mod:`.situation` (cars, limits, lane changes, how a scenario is run), :mod:`.expressions`
(names, numbers, smooth functions) and :mod:`.objective` (what the derivation consumes).
"""
from cbfgen.model.behaviour import (
    EQUILIBRIUM_RATIO_CAP,
    IDM,
    IDM_FORMS,
    IDM_PARAMS,
    IDM_SETS,
    BehaviourModel,
    UserModel,
    equilibrium_gap,
)
from cbfgen.model.situation import (
    CAR_LENGTH_M,
    HUMAN_PARAMS,
    SLACK_WEIGHT,
    Car,
    LaneChange,
    Limits,
    SimulationSpec,
    leaders_of,
)
from cbfgen.model.symbols import CarSymbols, Kind, real_symbol

__all__ = ["Kind", "CarSymbols", "Car", "Limits", "IDM", "IDM_FORMS", "UserModel", "BehaviourModel", "leaders_of",
           "LaneChange", "SimulationSpec", "real_symbol", "CAR_LENGTH_M", "SLACK_WEIGHT", "IDM_PARAMS", "IDM_SETS",
           "HUMAN_PARAMS",
           "equilibrium_gap", "EQUILIBRIUM_RATIO_CAP"]
