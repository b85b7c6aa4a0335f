"""``cbfgen reproduce waves`` (issue 20 item 6): stop-and-go waves on the ring, and whether the
published controllers and the wave objectives dissipate them.

Three rings, paired by seed across controllers (the draws and the acceleration noise of a seed do
not depend on the controller or the share). On the built-in engine the seeds of one ring and
controller are one lockstep batch (:func:`cbfgen.traffic.run.run_traffic_batch`: B trials of one
core, each trial's numbers those of its seed run alone as ``cbfgen traffic``; batches of
:data:`~cbfgen.studies.executor.MAX_BATCH` seeds past that many); on SUMO each seed
runs alone (in-process through libsumo, where a batch of SUMOs would need TraCI's sockets); the
batches are the tasks ``--jobs`` spreads:

- **(a)** the single-lane ring of :data:`RING_A` (22 cars, 230 m, the ``flow`` set, uniform start
  at rest, ``--accel-noise 0.2``, Δt = 0.1 s, 600 s with a 300 s warm-up), one robot, with the
  controllers of :data:`CONTROLLERS_A`: all human, FollowerStopper (U the ring's uniform
  equilibrium speed), PI with saturation, each wave objective over IDM, and the best objective
  (:data:`BEST_OBJECTIVE`, the lower development speed sd of the grid, BENCHMARKS.md §14) over the
  better published controller — the one of the two with the lower mean speed sd on development
  seeds :data:`DEVELOPMENT_SEEDS`, decided by the study itself before the reported runs;
- **(b)** a 3-lane ring of 300 cars with lane changes (:data:`RING_B`: the same density per lane,
  100 cars per lane on 1045 m), robot shares :data:`SHARES_B`, the robots on the better published
  controller;
- **(c)** ring (a) on ``--engine sumo`` (SUMO's IDM with the same parameters), every controller of (a).

Every run is a pure function of its task, so the results do not depend on ``--jobs`` or the order
the runs finish in.
"""
from __future__ import annotations

from dataclasses import asdict
from typing import Sequence

import numpy as np

from cbfgen.output.csvtext import csv_text, significant
from cbfgen.studies.executor import MAX_BATCH, map_trials
from cbfgen.studies.stats import paired_test
from cbfgen.traffic.draws import TrafficSpec

__all__ = ["RINGS", "RING_A", "RING_B", "SHARES_B", "CONTROLLERS_A", "BEST_OBJECTIVE", "DEVELOPMENT_SEEDS",
           "CSV_COLUMNS", "METRICS", "run_waves_study", "waves_csv"]

#: The study's rings, in its order (``cbfgen reproduce waves --rings``).
RINGS = ("a", "b", "c")
#: Ring (a): the field's ring (docs/traffic.md "The wave ring").
RING_A = dict(cars=22, lanes=1, length_m=230.0, humans="flow", start="uniform", accel_noise=0.2, dt=0.1,
              horizon_s=600.0, warmup_s=300.0)
#: Ring (b): 300 cars on 3 lanes at ring (a)'s density per lane, with lane changes.
RING_B = {**RING_A, "cars": 300, "lanes": 3, "length_m": 1045.0}
#: Ring (b)'s robot shares.
SHARES_B = (0.0, 0.05, 0.1, 0.2)
#: The objective the grid chose best (lowest development speed sd, BENCHMARKS.md §14).
BEST_OBJECTIVE = "wave_brake"
#: Seeds on which the study picks the better published controller (never reported).
DEVELOPMENT_SEEDS = tuple(range(100, 105))
ONE_ROBOT = 1.0 / 22.0
#: Ring (a)'s controllers: (label, robot share, nominal controller, objective file stem or None);
#: ``"better"`` is the better published controller.
CONTROLLERS_A = (("all human", 0.0, "idm", None), ("followerstopper", ONE_ROBOT, "followerstopper", None),
                 ("pi-saturation", ONE_ROBOT, "pi-saturation", None),
                 ("wave_brake over idm", ONE_ROBOT, "idm", "wave_brake"),
                 ("wave_chain over idm", ONE_ROBOT, "idm", "wave_chain"),
                 (f"{BEST_OBJECTIVE} over better", ONE_ROBOT, "better", BEST_OBJECTIVE))
#: waves.csv's metrics (``summary.json``'s ``waves``).
METRICS = ("speed_std", "speed_std_across_cars", "mean_speed", "min_speed", "hard_brakes_per_vkm", "energy_per_vkm",
           "human_jerk", "min_gap", "collisions", "dissipation_s")
