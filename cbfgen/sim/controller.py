"""The robots' controller: generated A(x), b(x) (and, with ``sc.minimize``, the cost terms'
c(x), d(x)) of the current topology + the Clarabel QP.

With a single-precision controller (``RunOptions(precision="single")``, or a Scenario that says
``precision="single"``) the robots' A, b (and the C QP with ``qp="c"``) come from the float
build, while ψ, which the simulator logs and checks the objective by, is evaluated by the double
build: the controller under test is float, the world that judges it is not.

The derivation depends on who follows whom, so the controller keeps one compiled objective per
leader relation (compiled on demand through cbfgen's cache) and always uses the one matching
the world now — never a stale one (docs/design.md §6, M3). Each step writes the state into one
preallocated x and the generated code fills preallocated A, b and ψ in place.
"""
from __future__ import annotations

import numpy as np

from cbfgen.authoring.dsl import Scenario
from cbfgen.build import CompiledObjective, StateError, compile_objective
from cbfgen.errors import DerivationError, ObjectiveError
from cbfgen.sim.qp import CbfQp, QpResult
from cbfgen.sim.world import World

__all__ = ["CbfController", "TopologyCache"]


class TopologyCache:
    """The objective compiled for each leader relation met, shared by the controllers of a
    batch's trials (each binds its own arrays): compiled on demand through cbfgen's cache.

    Parameters
    ----------
    objective : Objective
        The scenario's objective in its declared topology.
    backend : {"c", "python"}
    cache_dir : path, optional
    precision : {"double", "single"}, optional
        Of the controller's build (:meth:`controller`); default the objective's own. The builds
        of :meth:`get` (ψ) are always double.
    """

    def __init__(self, objective, backend: str = "c", cache_dir=None, precision: str | None = None):
        self.precision = precision or getattr(objective, "precision", "double")
        objective = objective.with_precision("double") if hasattr(objective, "with_precision") else objective
        self.objective, self.backend, self.cache_dir = objective, backend, cache_dir
        self._compiled: dict[tuple | None, CompiledObjective | None] = {}
        self._controllers: dict[tuple | None, CompiledObjective | None] = {}
        self._objectives: dict[tuple | None, object] = {}  # each topology's objective, as compiled

    def get(self, world: World | None, key: tuple | None) -> CompiledObjective | None:
        """The compiled objective (double) of the world's topology ``key`` (None: the declared
        one), or None where there is none to use (cars overlapping, or a derivation that fails
        there)."""
        if key not in self._compiled:
            self._objectives[key] = self._objective(world)
            self._compiled[key] = self._compile(self._objectives[key])
        return self._compiled[key]

    def controller(self, world: World | None, key: tuple | None) -> CompiledObjective | None:
        """The build the robots' controller uses in that topology: :meth:`get`'s in double, the
        same objective compiled in single precision otherwise."""
        compiled = self.get(world, key)
        if self.precision == "double" or compiled is None:
            return compiled
        if key not in self._controllers:
            self._controllers[key] = compile_objective(self._objectives[key], backend=self.backend,
                                                       cache_dir=self.cache_dir, precision=self.precision)
        return self._controllers[key]

    def _compile(self, objective) -> CompiledObjective | None:
        if objective is None:
            return None
        try:
            return compile_objective(objective, backend=self.backend, cache_dir=self.cache_dir)
        except DerivationError:  # e.g. the target human now follows a background car
            return None

    def _objective(self, world: World | None):
        """The objective in the world's topology (None: cars overlapping)."""
        objective = self.objective
        if world is not None:
            lanes = {n: int(lane) for n, lane in zip(world.names, world.lane)}
            positions = {n: float(p) for n, p in zip(world.names, world.p)}
            try:
                objective = self.objective.for_topology(lanes=lanes, positions=positions)
            except ObjectiveError:  # cars overlapping: a collision, no derivation to use
                return None
        return objective


