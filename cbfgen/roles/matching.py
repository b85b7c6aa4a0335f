"""Matching role objectives (:mod:`cbfgen.authoring.roles`) to traffic: every place where an objective's
roles exist, grouped by shape.

The matcher reads only the core's arrays — ``leader`` and ``kind``, (B, N), as
:class:`cbfgen.sim.core.Traffic` keeps them — so it does not depend on how the leaders were
computed (a straight road, a ring). It is numpy over the (B, N) leader array: one gather per role,
whatever the number of cars.

Rules (docs/roles.md):

- every robot not yet claimed is a candidate anchor; each role is found from the role it is
  defined from (``ahead_of``: that car's leader, ``behind``: its follower) and must be of the
  role's kind;
- an instance exists where every required role is found and no two roles are the same car (on a
  ring with few cars a chain can come back to itself); an optional role not found leaves the
  instance of a smaller shape;
- so each robot gets at most one instance per objective: the one it anchors;
- with several objectives, a robot is controlled by the first in the list that matches it
  (the list is the priority order); later objectives do not see it as a candidate.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cbfgen.sim.core import ABSENT, BACKGROUND, HUMAN, ROBOT

__all__ = ["Instances", "Match", "RoleMatcher", "followers", "match_roles"]

_KIND_CODES = {"human": HUMAN, "robot": ROBOT, "background": BACKGROUND}


@dataclass(frozen=True)
class Instances:
    """The instances of one shape of one objective.

    Attributes
    ----------
    objective : int
        Its index in the matcher's list (its priority).
    shape : tuple of str
        The roles present, in declaration order (the anchor first).
    trial : (M,) int array
    cars : (M, len(shape)) int array
        The car of every role of every instance (column 0: the anchor robot).
    """

    objective: int
    shape: tuple[str, ...]
    trial: np.ndarray
    cars: np.ndarray

    def __len__(self) -> int:
        return int(self.trial.size)


@dataclass(frozen=True)
class Match:
    """Every instance in the traffic, grouped by (objective, shape).

    Attributes
    ----------
    groups : tuple of Instances
        Ordered by objective, then by shape (largest first).
    owner : (B, N) int array
        The objective controlling each robot (−1: none).
    candidates : tuple of int
        Per objective, the robots it was offered (not claimed by an earlier one).
    """

    groups: tuple[Instances, ...]
    owner: np.ndarray
    candidates: tuple[int, ...]

    def count(self, objective: int | None = None) -> int:
        """Instances in all, or of one objective."""
        return sum(len(g) for g in self.groups if objective is None or g.objective == objective)

    def instances(self) -> list[tuple[int, tuple[str, ...], int, dict[str, int]]]:
        """Every instance as (objective, shape, trial, {role: car}), sorted (for tests and logs)."""
        out = [(g.objective, g.shape, int(b), dict(zip(g.shape, map(int, cars))))
               for g in self.groups for b, cars in zip(g.trial, g.cars)]
        return sorted(out, key=lambda i: (i[0], i[2], i[3][i[1][0]]))


def followers(leader: np.ndarray) -> np.ndarray:
    """(B, N): the car whose leader each car is (−1: none). A car is the leader of at most one
    car (the nearest behind it in its lane)."""
    leader = np.asarray(leader)
    out = np.full(leader.shape, -1, dtype=np.intp)
    b, i = np.nonzero(leader >= 0)
    out[b, leader[b, i]] = i
    return out


def _roles_of(objective):
    return tuple(getattr(objective, "roles", objective))


def match_roles(leader: np.ndarray, kind: np.ndarray, objectives: Sequence, claimed: np.ndarray | None = None) -> Match:
    """Match role objectives in traffic.

    Parameters
    ----------
    leader, kind : (B, N) int arrays
        Each car's leader (−1 none) and kind (the core's ROBOT, HUMAN, BACKGROUND, ABSENT).
    objectives : sequence
        Role objectives (:class:`~cbfgen.authoring.roles.RoleScenario`, or their ``roles`` tuples), in
        priority order.
    claimed : (B, N) bool array, optional
        Robots no objective may take (controlled by something else).

    Returns
    -------
    Match
    """
    kind = np.asarray(kind)
    B = kind.shape[0]
    # A sentinel column at index −1: "no car" (−1) indexes it, and it has no leader, no follower
    # and kind ABSENT, so following a missing role needs no masking.
    pad = np.full((B, 1), -1, dtype=np.intp)
    leader = np.where(np.asarray(leader) >= 0, leader, -1).astype(np.intp)
    step = {"ahead_of": np.concatenate([leader, pad], axis=1),
            "behind": np.concatenate([followers(leader), pad], axis=1)}
    kinds = np.concatenate([kind, np.full((B, 1), ABSENT, dtype=kind.dtype)], axis=1)
    owner = np.full(kind.shape, -1, dtype=np.intp)
    taken = np.zeros(kind.shape, dtype=bool) if claimed is None else np.array(claimed, dtype=bool)
    groups, candidates = [], []
    for index, objective in enumerate(objectives):
        roles = _roles_of(objective)
        trial, anchor = np.nonzero((kind == ROBOT) & ~taken)
        candidates.append(int(trial.size))
        cars = {roles[0].name: anchor}
        ok = np.ones(trial.size, dtype=bool)
        for role in roles[1:]:
            car = step[role.relation][trial, cars[role.of]]
            k = kinds[trial, car]
            found = (k != ABSENT) if role.kind == "any" else (k == _KIND_CODES[role.kind])
            car = np.where(found, car, -1)
            for other in cars.values():  # two roles on one car: the relations cannot hold as modelled
                ok &= ~(found & (car == other))
            if not role.optional:
                ok &= found
            cars[role.name] = car
        # The shape of each instance: which optional roles are present, as bits.
        optional = [r.name for r in roles if r.optional]
        code = np.zeros(trial.size, dtype=np.int64)
        for bit, name in enumerate(optional):
            code |= (cars[name] >= 0).astype(np.int64) << bit
        for value in sorted(np.unique(code[ok]).tolist(), key=lambda v: -bin(v).count("1")):
            rows = ok & (code == value)
            shape = tuple(r.name for r in roles if not r.optional or value >> optional.index(r.name) & 1)
            groups.append(Instances(index, shape, trial[rows], np.stack([cars[r][rows] for r in shape], axis=1)))
        owner[trial[ok], anchor[ok]] = index
        taken[trial[ok], anchor[ok]] = True
    return Match(tuple(groups), owner, tuple(candidates))


class RoleMatcher:
    """:func:`match_roles`, redone only when the leaders (or kinds) changed since the last match.

    Attributes
    ----------
    match : Match or None
    rematches : int
        How many times it matched.
    """

    def __init__(self, objectives: Sequence):
        self.objectives = list(objectives)
        self.match: Match | None = None
        self.rematches = 0
        self._leader = self._kind = None

    def update(self, leader: np.ndarray, kind: np.ndarray) -> bool:
        """Re-match if ``leader`` or ``kind`` differ from the last match; True if it did."""
        if self.match is not None and np.array_equal(leader, self._leader) and np.array_equal(kind, self._kind):
            return False
        self._leader, self._kind = np.array(leader), np.array(kind)
        self.match = match_roles(self._leader, self._kind, self.objectives)
        self.rematches += 1
        return True
