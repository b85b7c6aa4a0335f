"""Harmonization at traffic scale (issue 13's question): over seeds, does the share of robots
running a role objective change the humans' speeds, their jerk, the collisions and the
throughput?

Every (seed, share) pair is one ``cbfgen traffic`` run (:func:`cbfgen.traffic.run_traffic`) with
DESIGN §7's noise; runs of one seed are on the same draws whatever the share (the draws do not
depend on it, :mod:`cbfgen.traffic.draws`), so each share > 0 is compared with share 0 paired by
seed (:func:`.stats.paired_test`: mean difference, 95 % CI, t, p, d_z). A run is a pure function
of its task, so the results do not depend on the executor (:mod:`.executor`) or the order runs
finish in.
"""
from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..csvtext import csv_text, significant
from ..traffic.draws import TrafficSpec
from .executor import map_trials
from .stats import paired_test

__all__ = ["run_traffic_study", "METRICS", "SHARES", "trials_csv"]

#: The robot shares of the study.
SHARES = (0.0, 0.1, 0.3, 0.5)
#: Per run: name -> how to read it from a summary.
METRICS = {
    "human_mean_speed": lambda s: s["speed"]["humans"]["mean"],
    "human_speed_std": lambda s: s["speed"]["humans"]["std"],
    "human_jerk_applied": lambda s: s["human_mean_abs_jerk"]["applied"],
    "human_jerk_intended": lambda s: s["human_mean_abs_jerk"]["intended"],
    "collisions": lambda s: s["collisions"],
    "throughput_veh_per_h": lambda s: s["throughput_veh_per_h"],
}


def _run(task: tuple[str, dict]) -> dict:
    """One run: (objective file, TrafficSpec fields) -> its row (picklable both ways)."""
    from ..loader import load_objective_file
    from ..roles import RoleScenario
    from ..traffic.run import run_traffic

    path, fields = task
    objectives = [sc for sc in load_objective_file(path).scenarios if isinstance(sc, RoleScenario)]
    spec = TrafficSpec(**fields)
    s = run_traffic(spec, objectives, progress=False).summary
    return {"seed": spec.seed, "share": spec.robot_share, "robots": s["robots"],
            "instances_mean": s["instances"]["mean"], "relaxed_robot_steps": s["relaxed_robot_steps"],
            "wall_s": s["wall_s"], **{name: float(read(s)) for name, read in METRICS.items()}}


def run_traffic_study(objective: str, seeds: int, seed: int = 0, cars: int = 90, lanes: int = 3,
                      horizon_s: float = 60.0, idm_form: str = "standard", shares=SHARES, jobs: int = 1,
                      executor: str = "local", scheduler: str | None = None, progress=None) -> tuple[list, dict]:
    """Run every (seed, share) and compare each share with share 0 by seed.

    Returns
    -------
    rows : list of dict
        One per run, seeds ``seed … seed + seeds − 1`` for each share.
    summary : dict
        The settings and, per share > 0, per metric: the paired test against share 0.
    """
    base = TrafficSpec(cars=cars, lanes=lanes, horizon_s=horizon_s, noise=True, idm_form=idm_form)
    base.validate()
    tasks = [(str(objective), {**asdict(base), "seed": seed + k, "robot_share": float(share)})
             for share in shares for k in range(seeds)]
    rows = map_trials(_run, tasks, jobs=jobs, executor=executor, scheduler=scheduler, progress=progress)
    by = {(r["share"], r["seed"]): r for r in rows}
    order = [seed + k for k in range(seeds)]
    compare = {}
    for share in shares[1:]:
        compare[f"{share:g}"] = {
            name: paired_test([by[(share, s)][name] for s in order], [by[(shares[0], s)][name] for s in order]).as_dict()
            for name in METRICS}
    means = {f"{share:g}": {name: float(np.mean([by[(share, s)][name] for s in order])) for name in METRICS}
             for share in shares}
    summary = {"objective": str(objective), "seeds": seeds, "first_seed": seed, "cars": cars, "lanes": lanes,
               "ring_m": base.ring_m, "horizon_s": horizon_s, "dt": base.dt, "idm": idm_form, "noise": True,
               "shares": list(shares), "means": means, "against_share_0": compare,
               "collisions": {f"{share:g}": int(sum(by[(share, s)]["collisions"] for s in order)) for share in shares}}
    return rows, summary


def trials_csv(rows: list) -> str:
    """One line per run (floats to 10 significant digits)."""
    columns = list(rows[0])
    return csv_text(columns, ([r[c] for c in columns] for r in rows), number=significant(10))
