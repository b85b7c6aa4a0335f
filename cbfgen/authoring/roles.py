"""Role objectives: an objective written over *roles* (a robot R, the human H behind it, the car
L ahead of it, ...) instead of fixed cars, matched at run time to every place in the traffic
where the roles exist (:mod:`cbfgen.roles.matching`).

A :class:`RoleScenario` is a :class:`~cbfgen.authoring.dsl.Scenario` whose cars are declared with
:meth:`RoleScenario.role`: one *anchor*, the robot the objective controls, and every other role
defined by a leader relation to a role declared before it (``behind=X``: the car whose leader is
X; ``ahead_of=X``: X's leader). The requirements are written over the roles' handles as in any
scenario. Declared as a whole, a role scenario is an ordinary scenario (its roles at the declared
or canonical positions), so ``cbfgen compile`` and ``cbfgen simulate`` take it as they are.

A *shape* is which optional roles an instance has; the leader relations among the roles follow
from their definitions, so the shape fixes the derivation. :meth:`RoleScenario.shape_objective`
builds the objective of one shape (the roles present, the requirements over them), compiled once
per shape through the on-disk cache like any objective.
"""
from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass
from typing import Iterable, Literal

from cbfgen.authoring.dsl import CarHandle, Scenario
from cbfgen.errors import ObjectiveError, caller_location
from cbfgen.model import BehaviourModel, Kind, LaneChange
from cbfgen.model.objective import Objective

__all__ = ["RoleScenario", "Role", "RoleKind", "ROLE_SPACING_M"]

#: What a role's car must be: a human (driven by its model in the objective), a robot or a
#: background car, or any car; every role but a human and the anchor is a background car of the
#: objective (constant speed in its dynamics), whatever drives the matched car.
RoleKind = Literal["human", "robot", "background", "any"]
#: Distance between neighbouring roles at their canonical positions (m, centres).
ROLE_SPACING_M = 20.0


@dataclass(frozen=True)
class Role:
    """A role as the matcher reads it.

    Attributes
    ----------
    name : str
    kind : RoleKind
        ``"robot"`` for the anchor.
    anchor : bool
        The robot the objective controls (one per role scenario, declared first).
    relation : {"behind", "ahead_of"} or None
        ``behind``: this role is the follower of ``of``; ``ahead_of``: its leader. None for the anchor.
    of : str or None
    optional : bool
        An instance without it is still an instance (of another shape); a role defined from an
        optional role is optional too.
    side : int
        +1 for roles ahead of the anchor, −1 behind it, 0 for the anchor (a chain of relations
        never turns back: ``behind`` of an ``ahead_of`` role would be the role itself).
    """

    name: str
    kind: str
    anchor: bool
    relation: str | None
    of: str | None
    optional: bool
    side: int


