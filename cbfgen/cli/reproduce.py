"""``cbfgen reproduce``: the paper's scenarios, the two case studies, the SUMO comparison and
the report, each written only once its runs are done (see :mod:`cbfgen.cli` for the parser)."""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from cbfgen.cli.common import (
    OPTION_DEFAULTS,
    check_horizon,
    objectives_folder,
    progress_bar,
    run_options,
    writable_folder,
)
from cbfgen.errors import ObjectiveError

__all__ = ["reproduce_command", "check_options_apply"]


_STUDIES = ("flow", "aggressive", "all")
_ALL_BUT_ENGINES = ("scenarios", *_STUDIES, "sumo", "sweep", "traffic", "waves")

#: The targets each option applies to; every other target refuses it (never ignore an option
#: silently). Checked in this order, so the first option named is the first one refused.
#: ``--jobs`` and ``--out`` apply to every target. The sweep takes --executor, --qp and
#: --protocol only at the values it fixes (:func:`_check_sweep_options`).
_APPLIES = {
    # the options of a single run that only the nine scenarios use (the studies fix their own)
    "noise": ("scenarios", "all"), "generated": ("scenarios", "all"), "engine": ("scenarios", "all"),
    "lane_change": ("scenarios", "all"), "sumo_api": ("scenarios", "all"),
    "qp": ("scenarios", *_STUDIES, "sweep"),
    "horizon": ("scenarios", *_STUDIES, "traffic"),
    "seed": _ALL_BUT_ENGINES,
    "no_plots": ("scenarios", *_STUDIES, "sweep"),
    "trials": (*_STUDIES, "sweep"),
    "batch": _STUDIES,
    "executor": (*_STUDIES, "sweep", "traffic", "waves"),
    "scheduler": (*_STUDIES, "traffic", "waves"),
    "designs": ("aggressive", "all"),
    "protocol": ("aggressive", "sweep"),
    "seeds": ("sumo", "traffic", "waves"),
    "cars": ("traffic",),
    "rings": ("waves",),
    "objectives": ("scenarios", "all", "sumo", "engines", "traffic", "waves"),
    "sigmas": ("sweep",), "scales": ("sweep",), "models": ("sweep",), "noise_designs": ("sweep",),
}


def _refusal(name: str, what: str) -> str:
    """Why ``cbfgen reproduce WHAT`` refuses the option ``name``: one line."""
    option = f"--{name.replace('_', '-')}"
    targets = _APPLIES[name]
    if targets == ("scenarios", "all"):
        return (f"{option} applies to `cbfgen reproduce scenarios` (and the scenarios of `all`) only; the {what} study "
                "fixes its own settings")
    if targets == ("sweep",):
        return f"{option} applies to `cbfgen reproduce sweep` only"
    if name == "qp" and what in ("sumo", "engines"):
        return f"{option} does not apply to `cbfgen reproduce {what}`: it compares the engines with Clarabel"
    if name == "horizon" and what in ("sumo", "engines"):
        return f"{option} does not apply to `cbfgen reproduce {what}`: each scenario runs its own horizon"
    if name == "protocol" and what == "all":
        return f"{option} does not apply to `cbfgen reproduce all`: it runs the aggressive study under both protocols"
    names = [f"`{t}`" for t in targets]
    where = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return f"{option} does not apply to `cbfgen reproduce {what}`, only to {where}"


def check_options_apply(args: argparse.Namespace) -> None:
    """A one-line error for the first option given that ``args.what`` does not apply; then the
    defaults of the options left out (:data:`cbfgen.cli.common.OPTION_DEFAULTS`) filled in."""
    _check_sweep_options(args)
    for name, targets in _APPLIES.items():
        value = getattr(args, name, None)
        if args.what not in targets and value is not None and value is not False:  # (0 is given)
            raise ObjectiveError(_refusal(name, args.what))
    for name, default in OPTION_DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, default)


