"""The role objectives of a traffic run, loaded and compiled before anything runs (issue 23).

``cbfgen traffic``, ``cbfgen reproduce traffic`` and :func:`cbfgen.studies.traffic_study.run_traffic_grid`
read a file of :class:`~cbfgen.RoleScenario` and compile every shape of every objective the way
``cbfgen compile`` compiles an objective (:class:`cbfgen.roles.control.RoleControl`): a user error
in any shape is its one line, a shape in which no robot can influence a constraint is reported
(``uncompiled``), and an objective none of whose shapes compiles is refused.
"""
from __future__ import annotations

from cbfgen.errors import ObjectiveError
from cbfgen.roles.control import RoleControl

__all__ = ["load_role_objectives", "compile_role_objectives"]


def load_role_objectives(path: str) -> list:
    """The :class:`~cbfgen.RoleScenario` of the objective file ``path``, in their order (priority).

    Raises
    ------
    ObjectiveError
        For a file that does not load (one line, its file and line), or that defines no role
        objective.
    """
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.authoring.roles import RoleScenario

    roles = [sc for sc in load_objective_file(path).scenarios if isinstance(sc, RoleScenario)]
    if not roles:
        raise ObjectiveError(f"{path}: defines no role objective: declare one with cbfgen.RoleScenario "
                             "(see docs/roles.md)")
    return roles


def compile_role_objectives(objectives, cache_dir=None) -> list[dict]:
    """Compile every shape of ``objectives`` through the cache, as a run would; what it reports.

    Parameters
    ----------
    objectives : sequence of RoleScenario
    cache_dir : path, optional
        cbfgen's compile cache.

    Returns
    -------
    list of dict
        The shapes without code: ``objective``, ``shape`` (its objective's name), ``roles`` and
        ``reason`` (no robot can influence one of its constraints there).

    Raises
    ------
    ObjectiveError
        The first user error of any shape, as ``cbfgen compile`` prints it; an objective none of
        whose shapes compiles.
    """
    control = RoleControl(objectives, cache_dir=cache_dir)
    return [{"objective": control.objectives[key[0]].name, "shape": control.shape_name(key), "roles": list(key[1]),
             "reason": reason} for key, reason in control.uncompiled.items()]
