"""highway-env beside the built-in engine and SUMO (``cbfgen reproduce engines``): what its run
of a scenario shows (:func:`highway_facts`) and where and why its outcome differs from the
built-in engine's (:func:`highway_differences`), each cause checked on the runs' own numbers.

highway-env's drivers differ from docs/design.md §2 in four ways that matter here: its IDM measures the
distance to the leader between centres, with jam distance s0 + ℓ (the design: the bumper gap s and
s0); it clips every acceleration at ±ACC_MAX = 6 m/s²; MOBIL decides once per LANE_CHANGE_DELAY
(1 s) by an acceleration gain (≥ 0.2 m/s², politeness 0) and a braking limit for the new follower
(2 m/s²), not by the design's Δv_th and s_min; and a lane change is a steered bicycle-model manoeuvre
whose lane index changes only as the car crosses the line between the lanes.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from cbfgen.codegen.render import render_template
from cbfgen.model import LaneChange
from cbfgen.studies.outcomes import same_outcome
from cbfgen.studies.scenarios import lane_change_text

__all__ = ["highway_facts", "highway_differences", "engines_report", "ENGINE_NAMES"]

#: Column labels of the engines in the report.
ENGINE_NAMES = {"builtin": "built-in", "sumo_rule": "SUMO, rule", "sumo_lc": "SUMO, LC2013",
                "highway_env": "highway-env"}


def _neighbours(result, k: int, car: int, lane: int) -> dict:
    """The nearest cars ahead and behind ``car`` in ``lane`` at row ``k``: centre distances and
    the leader's speed minus the car's."""
    p, v, lanes = result.p[k], result.v[k], result.lane[k]
    others = [j for j in range(len(result.names)) if j != car and lanes[j] == lane]
    ahead = [j for j in others if p[j] >= p[car]]
    behind = [j for j in others if p[j] < p[car]]
    front = min(ahead, key=lambda j: p[j]) if ahead else None
    back = max(behind, key=lambda j: p[j]) if behind else None
    return {"v": float(v[car]),
            "dv_leader": None if front is None else float(v[front] - v[car]),
            "gap_front": None if front is None else float(p[front] - p[car]),
            "gap_back": None if back is None else float(p[car] - p[back])}


def highway_facts(result, lane_changes: Mapping[str, LaneChange]) -> dict:
    """What a highway-env run's report needs beyond the common columns: MOBIL's diagnostics, the
    humans' accelerations against the design's IDM on the same states, and the situation at each
    human's MOBIL decision and lane change.

    Parameters
    ----------
    result : SimulationResult
        The highway-env run.
    lane_changes : mapping of str to LaneChange
        Each human's lane-change rule in the scenario (docs/design.md §2's s_min and Δv_th), which the
        built-in engine applies and highway-env's MOBIL does not: every change records its
        mover's, for the explanation of :func:`highway_differences`.
    """
    s, dt = result.summary, result.summary["dt"]
    humans = [j for j, k in enumerate(result.kinds) if k == "human"]
    acc_max = (s["highway_env_mobil"] or {}).get("acc_max", 6.0)
    blocked = s["highway_env_lane_change_blocked"]
    # f: the design's IDM on the run's states (NaN for other models); a: what highway-env applied.
    # Compared where only the IDM form can differ: not clipped at ACC_MAX and not during a lane
    # change (from MOBIL's decision to 1.5 s after the index changed: the mover still steers and
    # takes the smaller IDM of both lanes, and highway-env counts it in both lanes meanwhile).
    a, f = result.a[1:, humans], result.f[:-1, humans]
    mask = np.isfinite(f) & (a > -acc_max + 1e-9) & (a < acc_max - 1e-9)
    for e in s["lane_changes"]:  # every human is masked: the followers see the mover in both lanes
        start = max([d for d in blocked.get(e["car"], {}).get("decided_at", []) if d <= e["t"]] or [e["t"] - 1.0])
        mask[int(start / dt):int((e["t"] + 1.5) / dt) + 1, :] = False
    finite = np.where(mask, np.abs(a - f), 0.0) if humans else np.zeros((1, 1))
    k, j = np.unravel_index(int(np.argmax(finite)), finite.shape)
    clipped = int(np.sum(a <= -acc_max + 1e-9))
    changes = []
    for e in s["lane_changes"]:
        car = result.names.index(e["car"])
        k_change = int(round(e["t"] / dt))
        decided = [d for d in blocked.get(e["car"], {}).get("decisions", []) if d["t"] <= e["t"]]
        k_decided = int(round(decided[-1]["t"] / dt)) if decided else None
        psi_after = result.psi[k_change:].min(axis=1).max() if result.psi.size else None
        rule = lane_changes[e["car"]]
        changes.append({**e, "s_min": rule.s_min, "dv_th": rule.dv_th,
                        "decided_at": decided[-1]["t"] if decided else None,
                        "mobil": decided[-1] if decided else None,
                        "at_decision": None if k_decided is None else _neighbours(result, k_decided, car, e["to"]),
                        "own_lane_at_decision": None if k_decided is None else _neighbours(result, k_decided, car,
                                                                                           e["from"]),
                        "at_change": _neighbours(result, k_change, car, e["to"]),
                        "best_psi_after": None if psi_after is None else float(psi_after)})
    signed = (a - f)[mask]
    return {"highway_blocked": blocked, "highway_crashed": s["highway_env_crashed"], "mobil": s["highway_env_mobil"],
            "idm_difference": {"max": float(finite[k, j]), "at_s": float(k * dt),
                               "mean": float(signed.mean()) if signed.size else 0.0,
                               "car": result.names[humans[j]] if humans else None},
            "braking_clipped_steps": clipped, "highway_changes": changes}


def _met(run: dict) -> str:
    return f"met at {run['objective_met_at_s']:.2f} s" if run["objective_met"] else "not met"


def highway_differences(runs: dict) -> list[str]:
    """Where highway-env's run differs from the built-in one, and why (each cause checked on the
    runs' numbers). ``runs``: the runs of a scenario by engine label, with their ``p``."""
    base, he = runs["builtin"], runs["highway_env"]
    mobil = he["mobil"] or {}
    notes = []
    drift = float(np.abs(base["p"] - he["p"]).max())
    verdict = "the same outcome" if same_outcome(base, he) else "a different outcome"
    notes.append(f"highway-env: {verdict} (objective {_met(he)}; built-in {_met(base)}), positions at most "
                 f"{drift:.3g} m from the built-in run's")
    idm = he["idm_difference"]
    if idm["car"] is not None and idm["max"] > 1e-6:
        notes.append(f"its IDM (centre distance s + ℓ, jam distance s0 + ℓ; the design: the gap s and s0) "
                     f"accelerates the humans differently from the design's on the same states (outside lane "
                     f"changes and the clip), by up to "
                     f"{idm['max']:.2f} m/s² ({idm['car']} at t = {idm['at_s']:.2f} s), on average "
                     f"{abs(idm['mean']):.3f} m/s² {'less' if idm['mean'] < 0 else 'more'}"
                     + (" (its equilibrium gap is longer by ℓ(1/r − 1))" if idm["mean"] < 0 else ""))
    if he["braking_clipped_steps"]:
        notes.append(f"it clips braking at ACC_MAX = {mobil.get('acc_max', 6.0):g} m/s² ({he['braking_clipped_steps']} "
                     f"human steps; the built-in IDM brakes at up to {base['hardest_human_braking']:.1f} m/s²)")
    base_changes = {e["car"]: e for e in base["lane_changes"]}
    for e in he["highway_changes"]:
        other = base_changes.get(e["car"])
        when = f"{e['car']} {e['from']}→{e['to']} at {e['t']:.2f} s" + (
            f" (built-in: at {other['t']:.2f} s)" if other else " (built-in: no such change)")
        if e["decided_at"] is not None:
            when += (f"; MOBIL decided at {e['decided_at']:.2f} s (once per LANE_CHANGE_DELAY = "
                     f"{mobil.get('lane_change_delay_s', 1.0):g} s) and the lane index changed "
                     f"{e['t'] - e['decided_at']:.2f} s later, at the line between the lanes")
        d, own = e["at_decision"], e["own_lane_at_decision"]
        if d:
            slot = [f"its new leader was {d['gap_front']:.1f} m ahead" if d["gap_front"] is not None
                    else "it had no new leader",
                    f"its new follower {d['gap_back']:.1f} m behind" if d["gap_back"] is not None
                    else "no new follower"]
            when += f"; at the decision (centre distances; s_min = {e['s_min']:g} m in §6) " + ", ".join(slot)
        if d and d["dv_leader"] is not None:
            dv = d["dv_leader"]
            current = ("" if not own or own["gap_front"] is None
                       else f" (its current leader {own['gap_front']:.1f} m ahead)")
            when += f"; the new leader was {abs(dv):.2f} m/s {'faster' if dv >= 0 else 'slower'} than it{current}"
        q = e["mobil"]
        if q:
            when += (f"; MOBIL's quantities (highway-env's IDM): its own acceleration behind the new leader "
                     f"{q['own_a_new_lane']:+.2f} m/s², the new follower's {q['new_follower_a']:+.2f} m/s² (limit "
                     f"−{mobil.get('lane_change_max_braking_imposed', 2.0):g}), the gain {q['gain']:+.2f} m/s²"
                     + (" (not tested: the target lane is its route)"
                        if he["highway_blocked"].get(e["car"], {}).get("route") else ""))
        if d and d["dv_leader"] is not None and (other is None or e["t"] < other["t"] - 0.05) \
                and d["dv_leader"] < e["dv_th"]:
            when += (f"; the design's rule waits for the new leader to be Δv_th = {e['dv_th']:g} m/s faster (§6), "
                     f"MOBIL only for a gain of {mobil.get('lane_change_min_acc_gain', 0.2):g} m/s²")
        if e["best_psi_after"] is not None and e["best_psi_after"] < 0 and not he["objective_met"]:
            when += (f"; after it the objective's constraints never all held again (best min ψ "
                     f"{e['best_psi_after']:.2f}): the human left the robots' reach too early")
        notes.append(when)
    for name, b in he["highway_blocked"].items():
        free = b["checks"]
        if not free:
            continue
        limit = mobil.get("lane_change_max_braking_imposed", 2.0)
        reasons = [f"its own braking behind the new leader above {limit:g} m/s² at {b['unsafe_for_self']}"
                   if b["unsafe_for_self"] else "",
                   f"the new follower's braking above {limit:g} m/s² at {b['unsafe_for_follower']}"
                   if b["unsafe_for_follower"] else "",
                   f"a gain below {mobil.get('lane_change_min_acc_gain', 0.2):g} m/s² at {b['no_gain']}"
                   if b["no_gain"] else ""]
        reasons = [r for r in reasons if r]
        if reasons:
            notes.append(f"MOBIL checked {name}'s move toward its target lane {free} times (once per second, over "
                         f"{b['steps'] * he['dt']:.1f} s outside it) and refused {free - b['mobil_yes']}: for "
                         + ", ".join(reasons) + " of the checks")
        if name not in {e["car"] for e in he["lane_changes"]} and not reasons and b["mobil_yes"] == 0:
            notes.append(f"{name} never changed: MOBIL never recommended it")
    if he["collisions"] or he["highway_crashed"]:
        crashed = ", ".join(f"{c['car']} at {c['t']:.2f} s" for c in he["highway_crashed"]) or "none"
        notes.append(f"{he['collisions']} collisions (highway-env marked crashed: {crashed})")
    return notes


def engines_report(rows: list[dict], versions: dict) -> str:
    """``engines.md``: the nine scenarios on every engine, from :func:`compare_engines`' rows."""
    return render_template("report/engines.md.j2", rows=rows, versions=versions, engine_names=ENGINE_NAMES,
                           changes=lambda run: lane_change_text(run["lane_changes"]))