def reproduce_command(args: argparse.Namespace) -> int:
    """``cbfgen reproduce``: see ``cbfgen reproduce --help``. ``args`` has been through
    :func:`cbfgen.cli.checks.check_options` (and so :func:`check_options_apply`: the defaults are
    filled in)."""
    from cbfgen.studies.executor import check_batch, check_count, check_trials

    out = Path(args.out)
    code = 0
    objectives = objectives_folder(args.objectives)
    # Every check before anything is written or run (a bad --trials must not surface only after
    # the scenarios have run).
    check_horizon(args.horizon)
    cells = _sweep_cells(args) if args.what == "sweep" else None
    if args.what in (*_STUDIES, "sweep"):
        check_trials(args.trials, "--trials")
        check_batch(args.batch, "--batch", hint="")
    if args.what in (*_STUDIES, "traffic"):
        _executor(args)
    if args.what == "traffic":
        from cbfgen.studies.traffic_study import grid_conditions

        check_trials(args.seeds, "--seeds")
        grid_conditions(args.cars, horizon_s=args.horizon if args.horizon is not None else 60.0)  # --cars, --horizon
        if not (objectives / "harmonize.py").is_file():
            raise ObjectiveError(f"{objectives / 'harmonize.py'}: no such file (the study runs harmonize.py of "
                                 "--objectives)")
        from cbfgen.traffic.objectives import compile_role_objectives, load_role_objectives

        compile_role_objectives(load_role_objectives(str(objectives / "harmonize.py")))  # its errors, now
    if args.what == "waves":
        from cbfgen.traffic import TrafficSpec, check_engine

        check_trials(args.seeds, "--seeds")
        _executor(args)
        args.rings = _waves_rings(args.rings)
        for stem in ("wave_brake", "wave_chain"):
            if not (objectives / f"{stem}.py").is_file():
                raise ObjectiveError(f"{objectives / (stem + '.py')}: no such file (the waves study runs "
                                     "wave_brake.py and wave_chain.py of --objectives)")
        if "c" in args.rings:
            check_engine(TrafficSpec(cars=22, lanes=1, length_m=230.0, dt=0.1, horizon_s=1.0), "sumo")  # ring (c)
    if args.what == "sumo":
        check_count(args.seeds, "--seeds", 1)
    if args.what in ("scenarios", "all", "sumo", "engines"):
        from cbfgen.studies.scenarios import SCENARIOS

        missing = [n for n in SCENARIOS if not (objectives / f"{n}.py").is_file()]
        if missing:
            raise ObjectiveError(f"{objectives / (missing[0] + '.py')}: no such scenario file "
                                 f"(give the folder of the nine scenario files with --objectives)")
    if args.what in ("scenarios", "all"):
        from cbfgen.output.atomic import atomic_folder
        from cbfgen.studies.scenarios import reproduce_scenarios

        writable_folder(out / "scenarios")
        with atomic_folder(out / "scenarios") as staging:  # replaced whole once all eighteen runs are done
            rows = reproduce_scenarios(objectives, staging, run_options(args), plots=not args.no_plots,
                                      jobs=args.jobs or os.cpu_count() or 1)
        bad = [r["scenario"] for r in rows if not r["as_required"]]
        print(f"{len(rows) - len(bad)}/{len(rows)} scenarios as required -> {out / 'scenarios'}/scenarios.md")
        code = 1 if bad else 0
    if args.what == "sumo":
        _reproduce_sumo(args, out, objectives)
    if args.what == "engines":
        _reproduce_engines(args, out, objectives)
    if args.what == "sweep":
        _reproduce_sweep(args, out, cells)
    if args.what == "traffic":
        _reproduce_traffic(args, out, objectives)
    if args.what == "waves":
        _reproduce_waves(args, out, objectives)
    if args.what in ("flow", "all"):
        _reproduce_flow(args, out)
    if args.what in ("aggressive", "all"):
        protocols = ("safe", "paper") if args.what == "all" else (args.protocol,)
        for protocol in protocols:
            _reproduce_aggressive(args, out, protocol)
        if args.designs:
            _reproduce_designs(args, out)
    from cbfgen.studies.report import write_report

    print(f"report -> {write_report(out)}")
    return code


