"""Role objectives at run time: matching them to every place in traffic where their roles exist
(:mod:`.matching`), the per-shape compile cache (:mod:`.shapes`) and the batched control of every
matched robot (:mod:`.control`). :class:`RoleScenario`, what an objective file writes, is
:mod:`cbfgen.authoring.roles`'s (exported here too, where an earlier cbfgen had it)."""
from cbfgen.authoring.roles import RoleScenario
from cbfgen.roles.control import RoleControl
from cbfgen.roles.matching import match_roles

__all__ = ["RoleControl", "match_roles", "RoleScenario"]
