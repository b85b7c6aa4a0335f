"""One run's world: the cars of an objective on the simulator core (:mod:`.core`), B = 1.

:class:`World` names the cars and gives 1-D views (by car, in declaration order) of the core's
(1, N) arrays, which every engine and the controller read and write in place. The rules
themselves — leaders, IDM, lane changes, motion, collisions — are the core's.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from cbfgen.model import HUMAN_PARAMS, IDM, Kind, LaneChange, UserModel
from cbfgen.model.objective import Objective
from cbfgen.sim.core import ABSENT, BACKGROUND, HUMAN, IDM_FORM_CODES, IDM_NONE, ROBOT, Traffic, idm_acceleration

__all__ = ["World", "CarSpec", "LaneChangeEvent", "idm_acceleration", "ROBOT", "HUMAN", "BACKGROUND", "ABSENT"]

_KIND_CODE = {Kind.ROBOT: ROBOT, Kind.HUMAN: HUMAN, Kind.BACKGROUND: BACKGROUND}


@dataclass(frozen=True)
class CarSpec:
    """What the world needs of a car: for humans their IDM parameters (the true ones; a
    non-IDM human has ``idm=None`` and gets its acceleration from generated code) and their
    lane-change rule."""

    name: str
    kind: Kind
    lane: int
    p: float
    v: float
    idm: IDM | None = None
    s_min: float = LaneChange().s_min
    dv_th: float = LaneChange().dv_th


@dataclass(frozen=True)
class LaneChangeEvent:
    car: str
    t: float
    from_lane: int
    to_lane: int


def human_parameter_arrays(cars) -> dict[str, np.ndarray]:
    """The (N,) arrays of :data:`HUMAN_PARAMS` and ``idm`` (the core's flag of each IDM human's
    form, :data:`~cbfgen.sim.core.IDM_NONE` for the others) for cars of :class:`CarSpec` shape
    (NaN where a car is not a human or not an IDM human)."""
    out = {k: np.full(len(cars), np.nan) for k in HUMAN_PARAMS}
    out["idm"] = np.full(len(cars), IDM_NONE, dtype=np.intc)
    for i, car in enumerate(cars):
        if car.kind is not Kind.HUMAN:
            continue
        out["s_min"][i], out["dv_th"][i] = car.s_min, car.dv_th
        if car.idm is not None:
            for name, value in car.idm.parameter_defaults().items():
                out[name][i] = value
            out["delta"][i] = car.idm.delta
            out["idm"][i] = IDM_FORM_CODES[car.idm.form]
    return out


class World:
    """The state of every car of one run.

    Attributes
    ----------
    names : list of str
    kind, lane : (N,) int arrays
    p, v, a, last_change : (N,) float arrays (views of :attr:`traffic`'s arrays)
    traffic : Traffic
        The core, with one trial.
    model_noise : tuple of (str, float, float, float)
        ``(θ name, default, σ, floor)`` of every user-model parameter declared with noise, in
        car order (:func:`cbfgen.sim.noise.draw_model_params`); empty for cars of
        :meth:`of_cars`.
    model_theta : dict of str to float
        The true values drawn for those parameters (θ name → value; empty without ``--noise``):
        the non-IDM humans' models run with them (:class:`cbfgen.sim.humans.HumanModels`), the
        controller with the defaults.
    """

    def __init__(self, names: list[str], traffic: Traffic, b: int = 0):
        self.names, self.traffic, self.b = list(names), traffic, b
        self.lanes, self.ell = traffic.lanes, traffic.ell
        t = traffic
        self.kind, self.lane, self.p, self.v, self.a = t.kind[b], t.lane[b], t.p[b], t.v[b], t.a[b]
        self.last_change, self.acc = t.last_change[b], t.acc[b]
        self.human_idx = np.flatnonzero(self.kind == HUMAN)
        #: the humans the core drives by IDM; the others take their f from generated code
        self.idm_humans = np.flatnonzero(t.idm[b].astype(bool) & (self.kind == HUMAN))
        self.model_noise: tuple[tuple[str, float, float, float], ...] = ()
        self.model_theta: dict[str, float] = {}

    @classmethod
    def of_cars(cls, cars, lanes: int, ell: float, dt: float = 0.01, incentive: bool = True,
                targets: dict[str, int] | None = None, lane_change_interval_s: float = 2.0,
                trials: int = 1) -> list["World"]:
        """``trials`` worlds of the same cars (:class:`CarSpec`) on one core, one per trial."""
        kind = np.array([[_KIND_CODE[c.kind] for c in cars]] * trials)
        target = np.array([[(targets or {}).get(c.name, 0) for c in cars]] * trials)
        params = {k: np.tile(v, (trials, 1)) for k, v in human_parameter_arrays(cars).items()}
        traffic = Traffic(kind, [[c.lane for c in cars]] * trials, [[c.p for c in cars]] * trials,
                          [[c.v for c in cars]] * trials, lanes, ell, dt, params, incentive=incentive,
                          target=target, lane_change_interval_s=lane_change_interval_s)
        return [cls([c.name for c in cars], traffic, b) for b in range(trials)]

    @classmethod
    def from_objective(cls, objective: Objective, spec=None, trials: int = 1) -> "World | list[World]":
        """The objective's cars at their declared initial state (humans with their declared,
        nominal parameters; ``spec``, a SimulationSpec, gives the lane-change setting); with
        ``trials`` > 1, that many worlds on one core (a list)."""
        cars = []
        for car in objective.cars:
            rule = car.lane_change or LaneChange()
            idm = car.model if isinstance(car.model, IDM) else None
            cars.append(CarSpec(car.name, car.kind, car.lane, car.p, car.v, idm, rule.s_min, rule.dv_th))
        options = {} if spec is None else dict(incentive=spec.incentive, targets=dict(spec.targets),
                                               lane_change_interval_s=spec.lane_change_interval_s)
        worlds = cls.of_cars(cars, objective.lanes, objective.ell, objective.dt, trials=trials, **options)
        noisy = tuple((f"{base}_{car.name}", car.model.parameter_defaults()[base], sd, floor)
                      for car in objective.cars if car.kind is Kind.HUMAN and isinstance(car.model, UserModel)
                      for base, (sd, floor) in car.model.parameter_noise().items())
        for world in worlds:
            world.model_noise = noisy
        return worlds[0] if trials == 1 else worlds

    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def params(self) -> dict[str, np.ndarray]:
        """The humans' true parameters by name, (N,) views (change them, then :meth:`prepare`)."""
        return {k: v[self.b] for k, v in self.traffic.params.items()}

    @property
    def humans(self) -> SimpleNamespace:
        """The same parameters as attributes (``world.humans.v0[i]``)."""
        return SimpleNamespace(**self.params)

    def prepare(self) -> None:
        """Re-read the parameters after a change (the noise draws)."""
        self.traffic.prepare()

    def observe(self) -> bool:
        """Leaders and collisions after the state changed; True when a leader changed."""
        return bool(self.traffic.observe())

    def leaders(self) -> np.ndarray:
        """Index of each car's leader (nearest car ahead in its lane), −1 for none, at the
        current state."""
        self.traffic.observe()
        return self.traffic.leader[self.b].astype(int)

    def human_accelerations(self) -> np.ndarray:
        """IDM acceleration f of every IDM human (NaN for the others), by car."""
        return self.traffic.human_idm()[self.b]