CSV_COLUMNS = ("ring", "share", "controller", "objective", "seed", *METRICS)
#: The paired comparisons in waves.json.
PAIRED = ("speed_std", "speed_std_across_cars", "hard_brakes_per_vkm", "energy_per_vkm", "human_jerk", "min_gap")
#: Every how many recorded samples (0.1 s) the across-car sd series keeps one.
SERIES_EVERY = 10


def _run(task: tuple) -> list[dict]:
    """One batch: (ring, label, objectives folder, each seed's spec fields, objective stem, engine,
    keep the first seed's trajectory) -> a row per seed (picklable both ways)."""
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.traffic.run import run_traffic_batch

    ring, label, folder, fields, objective, engine, keep = task
    objectives = [] if objective is None else load_objective_file(f"{folder}/{objective}.py").scenarios
    results = run_traffic_batch([TrafficSpec(**f) for f in fields], objectives, progress=False, engine=engine)
    return [_row(ring, label, objective, result, keep and b == 0) for b, result in enumerate(results)]


def _row(ring: str, label: str, objective: str | None, result, keep: bool) -> dict:
    """waves.csv's row of one seed's result, with its across-car sd series (and its trajectory)."""
    spec = result.spec
    w = result.summary["waves"]
    late = result.t > spec.warmup_s + 1e-9
    sd = result.v[late].astype(float).std(axis=1)[::SERIES_EVERY]
    row = {"ring": ring, "share": round(spec.robot_share, 6), "controller": label, "objective": objective or "",
           "seed": spec.seed, **{m: w[m] for m in METRICS}, "series_t": result.t[late][::SERIES_EVERY].tolist(),
           "series_sd": sd.tolist(), "nominal": spec.robot_controller, "fs_speed": _fs_speed(spec, result.summary)}
    if keep:  # the space-time diagram's data, every 0.5 s
        row["trajectory"] = {"t": result.t[::5].tolist(), "p": result.p[::5].tolist(), "v": result.v[::5].tolist(),
                             "kind": result.kind.tolist(), "ring_m": spec.ring_m}
    return row


def _fs_speed(spec: TrafficSpec, summary: dict) -> float | None:
    """The U a FollowerStopper robot drove at (None for other controllers): ``--fs-speed``, else the
    ring's uniform equilibrium speed, as :func:`cbfgen.traffic.run.robot_controller` chooses it
    (read here from the run's string stability, so waves.md need not hard-code it)."""
    if spec.robot_controller != "followerstopper" or spec.robot_share == 0:
        return None
    return spec.fs_speed if spec.fs_speed is not None else summary["string_stability"].get("equilibrium_speed")


def _fields(ring: dict, seed: int, share: float, nominal: str, times: dict | None = None) -> dict:
    spec = TrafficSpec(**{**ring, **(times or {})}, seed=seed, robot_share=share, robot_controller=nominal)
    spec.validate()
    return asdict(spec)


def better_published(folder: str, jobs: int = 1, executor: str = "local", scheduler=None,
                     times: dict | None = None) -> tuple[str, dict]:
    """The published controller (FollowerStopper or PI with saturation) with the lower mean speed
    sd on ring (a) over :data:`DEVELOPMENT_SEEDS`, and both means."""
    tasks = [("a", c, folder, [_fields(RING_A, s, ONE_ROBOT, c, times) for s in DEVELOPMENT_SEEDS], None,
              "builtin", False) for c in ("followerstopper", "pi-saturation")]
    rows = _flat(map_trials(_run, tasks, jobs=jobs, executor=executor, scheduler=scheduler))
    means = {c: float(np.mean([r["speed_std"] for r in rows if r["controller"] == c]))
             for c in ("followerstopper", "pi-saturation")}
    return min(means, key=means.get), means