def _reproduce_sumo(args: argparse.Namespace, out: Path, objectives: Path) -> None:
    from cbfgen.engines.sumo import SumoEngine
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.engines import compare_engines, mismatch_study, sumo_report

    api = SumoEngine("probe", dt=0.1, horizon_s=1.0).api  # fails now, with the install hint, if SUMO is missing
    folder = out / "sumo"
    writable_folder(folder)
    jobs = args.jobs or os.cpu_count() or 1
    bar = progress_bar(9 * 3, "engines")
    rows = compare_engines(objectives, jobs=jobs, progress=bar.update)
    bar.close()
    bar = progress_bar(9 * 5 * args.seeds, "mismatch")
    mismatch = mismatch_study(objectives, seeds=args.seeds, jobs=jobs, progress=bar.update, first_seed=args.seed)
    bar.close()
    from cbfgen.engines.sumo import sumo_version

    version = sumo_version()
    files = {"engines.json": json.dumps(rows, indent=2) + "\n", "mismatch.json": json.dumps(mismatch, indent=2) + "\n",
             "sumo.md": sumo_report(rows, mismatch, version, api)}
    write_folder(folder, files)
    same = sum(r["same_outcome"] for r in rows)
    print(f"sumo: {same}/{len(rows)} scenarios with the same outcome on both engines (rule-based lane changes); "
          f"model mismatch (full noise) success in SUMO {sum(r['sumo_full']['success'] for r in mismatch)}/"
          f"{sum(r['seeds'] for r in mismatch)} runs, with SUMO's lane-change model "
          f"{sum(r['sumo_lc']['success'] for r in mismatch)}/{sum(r['seeds'] for r in mismatch)} -> {folder}/sumo.md")


def _reproduce_engines(args: argparse.Namespace, out: Path, objectives: Path) -> None:
    from cbfgen.engines.highway import highway_env_version
    from cbfgen.engines.sumo import SumoEngine, sumo_version
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.engines import ALL_ENGINES, compare_engines
    from cbfgen.studies.engines_highway import engines_report

    # both fail now, with their install hints, if an engine is missing
    versions = {"sumo": f"{sumo_version()} ({SumoEngine('probe', dt=0.1, horizon_s=1.0).api})",
                "highway_env": highway_env_version()}
    folder = out / "engines"
    writable_folder(folder)
    bar = progress_bar(9 * len(ALL_ENGINES), "engines")
    rows = compare_engines(objectives, jobs=args.jobs or os.cpu_count() or 1, progress=bar.update,
                           engines=ALL_ENGINES)
    bar.close()
    write_folder(folder, {"engines.json": json.dumps(rows, indent=2) + "\n",
                          "engines.md": engines_report(rows, versions)})
    met = {label: sum(r["runs"][label]["success"] for r in rows) for label, _ in ALL_ENGINES}
    print("engines: objective met without collision in "
          + ", ".join(f"{label} {n}/{len(rows)}" for label, n in met.items())
          + f" -> {folder}/engines.md")