class RoleScenario(Scenario):
    """A scenario over roles; the parameters are those of :class:`~cbfgen.authoring.dsl.Scenario`.

    Examples
    --------
    >>> sc = RoleScenario("keep", dt=0.01)
    >>> R = sc.role("R", robot=True)
    >>> H = sc.role("H", behind=R, kind="human")
    >>> sc.require("gap", R.p - H.p - 30.0, poles=[1.0, 2.0, 3.0])
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.roles: tuple[Role, ...] = ()

    def role(self, name: str, robot: bool = False, behind: "CarHandle | str | None" = None,
             ahead_of: "CarHandle | str | None" = None, kind: RoleKind | None = None, optional: bool = False,
             model: BehaviourModel | None = None, lane_change: LaneChange | None = None,
             p: float | None = None, v: float | None = None) -> CarHandle:
        """Declare a role; returns its handle (``.p``, ``.v``, and ``.f``, ``.jerk`` for humans).

        Parameters
        ----------
        name : str
        robot : bool
            The anchor: the robot the objective controls. Exactly one role, the first.
        behind, ahead_of : handle or name of a declared role
            Exactly one for every other role: the car directly behind it (its follower) or
            directly ahead of it (its leader) in its lane.
        kind : {"human", "robot", "background", "any"}
            What the matched car must be (default ``"any"``). A ``"human"`` role is driven by
            ``model`` in the objective and must be ``behind=`` a role (its leader must be in the
            objective); the others are background cars of the objective.
        optional : bool
            Instances are also made without it (another shape).
        model, lane_change
            A human role's model (default ``IDM.normal()``; in traffic θ gets the matched
            human's nominal parameters) and lane-change rule (for ``cbfgen simulate``).
        p, v : float, optional
            Position and speed when the scenario is run as it is declared; ``p`` defaults to
            :data:`ROLE_SPACING_M` per relation from the anchor at 0.
        """
        where = caller_location()
        if robot:
            if behind is not None or ahead_of is not None or kind not in (None, "robot") or optional:
                raise ObjectiveError(f"role {name!r}: the robot the objective controls (robot=True) is the "
                                     "anchor: it takes no behind=, ahead_of=, kind= or optional=", where)
            if self.roles:
                raise ObjectiveError(f"role {name!r}: the anchor (robot=True) must be the first role declared",
                                     where)
            handle = self._add_car(name, Kind.ROBOT, 1, 0.0 if p is None else p, v, None, None)
            self.roles = (Role(name, "robot", True, None, None, False, 0),)
            return handle
        if not self.roles:
            raise ObjectiveError(f"role {name!r}: declare the robot the objective controls first, "
                                 "sc.role(name, robot=True)", where)
        if (behind is None) == (ahead_of is None):
            raise ObjectiveError(f"role {name!r}: give exactly one of behind= or ahead_of= (a role declared "
                                 "before it)", where)
        relation, target = ("behind", behind) if behind is not None else ("ahead_of", ahead_of)
        of = target.name if isinstance(target, CarHandle) else target
        base = next((r for r in self.roles if r.name == of), None)
        if base is None:
            raise ObjectiveError(f"role {name!r}: {relation}={of!r} is not a role declared before it", where)
        if base.relation is not None and base.relation != relation:
            raise ObjectiveError(f"role {name!r}: {relation} {of} is {base.of} itself: a role names another "
                                 "car", where)
        twin = next((r for r in self.roles if r.relation == relation and r.of == of), None)
        if twin is not None:
            raise ObjectiveError(f"role {name!r}: {relation}={of} is role {twin.name} already (a car has one "
                                 "leader and one follower)", where)
        kind = "any" if kind is None else kind
        if kind not in ("human", "robot", "background", "any"):
            raise ObjectiveError(f"role {name!r}: kind must be 'human', 'robot', 'background' or 'any', "
                                 f"got {kind!r}", where)
        if kind == "human" and relation != "behind":
            raise ObjectiveError(f"role {name!r}: a human role must be behind= a role, so that the objective "
                                 "knows its leader; declare it kind='any' (constant speed in the objective) "
                                 "or declare its leader as a role", where)
        if kind != "human" and (model is not None or lane_change is not None):
            raise ObjectiveError(f"role {name!r}: only a human role has a model and a lane-change rule", where)
        side = 1 if relation == "ahead_of" else -1
        if p is None:
            p = self._handles[of]._car.p + side * ROLE_SPACING_M
        if kind == "human":
            handle = Scenario.human(self, name, lane=1, p=p, v=v, model=model, lane_change=lane_change)
        else:  # constant speed in the objective, whatever drives the matched car
            handle = self._add_car(name, Kind.BACKGROUND, 1, p, v, None, None)
        self.roles = (*self.roles, Role(name, kind, False, relation, of, bool(optional) or base.optional, side))
        return handle

    def robot(self, *args, **kwargs):
        """Refused: a role scenario's cars are roles (:meth:`role`)."""
        raise ObjectiveError("a role scenario declares its cars with sc.role(...), not robot/human/background",
                             caller_location())

    human = background = robot

    # -- shapes ------------------------------------------------------------------------------
    @property
    def anchor(self) -> Role:
        """The role of the robot the objective controls."""
        return self.roles[0]

    def shapes(self) -> list[tuple[str, ...]]:
        """Every shape: the roles present (declaration order), each present role's ``of`` present."""
        optional = [r.name for r in self.roles if r.optional]
        shapes = []
        for n in range(len(optional), -1, -1):
            for absent in itertools.combinations(optional, n):
                present = tuple(r.name for r in self.roles if r.name not in absent)
                if all(r.of is None or r.of in present for r in self.roles if r.name in present):
                    shapes.append(present)
        return sorted(shapes, key=lambda s: -len(s))

    def shape_name(self, present: Iterable[str]) -> str:
        """The objective name of a shape: the scenario's, with ``_no_<role>`` per absent role."""
        present = set(present)
        absent = [r.name for r in self.roles if r.name not in present]
        return "_".join([self.name, *(f"no_{a}" for a in absent)])

    def shape_objective(self, present: Iterable[str]) -> Objective:
        """The objective of one shape: the roles ``present``, the requirements over them only.

        Raises
        ------
        ObjectiveError
            For a role that does not exist, a shape without a required role or with a role whose
            ``of`` is absent, or a shape in which no requirement is left.
        """
        present = set(present)
        unknown = present - {r.name for r in self.roles}
        if unknown:
            raise ObjectiveError(f"{self.name}: no role named {sorted(unknown)[0]!r}", self.where)
        shape = tuple(r.name for r in self.roles if r.name in present)
        if shape not in self.shapes():
            raise ObjectiveError(f"{self.name}: {list(shape)} is not a shape of its roles (a required role, or "
                                 "the role another is defined from, is missing)", self.where)
        if len(shape) == len(self.roles):
            return self.build()
        uses = self._requirement_roles()
        other = copy.deepcopy(self)
        other.name = self.shape_name(shape)
        other._cars = [c for c in other._cars if c.name in present]
        other._handles = {n: h for n, h in other._handles.items() if n in present}
        other._requirements = [r for r in other._requirements if uses[r.name] <= present]
        other.roles = tuple(r for r in other.roles if r.name in present)
        return other.build()

    def build(self, lanes=None, positions=None) -> Objective:
        """:meth:`Scenario.build`, after checking that the declared positions give the roles'
        relations."""
        if not lanes and not positions:
            self._check_relations()
        return super().build(lanes=lanes, positions=positions)

    # -- internals ---------------------------------------------------------------------------
    def _check_relations(self) -> None:
        if not self.roles:
            raise ObjectiveError(f"role scenario {self.name!r} declares no roles: sc.role(name, robot=True)",
                                 self.where)
        leaders = self._leaders()
        for r in self.roles[1:]:
            follower, leader = (r.name, r.of) if r.relation == "behind" else (r.of, r.name)
            if leaders[follower] != leader:
                raise ObjectiveError(f"role {r.name}: its position p={self._handles[r.name]._car.p} does not put "
                                     f"it {r.relation.replace('_', ' ')} {r.of} (directly)",
                                     self._handles[r.name]._car.where)

    def _requirement_roles(self) -> dict[str, set[str]]:
        """The roles each requirement's ψ reads (by its state symbols)."""
        params = list(self._params)
        for car in self._cars:
            if car.kind is Kind.HUMAN:
                params.extend(self._model_params(car))
        known = self._known_symbols(params)
        states = {f"{k}_{r.name}": r.name for r in self.roles for k in "pvfj"}
        out = {}
        for req in self._requirements:
            psi = self._to_sympy(req.psi, known, f"constraint {req.name!r}", req.where)
            out[req.name] = {states[s.name] for s in psi.free_symbols if s.name in states}
        return out
