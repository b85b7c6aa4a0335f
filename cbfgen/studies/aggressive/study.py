"""Aggressive-behaviour mitigation (paper §V-B, docs/design.md §7).

One lane B1 → R1 → H1, H1 with the aggressive IDM set; R1 runs the CBF objective of
``objectives/aggressive.py`` (gap, speed, acceleration and jerk bounds on H1, R1's own gap to
B1). Each trial draws an initial state and noise and runs it twice — with influence, and the
control in which R1 drives IDM with the normal parameters — from the same initial state and the
same noise streams (common random numbers; the authors' pairs did not share them). The metric
is H1's mean |jerk|, from its applied acceleration (the paper's) and from its intended, noise-free
model acceleration; the two are compared with a paired t-test.

Protocols: ``paper`` draws the paper's literal ranges (H1 0–10 m behind R1, bumper to bumper);
``safe`` draws the same ranges as bumper gaps and redraws — and counts — any start in which a
follower's IDM would need more than 1.5 b_max of braking.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbfgen.authoring.loader import load_objective_file
from cbfgen.model import CAR_LENGTH_M, IDM, IDM_PARAMS
from cbfgen.output.csvtext import csv_text
from cbfgen.sim import NoiseConfig, RunOptions
from cbfgen.sim.run import simulate_batch
from cbfgen.sim.world import idm_acceleration
from cbfgen.studies.executor import (
    MAX_BATCH,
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

__all__ = ["AggressiveConfig", "TrialResult", "draw_initial_state", "run_trial", "run_trials", "run_study",
           "PAPER", "noise_floor", "run_trials_shared", "control_key"]

#: What the paper reports: t(100) = 2.368, p < 0.01 (mean |jerk| lower with influence).
PAPER = {"t": 2.368, "p": "< 0.01", "trials": 100}
ELL = CAR_LENGTH_M
MAX_REDRAWS = 1000


@dataclass(frozen=True)
class AggressiveConfig:
    """Every setting of a study run, fixed before it starts."""

    trials: int = 100
    protocol: str = "safe"  # "safe" | "paper"
    seed: int = 0
    dt: float = 0.1  # s (the authors' aggression code)
    horizon_s: float = 60.0
    qp: str = "c"  # a key of QP_SOLVERS
    objective: str | None = None  # an objective file to run instead of the built-in one
    design: str = "paper"  # a name of cbfgen.studies.aggressive.designs.DESIGNS; "paper" is objectives/aggressive.py's
    batch: int | None = None  # pairs per batch (None: an even split over the jobs)
    # issue 12's factors (the defaults are docs/design.md §7's): the acceleration noise SD on H1 and B1,
    # a factor on every parameter-noise SD, the controller's model of H1 ("nominal": the
    # aggressive set; "oracle": the trial's true drawn parameters) and a design of
    # designs.NOISE_DESIGNS (what the controller sees of H1's acceleration, or a margin).
    accel_sd: float = 0.2  # m/s²
    param_scale: float = 1.0
    model: str = "nominal"  # "nominal" | "oracle"
    noise_design: "str | object" = "measured"  # a name of NOISE_DESIGNS, or a NoiseDesign (settings searches)

    def noise(self) -> NoiseConfig:
        """docs/design.md §7's noise with the acceleration SD and the parameter-SD factor of this run."""
        k, base = self.param_scale, NoiseConfig()
        return NoiseConfig(s0=k * base.s0, v0=k * base.v0, a_max=k * base.a_max, b_max=k * base.b_max, T=k * base.T,
                           accel=self.accel_sd, background=True)


@dataclass(frozen=True)
class TrialResult:
    trial: int
    seed: int
    redrawn: int
    jerk_influence: float
    jerk_control: float
    jerk_intended_influence: float
    jerk_intended_control: float
    collisions_influence: int
    collisions_control: int
    robot_jerk_influence: float  # R1's own mean |jerk| (its applied accelerations)
    robot_jerk_control: float
    relaxed_share: float  # share of steps in which the hard QP was infeasible (influence)
    series: dict  # time series of H1 for the figures: gap, v, a per condition
    relaxed_steps: int = 0  # steps in which the hard QP was infeasible (influence)
    # The part of H1's mean |jerk| that no causal controller can remove (noise_floor):
    floor_intended_influence: float = float("nan")
    floor_intended_control: float = float("nan")
    floor_applied_influence: float = float("nan")
    floor_applied_control: float = float("nan")