def _reproduce_flow(args: argparse.Namespace, out: Path) -> None:
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.flow import flow_figure, flow_trials_csv, run_flow_study

    folder = out / "flow"
    writable_folder(folder)
    bar = progress_bar(args.trials, "flow")
    rows, summary = run_flow_study(args.trials, args.seed, args.jobs or os.cpu_count() or 1,
                                   horizon_s=args.horizon if args.horizon is not None else 120.0,
                                   progress=bar.update, batch=args.batch, qp=args.qp or "c", **_executor(args))
    bar.close()
    files = {"flow.json": json.dumps(summary, indent=2) + "\n", "flow_trials.csv": flow_trials_csv(rows)}
    if not args.no_plots:
        files["flow.png"] = flow_figure(rows)
    write_folder(folder, files)
    ms, sg = summary["mean_speed"], summary["speed_gap"]
    print(f"flow: {summary['trials']} trials; {summary['in_assigned_lane']:.0%} of the humans in their assigned "
          f"lane ({summary['in_assigned_lane_noinf']:.0%} without influence); first pass: {summary['turns']} turns, "
          f"{summary['moved']} moved, {summary['skipped']} skipped ({summary['skipped_no_robot']} with no robot "
          f"able to act, {summary['skipped_timeout']} out of time), {summary['unfinished']} unfinished, "
          f"{summary['not_reached']} humans never reached; mean "
          f"speed {ms['t0']:.2f} -> {ms['t120']:.2f} m/s (t = {ms['t']:.2f}), vs no influence "
          f"{ms['noinf']['t120_noinf']:.2f} (t = {ms['noinf']['t']:.2f}); speed gap {sg['t0']:.2f} -> "
          f"{sg['t120']:.2f} (t = {sg['t']:.2f}), vs no influence {sg['noinf']['t120_noinf']:.2f} "
          f"(t = {sg['noinf']['t']:.2f}); collisions {summary['collisions']}/{summary['collisions_noinf']} "
          f"-> {folder}/")


def _reproduce_designs(args: argparse.Namespace, out: Path) -> None:
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.aggressive.study import designs_markdown, run_designs

    folder = out / "aggressive_designs"
    writable_folder(folder)
    trials = min(args.trials, 30)  # --trials >= 2 is checked up front
    rows = run_designs(trials, args.seed, args.jobs or os.cpu_count() or 1)
    write_folder(folder, {"designs.json": json.dumps(rows, indent=2) + "\n",
                              "designs.md": designs_markdown(rows)})
    for r in rows:
        ji = r["jerk_intended"]
        print(f"design {r['design']}: intended jerk {ji['influence_mean']:.4f} vs {ji['control_mean']:.4f} "
              f"(t = {ji['t']:.2f}); R1's own jerk {r['robot_jerk']['influence_mean']:.3f} vs "
              f"{r['robot_jerk']['control_mean']:.3f}")
    print(f"-> {folder}/designs.md")


def _reproduce_aggressive(args: argparse.Namespace, out: Path, protocol: str) -> None:
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.aggressive import AggressiveConfig, run_study
    from cbfgen.studies.aggressive.study import figure, trials_csv

    folder = out / f"aggressive_{protocol}"
    writable_folder(folder)
    jobs = args.jobs or os.cpu_count() or 1
    files, results = {}, {}
    for dt in (0.1, 0.01):  # the authors' Δt, and the scenarios' (docs/design.md §7)
        config = AggressiveConfig(trials=args.trials, protocol=protocol, seed=args.seed, dt=dt, qp=args.qp or "c",
                                  batch=args.batch, horizon_s=args.horizon if args.horizon is not None else 60.0)
        bar = progress_bar(args.trials, f"aggressive {protocol} dt={dt}")
        trials, summary = run_study(config, jobs=jobs, progress=bar.update, **_executor(args))
        bar.close()
        results[dt] = summary
        suffix = "" if dt == 0.1 else "_dt0.01"
        files[f"aggressive_trials{suffix}.csv"] = trials_csv(trials)
        if not args.no_plots:
            files[f"aggressive{suffix}.png"] = figure(trials, dt)
    main = dict(results[0.1])
    main["dt_0.01"] = results[0.01]
    files["aggressive.json"] = json.dumps(main, indent=2) + "\n"
    write_folder(folder, files)
    for dt, s in results.items():
        j, ji = s["jerk"], s["jerk_intended"]
        print(f"aggressive ({protocol}, dt={dt}): {s['trials']} pairs, {s['redrawn']} redrawn, collisions "
              f"{s['collisions']['influence']}/{s['collisions']['control']} (influence/control); mean |jerk| "
              f"{j['influence_mean']:.3f} vs {j['control_mean']:.3f} (t = {j['t']:.2f}, p = {j['p']:.2g}); "
              f"intended {ji['influence_mean']:.3f} vs {ji['control_mean']:.3f} (t = {ji['t']:.2f}, p = {ji['p']:.2g}) "
              f"-> {folder}/")


