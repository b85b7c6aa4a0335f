"""The paper's nine scenarios (docs/design.md §6) in closed loop, with and without influence.

``cbfgen reproduce scenarios`` runs every scenario twice — the robots influencing, and the
counterfactual in which they hold their initial speed — writes each run's files and a summary
table that says whether each scenario behaves as docs/design.md §6 requires.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from cbfgen.authoring.loader import load_objective_file
from cbfgen.build.cache import write_file_atomically
from cbfgen.output.rundata import scenario_run
from cbfgen.output.viewer import view_page
from cbfgen.sim import RunOptions, simulate
from cbfgen.sim.output import write_run

__all__ = ["SCENARIOS", "reproduce_scenarios", "scenario_table", "lane_change_text"]

#: The nine scenario files, in the paper's order.
SCENARIOS = ("s1", "s2", "s3", "sm1", "sm2", "sm3", "m1", "m2", "m3")


def _left_move(summary: dict) -> bool:
    """SM3's counterfactual: left alone, the human moves left (to a lower lane number)."""
    return any(e["to"] < e["from"] for e in summary["lane_changes"])


def _verdict(name: str, influenced: dict, alone: dict) -> bool:
    ok = influenced["objective_met"] and influenced["collisions"] == 0 and not alone["objective_met"]
    if name == "sm3":  # H1 goes right, never left; left alone it moves left
        ok = ok and _left_move(alone) and not _left_move(influenced)
    return ok


def _scenario(task: tuple) -> dict:
    """One scenario with and without influence, its two folders written: its row (picklable)."""
    objectives_dir, name, out, options, plots, cache_dir = task
    (scenario,) = load_objective_file(str(Path(objectives_dir) / f"{name}.py")).scenarios
    runs = {}
    for influence in (True, False):
        result = simulate(scenario, replace(options, influence=influence), cache_dir=cache_dir)
        folder = Path(out) / (name if influence else f"{name}_no_influence")
        # view.html beside each run's files (cbfgen view's page, from the same data)
        page = view_page([scenario_run(result, folder.name)], folder.name)
        write_run(result, folder, plots=plots, extra={"view.html": page})
        runs[influence] = result.summary
    return {"scenario": name, "influence": runs[True], "no_influence": runs[False],
            "as_required": _verdict(name, runs[True], runs[False])}


def reproduce_scenarios(objectives_dir: Path, out: Path, options: RunOptions = RunOptions(),
                        plots: bool = True, cache_dir=None, names=SCENARIOS, log=print, jobs: int = 1) -> list[dict]:
    """Run every scenario with and without influence; write ``out/<name>/``,
    ``out/<name>_no_influence/``, ``out/scenarios.json`` and ``out/scenarios.md``.

    ``jobs`` processes run the scenarios (each one both of its runs and its figures); every run
    is a pure function of its scenario and options, so the files do not depend on ``jobs``.
    """
    from cbfgen.studies.executor import map_trials

    tasks = [(str(objectives_dir), name, str(out), options, plots, cache_dir) for name in names]
    rows = map_trials(_scenario, tasks, jobs=min(max(1, jobs), len(tasks)) if tasks else 1)
    for row in rows:
        log(_line(row))
    write_file_atomically(out / "scenarios.json", json.dumps(rows, indent=2) + "\n")
    write_file_atomically(out / "scenarios.md", scenario_table(rows))
    return rows


def lane_change_text(events: list[dict]) -> str:
    """``summary.json`` lane changes as text: "H1 1→2 at 3.20 s; …", or "none"."""
    return "; ".join(f"{e['car']} {e['from']}→{e['to']} at {e['t']:.2f} s" for e in events) or "none"


def _line(row: dict) -> str:
    inf, alone = row["influence"], row["no_influence"]
    met = f"met at {inf['met_at_s']:.2f} s" if inf["objective_met"] else "NOT met"
    return (f"{row['scenario']}: {met}; lane changes {lane_change_text(inf['lane_changes'])}; "
            f"{inf['collisions']} collisions; "
            f"relaxed QP in {inf['infeasible_steps']}/{inf['steps']} steps | without influence: "
            f"{'met' if alone['objective_met'] else 'not met'}, "
            f"lane changes {lane_change_text(alone['lane_changes'])} | "
            f"{'as required' if row['as_required'] else 'NOT AS REQUIRED'}")


def scenario_table(rows: list[dict]) -> str:
    """``scenarios.md``: the summary table of :func:`reproduce_scenarios`."""
    from cbfgen.codegen.render import render_template

    return render_template("report/scenarios.md.j2", rows=rows, changes=lane_change_text)