def braking_needed(v_followers, v_leaders, gaps, models: tuple) -> np.ndarray:
    """The decelerations the followers' IDMs ask for at a start (m/s², positive): arrays whose
    last axis runs over ``models``, in one core call."""
    (delta,) = {m.delta for m in models}
    (form,) = {m.form for m in models}
    params = [np.array([getattr(m, name) for m in models]) for name in IDM_PARAMS]
    f = idm_acceleration(np.asarray(v_followers, dtype=float), *params, delta, np.asarray(gaps, dtype=float),
                         np.asarray(v_leaders, dtype=float), form=form)
    return np.maximum(-f, 0.0)


def _candidates(protocol: str, u: np.ndarray) -> tuple[np.ndarray, ...]:
    """Candidate starts from rows of 5 uniform draws: p_H1, p_B1, v_B1, v_R1, v_H1 (m, m/s).

    ``lo + (hi − lo) u`` is exactly what ``Generator.uniform(lo, hi)`` computes from the same
    double, so a row is the candidate that five scalar draws in this order would give."""
    if protocol == "paper":  # the literal draws: centre positions
        p_h1, p_b1 = -3 * ELL + (-ELL - -3 * ELL) * u[:, 0], ELL + (3 * ELL - ELL) * u[:, 1]
    else:  # the same ranges as bumper gaps
        p_h1, p_b1 = -ELL - (ELL + (3 * ELL - ELL) * u[:, 0]), ELL + (ELL + (3 * ELL - ELL) * u[:, 1])
    v_b1, v_r1, v_h1 = (25.0 + (35.0 - 25.0) * u[:, k] for k in (2, 3, 4))
    return p_h1, p_b1, v_b1, v_r1, v_h1


#: Candidates drawn and checked at once by the safe protocol (it rejects about 60 per trial).
_BLOCK = 64


def draw_initial_state(protocol: str, rng: np.random.Generator) -> tuple[dict, dict, int]:
    """Positions and speeds of B1, R1, H1, and how many draws were rejected (safe protocol).

    The safe protocol redraws a candidate until neither H1 nor R1 (as the control drives it)
    would brake harder than 1.5 b_max at the start. Candidates are checked in blocks; the
    generator is then left exactly where drawing them one at a time would leave it."""
    if protocol not in ("safe", "paper"):
        raise ValueError(f"protocol must be 'safe' or 'paper', got {protocol!r}")
    aggressive, normal = IDM.aggressive(), IDM.normal()  # H1's model; R1's as the control drives it
    limits = np.array([1.5 * aggressive.b_max, 1.5 * normal.b_max])
    redrawn = 0
    while redrawn < MAX_REDRAWS:
        block = 1 if protocol == "paper" else min(_BLOCK, MAX_REDRAWS - redrawn)
        state = rng.bit_generator.state
        p_h1, p_b1, v_b1, v_r1, v_h1 = _candidates(protocol, rng.random((block, 5)))
        if protocol == "paper":
            first = 0
        else:
            braking = braking_needed(np.column_stack([v_h1, v_r1]), np.column_stack([v_r1, v_b1]),
                                     np.column_stack([-p_h1 - ELL, p_b1 - ELL]), (aggressive, normal))
            safe = np.all(braking <= limits, axis=1)
            if not safe.any():
                redrawn += block
                continue
            first = int(np.argmax(safe))
            rng.bit_generator.state = state
            rng.random(5 * (first + 1))  # consume exactly the candidates up to the accepted one
        positions = {"B1": float(p_b1[first]), "R1": 0.0, "H1": float(p_h1[first])}
        speeds = {"B1": float(v_b1[first]), "R1": float(v_r1[first]), "H1": float(v_h1[first])}
        return positions, speeds, redrawn + first
    raise RuntimeError("no safe initial state in 1000 draws")


def _mean_abs_jerk(acc: np.ndarray, dt: float) -> float:
    acc = acc[np.isfinite(acc)]
    return float(np.mean(np.abs(np.diff(acc)) / dt)) if acc.size > 1 else float("nan")