def _check_sweep_options(args: argparse.Namespace) -> None:
    """The settings the sweep fixes: given at another value, a one-line error."""
    if args.what != "sweep":
        return
    if args.executor not in (None, "local") or args.batch is not None or args.qp not in (None, "c") \
            or args.horizon is not None or args.protocol not in (None, "safe") or args.designs:
        raise ObjectiveError("`cbfgen reproduce sweep` fixes its own settings (safe protocol, Δt = 0.1 s, 60 s, the C "
                             "QP, local processes): only --trials, --seed, --jobs, --out and the sweep's lists apply")


def _list(text: str | None, name: str, default, convert):
    if text is None:
        return tuple(default)
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ObjectiveError(f"--{name} is an empty list: the sweep would have no cells of it")
    try:
        return tuple(convert(t) for t in items)
    except ValueError:
        raise ObjectiveError(f"--{name}: not a comma-separated list of numbers: {text!r}") from None


def _sweep_cells(args: argparse.Namespace) -> list:
    """The sweep's cells from the options, every error (an unknown design, an empty cell list,
    a σ < 0) a one-line error before any run."""
    from cbfgen.studies.aggressive import sweep
    from cbfgen.studies.aggressive.designs import NOISE_DESIGNS

    sigmas = _list(args.sigmas, "sigmas", sweep.SIGMAS, float)
    scales = _list(args.scales, "scales", sweep.SCALES, float)
    models = _list(args.models, "models", sweep.MODELS, str)
    designs = _list(args.noise_designs, "noise-designs", [d.name for d in NOISE_DESIGNS], str)
    cells = sweep.default_cells(sigmas, scales, models, designs)
    try:
        for value in (*sigmas, *scales):
            if not 0 <= value < float("inf"):
                raise ValueError(f"--sigmas and --scales must be finite and ≥ 0, got {value:g}")
        sweep.check_cells(cells)
        from cbfgen.studies.aggressive.designs import noise_design

        for name in designs:
            noise_design(name)
    except ValueError as error:
        raise ObjectiveError(str(error)) from None
    return cells


def _reproduce_sweep(args: argparse.Namespace, out: Path, cells: list) -> None:
    import time

    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.aggressive import sweep
    from cbfgen.studies.aggressive.designs import noise_design

    folder = out / "sweep"
    writable_folder(folder)
    jobs = args.jobs or os.cpu_count() or 1
    running = [c for c in cells if not noise_design(c.design).needs]
    bar = progress_bar(args.trials * len(running), "sweep")
    started = time.perf_counter()
    rows = sweep.run_sweep(cells, args.trials, args.seed, jobs=jobs, progress=bar.update)
    wall = time.perf_counter() - started
    bar.close()
    meta = {"trials": args.trials, "seed": args.seed, "jobs": jobs, "wall_s": round(wall, 1), "protocol": "safe",
            "dt": 0.1, "horizon_s": 60.0, "qp": "c", "cells": len(cells),
            "skipped": [{"cell": r["cell"].key, "reason": r["skipped"]} for r in rows if r["skipped"]]}
    files = {"sweep.csv": sweep.sweep_csv(rows), "sweep_trials.csv": sweep.sweep_trials_csv(rows),
             "sweep.json": json.dumps(sweep.sweep_json(rows, meta), indent=2) + "\n",
             "sweep.md": sweep.sweep_markdown(rows, meta)}
    if not args.no_plots:
        files["sweep.png"] = sweep.sweep_figure(rows)
    write_folder(folder, files)
    for line in sweep.findings(rows):
        print(line.replace("**", ""))
    print(f"sweep: {len(cells)} cells ({len(meta['skipped'])} skipped), {args.trials} pairs each, "
          f"{wall:.0f} s -> {folder}/")


