"""Traffic-flow optimisation (paper §V-A, DESIGN §7): the trial draws, the lane assignment, the
no-influence counterfactual and the metrics.

A trial is three lanes, each with 1–3 robots and 1–3 humans in random order. Every car draws a
desired speed U(25, 40); humans also a lane-change threshold Δv_th U(2, 5) and the IDM noise of
DESIGN §7 (their lane-change space threshold is their s0, a bumper gap, so s_min = s0 + ℓ).
At the start, each lane's cars are spaced at their IDM equilibrium gaps and all drive at the
lowest desired speed among the cars at or ahead of them. One-dimensional k-means (k = 3) on the
humans' desired speeds assigns lanes, the fastest cluster to lane 1 (the leftmost).

The counterfactual (robots driving IDM at their own desired speeds, humans changing lanes by
their own rule) and the metrics are here, and :func:`run_influence` is a first version of the
influence: one human at a time, the robots around it only, no repositioning, the generated C
controller (each configuration shape is compiled once and shared across trials, its values
passed as θ). Known weaknesses, for the next step: a human with no robot around is skipped
(robots should first move into place), and lane changes into a space of s0 + ℓ (DESIGN §7: the threshold is s0 as a bumper gap) cause rear
collisions in both conditions, which are counted.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.vq import kmeans2

from ..model import CAR_LENGTH_M, IDM, Kind, SimulationSpec
from ..sim.lanes import apply_lane_changes, decide_lane_changes
from ..sim.world import HUMAN, ROBOT, World, idm_acceleration

__all__ = ["FlowCar", "FlowTrial", "draw_trial", "assign_lanes", "equilibrium_gap", "world_of",
           "run_counterfactual", "flow_metrics"]

LANES = 3
ELL = CAR_LENGTH_M


@dataclass(frozen=True)
class FlowCar:
    name: str
    kind: Kind
    lane: int
    p: float
    v: float
    desired: float  # the desired speed drawn for the car (m/s)
    dv_th: float = float("nan")  # humans: lane-change speed threshold (m/s)
    idm: IDM = field(default_factory=IDM.normal)  # humans: the true, noisy parameters

    @property
    def s_min(self) -> float:
        """The lane-change space threshold: s0 as a bumper gap, in centre distance (DESIGN §7)."""
        return self.idm.s0 + ELL


@dataclass(frozen=True)
class FlowTrial:
    cars: tuple[FlowCar, ...]
    assigned: dict  # human name -> assigned lane


#: The speed ratio v/v0 at which the equilibrium gap is capped. The gap grows without bound as v
#: approaches v0 (a car at its own desired speed follows no one); at 0.95 it is 2.3 s*.
EQUILIBRIUM_RATIO_CAP = 0.95


def equilibrium_gap(v: float, idm: IDM) -> float:
    """The bumper gap at which this IDM driver keeps speed v behind a leader at the same speed
    (capped at the ratio :data:`EQUILIBRIUM_RATIO_CAP`)."""
    ratio = min(v / idm.v0, EQUILIBRIUM_RATIO_CAP)
    return (idm.s0 + v * idm.T) / np.sqrt(1.0 - ratio**idm.delta)


def _noisy_idm(desired: float, rng: np.random.Generator) -> IDM:
    n = IDM.normal()
    return IDM(v0=desired + rng.normal(0.0, 2.0), T=max(n.T + rng.normal(0.0, 0.1), 0.1),
               s0=max(n.s0 + rng.normal(0.0, 0.2), 0.0), a_max=max(n.a_max + rng.normal(0.0, 0.1), 0.1),
               b_max=max(n.b_max + rng.normal(0.0, 0.1), 0.1))


def draw_trial(rng: np.random.Generator) -> FlowTrial:
    """One trial's cars (draws in a fixed order from ``rng``) and its lane assignment."""
    cars: list[FlowCar] = []
    counts = {"robot": 0, "human": 0}
    for lane in range(1, LANES + 1):
        kinds = ["robot"] * int(rng.integers(1, 4)) + ["human"] * int(rng.integers(1, 4))
        order = rng.permutation(len(kinds))
        p, v_lane = 0.0, np.inf
        for position, index in enumerate(order):
            kind = kinds[index]
            counts[kind] += 1
            name = f"{'R' if kind == 'robot' else 'H'}{counts[kind]}"
            desired = float(rng.uniform(25.0, 40.0))
            if kind == "human":
                idm, dv_th = _noisy_idm(desired, rng), float(rng.uniform(2.0, 5.0))
            else:
                idm, dv_th = IDM.normal(v0=desired), float("nan")
            v_lane = min(v_lane, desired)  # stuck behind the slowest car at or ahead of it
            if position > 0:
                p -= ELL + equilibrium_gap(v_lane, idm)
            cars.append(FlowCar(name, Kind.HUMAN if kind == "human" else Kind.ROBOT, lane, float(p),
                                float(v_lane), desired, dv_th, idm))
    return FlowTrial(tuple(cars), assign_lanes(cars, rng))


