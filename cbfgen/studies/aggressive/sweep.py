"""When does influence help? The aggressive study mapped over noise and model mismatch (issue 12).

The aggressive study (safe protocol, Δt = 0.1 s, matched pairs), one factor varied at a time, the
others at docs/design.md §7's values: the acceleration noise σ_a on H1 and B1 (:data:`SIGMAS`), a factor k
on every parameter-noise SD (:data:`SCALES`), and the controller's model of H1 — ``nominal`` (the
aggressive set) or ``oracle`` (the trial's true drawn parameters) — each σ_a and k with both
models. Then the designs of :data:`cbfgen.studies.aggressive.designs.NOISE_DESIGNS` on the same trials at
σ_a ∈ :data:`DESIGN_SIGMAS`. Every cell runs the same trials (the seeds depend only on the study
seed and the trial index; a cell's noise is the same standard-normal draws scaled), so cells
differ only in what they vary.

Per cell: the paired difference in H1's mean |jerk| (intended and applied) with its 95 % CI, t,
p and d_z (:func:`cbfgen.studies.stats.paired_test`), collisions, relaxed steps, and the part of
the jerk no causal controller can remove (:func:`cbfgen.studies.aggressive.noise_floor`).
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass, replace

import numpy as np

from cbfgen.output.csvtext import csv_text
from cbfgen.studies.aggressive.designs import NOISE_DESIGNS, DesignUnavailable, noise_design
from cbfgen.studies.aggressive.study import AggressiveConfig, TrialResult, control_key, run_trials_shared
from cbfgen.studies.executor import MAX_BATCH, batches, check_positive, check_trials, map_trials
from cbfgen.studies.stats import paired_test

__all__ = ["Cell", "SIGMAS", "SCALES", "MODELS", "DESIGN_SIGMAS", "default_cells", "check_cells", "run_sweep",
           "sweep_csv", "sweep_trials_csv", "sweep_figure", "findings", "design_findings", "floor_findings",
           "cell_stats", "sweep_json", "sweep_markdown", "crossing", "rows_from_csv", "TRIAL_COLUMNS", "SWEEP_COLUMNS"]

SIGMAS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)  # m/s², the acceleration noise
SCALES = (0.0, 0.5, 1.0, 2.0)  # factor on docs/design.md §7's parameter-noise SDs
MODELS = ("nominal", "oracle")
DESIGN_SIGMAS = (0.1, 0.2)
BASE_SIGMA, BASE_SCALE = 0.2, 1.0  # docs/design.md §7


@dataclass(frozen=True)
class Cell:
    """One configuration of the sweep: which factor it belongs to and its settings."""

    factor: str  # "sigma_a" (σ_a varies), "param_scale" (k varies) or "design"
    accel_sd: float
    param_scale: float
    model: str
    design: str = "measured"

    @property
    def design_name(self) -> str:
        return getattr(self.design, "name", self.design)

    @property
    def key(self) -> str:
        return f"{self.factor}/sigma={self.accel_sd:g}/k={self.param_scale:g}/{self.model}/{self.design_name}"

    def config(self, trials: int, seed: int, horizon_s: float = 60.0) -> AggressiveConfig:
        return AggressiveConfig(trials=trials, seed=seed, protocol="safe", dt=0.1, horizon_s=horizon_s,
                                accel_sd=self.accel_sd,
                                param_scale=self.param_scale, model=self.model, noise_design=self.design)


def default_cells(sigmas=SIGMAS, scales=SCALES, models=MODELS, designs=None,
                  design_sigmas=DESIGN_SIGMAS) -> list[Cell]:
    """The sweep's cells: σ_a × model (k = 1), k × model (σ_a = 0.2; the k = 1 cell is the
    σ_a sweep's and is not repeated), and every design but ``measured`` × σ_a of the designs ×
    model (k = 1; the ``measured`` design is the σ_a sweep's own cell)."""
    designs = [d.name for d in NOISE_DESIGNS] if designs is None else list(designs)
    cells = [Cell("sigma_a", s, BASE_SCALE, m) for m in models for s in sigmas]
    cells += [Cell("param_scale", BASE_SIGMA, k, m) for m in models for k in scales
              if not (k == BASE_SCALE and BASE_SIGMA in sigmas)]
    cells += [Cell("design", s, BASE_SCALE, m, d) for d in designs if d != "measured" for m in models
              for s in design_sigmas]
    return cells


def check_cells(cells: list[Cell]) -> None:
    """Every error a sweep's cells can have, before any run (ValueError, one line)."""
    if not cells:
        raise ValueError("the sweep has no cells: give at least one σ_a, k, model or design")
    for cell in cells:
        if not (math.isfinite(cell.accel_sd) and cell.accel_sd >= 0):
            raise ValueError(f"the acceleration noise σ_a must be a finite number ≥ 0, got {cell.accel_sd:g}")
        if not (math.isfinite(cell.param_scale) and cell.param_scale >= 0):
            raise ValueError(f"the parameter-noise factor k must be a finite number ≥ 0, got {cell.param_scale:g}")
        if cell.model not in MODELS:
            raise ValueError(f"unknown controller model {cell.model!r}: use one of {', '.join(MODELS)}")
        noise_design(cell.design)  # an unknown design: ValueError naming the known ones


def run_sweep(cells: list[Cell], trials: int, seed: int, jobs: int = 1, progress=None,
              horizon_s: float = 60.0) -> list[dict]:
    """Run every cell (all cells' batches in one pool) and return one row per cell: the cell,
    its trials (:class:`TrialResult`) and statistics, or ``skipped`` with the reason.
    ``horizon_s`` is the study's 60 s (shorter only in tests). ``trials`` below 2 (no paired
    test) is a ``ValueError`` before any run, as are a horizon that is not positive and a bad cell
    (:func:`check_cells`)."""
    check_trials(trials)
    check_positive(horizon_s, "horizon_s")
    check_cells(cells)
    rows, groups = [], {}
    for index, cell in enumerate(cells):
        row = {"cell": cell, "trials": [], "skipped": None}
        try:
            design = noise_design(cell.design)
            if design.needs:
                design.objective_design(cell.accel_sd)  # raises DesignUnavailable with the reason
        except DesignUnavailable as error:
            row["skipped"] = str(error)
        rows.append(row)
        if row["skipped"] is None:  # cells of one control key share their control runs
            config = cell.config(trials, seed, horizon_s)
            groups.setdefault(control_key(config), []).append((index, config))
    tasks, owners = [], []
    for members in groups.values():
        for indices in batches(trials, jobs, None, MAX_BATCH):
            tasks.append((tuple(c for _, c in members), list(indices)))
            owners.append([i for i, _ in members])
    results = map_trials(run_trials_shared, tasks, jobs=jobs, progress=progress,
                         weight=lambda result: sum(len(r) for r in result))
    for owner, result in zip(owners, results):
        for index, batch in zip(owner, result):
            rows[index]["trials"].extend(_lean(t) for t in batch)
    for row in rows:
        row["stats"] = cell_stats(row["trials"]) if row["skipped"] is None else None
    return rows


@dataclass(frozen=True)
class SweepTrial:
    """One trial of a cell: :class:`TrialResult`'s numbers without the time series (hundreds
    of cells × trials would not fit in memory), plus H1's mean gap and speed per condition (the
    operating point, which sets how much of the noise reaches the jerk)."""

    result: TrialResult
    gap_influence: float
    gap_control: float
    speed_influence: float
    speed_control: float

    def __getattr__(self, name):
        return getattr(self.result, name)


def _lean(trial: TrialResult) -> SweepTrial:
    series = trial.series
    return SweepTrial(replace(trial, series={}), *(float(np.mean(series[c][k])) for k in ("gap", "v")
                                                  for c in ("influence", "control")))


#: sweep_trials.csv: the cell's settings, then the trial's numbers (every statistic of sweep.csv
#: is a function of these columns, tests/studies/test_studies.py recomputes them).
TRIAL_COLUMNS = ["cell", "factor", "sigma_a", "param_scale", "model", "design", "trial", "seed", "redrawn",
                 "jerk_influence", "jerk_control", "jerk_intended_influence", "jerk_intended_control",
                 "collisions_influence", "collisions_control", "relaxed_steps", "floor_intended_influence",
                 "floor_intended_control", "floor_applied_influence", "floor_applied_control",
                 "gap_influence", "gap_control", "speed_influence", "speed_control"]


def cell_stats(trials: list) -> dict:
    """The statistics of one cell from its trials (objects or dicts with :data:`TRIAL_COLUMNS`)."""
    def column(name):
        return np.array([t[name] if isinstance(t, dict) else getattr(t, name) for t in trials], dtype=float)

    out = {}
    for what, a, b in (("intended", "jerk_intended_influence", "jerk_intended_control"),
                       ("applied", "jerk_influence", "jerk_control")):
        test = paired_test(column(a), column(b))
        out[what] = {"influence": test.mean_a, "control": test.mean_b, "diff": test.mean_diff,
                     "ci_low": test.ci95[0], "ci_high": test.ci95[1], "t": test.t, "p": test.p, "dz": test.cohen_dz,
                     "n": test.n}
    out["collisions_influence"] = int(column("collisions_influence").sum())
    out["collisions_control"] = int(column("collisions_control").sum())
    out["relaxed_steps"] = int(column("relaxed_steps").sum())
    out["redrawn"] = int(column("redrawn").sum())
    for name in ("floor_intended_influence", "floor_intended_control", "floor_applied_influence",
                 "floor_applied_control", "gap_influence", "gap_control", "speed_influence", "speed_control"):
        values = column(name)
        out[name] = float(np.mean(values)) if values.size else float("nan")
    return out


_STAT_COLUMNS = [f"{w}_{s}" for w in ("intended", "applied")
                 for s in ("influence", "control", "diff", "ci_low", "ci_high", "t", "p", "dz", "n")]
SWEEP_COLUMNS = ["cell", "factor", "sigma_a", "param_scale", "model", "design", "status", *_STAT_COLUMNS,
                 "collisions_influence", "collisions_control", "relaxed_steps", "redrawn",
                 "floor_intended_influence", "floor_intended_control", "floor_applied_influence",
                 "floor_applied_control", "gap_influence", "gap_control", "speed_influence", "speed_control"]


def _cell_fields(cell: Cell) -> list:
    return [cell.key, cell.factor, cell.accel_sd, cell.param_scale, cell.model, cell.design_name]


def sweep_csv(rows: list[dict]) -> str:
    """``sweep.csv``: one row per cell (a skipped cell: its reason under ``status``)."""
    records = []
    for row in rows:
        stats = row["stats"]
        if stats is None:
            values = [*_cell_fields(row["cell"]), f"skipped: {row['skipped']}"] + [""] * (len(SWEEP_COLUMNS) - 7)
        else:
            flat = {f"{w}_{s}": stats[w][s] for w in ("intended", "applied") for s in stats[w]}
            values = [*_cell_fields(row["cell"]), "ok", *(flat[c] for c in _STAT_COLUMNS),
                      *(stats[c] for c in SWEEP_COLUMNS[7 + len(_STAT_COLUMNS):])]
        records.append(values)
    return csv_text(SWEEP_COLUMNS, records)  # exact floats: the statistics recompute to the last bit


def sweep_trials_csv(rows: list[dict]) -> str:
    """``sweep_trials.csv``: one row per trial and cell."""
    def value(t, c):
        return t[c] if isinstance(t, dict) else getattr(t, c)

    return csv_text(TRIAL_COLUMNS, (_cell_fields(row["cell"]) + [value(t, c) for c in TRIAL_COLUMNS[6:]]
                                    for row in rows for t in row["trials"]))


def _sigma_curves(rows: list[dict], what: str) -> dict[str, list[tuple[float, dict]]]:
    curves: dict[str, list] = {}
    for row in rows:
        cell = row["cell"]
        if cell.factor == "sigma_a" and row["stats"]:
            curves.setdefault(cell.model, []).append((cell.accel_sd, row["stats"][what]))
    return {m: sorted(c, key=lambda x: x[0]) for m, c in curves.items()}


def sweep_figure(rows: list[dict]) -> bytes:
    """The paired difference (influence − control) in H1's mean |jerk| with its 95 % CI against
    σ_a, one curve per controller model; intended jerk left, applied right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for ax, what in zip(axes, ("intended", "applied")):
        for (model, curve), color, shift in zip(sorted(_sigma_curves(rows, what).items()), ("tab:red", "tab:blue"),
                                                (-0.002, 0.002)):
            x = np.array([s for s, _ in curve]) + shift  # side by side, not on top of each other
            d = np.array([c["diff"] for _, c in curve])
            lo, hi = np.array([c["ci_low"] for _, c in curve]), np.array([c["ci_high"] for _, c in curve])
            ax.errorbar(x, d, yerr=[d - lo, hi - d], color=color, marker="o", ms=4, capsize=3, lw=1.2, label=model)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("acceleration noise σ_a (m/s²)")
        ax.set_ylabel(f"Δ mean |jerk|, {what} (m/s³)")
        ax.set_title(f"H1's {what} jerk: influence − control, 95 % CI", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, title="controller's model of H1", title_fontsize=8)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def _sign(stat: dict) -> str:
    if stat["ci_high"] < 0:
        return "lowers"
    if stat["ci_low"] > 0:
        return "raises"
    return "no significant change in"


def crossing(curve: list[tuple[float, dict]]) -> float | None:
    """The σ_a at which the mean difference changes sign, by linear interpolation between the
    first pair of neighbouring grid points on either side of 0 (None: no change of sign)."""
    for (s0, a), (s1, b) in zip(curve, curve[1:]):
        if a["diff"] <= 0 < b["diff"] or a["diff"] >= 0 > b["diff"]:
            return s0 + (s1 - s0) * a["diff"] / (a["diff"] - b["diff"])
    return None


def findings(rows: list[dict]) -> list[str]:
    """What the sweep finds, in words: per model and jerk measure where influence lowers H1's
    jerk (95 % CI below 0), raises it (above 0) and where the mean difference crosses 0."""
    lines = []
    for what in ("intended", "applied"):
        for model, curve in sorted(_sigma_curves(rows, what).items()):
            parts = [f"σ_a = {s:g}: {_sign(c)} ({c['diff']:+.4f} [{c['ci_low']:+.4f}, {c['ci_high']:+.4f}], "
                     f"t = {c['t']:.2f})" for s, c in curve]
            cross = crossing(curve)
            where = ("The mean difference does not change sign over the grid" if cross is None else
                     f"The mean difference crosses 0 at σ_a ≈ {cross:.3f} m/s² (linear interpolation)")
            lines.append(f"**{what} jerk, {model} model**: influence " + "; ".join(parts) + f". {where}.")
    return lines


def design_findings(rows: list[dict]) -> list[str]:
    """In words, per design cell: does the design keep a significant reduction of the intended
    jerk (95 % CI below 0)? Skipped designs with their reason."""
    lines = []
    for row in rows:
        cell = row["cell"]
        if cell.factor != "design":
            continue
        label = f"design {cell.design_name}, σ_a = {cell.accel_sd:g}, {cell.model} model"
        if row["stats"] is None:
            lines.append(f"{label}: not run ({row['skipped']})")
            continue
        c = row["stats"]["intended"]
        lines.append(f"{label}: influence {_sign(c)} the intended jerk ({c['diff']:+.4f} [{c['ci_low']:+.4f}, "
                     f"{c['ci_high']:+.4f}], t = {c['t']:.2f}; relaxed steps {row['stats']['relaxed_steps']}, "
                     f"collisions {row['stats']['collisions_influence']})")
    return lines


def floor_findings(rows: list[dict]) -> list[str]:
    """The noise floor in words for every σ_a and design cell: how much of the control's intended
    jerk a causal controller could remove at most, what influence leaves above its own floor, and
    the difference split into the floor's part (the operating point) and the part above it."""
    lines = []
    for row in rows:
        cell, stats = row["cell"], row["stats"]
        if cell.factor == "param_scale" or stats is None or cell.accel_sd == 0:
            continue
        i = stats["intended"]
        floor_i, floor_c = stats["floor_intended_influence"], stats["floor_intended_control"]
        above_i, above_c = i["influence"] - floor_i, i["control"] - floor_c
        lines.append(f"σ_a = {cell.accel_sd:g}, {cell.model}, {cell.design_name}: control {i['control']:.4f} of which "
                     f"floor {floor_c:.4f} (removable at most {above_c:.4f}); influence {i['influence']:.4f} with "
                     f"floor {floor_i:.4f}; Δ {i['diff']:+.4f} = floor {floor_i - floor_c:+.4f} + above the floor "
                     f"{above_i - above_c:+.4f} (H1 at {stats['speed_influence']:.1f} against "
                     f"{stats['speed_control']:.1f} m/s, gap {stats['gap_influence']:.1f} against "
                     f"{stats['gap_control']:.1f} m)")
    return lines


def rows_from_csv(sweep_text: str, trials_text: str) -> list[dict]:
    """The rows of :func:`run_sweep` rebuilt from ``sweep.csv`` (the cells, skipped ones with
    their reason) and ``sweep_trials.csv`` (every statistic recomputed from the trials), for
    :func:`sweep_json` / :func:`sweep_markdown` without running anything again."""
    import csv

    trials: dict[str, list] = {}
    for t in csv.DictReader(io.StringIO(trials_text)):
        trials.setdefault(t["cell"], []).append({k: v if k in ("cell", "factor", "model", "design") else
                                                 int(v) if v.lstrip("-").isdigit() else float(v)
                                                 for k, v in t.items()})
    rows = []
    for c in csv.DictReader(io.StringIO(sweep_text)):
        cell = Cell(c["factor"], float(c["sigma_a"]), float(c["param_scale"]), c["model"], c["design"])
        ok = c["status"] == "ok"
        mine = trials.get(c["cell"], [])
        rows.append({"cell": cell, "trials": mine, "skipped": None if ok else c["status"].removeprefix("skipped: "),
                     "stats": cell_stats(mine) if ok else None})
    return rows


def _clean(value):
    """JSON without NaN (null instead)."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def sweep_json(rows: list[dict], meta: dict) -> dict:
    """``sweep.json``: the run's settings, every cell's statistics and the findings in words
    (``report.md`` is rebuilt from it)."""
    cells = [{"cell": r["cell"].key, "factor": r["cell"].factor, "sigma_a": r["cell"].accel_sd,
              "param_scale": r["cell"].param_scale, "model": r["cell"].model, "design": r["cell"].design_name,
              "status": "ok" if r["stats"] else f"skipped: {r['skipped']}", "stats": r["stats"]} for r in rows]
    return _clean({"meta": meta, "cells": cells, "findings": findings(rows), "designs": design_findings(rows),
                   "floor": floor_findings(rows)})


def sweep_markdown(rows: list[dict], meta: dict) -> str:
    """``sweep.md``: the table of every cell and the findings."""
    from cbfgen.codegen.render import render_template

    return render_template("report/sweep.md.j2", sweep=sweep_json(rows, meta))
