"""The flow study's influence planner (docs/design.md §7: "which robots act, repositioning them first,
two-lane moves, what the others do meanwhile").

Humans are taken one at a time in index order (H1, H2, …); a human already in its assigned lane
when its turn comes needs nothing. A move across two lanes is two single-lane moves, each with
its own time budget. For the current human H, moving toward the next lane N, the cars around it
are L (its leader), F and B (the nearest cars ahead and behind it in N). Every step the planner
picks one mode from them:

``act``
    A robot among L, F, B can make the change happen: L by slowing H (the incentive and the
    front gap), F by pulling ahead and driving faster than H, B by dropping back — or the
    incentive already holds and a robot only has to open room. These robots (up to three) run
    the configuration's CBF objective through the generated C controller, with the cost
    ‖u − u_IDM‖² toward their own IDM: first only the gaps (``open``) and, once the planner's
    gaps hold, the incentive as well (``invite``), so the human is never invited into a gap the
    robots have not yet opened. The planner's gap is ℓ + :data:`GAP_M` in centre distance, more
    than the humans' own s_min = s0 + ℓ: a robot never opens a gap that only just satisfies the
    human's rule and then brakes into the merging human.
``pass``
    No robot can create the incentive from where it is, but B is a robot: B moves up past H (a
    speed command toward the spot ℓ + GAP_M + :data:`PASS_MARGIN_M` ahead of H, its own IDM
    toward its leader as an upper bound) and so becomes F.
``approach``
    The nearest robot ahead of H in N, beyond F, slows to :data:`APPROACH_DV` below H's speed
    so that H catches up with it past the cars between; it then becomes F.
``wait``
    B is faster than H and a robot follows somewhere behind it in N: the cars of N pass H until
    a robot is B.

A human for which none of these exists for :data:`NO_LEVER_GRACE_S` is skipped (reason
``no_robot``); a turn in which a single-lane step makes no progress for :data:`STEP_BUDGET_S`,
or which outlasts STEP_BUDGET_S per lane the human had to go, is skipped (``timeout``); both are
counted, and neither can hang a trial. Robots not involved drive IDM at their own desired speed;
once every human has had its turn (the first pass), each robot not involved drives IDM at the
highest desired speed of the humans in its lane. Humans leave their assigned lanes again by their
own rule, so with :data:`FURTHER_PASSES` the planner then makes further passes, in index order,
over the humans not in their assigned lane (their moves and skips are counted apart). Every
acting robot's acceleration is also capped by a guard IDM toward its own leader, whatever the QP
returns (a relaxed QP may trade a robot's own gap for the others). The guard is a cap, not a
driver: the simulator core's IDM (:class:`RobotGuard`) with only the interaction term (no desired
speed), the robot's a_max, the headway :data:`GUARD_T` and s* floored at 0 (:data:`GUARD_FORM`).

The controller is given the robots' applied accelerations and, for the humans, their model
acceleration with the nominal parameters rather than the noisy measured one (see
:class:`~.flow_qps.PlannerQPs`).
The acting robots' QPs of a step are solved for all trials at once, one generated
``<name>_control_batch_theta`` call per configuration shape (:mod:`.flow_qps`).
"""
from __future__ import annotations

import math
import weakref

import numpy as np

from cbfgen.roles.shapes import theta_rows
from cbfgen.sim.core import NO_FREE_ROAD, idm_acceleration
from cbfgen.studies.flow.batch import ROBOT_A_MAX, ROBOT_A_MIN, ROBOT_IDM, FlowBatch, FlowView, run_flow_batch
from cbfgen.studies.flow.draws import ELL, FlowTrial
from cbfgen.studies.flow.objectives import Shape, build_objective, theta_values
from cbfgen.studies.flow.qps import Bound, PlannerQPs, shared_shapes

__all__ = ["InfluencePlanner", "RobotGuard", "guard_at", "run_influence", "GAP_M", "STEP_BUDGET_S",
           "INCENTIVE_MARGIN", "SKIP_REASONS", "GUARD_T", "GUARD_FORM"]