def noise_floor(p_h, v_h, a_h, f_h, p_lead, v_lead, params: dict, dt: float) -> tuple[float, float]:
    """The part of H1's mean |jerk| (intended, applied) that no causal controller can remove.

    The noise ε_k of step k (H1's applied minus intended acceleration) is drawn after the robot
    chose u_k, yet it moves H1's speed and position and so its next intended acceleration:
    f_{k+1} = c_k + n_k, where c_k is what the state at k and u_k determine and
    n_k = f(x_{k+1}) − f(x_{k+1} without ε_k) (H1 moved by f_k alone; the true parameters).
    For noise symmetric about 0 and independent of the past, E|c + n| ≥ E|n| whatever c is
    (|c + n| + |c − n| ≥ 2|n|), so mean_k |n_k|/Δt is a floor on the intended mean |jerk| (to
    first order in ε: n is odd in ε only to first order). The applied acceleration a_{k+1} =
    f_k + ε_k is fixed at step k up to ε_k, and u_{k−1} is the last control that reaches f_k, so
    the applied jerk's floor is mean_k |n_{k−1} + ε_k − ε_{k−1}|/Δt. Computed from a run's logs
    (arrays over the steps, row k = the state at t = k Δt, a_h[k] = the acceleration applied
    over step k − 1), with H1's true parameters ``params`` (v0, T, s0, a_max, b_max, delta).
    """
    from cbfgen.sim.core import idm_acceleration

    eps = a_h[1:] - f_h[:-1]  # ε_k, k = 0 .. steps − 1
    # x_{k+1} without ε_k: the integrator's p += v Δt + a Δt²/2, v += a Δt
    v_clean, p_clean = v_h[1:] - eps * dt, p_h[1:] - 0.5 * eps * dt * dt
    args = [params[k] for k in IDM_PARAMS]
    f_clean = idm_acceleration(v_clean, *args, params["delta"], p_lead[1:] - p_clean - ELL, v_lead[1:])
    n = f_h[1:] - f_clean  # n_k, the noise's part of f_{k+1}
    n = n[:-1]  # f has steps + 1 rows; the intended jerk uses f_0 .. f_{steps−1}: n_0 .. n_{steps−2}
    applied = n + eps[1:] - eps[:-1]  # a_{k+1} − a_k, k = 1 .. steps − 1: n_{k−1} + ε_k − ε_{k−1}
    keep, keep_a = np.isfinite(n), np.isfinite(applied)
    return float(np.mean(np.abs(n[keep])) / dt), float(np.mean(np.abs(applied[keep_a])) / dt)


def _scenario(config: AggressiveConfig):
    """The objective of the study's design (the paper's is objectives/aggressive.py, built in
    the package by :func:`cbfgen.studies.aggressive.designs.aggressive_scenario`; a test checks they are
    the same objective), at the study's Δt. A noise design with a margin changes s_min."""
    from cbfgen.studies.aggressive.designs import DESIGNS, aggressive_scenario, noise_design

    if config.objective is not None:
        (base,) = load_objective_file(config.objective).scenarios
    elif noise_design(config.noise_design).name != "measured":
        if config.design != "paper":
            raise ValueError("a noise design applies to the paper's design only")
        base = aggressive_scenario(noise_design(config.noise_design).objective_design(config.accel_sd))
    else:
        base = aggressive_scenario(next(d for d in DESIGNS if d.name == config.design))
    return base.variant(dt=config.dt)


def _views(config: AggressiveConfig):
    """The observers of the influenced and the control run (:class:`.estimators.ControllerView`):
    the design's estimator and the oracle for the influenced run; the control's only records the
    true parameters (its R1 drives IDM and sees nothing of H1's model)."""
    from cbfgen.studies.aggressive.designs import noise_design
    from cbfgen.studies.aggressive.estimators import ControllerView

    design = noise_design(config.noise_design)
    influenced = ControllerView("H1", design.estimator, config.accel_sd, oracle=config.model == "oracle")
    return influenced, ControllerView("H1", sigma_a=config.accel_sd)


def run_trial(config: AggressiveConfig, trial: int) -> TrialResult:
    """One pair of runs sharing the initial state and the noise streams."""
    return run_trials((config, [trial]))[0]


def run_trials(args) -> list[TrialResult]:
    """A batch of pairs: each trial's initial state from SeedSequence([seed, trial]), then every
    trial's influenced run and every trial's control run, each set in lockstep."""
    config, indices = args
    return run_trials_shared(((config,), indices))[0]


def control_key(config: AggressiveConfig) -> tuple:
    """What a run's control depends on: configs with the same key share their control runs
    (R1 drives IDM and sees neither H1's model nor any estimate or margin)."""
    return (config.seed, config.protocol, config.dt, config.horizon_s, config.qp, config.accel_sd,
            config.param_scale, config.objective)