class CbfController:
    """Computes the robots' accelerations for a scenario's constraints.

    Parameters
    ----------
    scenario : Scenario
        The objective (its constraints are the same in every topology).
    backend : {"c", "python"}
        Generated code used for A and b.
    cache_dir : path, optional
        cbfgen's compile cache.
    qp : {"clarabel", "c"}
    x : (3N,) float64 array, optional
        The state vector to read (C-contiguous; a row of a batch's state matrix).
    precision : {"double", "single"}, optional
        Of the robots' A, b and C QP (default: the scenario's own); ψ is always the double
        build's (see the module).
    """

    def __init__(self, scenario: Scenario, backend: str = "c", cache_dir=None, qp: str = "clarabel",
                 x: np.ndarray | None = None, topologies: "TopologyCache | None" = None,
                 precision: str | None = None):
        if qp not in ("clarabel", "c") or (qp == "c" and backend != "c"):
            raise ValueError("qp must be 'clarabel', or 'c' with the C backend")
        self.scenario = scenario
        self.backend = backend
        self.qp_solver = qp
        self.cache_dir = cache_dir
        self.topologies = topologies or TopologyCache(scenario.build(), backend, cache_dir, precision)
        base = self.objective = self.topologies.objective
        self.nu = len(base.control_symbols())
        self.nc = len(base.constraints)
        self.weights = np.array([k.weight for k in base.costs], dtype=float)  # the same in every topology
        self.cost_c = np.zeros(len(self.weights) * self.nu)
        self.cost_d = np.zeros(len(self.weights))
        self._cost_terms = (self.cost_c.reshape(len(self.weights), self.nu), self.cost_d)
        self.u = np.zeros(self.nu)
        self._qp: CbfQp | None = None  # Clarabel's, made on first use
        # x may be a row of a batch's state matrix, which the core fills for every trial at once.
        self.x = np.zeros(3 * len(base.cars)) if x is None else x
        self.theta = np.array([p.default for p in base.params], dtype=float)
        self.A = np.zeros(self.nc * self.nu)
        self.b = np.zeros(self.nc)
        self.psi_values = np.zeros(self.nc)
        self._A2 = self.A.reshape(self.nc, self.nu)
        self._by_topology: dict[tuple | None, tuple | None] = {}
        self.compiles = 0  # topologies this controller has used
        self.current: CompiledObjective | None = None  # the robots' build (single or double)
        self.measure: CompiledObjective | None = None  # the double build ψ comes from
        self._setup = self._values = None
        self._control = self._cost = None
        self._base = self._compiled_for(None, None)  # ψ of the declared topology, always there
        self._use(self._base)

    def _compiled_for(self, world: World | None, key: tuple | None):
        if key not in self._by_topology:
            compiled = self.topologies.get(world, key)
            entry = None
            if compiled is not None:
                self.compiles += 1
                robots = self.topologies.controller(world, key)  # compiled itself in double
                setup, values = compiled.bind(self.x, self.theta, self.A, self.b, self.psi_values)
                if robots is not compiled:  # a single build's A, b (into the same arrays); ψ stays double
                    setup, _ = robots.bind(self.x, self.theta, self.A, self.b, np.zeros(self.nc))
                entry = (robots, setup, values,
                         robots.bind_control(self.x, self.theta, self.u) if self.qp_solver == "c" else None,
                         robots.bind_cost(self.x, self.theta, self.cost_c, self.cost_d)
                         if robots.nk and self.qp_solver == "clarabel" else None, compiled)
            self._by_topology[key] = entry
        return self._by_topology[key]

    @property
    def qp(self) -> CbfQp:
        """The Clarabel QP (docs/design.md §4), created once, on first use."""
        if self._qp is None:
            self._qp = CbfQp(self.nu, self.nc, self.objective.limits, self.objective.dt,
                             weights=self.weights if self.weights.size else None)
        return self._qp

    def _use(self, entry) -> None:
        self.current, self._setup, self._values, self._control, self._cost, self.measure = \
            entry if entry else (None,) * 6

    def update_topology(self, world: World, leaders: np.ndarray) -> None:
        """Switch to the derivation for the world's leader relations."""
        self._use(self._compiled_for(world, tuple(leaders.tolist())))

    def load_state(self, world: World) -> None:
        """Copy the world's p, v, a into x (the manifest's order: p, v, a of every car)."""
        x = self.x
        x[0::3], x[1::3], x[2::3] = world.p, world.v, world.a

    def control(self, v_robots: np.ndarray, u_nom: np.ndarray | None) -> QpResult | None:
        """The QP's u at the loaded state, or None when the current topology cannot be
        influenced or the state cannot be evaluated (a collision)."""
        if self._setup is None:
            return None
        if self._control is not None and u_nom is not None:  # C controller, J = ‖u − u_nom‖²
            try:
                u, status, info = self.current.control(self.x, self.theta, u_nom)
            except StateError:
                return None
            mode = ("hard", "relaxed", "fallback")[status]
            return QpResult(np.asarray(u, dtype=float), mode, float(info["max_slack"]) if mode == "relaxed" else 0.0,
                            info["iterations"])
        if self._control is not None:  # the generated C controller, J = ‖u‖²
            status, slack = self._control()
            if status < 0:
                return None
            mode = ("hard", "relaxed", "fallback")[status]
            return QpResult(self.u.copy(), mode, float(slack) if mode == "relaxed" else 0.0, 0)
        if self._setup() != 0 or (self._cost is not None and self._cost() != 0):
            return None
        return self.qp.solve(self._A2, self.b, v_robots, u_nom, finite=True,  # checked in C
                             cost=self._cost_terms if self._cost is not None else None)

    def psi_address(self) -> int | None:
        """The generated C ``<name>_psi`` that :meth:`psi` evaluates now (0 when none can be;
        None with the Python backend): what the simulator core calls for this trial."""
        if self.backend != "c":
            return None
        entry = self.measure if self._values else (self._base[-1] if self._base else None)  # the double build
        return entry.psi_address() if entry is not None else 0

    def psi(self) -> np.ndarray:
        """ψ at the loaded state (with the current topology's models; NaN where it cannot be
        evaluated). Without a usable topology, ψ of the declared one is used."""
        values = self._values or (self._base[2] if self._base else None)
        if values is None or values() != 0:
            return np.full(self.nc, np.nan)
        return self.psi_values