def _reproduce_traffic(args: argparse.Namespace, out: Path, objectives: Path) -> None:
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.traffic_study import DENSITIES, FORMS, SHARES, run_traffic_grid, trials_csv

    objective = objectives / "harmonize.py"  # there: checked up front
    folder = out / "traffic"
    writable_folder(folder)
    bar = progress_bar(args.seeds * (2 * len(SHARES) - 1) * len(DENSITIES) * len(FORMS), "traffic")
    rows, summary = run_traffic_grid(str(objective), args.seeds, args.seed, cars=args.cars,
                                     horizon_s=args.horizon if args.horizon is not None else 60.0,
                                     jobs=args.jobs or os.cpu_count() or 1, progress=bar.update, **_executor(args))
    bar.close()
    write_folder(folder, {"traffic.json": json.dumps(summary, indent=2) + "\n", "traffic_trials.csv": trials_csv(rows)})
    for condition in summary["conditions"]:
        label = f"{condition['density_per_km_per_lane']:g}/km/lane, IDM {condition['idm']}"
        for share, block in condition["against_idm_robots"].items():
            v, j = block["human_speed_std"], block["human_jerk_intended"]
            print(f"traffic {label}, share {share}, vs the same robots on IDM: humans' speed sd {v['mean_diff']:+.4f} "
                  f"m/s [{v['ci95'][0]:+.4f}, {v['ci95'][1]:+.4f}]; intended jerk {j['mean_diff']:+.4f} "
                  f"[{j['ci95'][0]:+.4f}, {j['ci95'][1]:+.4f}]; collisions {condition['collisions'][share]}")
    print(f"-> {folder}/traffic.json")


def _reproduce_waves(args: argparse.Namespace, out: Path, objectives: Path) -> None:
    from cbfgen.output.atomic import write_folder
    from cbfgen.studies.waves_report import space_time_figure, speed_sd_figure, waves_answers, waves_markdown
    from cbfgen.studies.waves_study import CONTROLLERS_A, SHARES_B, run_waves_study, waves_csv

    folder = out / "waves"
    writable_folder(folder)
    runs = len(CONTROLLERS_A) * (("a" in args.rings) + ("c" in args.rings)) + len(SHARES_B) * ("b" in args.rings)
    bar = progress_bar(args.seeds * runs, "waves")
    rows, summary = run_waves_study(str(objectives), args.seeds, args.seed, jobs=args.jobs or os.cpu_count() or 1,
                                    rings=args.rings, progress=bar.update, **_executor(args))
    bar.close()
    text = waves_markdown(summary)
    figures = {f"speed_sd_{ring}.png": speed_sd_figure(summary, ring) for ring in summary["rings"]}
    if "a" in args.rings:  # the space-time diagrams are ring (a)'s
        figures["space_time_a.png"] = space_time_figure(rows)
    write_folder(folder, {"waves.csv": waves_csv(rows), "waves.json": json.dumps(summary, indent=1) + "\n",
                          "waves.md": text, **figures})
    for line in waves_answers(summary):  # waves.md's "What the data say", without its bullets
        print(line)
    print(f"-> {folder}/waves.md")


def _waves_rings(text: str) -> tuple[str, ...]:
    """``--rings`` as the study's ring names, in the study's order; a one-line error otherwise."""
    from cbfgen.studies.waves_study import RINGS

    given = [part.strip() for part in text.split(",")]
    unknown = [name for name in given if name not in RINGS]
    if unknown or not given:
        name = unknown[0] if len(unknown[0]) <= 20 else unknown[0][:20] + "…"  # one readable line, any input
        raise ObjectiveError(f"--rings: unknown ring {name!r} (give a comma list of {', '.join(RINGS)}, "
                             "e.g. --rings a,b)")
    return tuple(name for name in RINGS if name in given)


def _executor(args: argparse.Namespace) -> dict:
    if args.executor == "dask" and not args.scheduler:
        raise ObjectiveError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    if args.scheduler and args.executor != "dask":
        raise ObjectiveError("--scheduler applies only with --executor dask (the local executor starts its own "
                             "processes)")
    return {"executor": args.executor, "scheduler": args.scheduler}