def run_trials_shared(args) -> list[list[TrialResult]]:
    """:func:`run_trials` for several configs of one :func:`control_key` on the same trials:
    the control runs once, each config's influenced run on its own. The results equal
    :func:`run_trials` of each config (tested)."""
    configs, indices = args
    if len({control_key(c) for c in configs}) != 1:
        raise ValueError("configs sharing a control must agree on its settings")
    first = configs[0]
    seeds = [np.random.SeedSequence([first.seed, trial]).generate_state(2) for trial in indices]
    starts = [draw_initial_state(first.protocol, np.random.default_rng(s[0])) for s in seeds]
    noise = first.noise()
    batch = dict(positions=[p for p, _, _ in starts], speeds=[v for _, v, _ in starts])

    def simulate(config, view, **options):
        results = simulate_batch(_scenario(config), RunOptions(noise=noise, horizon_s=config.horizon_s, qp=config.qp,
                                                               **options),
                                 [int(s[1]) for s in seeds], observer=view, **batch)
        return results, [{k: float(v[b]) for k, v in view.true_params.items()} for b in range(len(indices))]

    control, control_params = simulate(first, _views(first)[1], influence=False, baseline="idm")
    out = []
    for config in configs:
        influenced, params = simulate(config, _views(config)[0])
        out.append([_pair(config, trial, int(s[1]), start[2], influenced[k], control[k], params[k],
                          control_params[k])
                    for k, (trial, s, start) in enumerate(zip(indices, seeds, starts))])
    return out


def _pair(config: AggressiveConfig, trial: int, seed: int, redrawn: int, influenced, control,
          params_influence: dict | None = None, params_control: dict | None = None) -> TrialResult:
    dt, runs, series, floors = config.dt, {}, {}, {}
    for condition, result, params in (("influence", influenced, params_influence),
                                      ("control", control, params_control)):
        r1, h1 = result.names.index("R1"), result.names.index("H1")
        runs[condition] = (result.a[1:, h1], result.f[:-1, h1], result.summary["collisions"], result.a[1:, r1],
                           result.summary["infeasible_steps"] / result.summary["steps"])
        series[condition] = {"gap": result.p[:, r1] - result.p[:, h1] - ELL, "v": result.v[:, h1],
                             "a": result.a[:, h1], "f": result.f[:, h1]}
        floors[condition] = (float("nan"),) * 2 if params is None else noise_floor(
            result.p[:, h1], result.v[:, h1], result.a[:, h1], result.f[:, h1], result.p[:, r1], result.v[:, r1],
            params, dt)
    return TrialResult(
        trial=trial, seed=seed, redrawn=redrawn,
        jerk_influence=_mean_abs_jerk(runs["influence"][0], dt), jerk_control=_mean_abs_jerk(runs["control"][0], dt),
        jerk_intended_influence=_mean_abs_jerk(runs["influence"][1], dt),
        jerk_intended_control=_mean_abs_jerk(runs["control"][1], dt),
        collisions_influence=runs["influence"][2], collisions_control=runs["control"][2],
        robot_jerk_influence=_mean_abs_jerk(runs["influence"][3], dt),
        robot_jerk_control=_mean_abs_jerk(runs["control"][3], dt), relaxed_share=runs["influence"][4],
        series=series, relaxed_steps=int(influenced.summary["infeasible_steps"]),
        floor_intended_influence=floors["influence"][0], floor_intended_control=floors["control"][0],
        floor_applied_influence=floors["influence"][1], floor_applied_control=floors["control"][1],
    )


def run_study(config: AggressiveConfig, jobs: int = 1, progress=None, executor: str = "local",
              scheduler: str | None = None) -> tuple[list[TrialResult], dict]:
    """All trials (in batches, in parallel; the results depend neither on ``jobs``, the batch
    size nor the executor) and the statistics of ``aggressive.json``.

    Raises
    ------
    ValueError
        Before any trial runs, if ``config.trials`` is below 2 (no paired test), ``config.batch``
        is neither None nor at least 1, ``config.qp`` is not a key of ``QP_SOLVERS`` or
        ``config.horizon_s`` is not positive.
    """
    check_trials(config.trials)
    check_count(config.seed, "seed", 0)  # before the workers: SeedSequence takes no negative entropy (issue 23)
    check_batch(config.batch)
    check_qp(config.qp)
    check_positive(config.horizon_s, "horizon_s")
    tasks = [(config, list(indices)) for indices in batches(config.trials, jobs, config.batch, MAX_BATCH)]
    trials = [t for batch in map_trials(run_trials, tasks, jobs=jobs, executor=executor, scheduler=scheduler,
                                        progress=progress, weight=len) for t in batch]
    return trials, summarise(config, trials)