def run_waves_study(folder: str, seeds: int, seed: int = 0, jobs: int = 1, executor: str = "local", scheduler=None,
                    rings: Sequence[str] = RINGS, progress=None, horizon_s: float | None = None,
                    warmup_s: float | None = None) -> tuple[list, dict]:
    """Run the rings of ``rings`` over seeds ``seed … seed + seeds − 1``.

    Parameters
    ----------
    folder : str
        The objectives folder (``wave_brake.py``, ``wave_chain.py``).
    rings : sequence of str
        Which of :data:`RINGS` to run (``"c"`` needs SUMO). The development runs that choose the
        better published controller run whatever the rings.
    horizon_s, warmup_s : float, optional
        Other horizon and warm-up than the rings' (600 s, 300 s), for quick checks.

    Returns
    -------
    rows : list of dict
        One per run (waves.csv's columns, the across-car sd series, and for the first seed of
        ring (a) the trajectory).
    summary : dict
        The settings (``ring_a``, ``ring_b``: the rings as run; ``followerstopper_u``: per ring,
        FollowerStopper's U), the development choice, per ring and controller the means and the
        paired tests against all human (ring (b): against share 0).
    """
    times = {k: v for k, v in (("horizon_s", horizon_s), ("warmup_s", warmup_s)) if v is not None}
    better, dev = better_published(folder, jobs, executor, scheduler, times)
    order = [seed + k for k in range(seeds)]
    tasks = []
    for ring, engine in (("a", "builtin"), ("c", "sumo")):
        if ring not in rings:
            continue
        for label, share, nominal, objective in CONTROLLERS_A:
            nominal = better if nominal == "better" else nominal
            label = label.replace("better", better)
            fields = [_fields(RING_A, s, share, nominal, times) for s in order]
            # On SUMO each seed is its own task: a batch of SUMOs talks to them through TraCI's
            # sockets, and those round trips made ring (c) about 3x slower than each seed alone through
            # libsumo in-process (BENCHMARKS §15); the numbers are the same either way.
            for batch in (_chunks(fields) if engine == "builtin" else [[f] for f in fields]):
                tasks.append((ring, label, folder, batch, objective, engine, ring == "a" and batch[0] is fields[0]))
    for share in SHARES_B if "b" in rings else ():
        label = "all human" if share == 0 else better
        fields = [_fields(RING_B, s, share, better if share else "idm", times) for s in order]
        tasks.extend(("b", label, folder, batch, None, "builtin", False) for batch in _chunks(fields))
    rows = _flat(map_trials(_run, tasks, jobs=jobs, executor=executor, scheduler=scheduler, progress=progress,
                             weight=len))  # progress in runs: a batch is its seeds
    return rows, _summarize(rows, order, better, dev, times)


def _chunks(fields: list[dict]) -> list[list[dict]]:
    """The lockstep batches of one ring and controller: every seed in one batch up to
    :data:`~cbfgen.studies.executor.MAX_BATCH` seeds (the study's 20 are one), and more seeds in
    batches of that size, so that any ``--seeds`` fits in memory (a trial's numbers do not depend
    on its batch)."""
    return [fields[k:k + MAX_BATCH] for k in range(0, len(fields), MAX_BATCH)]


def _flat(batches: list[list[dict]]) -> list[dict]:
    """The rows of every batch, in the tasks' order and each batch's seed order."""
    return [row for rows in batches for row in rows]


def _summarize(rows: list, order: list, better: str, dev: dict, times: dict | None = None) -> dict:
    by = {(r["ring"], r["controller"], r["share"], r["seed"]): r for r in rows}
    # the rings as run (a quick check's horizon and warm-up included): waves.md reads its settings here
    out = {"seeds": order, "better_published": better, "development_seeds": list(DEVELOPMENT_SEEDS),
           "development_speed_std": dev, "best_objective": BEST_OBJECTIVE,
           "ring_a": {**RING_A, **(times or {})}, "ring_b": {**RING_B, **(times or {})}, "shares_b": list(SHARES_B),
           "followerstopper_u": _followerstopper_u(rows), "rings": {}}
    groups = sorted({(r["ring"], r["controller"], r["share"]) for r in rows},
                    key=lambda g: (g[0], g[2], [r["controller"] for r in rows].index(g[1])))
    for ring, label, share in groups:
        runs = [by[(ring, label, share, s)] for s in order]
        base_key = (ring, "all human", 0.0)
        entry = {"controller": label, "share": share, "objective": runs[0]["objective"],
                 "means": {m: _mean([r[m] for r in runs]) for m in METRICS if m != "dissipation_s"},
                 "dissipated": sum(r["dissipation_s"] is not None for r in runs),
                 "collisions": int(sum(r["collisions"] for r in runs)),
                 "speed_sd_over_time": {"t": runs[0]["series_t"],
                                        "mean_sd": np.mean([r["series_sd"] for r in runs], axis=0).round(6).tolist()}}
        if (ring, label, share) != base_key:
            base = [by[base_key + (s,)] for s in order]
            entry["against_all_human"] = {m: paired_test([r[m] for r in runs], [b[m] for b in base]).as_dict()
                                          for m in PAIRED}
        out["rings"].setdefault(ring, []).append(entry)
    return out


def _followerstopper_u(rows: list) -> dict:
    """Per ring, the U its FollowerStopper robots drove at (the same on every seed: the humans' set
    and the ring's density fix it); rings without FollowerStopper robots are left out."""
    return {r["ring"]: r["fs_speed"] for r in rows if r.get("fs_speed") is not None}


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def waves_csv(rows: list) -> str:
    """waves.csv: one line per run, :data:`CSV_COLUMNS` (floats to 10 significant digits)."""
    return csv_text(list(CSV_COLUMNS), (["" if r[c] is None else r[c] for c in CSV_COLUMNS] for r in rows),
                    number=significant(10))
