"""Modules that moved when the package was laid out by layers, still importable by their old
names (with a :class:`DeprecationWarning` that names the new one), so that code written against
an earlier cbfgen keeps working. Nothing inside cbfgen imports an old name.

``cbfgen.roles`` is a package now (role objectives at run time); it still exports
:class:`~cbfgen.authoring.roles.RoleScenario`, which the old module of that name defined."""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__all__ = ["MOVED", "install"]

#: old module → its home since cbfgen 0.1.0's layered layout
MOVED = {
    "cbfgen.atomic": "cbfgen.output.atomic",
    "cbfgen.csvtext": "cbfgen.output.csvtext",
    "cbfgen.plots": "cbfgen.output.plots",
    "cbfgen.behaviour": "cbfgen.model.behaviour",
    "cbfgen.symbols": "cbfgen.model.symbols",
    "cbfgen.expressions": "cbfgen.model.expressions",
    "cbfgen.objective": "cbfgen.model.objective",
    "cbfgen.dsl": "cbfgen.authoring.dsl",
    "cbfgen.handles": "cbfgen.authoring.handles",
    "cbfgen.spelling": "cbfgen.authoring.spelling",
    "cbfgen.psi_parser": "cbfgen.authoring.psi_parser",
    "cbfgen.casadi_bridge": "cbfgen.authoring.casadi_bridge",
    "cbfgen.loader": "cbfgen.authoring.loader",
    "cbfgen.compiled": "cbfgen.build.compiled",
    "cbfgen.shared_library": "cbfgen.build.shared_library",
    "cbfgen.qp": "cbfgen.sim.qp",
    "cbfgen.sim.sumo": "cbfgen.engines.sumo",
    "cbfgen.sim.sumo_inputs": "cbfgen.engines.sumo_inputs",
    "cbfgen.sim.sumo_session": "cbfgen.engines.sumo_session",
    "cbfgen.sim.highway": "cbfgen.engines.highway",
    "cbfgen.sim.matching": "cbfgen.roles.matching",
    "cbfgen.sim.role_control": "cbfgen.roles.control",
    "cbfgen.sim.shapes": "cbfgen.roles.shapes",
    "cbfgen.scenarios": "cbfgen.studies.scenarios",
    "cbfgen.studies.flow_batch": "cbfgen.studies.flow.batch",
    "cbfgen.studies.flow_draws": "cbfgen.studies.flow.draws",
    "cbfgen.studies.flow_objectives": "cbfgen.studies.flow.objectives",
    "cbfgen.studies.flow_planner": "cbfgen.studies.flow.planner",
    "cbfgen.studies.flow_qps": "cbfgen.studies.flow.qps",
    "cbfgen.studies.designs": "cbfgen.studies.aggressive.designs",
    "cbfgen.studies.estimators": "cbfgen.studies.aggressive.estimators",
    "cbfgen.studies.sweep": "cbfgen.studies.aggressive.sweep",
    "cbfgen.cli_common": "cbfgen.cli.common",
    "cbfgen.cli_compare": "cbfgen.cli.compare",
    "cbfgen.cli_reproduce": "cbfgen.cli.reproduce",
    "cbfgen.cli_traffic": "cbfgen.cli.traffic",
    # the one tick (issue 21): SUMO's ring is an engine now, and traffic has one run for every engine
    "cbfgen.traffic.sumo_ring": "cbfgen.engines.sumo_ring",
    "cbfgen.traffic.sumo_run": "cbfgen.traffic.run",
}


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old name and hands out the module at its new home."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} moved to {new}; import it from there", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass  # the module at its new home is already executed


def install() -> None:
    """Put the alias finder on :data:`sys.meta_path` (once)."""
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.append(_Alias())
