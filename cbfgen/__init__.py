"""cbfgen: compile influence objectives into CBF QP set-up code (C99 and Python).

An objective file declares a :class:`Scenario` of cars and its constraints ψ ≥ 0;
:func:`compile` derives the affine constraint A(x) u ≥ b(x) on the robot accelerations
(DESIGN §3) and returns callable generated code, cached on disk.
"""
__version__ = "0.1.0"

from .dsl import IDM, LaneChange, Limits, Scenario, UserModel  # noqa: E402
from .errors import DerivationError, ObjectiveError  # noqa: E402
from .roles import RoleScenario  # noqa: E402

__all__ = ["Scenario", "RoleScenario", "IDM", "UserModel", "Limits", "LaneChange", "ObjectiveError", "DerivationError",
           "compile", "__version__"]


def compile(objective, backend="python", cache_dir=None):  # noqa: A001 - the product's verb
    """Compile an objective (a :class:`Scenario` or its built ``Objective``); see
    :func:`cbfgen.build.compile_objective`."""
    from .build import compile_objective

    return compile_objective(objective, backend=backend, cache_dir=cache_dir)
