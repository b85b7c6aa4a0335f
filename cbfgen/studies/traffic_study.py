"""Harmonization at traffic scale (issue 13's question): over seeds, does the share of robots
running a role objective change the humans' speeds, their jerk, the collisions and the
throughput?

Every run is one ``cbfgen traffic`` run (:func:`cbfgen.traffic.run_traffic`) with docs/design.md §7's
noise, at each of a fixed grid of densities and IDM forms (:data:`DENSITIES`, :data:`FORMS`).
Runs of one seed are on the same draws whatever the share (the draws do not depend on it,
:mod:`cbfgen.traffic.draws`). Each share > 0 with the objective is compared, paired by seed
(:func:`.stats.paired_test`: mean difference, 95 % CI, t, p, d_z), with two baselines:

- the same robots driving IDM: the objective's own effect;
- share 0: the objective together with having noise-free robots instead of noisy humans (robots
  have no acceleration noise, so some smoothing comes from them being on the road at all).

A run is a pure function of its task, so the results do not depend on the executor
(:mod:`.executor`) or the order runs finish in.
"""
from __future__ import annotations

from dataclasses import asdict

import numpy as np

from cbfgen.errors import ObjectiveError
from cbfgen.output.csvtext import csv_text, significant
from cbfgen.studies.executor import check_trials, map_trials
from cbfgen.studies.stats import paired_test
from cbfgen.traffic.draws import CARS_PER_KM_PER_LANE, TrafficSpec

__all__ = ["run_traffic_study", "run_traffic_grid", "grid_conditions", "METRICS", "SHARES", "DENSITIES", "FORMS",
           "trials_csv"]

#: The robot shares of the study.
SHARES = (0.0, 0.1, 0.3, 0.5)
#: The densities of the study, cars per km per lane: ``cbfgen traffic``'s default (free flow,
#: about 20 m/s) and a congested ring (about 7.5 m/s). Fixed on development seeds 1000-1001
#: before the reported run: no density tried there (25, 40, 55, 70) formed waves or lane changes
#: in 60 s or 300 s; 70 leaves harmonize.py's QP relaxed on most robot-steps (its speed band
#: cannot hold), so 55 is the densest with a well-posed objective.
DENSITIES = (25.0, 55.0)
#: Both IDM forms, as issue 13 asks: the standard one (``cbfgen traffic``'s default) and the design's.
FORMS = ("standard", "paper")
#: Per run: name -> how to read it from a summary.
METRICS = {
    "human_mean_speed": lambda s: s["speed"]["humans"]["mean"],
    "human_speed_std": lambda s: s["speed"]["humans"]["std"],
    "human_jerk_applied": lambda s: s["human_mean_abs_jerk"]["applied"],
    "human_jerk_intended": lambda s: s["human_mean_abs_jerk"]["intended"],
    "collisions": lambda s: s["collisions"],
    "throughput_veh_per_h": lambda s: s["throughput_veh_per_h"],
}


def _run(task: tuple[str, dict, bool]) -> dict:
    """One run: (objective file, TrafficSpec fields, whether the robots run it) -> its row
    (picklable both ways). Without the objective the robots drive IDM: the counterfactual that
    isolates the objective from merely having noise-free robots on the road."""
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.authoring.roles import RoleScenario
    from cbfgen.traffic.run import run_traffic

    path, fields, influence = task
    objectives = [sc for sc in load_objective_file(path).scenarios if isinstance(sc, RoleScenario)] if influence else []
    spec = TrafficSpec(**fields)
    s = run_traffic(spec, objectives, progress=False).summary
    return {"density": spec.cars / (spec.lanes * spec.ring_m / 1000.0), "idm": spec.idm_form,
            "seed": spec.seed, "share": spec.robot_share, "robots_run": "objective" if influence else "idm",
            "robots": s["robots"],
            "instances_mean": s["instances"]["mean"], "relaxed_robot_steps": s["relaxed_robot_steps"],
            "lane_changes": s["lane_changes"], "wall_s": s["wall_s"],
            **{name: float(read(s)) for name, read in METRICS.items()}}


def _base(cars: int, lanes: int, horizon_s: float, density: float, idm_form: str) -> TrafficSpec:
    if not (np.isfinite(density) and density > 0):
        raise ObjectiveError(f"the density must be positive cars per km per lane, got {density}")
    base = TrafficSpec(cars=cars, lanes=lanes, horizon_s=horizon_s, noise=True, idm_form=idm_form,
                       length_m=1000.0 * cars / (density * lanes))
    base.validate()
    return base


def _paired(rows: dict, a, b, order) -> dict:
    return {name: paired_test([rows[a + (s,)][name] for s in order], [rows[b + (s,)][name] for s in order]).as_dict()
            for name in METRICS}