def summarise(config: AggressiveConfig, trials: list[TrialResult]) -> dict:
    """The statistics, side by side with the paper's."""
    def column(name):
        return np.array([getattr(t, name) for t in trials], dtype=float)

    jerk = paired_test(column("jerk_influence"), column("jerk_control"))
    intended = paired_test(column("jerk_intended_influence"), column("jerk_intended_control"))
    return {
        "trials": len(trials),
        "protocol": config.protocol,
        "dt": config.dt,
        "horizon_s": config.horizon_s,
        "seed": config.seed,
        "qp": config.qp,
        "solver": QP_SOLVERS[config.qp],
        "design": config.design,
        "redrawn": int(sum(t.redrawn for t in trials)),
        "collisions": {"influence": int(sum(t.collisions_influence for t in trials)),
                       "control": int(sum(t.collisions_control for t in trials)),
                       "trials_with_collision_influence": int(sum(t.collisions_influence > 0 for t in trials)),
                       "trials_with_collision_control": int(sum(t.collisions_control > 0 for t in trials))},
        "jerk": _stat(jerk),
        "jerk_intended": _stat(intended),
        "robot_jerk": _stat(paired_test(column("robot_jerk_influence"), column("robot_jerk_control"))),
        "relaxed_share_mean": float(np.mean(column("relaxed_share"))),
        "paper": PAPER,
        "pairs": "each pair shares its initial state and its noise streams (the authors' pairs did not)",
    }


def _stat(test) -> dict:
    return {"influence_mean": test.mean_a, "control_mean": test.mean_b, "mean_diff": test.mean_diff,
            "ci95": list(test.ci95), "t": test.t, "p": test.p, "cohen_dz": test.cohen_dz, "n": test.n}


CSV_COLUMNS = ["trial", "seed", "jerk_influence", "jerk_control", "jerk_intended_influence",
               "jerk_intended_control", "collisions_influence", "collisions_control"]


def trials_csv(trials: list[TrialResult]) -> str:
    """``aggressive_trials.csv``: one line per pair, :data:`CSV_COLUMNS` (exact floats)."""
    return csv_text(CSV_COLUMNS, ([getattr(t, c) for c in CSV_COLUMNS] for t in trials))


def percentile_band(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 10 and 90 % percentiles of each column, ignoring NaN (a trial that ended early).

    ``np.nanpercentile`` along an axis loops in Python over the columns (seconds for the
    thousands of time steps here); columns without NaN go through the vectorised
    ``np.percentile`` instead, which gives the same numbers there."""
    band = np.empty((2, data.shape[1]))
    gaps = np.isnan(data).any(axis=0)
    band[:, ~gaps] = np.percentile(data[:, ~gaps], [10, 90], axis=0)
    if gaps.any():
        band[:, gaps] = np.nanpercentile(data[:, gaps], [10, 90], axis=0)
    return band[0], band[1]


def figure(trials: list[TrialResult], dt: float) -> bytes:
    """H1's following distance, velocity and acceleration vs time, both conditions: the mean
    over trials with the 10–90 % band (the paper's three figures, in one)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    labels = {"gap": "H1 following distance (m)", "v": "H1 velocity (m/s)", "a": "H1 acceleration (m/s²)"}
    for ax, key in zip(axes, labels):
        for condition, color in (("influence", "tab:red"), ("control", "tab:gray")):
            data = np.array([t.series[condition][key] for t in trials])
            time_s = np.arange(data.shape[1]) * dt
            ax.plot(time_s, np.nanmean(data, axis=0), color=color, lw=1.3, label=condition)
            lo, hi = percentile_band(data)
            ax.fill_between(time_s, lo, hi, color=color, alpha=0.15, lw=0)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(labels[key])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Aggressive H1, {len(trials)} trials: mean and 10–90 % band", fontsize=9)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def run_designs(trials: int, seed: int, jobs: int, protocol: str = "safe", progress=None) -> list[dict]:
    """Every design of :mod:`cbfgen.studies.aggressive.designs` on the same trials (same initial states
    and noise: the seeds depend only on ``seed`` and the trial index)."""
    from cbfgen.studies.aggressive.designs import DESIGNS

    rows = []
    for design in DESIGNS:
        config = AggressiveConfig(trials=trials, protocol=protocol, seed=seed, design=design.name)
        _, summary = run_study(config, jobs=jobs, progress=progress)
        rows.append({"design": design.name, "description": design.description, **summary})
    return rows


def designs_markdown(rows: list[dict]) -> str:
    """``designs.md``: the designs of :func:`run_designs` side by side."""
    from cbfgen.codegen.render import render_template

    return render_template("report/designs.md.j2", rows=rows)
