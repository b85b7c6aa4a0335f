"""cbfgen: compile influence objectives into CBF QP set-up code (C99 and Python).

An objective file declares a :class:`Scenario` of cars and its constraints ψ ≥ 0;
:func:`compile` derives the affine constraint A(x) u ≥ b(x) on the robot accelerations
(docs/design.md §3) and returns callable generated code, cached on disk.
"""
from cbfgen import moved
from cbfgen.authoring.dsl import IDM, LaneChange, Limits, Scenario, UserModel
from cbfgen.authoring.loader import load_objective_file
from cbfgen.authoring.roles import RoleScenario
from cbfgen.errors import DerivationError, ObjectiveError
from cbfgen.version import __version__

__all__ = ["Scenario", "RoleScenario", "IDM", "UserModel", "Limits", "LaneChange", "ObjectiveError", "DerivationError",
           "compile", "load_objective_file", "__version__"]

moved.install()


def compile(objective, backend="python", cache_dir=None, precision=None):  # noqa: A001 - the product's verb
    """Compile an objective (a :class:`Scenario` or its built ``Objective``); see
    :func:`cbfgen.build.compile_objective` (``precision``: "double" or "single", default the
    objective's own)."""
    from cbfgen.build import compile_objective  # the build and code generation only when something is compiled

    return compile_objective(objective, backend=backend, cache_dir=cache_dir, precision=precision)
