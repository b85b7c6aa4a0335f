"""The nine scenarios on several engines, and the model-mismatch study in SUMO.

``cbfgen reproduce sumo`` runs every scenario on the built-in engine, in SUMO with docs/design.md §2's
lane-change rule, and in SUMO with SUMO's own lane-change model; it puts the times at which the
objectives were met, the lane changes and the collisions side by side and says where and why
they differ. The model-mismatch study then keeps the controller's nominal IDM while the SUMO
drivers get the perturbed parameters of docs/design.md §7, over 20 seeds per scenario.
``cbfgen reproduce engines`` adds highway-env (:data:`ALL_ENGINES`, explained by
:mod:`cbfgen.studies.engines_highway`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cbfgen.authoring.loader import load_objective_file
from cbfgen.codegen.render import render_template
from cbfgen.engines.sumo import HUMAN_EMERGENCY_DECEL_M_S2
from cbfgen.model import Kind, LaneChange
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from cbfgen.studies.engines_highway import highway_differences, highway_facts
from cbfgen.studies.executor import check_count, map_trials
from cbfgen.studies.outcomes import lane_change_moves, same_outcome, same_time
from cbfgen.studies.scenarios import SCENARIOS, lane_change_text

__all__ = ["ENGINES", "ALL_ENGINES", "compare_engines", "mismatch_study", "engine_differences", "same_outcome",
           "sumo_report"]

#: The three ways a scenario is run: (label, options).
ENGINES = (
    ("builtin", RunOptions()),
    ("sumo_rule", RunOptions(engine="sumo", lane_change="rule")),
    ("sumo_lc", RunOptions(engine="sumo", lane_change="sumo")),
)
#: ``cbfgen reproduce engines``: the same, and highway-env (its IDMVehicles: IDM and MOBIL).
ALL_ENGINES = ENGINES + (("highway_env", RunOptions(engine="highway-env")),)


@dataclass(frozen=True)
class _Task:
    objectives: str
    name: str
    label: str
    options: RunOptions


def _scenario(objectives: str, name: str):
    (scenario,) = load_objective_file(str(Path(objectives) / f"{name}.py")).scenarios
    return scenario


def _run(task: _Task) -> dict:
    scenario = _scenario(task.objectives, task.name)
    result = simulate(scenario, task.options)
    humans = [j for j, k in enumerate(result.kinds) if k == "human"]
    s = result.summary
    return {
        "scenario": task.name, "engine": task.label, "seed": task.options.seed,
        "objective_met": s["objective_met"], "objective_met_at_s": s["objective_met_at_s"],
        "lane_changes": s["lane_changes"], "collisions": s["collisions"],
        "hardest_human_braking": float(-np.nanmin(result.a[1:, humans])) if humans else 0.0,
        "min_gap": _min_gap(result),
        "p": result.p,  # for the drift between engines; dropped from engines.json
        "lane_change_blocked": s.get("sumo_lane_change_blocked", {}),
        "wall_s": s["wall_s"], "steps": s["steps"], "dt": s["dt"],
        # per-step cost: the whole tick, the engine's phase 2, the controllers (ms)
        "step_ms": 1e3 * s["wall_s"] / s["steps"], "engine_ms": 1e3 * s["engine_s"] / s["steps"],
        "controller_ms": 1e3 * s["controller_s"] / s["steps"],
        "success": bool(s["objective_met"] and s["collisions"] == 0),
        **({} if s["engine"] != "highway-env" else highway_facts(result, _lane_change_rules(scenario))),
    }


def _lane_change_rules(scenario) -> dict:
    """Each human's lane-change rule, as the scenario declares it."""
    return {car.name: car.lane_change or LaneChange() for car in scenario.build().cars if car.kind is Kind.HUMAN}