def assign_lanes(cars, rng: np.random.Generator) -> dict:
    """k-means (k = 3) on the humans' desired speeds; the fastest cluster goes to lane 1."""
    humans = [c for c in cars if c.kind is Kind.HUMAN]
    speeds = np.array([c.desired for c in humans])
    k = min(LANES, len(np.unique(speeds)))
    centroids, labels = kmeans2(speeds, k, minit="++", seed=rng)
    rank = {int(cluster): lane for lane, cluster in enumerate(np.argsort(-centroids), start=1)}
    return {c.name: rank[int(label)] for c, label in zip(humans, labels)}


def world_of(trial: FlowTrial) -> World:
    """The simulator's world for a trial (humans with their true parameters)."""
    return World.of_cars(trial.cars, LANES, ELL)


def flow_metrics(world: World, trial: FlowTrial) -> tuple[float, float]:
    """Mean speed of all cars, and mean (desired − actual) speed of the humans."""
    humans = world.kind == HUMAN
    desired = np.array([c.desired for c in trial.cars])
    return float(world.v.mean()), float(np.mean(desired[humans] - world.v[humans]))


class _Stepper:
    """Phase 2 of a flow tick: the lane changes decided on the state at t (applied in car order),
    the motion, the new leaders, and the collisions counted once per touching pair."""

    def __init__(self, spec: SimulationSpec):
        self.spec, self.collisions, self.colliding = spec, 0, set()

    def step(self, world: World, acc: np.ndarray, t: float, dt: float) -> np.ndarray:
        apply_lane_changes(world, decide_lane_changes(world, t, self.spec), t + dt)
        acc = np.where(world.v + acc * dt < 0.0, -world.v / dt, acc)  # cars stop, never reverse
        world.p = world.p + world.v * dt + 0.5 * acc * dt * dt
        world.v = world.v + acc * dt
        world.a = acc
        now = world.colliding_pairs()
        self.collisions += len(now - self.colliding)
        self.colliding = now
        return world.leaders()


def run_counterfactual(trial: FlowTrial, seed: int, horizon_s: float = 120.0, dt: float = 0.01,
                       record_every: int = 100) -> dict:
    """The trial without influence: robots drive IDM at their own desired speeds, humans change
    lanes by their own rule (with the incentive). Acceleration noise N(0, 0.2) on the humans."""
    world = world_of(trial)
    rng = np.random.default_rng(seed)
    spec = SimulationSpec(horizon_s=horizon_s, incentive=True)
    robots = np.flatnonzero(world.kind == ROBOT)
    humans = world.human_idx
    robot_v0 = np.array([trial.cars[i].desired for i in robots])
    mean_speed = [world.v.mean()]
    start = flow_metrics(world, trial)
    leaders = world.leaders()
    stepper = _Stepper(spec)
    for k in range(int(round(horizon_s / dt))):
        acc = np.zeros(world.n)
        acc[humans] = world.human_accelerations(leaders) + rng.normal(0.0, 0.2, humans.size)
        acc[robots] = _robot_idm(world, robots, leaders, robot_v0)
        leaders = stepper.step(world, acc, k * dt, dt)
        if (k + 1) % record_every == 0:
            mean_speed.append(world.v.mean())
    end = flow_metrics(world, trial)
    return {"mean_speed_t0": start[0], "speed_gap_t0": start[1], "mean_speed_end": end[0],
            "speed_gap_end": end[1], "collisions": stepper.collisions, "mean_speed_curve": mean_speed,
            "in_assigned_lane": float(np.mean([world.lane[world.names.index(h)] == lane
                                               for h, lane in trial.assigned.items()]))}


# -- influence ----------------------------------------------------------------------------------
#: How long the robots try to move one human before it is skipped (s).
PER_HUMAN_BUDGET_S = 30.0
#: Poles of the flow objectives: gaps (b = 3) and the incentive (b = 2).
GAP_POLES = (1.0, 2.0, 3.0)
SPEED_POLES = (1.0, 2.0)


def _neighbours(world: World, i: int, lane: int) -> tuple[int, int]:
    return world.lane_neighbours(i, lane)