#: The planner's bumper gap ahead of and behind the human in the next lane (m); s_gap = ℓ + GAP_M.
GAP_M = 10.0
#: The acting robots' own bumper gap to their leaders, a hard CBF constraint (m).
OWN_GAP_M = 4.0
#: Added to the human's Δv_th in the incentive (m/s): its speed is noisy, the rule is a threshold.
INCENTIVE_MARGIN = 0.5
#: Time budget of one single-lane move (s); a two-lane move has two.
STEP_BUDGET_S = 20.0
#: Robot speed limit (m/s, docs/design.md §4): a robot F cannot invite a human faster than this − Δv.
V_MAX_ROBOT = 35.0
#: The pass: the robot's target is this far beyond the planner's front gap (m); its speed
#: command approaches at most REL_MAX faster or slower than H, with gains K_P (1/s), K_V (1/s).
PASS_MARGIN_M = 3.0
REL_MAX = 6.0
K_P, K_V = 0.3, 1.0
#: The comfortable braking of a robot's own speed commands (m/s²): the normal b_max.
COMFORT_BRAKE = 2.0
#: The approach: the robot ahead slows to this below H's speed (m/s), if within reach (m).
APPROACH_DV = 4.0
APPROACH_RANGE_M = 0.5 * APPROACH_DV * STEP_BUDGET_S
#: The wait: the robot behind must be within this distance (m) and B faster by WAIT_DV (m/s).
WAIT_RANGE_M = 150.0
WAIT_DV = 1.0
#: After the first pass, further passes over the humans not in their assigned lanes.
FURTHER_PASSES = True
#: How long a human with no lever at all waits for its neighbours to change before it is skipped (s).
NO_LEVER_GRACE_S = 2.0
#: The guard on every acting robot: IDM toward its own leader with this headway (s), ...
GUARD_T = 0.8
#: ... with the paper's s* floored at 0 (the core's "nonnegative" form): behind a leader pulling
#: away s* = s0 + v T + v Δv/(2√(ab)) turns negative, and its square would make the guard brake
#: the robot hard for no reason. (IDM's standard form floors s* at s0 instead: a tighter cap that
#: changes the study's numbers, docs/studies-flow.md.)
GUARD_FORM = "nonnegative"

SKIP_REASONS = ("no_robot", "timeout")


def _guard_idm():
    """The guard's IDM parameters after v: v0 (none: only the interaction term, a cap must not
    depend on a desired speed), T, s0, a_max, b_max, δ: the robots' normal s0 and b_max with
    their own a_max, so that free road gives ROBOT_A_MAX."""
    return NO_FREE_ROAD, GUARD_T, ROBOT_IDM.s0, ROBOT_A_MAX, ROBOT_IDM.b_max, ROBOT_IDM.delta


def guard_at(sim: FlowView, r: int) -> float:
    """The upper bound on robot r's acceleration at the state of ``sim`` (anything with ``p``,
    ``v`` and ``leader`` lists), one core call: what :class:`RobotGuard` gives, for checks."""
    j = sim.leader[r]
    gap = sim.p[j] - sim.p[r] - ELL if j >= 0 else math.nan  # NaN: no leader
    if gap <= 0.0:  # touching: IDM divides by the gap
        return ROBOT_A_MIN
    v_lead = sim.v[j] if j >= 0 else 0.0
    return float(idm_acceleration([sim.v[r]], *_guard_idm(), gap=[gap], v_lead=[v_lead], form=GUARD_FORM)[0])