def _min_gap(result) -> float:
    """The smallest bumper gap between consecutive cars of a lane over the run (m)."""
    smallest = np.inf
    for k in range(0, len(result.t), 10):
        order = np.lexsort((-result.p[k], result.lane[k]))
        same = result.lane[k][order][1:] == result.lane[k][order][:-1]
        gaps = result.p[k][order][:-1] - result.p[k][order][1:] - result.ell
        if same.any():
            smallest = min(smallest, float(gaps[same].min()))
    return smallest


def compare_engines(objectives: Path, jobs: int = 1, progress=None, names=SCENARIOS, engines=ENGINES) -> list[dict]:
    """One row per scenario: its run on each of ``engines`` (:data:`ENGINES`, or
    :data:`ALL_ENGINES` with highway-env) and the differences found."""
    tasks = [_Task(str(objectives), name, label, options) for name in names for label, options in engines]
    runs = map_trials(_run, tasks, jobs=jobs, progress=progress)
    rows = []
    for name in names:
        by_engine = {r["engine"]: r for r in runs if r["scenario"] == name}
        row = {"scenario": name, "runs": by_engine}
        if {"sumo_rule", "sumo_lc"} <= by_engine.keys():
            base, rule = by_engine["builtin"]["p"], by_engine["sumo_rule"]["p"]
            at = int(np.argmax(np.abs(base - rule).max(axis=1)))
            drift = {"max_m": float(np.abs(base - rule).max()), "at_s": at * by_engine["builtin"]["dt"]}
            row.update(drift=drift, same_outcome=same_outcome(by_engine["builtin"], by_engine["sumo_rule"]),
                       differences=engine_differences(by_engine, drift))
        if "highway_env" in by_engine:
            row["highway_differences"] = highway_differences(by_engine)
        for run in by_engine.values():
            del run["p"]
        rows.append(row)
    return rows


def engine_differences(runs: dict, drift: dict) -> list[str]:
    """Where SUMO's runs differ from the built-in one, and why (the known causes, each checked
    on the runs' own numbers).

    ``drift``: the largest difference of a car's position between the built-in run and SUMO's
    with the rule, over the whole run (``max_m``), and when (``at_s``)."""
    base, rule, lc = runs["builtin"], runs["sumo_rule"], runs["sumo_lc"]
    notes = []
    apart = f"positions at most {drift['max_m']:.3g} m apart (at t = {drift['at_s']:.2f} s)"
    if same_outcome(base, rule):
        notes.append(f"SUMO with the rule: the same outcome, {apart}")
    else:
        notes.append(f"SUMO with the rule: a different outcome, {apart}")
    if base["hardest_human_braking"] > HUMAN_EMERGENCY_DECEL_M_S2 + 1e-6:
        notes.append(f"the built-in IDM brakes a human at {base['hardest_human_braking']:.1f} m/s² (a lane "
                     f"change into a short gap); SUMO clamps braking at the emergency deceleration "
                     f"{HUMAN_EMERGENCY_DECEL_M_S2:g} m/s² ({rule['hardest_human_braking']:.1f} m/s² here), so "
                     f"the cars behind move differently from then on")
    if (lane_change_moves(lc) != lane_change_moves(rule)
            or not same_time(lc["objective_met_at_s"], rule["objective_met_at_s"])):
        when = lane_change_text(lc["lane_changes"])
        note = (f"SUMO's own lane-change model (LC2013) decides differently: lane changes {when} (with the "
                f"rule: {', '.join(f'{e[0]} at {e[1]:.2f} s' for e in _change_times(rule)) or 'none'})")
        counts = {name: c for name, c in lc["lane_change_blocked"].items() if c["steps"]}
        blocked = [f"{name} {100 * c['blocked_by_leader'] / c['steps']:.0f} % of its {c['steps']} steps by the "
                   f"leader and {100 * c['blocked_by_follower'] / c['steps']:.0f} % by the follower there"
                   for name, c in counts.items()]
        mostly = any(max(c["blocked_by_leader"], c["blocked_by_follower"]) >= 0.5 * c["steps"] for c in counts.values())
        if blocked:
            note += ("; while outside its target lane, SUMO reported the move toward it blocked for "
                     + "; ".join(blocked))
        if mostly:
            note += (": LC2013's own safety test (secure gaps to the new leader and follower) asks for more room "
                     "than the s_min that the design's rule and the objective use")
        else:
            note += (": mostly not blocked, LC2013 changes by its own incentives (a speed gain it accumulates over "
                     "time, keeping right), not as soon as the design's Δv_th holds")
        notes.append(note)
    return notes


