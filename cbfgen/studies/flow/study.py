"""Traffic-flow optimisation (paper §V-A, docs/design.md §7): the study.

Each trial draws its cars (:mod:`.draws`) and runs twice on the same noise stream: with
influence (:mod:`.planner`: one human at a time in index order, the robots around it running
CBF objectives built per configuration (:mod:`.flow_objectives`) through the generated C
controller, their QPs batched per shape by :mod:`.flow_qps`) and the no-influence counterfactual
(the robots drive IDM at their own desired speeds, the humans change lanes by their own rule).
Both runs step on the simulator core (:mod:`.flow_batch`) at :data:`DT_S`.
The statistics compare t = 0 with t = 120 s (the paper's
comparison) and, at 120 s, influence with the counterfactual.
"""
from __future__ import annotations

import numpy as np

from cbfgen.output.csvtext import csv_text
from cbfgen.studies.flow.batch import run_flow_batch
from cbfgen.studies.flow.draws import ELL, LANES, FlowCar, FlowTrial, assign_lanes, draw_trial, equilibrium_gap
from cbfgen.studies.flow.planner import run_influence

__all__ = ["FlowCar", "FlowTrial", "draw_trial", "assign_lanes", "equilibrium_gap", "run_counterfactual",
           "run_influence", "run_flow_trials", "run_flow_study", "flow_trials_csv", "flow_figure", "CSV_COLUMNS",
           "PAPER", "DT_S", "ELL", "LANES"]

#: The flow study's time step (s). docs/design.md §6's Δt, kept for this study too: a trial costs well
#: under a second at it (BENCHMARKS.md §5), so nothing needed a coarser step.
DT_S = 0.01


def run_counterfactual(trials: list[FlowTrial], seeds: list[int], horizon_s: float = 120.0,
                       dt: float = DT_S) -> list[dict]:
    """The trials without influence: robots drive IDM at their own desired speeds, humans change
    lanes by their own rule (with the incentive); N(0, 0.2) noise on the humans' accelerations
    from each trial's ``seed`` (the influenced run's stream)."""
    return run_flow_batch(trials, seeds, None, horizon_s, dt)[1]


# -- the study ----------------------------------------------------------------------------------
CSV_COLUMNS = ["trial", "seed", "mean_speed_t0", "mean_speed_t120", "mean_speed_t120_noinf", "speed_gap_t0",
               "speed_gap_t120", "speed_gap_t120_noinf", "skipped"]
PAPER = {"mean_speed": {"t": 3.829, "p": "< 0.001"}, "speed_gap": {"t": 7.146, "p": "< 0.0001"}, "trials": 100}


def run_flow_trials(args) -> list[dict]:
    """A batch of trials: each one's draws from SeedSequence([seed, trial]), then the influenced
    runs and the counterfactuals, each in lockstep on the same noise streams."""
    seed, indices, horizon_s, cache_dir, qp = args
    seeds = [np.random.SeedSequence([seed, k]).generate_state(2) for k in indices]
    trials = [draw_trial(np.random.default_rng(draw_seed)) for draw_seed, _ in seeds]
    noise = [int(noise_seed) for _, noise_seed in seeds]
    influenced = run_influence(trials, noise, horizon_s=horizon_s, cache_dir=cache_dir, qp=qp)
    alone = run_counterfactual(trials, noise, horizon_s=horizon_s)
    return [_row(k, s, t, i, a) for k, s, t, i, a in zip(indices, noise, trials, influenced, alone)]


def _row(trial_index: int, noise_seed: int, trial: FlowTrial, influenced: dict, alone: dict) -> dict:
    needed = sum(trial.cars[i].lane != trial.assigned[c.name] for i, c in enumerate(trial.cars)
                 if c.name in trial.assigned)
    row = {"trial": trial_index, "seed": noise_seed, "humans": len(trial.assigned), "needed": needed,
           "mean_speed_t0": influenced["mean_speed_t0"], "mean_speed_t120": influenced["mean_speed_end"],
           "mean_speed_t120_noinf": alone["mean_speed_end"], "speed_gap_t0": influenced["speed_gap_t0"],
           "speed_gap_t120": influenced["speed_gap_end"], "speed_gap_t120_noinf": alone["speed_gap_end"],
           "in_assigned_lane_noinf": alone["in_assigned_lane"],
           "in_assigned_lane_mean_noinf": alone["in_assigned_lane_mean"], "collisions_noinf": alone["collisions"],
           "lane_changes_noinf": alone["lane_changes"], "curve": influenced["mean_speed_curve"],
           "curve_noinf": alone["mean_speed_curve"]}
    for key in ("skipped", "skipped_no_robot", "skipped_timeout", "not_reached", "turns", "unfinished", "moved",
                "moved_later", "skipped_later", "passes", "in_assigned_lane", "in_assigned_lane_mean", "collisions",
                "lane_changes", "relaxed_steps", "qp_steps", "done_at_s"):
        row[key] = influenced[key]
    return row