class RobotGuard:
    """The guard of a batch's robots: the core's IDM toward each robot's leader (v0 =
    :data:`~cbfgen.sim.core.NO_FREE_ROAD`, headway :data:`GUARD_T`, :data:`GUARD_FORM`), for every
    robot of every trial in one bound core call per step, made when the step first asks for one
    (:meth:`of` gives the batch's one instance, shared by its planners); a robot touching its
    leader gets ROBOT_A_MIN (IDM divides by the gap)."""

    _shared: "weakref.WeakKeyDictionary[FlowBatch, RobotGuard]" = weakref.WeakKeyDictionary()

    def __init__(self, batch: FlowBatch):
        traffic = batch.traffic
        cars = np.where(batch.robot, np.arange(traffic.N)[None, :], -1).astype(np.intc)  # humans: skipped
        # (nothing here refers to the batch itself, so that :meth:`of`'s entry goes with it)
        self._idm = traffic.bind_idm_cars(cars, *_guard_idm(), form=GUARD_FORM)
        self._k, self._rows = -1, []

    @classmethod
    def of(cls, batch: FlowBatch) -> "RobotGuard":
        """The batch's guard, made on first use."""
        guard = cls._shared.get(batch)
        if guard is None:
            guard = cls._shared[batch] = cls(batch)
        return guard

    def __call__(self, sim: FlowView, r: int) -> float:
        """Robot r's guard in the trial of ``sim`` at its step."""
        j = sim.leader[r]
        if j >= 0 and sim.p[j] - sim.p[r] - ELL <= 0.0:
            return ROBOT_A_MIN
        if self._k != sim.k:  # this step's state (the core's leaders are the views')
            self._rows, self._k = self._idm().tolist(), sim.k
        return self._rows[sim.b][r]