def configuration(world: World, trial: FlowTrial, h: int, target: int):
    """The cars of the objective that moves human h one lane toward ``target``: h, its leader,
    the nearest cars ahead (F) and behind (B) in the next lane and F's leader; the robots among
    h's leader, F and B (up to three) are the ones that act."""
    lane = int(world.lane[h])
    next_lane = lane + (1 if target > lane else -1)
    leaders = world.leaders()
    front, back = _neighbours(world, h, next_lane)
    members = [h]
    for j in (int(leaders[h]), front, back, int(leaders[front]) if front >= 0 else -1):
        if j >= 0 and j not in members:
            members.append(j)
    acting = [j for j in (int(leaders[h]), front, back) if j >= 0 and world.kind[j] == ROBOT]
    return next_lane, front, back, sorted(members), sorted(set(acting))


def objective_for(world: World, trial: FlowTrial, h: int, front: int, back: int, members, acting):
    """A scenario for this configuration, built in code, and its θ.

    Cars get roles for names (H the human, L its leader, F and B ahead and behind in the next
    lane, FL F's leader) and lanes relative to the human (its lane is 1, the next is 2), and the
    human's thresholds and every human's desired speed are parameters: the generated code then
    depends only on the configuration's shape, so it is compiled once and shared by every trial.
    θ holds the humans' nominal, noise-free values (the true ones stay unknown to the controller).
    """
    from ..dsl import Scenario

    lane, next_lane = int(world.lane[h]), int(world.lane[front if front >= 0 else back])
    leaders = world.leaders()
    role = {h: "H"}
    if leaders[h] >= 0:
        role[int(leaders[h])] = "L"
    if front >= 0:
        role[front] = "F"
        if leaders[front] >= 0:
            role[int(leaders[front])] = "FL"
    if back >= 0:
        role[back] = "B"
    sc = Scenario("flow", lanes=2, dt=0.01)
    handles, theta = {}, {}
    for j in members:
        c = trial.cars[j]
        place = dict(lane=1 if int(world.lane[j]) == lane else 2, p=float(world.p[j]), v=float(world.v[j]))
        if c.kind is Kind.HUMAN:
            handles[j] = sc.human(role[j], model=IDM.normal(), **place)
            theta[f"v0_{role[j]}"] = c.desired
        elif j in acting:
            handles[j] = sc.robot(role[j], **place)
        else:  # a robot that does not act here: constant speed in the objective's model
            handles[j] = sc.background(role[j], **place)
    me = handles[h]
    s_min = sc.param("s_min", 10.0)
    dv_th = sc.param("dv_th", 3.0)
    theta.update(s_min=trial.cars[h].idm.s0 + ELL, dv_th=trial.cars[h].dv_th)
    if front >= 0:
        sc.require("front", handles[front].p - me.p - s_min, poles=list(GAP_POLES))
        sc.require("incentive", handles[front].v - me.v - dv_th, poles=list(SPEED_POLES))
    else:
        v_free = sc.param("v_free", 35.0)  # no car ahead there: the human's own desired speed
        theta["v_free"] = trial.cars[h].desired
        sc.require("incentive", v_free - me.v - dv_th, poles=list(SPEED_POLES))
    if back >= 0:
        sc.require("back", me.p - handles[back].p - s_min, poles=list(GAP_POLES))
    del next_lane
    return sc, theta


def theta_vector(compiled, values: dict) -> np.ndarray:
    """θ in the compiled objective's order: the given values, else the defaults."""
    return np.array([values.get(p["name"], p["default"]) for p in compiled.manifest["params"]], dtype=float)


def _robot_idm(world: World, robots: np.ndarray, leaders: np.ndarray, v0: np.ndarray) -> np.ndarray:
    normal = IDM.normal()
    lead = leaders[robots]
    gap = np.where(lead >= 0, world.p[np.maximum(lead, 0)] - world.p[robots] - ELL, np.nan)
    v_lead = np.where(lead >= 0, world.v[np.maximum(lead, 0)], np.nan)
    return np.clip(idm_acceleration(world.v[robots], v0, normal.T, normal.s0, normal.a_max, normal.b_max,
                                    normal.delta, gap, v_lead), -4.0, 2.0)