def run_flow_study(trials: int, seed: int, jobs: int, horizon_s: float = 120.0, cache_dir=None,
                   progress=None, executor: str = "local", scheduler: str | None = None,
                   batch: int | None = None, qp: str = "c") -> tuple[list[dict], dict]:
    """All trials (in batches, in parallel; results independent of ``jobs``, ``batch`` and the
    executor) and the statistics of flow.json.

    Raises
    ------
    ValueError
        Before any trial runs, if ``trials`` is below 2 (no paired test), ``batch`` is neither
        None nor at least 1, ``qp`` is not a key of ``QP_SOLVERS`` or ``horizon_s`` is not
        positive.
    """
    from cbfgen.studies.executor import (
        QP_SOLVERS,
        batches,
        check_batch,
        check_count,
        check_positive,
        check_qp,
        check_trials,
        map_trials,
    )
    from cbfgen.studies.stats import paired_test

    check_trials(trials)
    check_count(seed, "seed", 0)  # SeedSequence takes no negative entropy (issue 23)
    check_batch(batch)
    check_qp(qp)
    check_positive(horizon_s, "horizon_s")

    tasks = [(seed, list(indices), horizon_s, cache_dir, qp) for indices in batches(trials, jobs, batch)]
    rows = [row for rows in map_trials(run_flow_trials, tasks, jobs=jobs, executor=executor, scheduler=scheduler,
                                       progress=progress, weight=len)
            for row in rows]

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

    def share(name):  # over all humans, not a mean of the trials' shares
        return float(np.sum(col(name) * col("humans")) / humans)

    def total(name):
        return int(col(name).sum())

    done = [r["done_at_s"] for r in rows if r["done_at_s"] is not None]
    summary = {
        "trials": len(rows), "horizon_s": horizon_s, "seed": seed, "dt_s": DT_S,
        "qp": qp, "solver": QP_SOLVERS[qp],
        "humans": int(humans), "needed_a_move": total("needed"),
        "skipped": total("skipped"), "skipped_no_robot": total("skipped_no_robot"),
        "skipped_timeout": total("skipped_timeout"), "not_reached": total("not_reached"),
        "turns": total("turns"), "unfinished": total("unfinished"),
        "moved": total("moved"), "moved_later": total("moved_later"), "skipped_later": total("skipped_later"),
        "first_pass_done": len(done), "first_pass_done_at_s_mean": float(np.mean(done)) if done else None,
        "in_assigned_lane": share("in_assigned_lane"), "in_assigned_lane_noinf": share("in_assigned_lane_noinf"),
        "in_assigned_lane_mean": share("in_assigned_lane_mean"),
        "in_assigned_lane_mean_noinf": share("in_assigned_lane_mean_noinf"),
        "collisions": total("collisions"), "collisions_noinf": total("collisions_noinf"),
        "lane_changes": total("lane_changes"), "lane_changes_noinf": total("lane_changes_noinf"),
        "qp_steps": total("qp_steps"), "relaxed_steps": total("relaxed_steps"),
        "mean_speed": block("mean_speed"), "speed_gap": block("speed_gap"), "paper": PAPER,
        "pairs": "each trial's influenced run and counterfactual share the draws and the noise stream",
    }
    return rows, summary


def flow_trials_csv(rows: list[dict]) -> str:
    """``flow_trials.csv``: one line per trial, floats printed exactly."""
    return csv_text(CSV_COLUMNS, ([r[c] for c in CSV_COLUMNS] for r in rows))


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