class InfluencePlanner:
    """One trial's robots for :func:`~cbfgen.studies.flow.batch.run_flow_batch` (``prepare(view)``,
    then ``planner(view, u)`` every step); see the module docstring.

    Parameters
    ----------
    trial : FlowTrial
    sim : FlowView
        The trial it drives (for the car indices).
    qps : PlannerQPs
        Where its acting robots' QPs go (shared by the batch's planners; it calls
        :meth:`settle` with each result).
    cache_dir : path, optional
        The compile cache (see :func:`cbfgen.build.compile_objective`).
    """

    def __init__(self, trial: FlowTrial, sim: FlowView, qps: PlannerQPs, cache_dir=None):
        self.trial, self.dt, self.qps = trial, sim.dt, qps
        self.target = {i: trial.assigned[sim.names[i]] for i in sim.humans}
        self._order = sorted(sim.humans, key=lambda i: int(sim.names[i][1:]))  # H1, H2, …
        self.queue = list(self._order)
        self.passes, self.moved_later, self.skips_later = 0, 0, 0
        self.current, self.turn_start, self.step_start, self.step_lane = None, 0.0, 0.0, 0
        self.moved, self.skips = 0, dict.fromkeys(SKIP_REASONS, 0)
        self.turns, self.turn_lanes = 0, 0  # first-pass turns begun (the human outside its lane)
        self.done_at, self.relaxed_steps, self.qp_steps = None, 0, 0
        self.modes: dict[str, int] = {}
        self._compiled = shared_shapes(shape_objective, sim.dt, cache_dir)
        self._bounds: dict[tuple, Bound | None] = {}  # configuration -> its QP (see _act)
        self._lane_v0 = None
        self.no_lever_since = None
        self.guard = RobotGuard.of(sim.batch)

    # -- whose turn ------------------------------------------------------------------------
    def _advance(self, sim: FlowView, t: float) -> None:
        while True:
            if self.current is None:
                if not self.queue:
                    if self.done_at is None:
                        self.done_at = t
                    if not FURTHER_PASSES:
                        return
                    # Humans leave their assigned lanes by their own rule: a further pass, in
                    # index order, over those not in it (counted apart from the first pass).
                    self.queue = [i for i in self._order if sim.lane[i] != self.target[i]]
                    if not self.queue:
                        return
                    self.passes += 1
                h = self.queue.pop(0)
                if sim.lane[h] == self.target[h]:
                    continue
                self.current, self.turn_start, self.step_start, self.step_lane = h, t, t, sim.lane[h]
                self.turn_lanes = abs(sim.lane[h] - self.target[h])  # lanes to go when the turn began
                self.turns += not self.passes
            h = self.current
            if sim.lane[h] == self.target[h]:
                if self.passes:
                    self.moved_later += 1
                else:
                    self.moved += 1
                self.current = None
                continue
            to_go = abs(sim.lane[h] - self.target[h])
            if to_go < abs(self.step_lane - self.target[h]):  # one lane closer: a new step
                self.step_lane, self.step_start = sim.lane[h], t
            # A step that makes no progress in STEP_BUDGET_S ends the turn, and so does the whole
            # turn outlasting one budget per lane it had to go: a human that moves back and
            # forth between lanes by its own rule cannot hold the planner (and the humans
            # behind it in the order) for the rest of the run.
            if t - self.step_start > STEP_BUDGET_S or t - self.turn_start > STEP_BUDGET_S * self.turn_lanes:
                self._skip("timeout")
                continue
            return

    def _skip(self, reason: str) -> None:
        if self.passes:
            self.skips_later += 1
        else:
            self.skips[reason] += 1
        self.current, self.no_lever_since = None, None

    # -- the robots ------------------------------------------------------------------------
    def prepare(self, sim: FlowView) -> None:
        """Before the robots' nominal IDM of this step is computed: whose turn it is, and (after
        the first pass) each robot's nominal speed, the top desired speed of its lane's humans."""
        t = sim.t
        self._advance(sim, t)
        if self.done_at is not None:
            if self._lane_v0 is None or sim.changes and sim.changes[-1][0] > self._lane_v0[0]:
                self._lane_v0 = (t, self._top_speeds(sim))
                for r in sim.robots:
                    sim.v0_nominal[r] = self._lane_v0[1].get(sim.lane[r], sim.desired[r])

    def __call__(self, sim: FlowView, u: list) -> None:
        """``u`` holds every robot's IDM at its nominal speed; the acting robots' are replaced."""
        while self.current is not None and not self._influence(sim, u):
            self._advance(sim, sim.t)

    @staticmethod
    def _top_speeds(sim: FlowView) -> dict[int, float]:
        top: dict[int, float] = {}
        for i in sim.humans:
            top[sim.lane[i]] = max(top.get(sim.lane[i], -math.inf), sim.desired[i])
        return top

    def _influence(self, sim: FlowView, u: list) -> bool:
        """Set the acting robots' u for the current human; False if it is skipped now."""
        h = self.current
        lane = sim.lane[h]
        nxt = lane + (1 if self.target[h] > lane else -1)
        L = sim.leader[h]
        F, B = sim.neighbours(h, nxt)
        robot = sim.is_robot.__getitem__  # False for −1 (no car)
        dv = sim.dv_th[h] + INCENTIVE_MARGIN  # the human's true threshold: the model's Δv_th
        v_h = sim.v[h]
        natural = F >= 0 and sim.v[F] - v_h - dv >= 0.0  # the incentive holds already
        if robot(L) or (robot(F) and v_h + dv <= V_MAX_ROBOT) or (natural and robot(B)):
            self._mode("act")
            self.no_lever_since = None
            # The nominal commands that make the change happen, which the CBF objective then
            # keeps safe: L drives at the speed H must have for the incentive (H's IDM follows
            # it down), F at the speed that gives it.
            v_goal = (sim.v[F] if F >= 0 else sim.desired[h]) - dv - INCENTIVE_MARGIN
            if robot(L):
                sim.drive_idm(L, max(min(v_goal, sim.desired[L]), 5.0))
            if robot(F):
                sim.drive_idm(F, min(V_MAX_ROBOT, max(sim.desired[F], v_h + dv + INCENTIVE_MARGIN)))
            self._act(sim, u, h, L, F, B)
            return True
        if robot(B) and v_h + dv <= V_MAX_ROBOT:
            self._mode("pass")
            self.no_lever_since = None
            target = sim.p[h] + ELL + GAP_M + PASS_MARGIN_M
            rel = max(-REL_MAX, min(REL_MAX, K_P * (target - sim.p[B])))
            v_ref = min(V_MAX_ROBOT, v_h + rel)
            cmd = max(-COMFORT_BRAKE, min(ROBOT_A_MAX, K_V * (v_ref - sim.v[B])))
            u[B] = min(cmd, self.guard(sim, B))
            return True
        ahead = [j for j in sim.lane_cars(nxt) if sim.p[j] > sim.p[h]]  # front to back
        near = [j for j in reversed(ahead) if robot(j)]
        if near and sim.p[near[0]] - sim.p[h] <= APPROACH_RANGE_M and v_h + dv <= V_MAX_ROBOT:
            self._mode("approach")
            self.no_lever_since = None
            sim.drive_idm(near[0], max(v_h - APPROACH_DV, 5.0))
            return True
        behind = [j for j in sim.lane_cars(nxt) if sim.p[j] <= sim.p[h] and robot(j)
                  and sim.p[h] - sim.p[j] <= WAIT_RANGE_M]
        if B >= 0 and behind and sim.v[B] > v_h + WAIT_DV:
            self._mode("wait")
            self.no_lever_since = None
            return True
        # No lever now: the neighbours of a human change (its own lane changes, the others'),
        # so it waits NO_LEVER_GRACE_S before it is skipped.
        if self.no_lever_since is None:
            self.no_lever_since = sim.t
        if sim.t - self.no_lever_since < NO_LEVER_GRACE_S:
            self._mode("none")
            return True
        self._skip("no_robot")
        return False

    def _mode(self, name: str) -> None:
        self.modes[name] = self.modes.get(name, 0) + 1

    def _act(self, sim: FlowView, u: list, h: int, L: int, F: int, B: int) -> None:
        robot = sim.is_robot.__getitem__  # False for −1 (no car)
        LL = sim.leader[L] if robot(L) else -1
        FL = sim.leader[F] if F >= 0 else -1
        front_on = F >= 0 and (robot(F) or robot(L))
        back_on = B >= 0 and (robot(B) or (robot(F) and sim.is_human[B]))
        s_gap = ELL + GAP_M
        opened = ((not front_on or sim.p[F] - sim.p[h] >= s_gap)
                  and (not back_on or sim.p[h] - sim.p[B] >= s_gap))
        # The configuration (its shape, cars, θ) is a function of these cars and of ``opened``
        # alone (the kinds and the humans' parameters are fixed): bound once per trial, not per step.
        key = (h, L, F, B, LL, FL, opened)
        if key not in self._bounds:
            self._bounds[key] = self._configure(sim, h, L, F, B, LL, FL, front_on, back_on, opened)
        bound = self._bounds[key]
        if bound is not None:
            # Its u_nom is u at the end of this step's planning: the acting robots' entries are
            # the drive_idm commands set above (written into u before the QPs are solved) and
            # nothing else writes them.
            self.qps.add(self, sim, bound)

    def _configure(self, sim: FlowView, h: int, L: int, F: int, B: int, LL: int, FL: int, front_on: bool,
                   back_on: bool, opened: bool) -> Bound | None:
        """The QP of this configuration (None: no constraint on, no acting robot or no code)."""
        robot = sim.is_robot.__getitem__  # False for −1 (no car)
        ids = {role: j for role, j in (("H", h), ("L", L), ("LL", LL), ("F", F), ("FL", FL), ("B", B)) if j >= 0}
        kinds = {}
        for role, j in ids.items():
            if robot(j) and role in ("L", "F", "B"):
                kinds[role] = "robot"
            elif sim.is_human[j] and role in ("H", "F", "B"):
                kinds[role] = "human"
            else:
                kinds[role] = "background"
        cons = [c for c, on in (("front", front_on), ("back", back_on),
                                ("incentive", opened and (robot(F) or robot(L))),
                                ("own_L", "LL" in ids and kinds.get("L") == "robot"),
                                ("own_F", "FL" in ids and kinds.get("F") == "robot"),
                                ("own_B", F >= 0 and kinds.get("B") == "robot")) if on]
        acting = [ids[r] for r in ("L", "F", "B") if kinds.get(r) == "robot"]
        if not cons or not acting:
            return None
        order = tuple(r for r in ("H", "L", "LL", "F", "FL", "B") if r in ids)
        shape = Shape(tuple((r, kinds[r]) for r in order), tuple(cons))
        return self._bind(sim, shape, ids, order, h)

    def settle(self, sim: FlowView, bound: Bound, out: list, status: int, u) -> None:
        """Apply a deferred QP's result (``status`` 0 hard, 1 relaxed, 2 fallback) to this
        trial's row ``u``: each acting robot's u, capped by its guard."""
        self.qp_steps += 1
        self.relaxed_steps += status != 0
        for j, value in zip(bound.controls, out):
            u[j] = min(value, self.guard(sim, j))

    def _bind(self, sim: FlowView, shape: Shape, ids: dict, order: tuple, h: int) -> Bound | None:
        compiled = self._compiled.get(shape)  # None: no robot can influence a constraint here
        if compiled is None:
            return None
        desired = {r: sim.desired[ids[r]] for r, k in shape.kinds if k == "human"}
        values = theta_values(desired, s_gap=ELL + GAP_M, dv=sim.dv_th[h] + INCENTIVE_MARGIN,
                              s_own=ELL + OWN_GAP_M, v_free=sim.desired[h])
        theta = theta_rows(compiled, values)[0]
        by_role = {f"u_{r}": ids[r] for r in order}
        controls = tuple(by_role[name] for name in compiled.manifest["controls"])
        return Bound.at(compiled, [ids[r] for r in order], theta, controls, sim.b, sim.batch.traffic.p.shape)