def run_influence(trial: FlowTrial, seed: int, horizon_s: float = 120.0, dt: float = 0.01,
                  record_every: int = 100, cache_dir=None) -> dict:
    """The trial with influence: humans are taken one at a time in index order; the robots
    around the current one (its leader, and the nearest cars ahead and behind in the next lane
    toward its assigned lane, when they are robots) run the CBF objective that opens the gap and
    makes the lane faster, through the generated C controller; the human changes lanes by its
    own rule. A human not moved within PER_HUMAN_BUDGET_S, or with no robot around, is skipped.
    The other robots drive IDM at their desired speeds; once every human has been handled, each
    robot drives IDM at the highest desired speed of the humans in its lane. The noise stream is
    the counterfactual's (same seed, same draws per step)."""
    from ..build import StateError, compile_objective
    from ..errors import ObjectiveError

    world = world_of(trial)
    rng = np.random.default_rng(seed)
    spec = SimulationSpec(horizon_s=horizon_s, incentive=True)
    robots = np.flatnonzero(world.kind == ROBOT)
    humans = world.human_idx
    desired = np.array([c.desired for c in trial.cars])
    queue = [i for i in humans]  # index order: H1, H2, … as drawn
    current, started, config_key, compiled, acting = None, 0.0, None, None, []
    moved = skipped = no_robot = relaxed_steps = 0
    mean_speed = [world.v.mean()]
    start = flow_metrics(world, trial)
    leaders = world.leaders()
    stepper = _Stepper(spec)
    done_at = None
    for k in range(int(round(horizon_s / dt))):
        t = k * dt
        while current is None and queue:
            h = queue.pop(0)
            if world.lane[h] != trial.assigned[world.names[h]]:
                current, started, config_key = h, t, None
        if current is not None:
            if world.lane[current] == trial.assigned[world.names[current]]:
                moved += 1
                current = None
            elif t - started > PER_HUMAN_BUDGET_S:
                skipped += 1
                current = None
        if current is None and not queue and done_at is None:
            done_at = t
        # The robots' nominal driving: IDM at their desired speed, or, once done, at the highest
        # desired speed of the humans in their lane.
        v0 = desired[robots].copy()
        if done_at is not None:
            for n, r in enumerate(robots):
                in_lane = [desired[i] for i in humans if world.lane[i] == world.lane[r]]
                if in_lane:
                    v0[n] = max(in_lane)
        acc = np.zeros(world.n)
        acc[robots] = _robot_idm(world, robots, leaders, v0)
        if current is not None:
            target = trial.assigned[world.names[current]]
            _, front, back, members, acting_now = configuration(world, trial, current, target)
            key = (current, tuple(members), tuple(acting_now), tuple(int(world.lane[j]) for j in members))
            if key != config_key:
                config_key, acting, compiled = key, acting_now, None
                if acting:
                    try:
                        sc, values = objective_for(world, trial, current, front, back, members, acting)
                        compiled = compile_objective(sc.build(), backend="c", cache_dir=cache_dir)
                        theta = theta_vector(compiled, values)
                    except ObjectiveError:  # no robot can influence it here, or cars overlap
                        compiled = None
                if compiled is None:
                    no_robot += 1
                    skipped += 1
                    current = None
            if compiled is not None and current is not None:
                x = np.column_stack([world.p[members], world.v[members], world.a[members]]).ravel()
                try:
                    u, status, _ = compiled.control(x, theta)
                    acc[acting] = u
                    relaxed_steps += status != 0
                except StateError:
                    pass  # a state the objective cannot evaluate: the robots keep their IDM
        acc[humans] = world.human_accelerations(leaders) + rng.normal(0.0, 0.2, humans.size)
        leaders = stepper.step(world, acc, t, dt)
        if (k + 1) % record_every == 0:
            mean_speed.append(world.v.mean())
    end = flow_metrics(world, trial)
    in_lane = [world.lane[world.names.index(h)] == lane for h, lane in trial.assigned.items()]
    return {"mean_speed_t0": start[0], "speed_gap_t0": start[1], "mean_speed_end": end[0],
            "speed_gap_end": end[1], "collisions": stepper.collisions, "mean_speed_curve": mean_speed,
            "in_assigned_lane": float(np.mean(in_lane)), "moved": moved, "skipped": skipped,
            "skipped_no_robot": no_robot, "relaxed_steps": relaxed_steps, "done_at_s": done_at}


# -- the study ----------------------------------------------------------------------------------
CSV_COLUMNS = ["trial", "seed", "mean_speed_t0", "mean_speed_t120", "mean_speed_t120_noinf", "speed_gap_t0",
               "speed_gap_t120", "speed_gap_t120_noinf", "skipped"]
PAPER = {"mean_speed": {"t": 3.829, "p": "< 0.001"}, "speed_gap": {"t": 7.146, "p": "< 0.0001"}, "trials": 100}