def _summarize(objective: str, base: TrafficSpec, density: float, rows: list, seeds: int, seed: int,
               shares) -> dict:
    """For the rows of one condition: every share with the objective against share 0, and
    against the same share of robots driving IDM (paired by seed)."""
    by = {(r["robots_run"], r["share"], r["seed"]): r for r in rows}
    order = [seed + k for k in range(seeds)]
    zero = ("objective", shares[0])  # share 0: no robot, nothing runs the objective
    keys = [("objective", share) for share in shares] + [("idm", share) for share in shares[1:]]
    label = lambda key: f"{key[1]:g}" if key[0] == "objective" else f"{key[1]:g} idm"  # noqa: E731
    total = lambda key, name: int(sum(by[key + (s,)][name] for s in order))  # noqa: E731
    return {"objective": str(objective), "seeds": seeds, "first_seed": seed, "cars": base.cars, "lanes": base.lanes,
            "density_per_km_per_lane": float(density), "ring_m": base.ring_m, "horizon_s": base.horizon_s,
            "dt": base.dt, "idm": base.idm_form, "noise": True, "shares": list(shares),
            "means": {label(key): {name: float(np.mean([by[key + (s,)][name] for s in order])) for name in METRICS}
                      for key in keys},
            "against_share_0": {f"{share:g}": _paired(by, ("objective", share), zero, order) for share in shares[1:]},
            "against_idm_robots": {f"{share:g}": _paired(by, ("objective", share), ("idm", share), order)
                                   for share in shares[1:]},
            "collisions": {label(key): total(key, "collisions") for key in keys},
            "lane_changes": {label(key): total(key, "lane_changes") for key in keys},
            "relaxed_robot_steps": {label(key): total(key, "relaxed_robot_steps") for key in keys}}


def grid_conditions(cars: int, lanes: int = 3, horizon_s: float = 60.0, densities=DENSITIES,
                    forms=FORMS) -> list[tuple[float, str, TrafficSpec]]:
    """The (density, IDM form, base traffic) of every condition of :func:`run_traffic_grid`.

    Raises
    ------
    ObjectiveError
        If a condition cannot make a traffic (:meth:`TrafficSpec.validate`: e.g. ``cars`` < 1,
        a horizon that is not positive); ``cbfgen reproduce traffic`` calls it before it writes
        anything.
    """
    return [(float(d), form, _base(cars, lanes, horizon_s, float(d), form)) for d in densities for form in forms]


def run_traffic_grid(objective: str, seeds: int, seed: int = 0, cars: int = 90, lanes: int = 3,
                     horizon_s: float = 60.0, densities=DENSITIES, forms=FORMS, shares=SHARES, jobs: int = 1,
                     executor: str = "local", scheduler: str | None = None, progress=None) -> tuple[list, dict]:
    """Run every (density, IDM form, share, seed) in one pool and compare the shares per condition.

    Returns
    -------
    rows : list of dict
        One per run, in the order (density, form, robots run the objective or IDM, share, seed).
    summary : dict
        ``{"conditions": [...]}``, one :func:`run_traffic_study` summary per (density, form).

    Raises
    ------
    ValueError
        Before any run, if ``seeds`` is below 2 (no paired test).
    """
    check_trials(seeds, "seeds")
    conditions = grid_conditions(cars, lanes, horizon_s, densities, forms)
    uncompiled = _compiled(objective)
    runs = [(True, share) for share in shares] + [(False, share) for share in shares[1:]]  # + IDM robots
    tasks = [(str(objective), {**asdict(base), "seed": seed + k, "robot_share": float(share)}, influence)
             for _, _, base in conditions for influence, share in runs for k in range(seeds)]
    rows = map_trials(_run, tasks, jobs=jobs, executor=executor, scheduler=scheduler, progress=progress)
    per = seeds * len(runs)
    summaries = [_summarize(objective, base, d, rows[c * per:(c + 1) * per], seeds, seed, shares)
                 for c, (d, _, base) in enumerate(conditions)]
    return rows, {"conditions": summaries, "uncompiled": uncompiled}


def _compiled(objective: str) -> list[dict]:
    """Every shape of the file's role objectives compiled in this process, before any run (a user
    error is its one line, here, not a worker's); the shapes without code (issue 23)."""
    from cbfgen.traffic.objectives import compile_role_objectives, load_role_objectives

    return compile_role_objectives(load_role_objectives(str(objective)))


def run_traffic_study(objective: str, seeds: int, seed: int = 0, cars: int = 90, lanes: int = 3,
                      horizon_s: float = 60.0, idm_form: str = "standard", density: float = CARS_PER_KM_PER_LANE,
                      shares=SHARES, jobs: int = 1, executor: str = "local", scheduler: str | None = None,
                      progress=None) -> tuple[list, dict]:
    """Run every (seed, share) of one condition and compare each share with share 0 by seed.

    Returns
    -------
    rows : list of dict
        One per run, seeds ``seed … seed + seeds − 1`` for each share.
    summary : dict
        The settings and, per share > 0, per metric: the paired test against share 0.
    """
    rows, grid = run_traffic_grid(objective, seeds, seed, cars, lanes, horizon_s, densities=(density,),
                                  forms=(idm_form,), shares=shares, jobs=jobs, executor=executor,
                                  scheduler=scheduler, progress=progress)
    return rows, grid["conditions"][0]


def trials_csv(rows: list) -> str:
    """One line per run (floats to 10 significant digits)."""
    columns = list(rows[0])
    return csv_text(columns, ([r[c] for c in columns] for r in rows), number=significant(10))