def shape_objective(dt: float, shape: Shape):
    """The objective of a configuration shape at step ``dt``."""
    # Positions only fix who follows whom in the objective; these give the relations the
    # roles mean (LL ahead of L ahead of H; FL ahead of F ahead of B).
    canonical = {"H": 0.0, "L": 30.0, "LL": 60.0, "F": 20.0, "FL": 50.0, "B": -20.0}
    return build_objective(shape, canonical, dt).build()


def run_influence(trials: list[FlowTrial], seeds: list[int], horizon_s: float = 120.0, dt: float = 0.01,
                  cache_dir=None, qp: str = "c") -> list[dict]:
    """The trials with influence (the planner of this module, one per trial, in lockstep on
    the core; their QPs solved together, :mod:`.flow_qps`); each trial's noise stream is its
    counterfactual's for the same seed. ``qp`` is ``"c"`` (the generated C controller, the
    study's default) or ``"clarabel"`` (Clarabel on the generated A, b, docs/design.md §4's reference)."""
    planners, qps = [], PlannerQPs(qp, dt)

    def planner(trial: FlowTrial, view: FlowView) -> InfluencePlanner:
        planners.append(InfluencePlanner(trial, view, qps, cache_dir))
        return planners[-1]

    batch, results = run_flow_batch(trials, seeds, planner, horizon_s, dt, settle=qps)
    for view, planner_, result in zip(batch.views, planners, results):
        view.refresh()
        result.update(_planner_counts(planner_, view))
    return results


def _planner_counts(planner: InfluencePlanner, sim: FlowView) -> dict:
    first_pass = planner.passes == 0 and planner.done_at is None  # still running at the end
    # turns = moved + skipped + unfinished; not_reached: humans outside their lane whose first-
    # pass turn never came.
    unfinished = int(first_pass and planner.current is not None)
    not_reached = sum(sim.lane[i] != planner.target[i] for i in planner.queue) if first_pass else 0
    return dict(moved=planner.moved, skipped=sum(planner.skips.values()), turns=planner.turns,
                unfinished=unfinished, **{f"skipped_{r}": n for r, n in planner.skips.items()},
                not_reached=not_reached, relaxed_steps=planner.relaxed_steps, qp_steps=planner.qp_steps,
                done_at_s=planner.done_at, modes=dict(planner.modes), passes=planner.passes,
                moved_later=planner.moved_later, skipped_later=planner.skips_later)