def run_flow_trial(args) -> dict:
    """One trial: its draws from SeedSequence([seed, trial]), then the influenced run and the
    counterfactual on the same noise stream."""
    seed, trial_index, horizon_s, cache_dir = args
    draw_seed, noise_seed = np.random.SeedSequence([seed, trial_index]).generate_state(2)
    trial = draw_trial(np.random.default_rng(draw_seed))
    influenced = run_influence(trial, int(noise_seed), horizon_s=horizon_s, cache_dir=cache_dir)
    alone = run_counterfactual(trial, int(noise_seed), horizon_s=horizon_s)
    return {"trial": trial_index, "seed": int(noise_seed), "humans": len(trial.assigned),
            "mean_speed_t0": influenced["mean_speed_t0"], "mean_speed_t120": influenced["mean_speed_end"],
            "mean_speed_t120_noinf": alone["mean_speed_end"], "speed_gap_t0": influenced["speed_gap_t0"],
            "speed_gap_t120": influenced["speed_gap_end"], "speed_gap_t120_noinf": alone["speed_gap_end"],
            "skipped": influenced["skipped"], "skipped_no_robot": influenced["skipped_no_robot"],
            "moved": influenced["moved"], "in_assigned_lane": influenced["in_assigned_lane"],
            "in_assigned_lane_noinf": alone["in_assigned_lane"], "collisions": influenced["collisions"],
            "collisions_noinf": alone["collisions"], "curve": influenced["mean_speed_curve"],
            "curve_noinf": alone["mean_speed_curve"]}


def run_flow_study(trials: int, seed: int, jobs: int, horizon_s: float = 120.0, cache_dir=None,
                   progress=None, executor: str = "local", scheduler: str | None = None) -> tuple[list[dict], dict]:
    """All trials (in parallel; results independent of ``jobs`` and of the executor) and the
    statistics of flow.json."""
    from .executor import map_trials
    from .stats import paired_test

    tasks = [(seed, k, horizon_s, cache_dir) for k in range(trials)]
    rows = map_trials(run_flow_trial, tasks, jobs=jobs, executor=executor, scheduler=scheduler, progress=progress)

    def col(name):
        return np.array([r[name] for r in rows], dtype=float)

    def block(metric):
        before = paired_test(col(f"{metric}_t120"), col(f"{metric}_t0"))
        against = paired_test(col(f"{metric}_t120"), col(f"{metric}_t120_noinf"))
        return {"t0": before.mean_b, "t120": before.mean_a, "mean_diff": before.mean_diff, "t": before.t,
                "p": before.p, "ci95": list(before.ci95), "cohen_dz": before.cohen_dz,
                "noinf": {"t120_noinf": against.mean_b, "mean_diff": against.mean_diff, "t": against.t,
                          "p": against.p, "ci95": list(against.ci95), "cohen_dz": against.cohen_dz}}

    humans = col("humans").sum()
    summary = {
        "trials": len(rows), "horizon_s": horizon_s, "seed": seed,
        "skipped": int(col("skipped").sum()), "skipped_no_robot": int(col("skipped_no_robot").sum()),
        "humans": int(humans),
        "in_assigned_lane": float(np.sum(col("in_assigned_lane") * col("humans")) / humans),
        "in_assigned_lane_noinf": float(np.sum(col("in_assigned_lane_noinf") * col("humans")) / humans),
        "collisions": int(col("collisions").sum()), "collisions_noinf": int(col("collisions_noinf").sum()),
        "mean_speed": block("mean_speed"), "speed_gap": block("speed_gap"), "paper": PAPER,
        "pairs": "each trial's influenced run and counterfactual share the draws and the noise stream",
    }
    return rows, summary


def flow_trials_csv(rows: list[dict]) -> str:
    lines = [",".join(CSV_COLUMNS)]
    for r in rows:
        lines.append(",".join(repr(float(r[c])) if isinstance(r[c], float) else str(r[c]) for c in CSV_COLUMNS))
    return "\n".join(lines) + "\n"


def flow_figure(rows: list[dict], record_dt: float = 1.0) -> bytes:
    """Mean speed of all cars vs time, with influence and without (mean over trials)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4))
    for key, label, color in (("curve", "influence", "tab:red"), ("curve_noinf", "no influence", "tab:gray")):
        data = np.array([r[key] for r in rows])
        time_s = np.arange(data.shape[1]) * record_dt
        ax.plot(time_s, data.mean(axis=0), color=color, label=label)
        lo, hi = np.percentile(data, [10, 90], axis=0)
        ax.fill_between(time_s, lo, hi, color=color, alpha=0.15, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("mean speed of all cars (m/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"Traffic flow, {len(rows)} trials: mean and 10–90 % band", fontsize=9)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()