def _change_times(run: dict) -> list[tuple]:
    return [(e["car"], e["t"]) for e in run["lane_changes"]]


def mismatch_study(objectives: Path, seeds: int = 20, jobs: int = 1, progress=None,
                   names=SCENARIOS, first_seed: int = 0) -> list[dict]:
    """Success rate (objective met, no collision) per scenario when the drivers differ from
    the controller's model by docs/design.md §7's noise — their IDM parameters perturbed once and
    N(0, 0.2) added to every acceleration — while the controller keeps the nominal parameters.

    Each seed is run five ways: in SUMO and on the built-in engine with the parameter noise only
    (``sumo``, ``builtin_params``) and with the full noise (``sumo_full``, ``builtin_full``), the
    same draws on both engines; and in SUMO with the full noise and SUMO's own lane-change model
    deciding too (``sumo_lc``): the drivers then differ from the controller's model in their lane
    changes as well.
    """
    check_count(seeds, "seeds", 1)
    params_only, full = NoiseConfig(accel=0.0), NoiseConfig()
    variants = (("sumo", RunOptions(engine="sumo", noise=params_only)),
                ("builtin_params", RunOptions(noise=params_only)),
                ("sumo_full", RunOptions(engine="sumo", noise=full)),
                ("builtin_full", RunOptions(noise=full)),
                ("sumo_lc", RunOptions(engine="sumo", lane_change="sumo", noise=full)))
    tasks = [_Task(str(objectives), name, label, replace(options, seed=seed))
             for name in names for label, options in variants for seed in range(first_seed, first_seed + seeds)]
    runs = map_trials(_run, tasks, jobs=jobs, progress=progress)
    rows = []
    for name in names:
        row = {"scenario": name, "seeds": seeds, "first_seed": first_seed}
        for label, _ in variants:
            mine = [r for r in runs if r["scenario"] == name and r["engine"] == label]
            met_at = [r["objective_met_at_s"] for r in mine if r["success"]]
            row[label] = {"success": sum(r["success"] for r in mine), "met": sum(r["objective_met"] for r in mine),
                          "collisions": sum(r["collisions"] for r in mine),
                          "met_at_median_s": float(np.median(met_at)) if met_at else None,
                          "failed_seeds": [r["seed"] for r in mine if not r["success"]]}
        rows.append(row)
    return rows


_ENGINE_NAMES = {"builtin": "built-in", "sumo_rule": "SUMO, rule", "sumo_lc": "SUMO, LC2013"}


def sumo_report(rows: list[dict], mismatch: list[dict], sumo_version: str, api: str) -> str:
    """``sumo.md``: the engine comparison and the mismatch study, from their rows."""
    def changes(run):
        return lane_change_text(run["lane_changes"])

    def median(block):
        return "–" if block["met_at_median_s"] is None else f"{block['met_at_median_s']:.2f}"

    def failed(block):
        seeds = block["failed_seeds"]
        return "none" if not seeds else ", ".join(map(str, seeds[:10])) + (" …" if len(seeds) > 10 else "")

    def total(variant, key):
        return sum(row[variant][key] for row in mismatch)

    def failed_all(variant):
        seeds = [f"{row['scenario']} {seed}" for row in mismatch for seed in row[variant]["failed_seeds"]]
        return ", ".join(seeds) if seeds else "none"

    return render_template("report/sumo.md.j2", rows=rows, mismatch=mismatch, sumo_version=sumo_version, api=api,
                           engine_names=_ENGINE_NAMES, changes=changes, median=median, failed=failed, total=total,
                           failed_all=failed_all)
