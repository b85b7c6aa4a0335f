"""What an objective file is written with: :class:`Scenario` (:mod:`.dsl`), role objectives
(:mod:`.roles`), the cars' handles (:mod:`.handles`), the spellings of an expression
(:mod:`.spelling`: SymPy, CasADi through :mod:`.casadi_bridge`, ψ strings through
:mod:`.psi_parser`) and the loader of objective files (:mod:`.loader`)."""
from cbfgen.authoring.dsl import Scenario
from cbfgen.authoring.loader import load_objective_file
from cbfgen.authoring.roles import RoleScenario

__all__ = ["Scenario", "RoleScenario", "load_objective_file"]
