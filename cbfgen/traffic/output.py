"""The files of a ``cbfgen traffic`` run, written atomically (:mod:`cbfgen.output.atomic`): nothing half
written, and nothing at all when the run fails.

- ``summary.json``: :attr:`TrafficResult.summary`;
- ``trajectory.npz``: compressed NPZ (numpy only: a columnar format without pyarrow) with ``t``
  (S,), ``p``, ``v`` (S, N) float32, ``lane`` (S, N) int8, ``controlled`` (S, N) bool, ``kind``
  (N,) (0 robot, 1 human), ``ring_m``, ``lanes``, ``dt``;
- ``space_time_lane<l>.png``: position on the ring against time for every car in lane l,
  coloured by speed, the robots' points marked black — the way traffic engineers look at waves;
- ``speeds.png``: the humans' speed distribution over the run, with robots and, with
  ``--compare``, without them (the counterfactual's humans on the same draws);
- with ``--engine sumo``, ``sumo/``: SUMO's inputs (nodes, edges, the built network, the routes
  and vehicle types, the configuration), so that the ring can be looked at in sumo-gui.
"""
from __future__ import annotations

import io
import json

import numpy as np

from cbfgen.output.atomic import write_folder
from cbfgen.sim.core import HUMAN, ROBOT
from cbfgen.traffic.run import TrafficResult

__all__ = ["trajectory_npz", "traffic_files", "write_traffic", "compare_summaries"]

#: At most this many points per space-time figure (older samples are thinned in time).
MAX_POINTS = 400_000


def trajectory_npz(result: TrafficResult) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, t=result.t, p=result.p, v=result.v, lane=result.lane, controlled=result.controlled,
                        kind=result.kind.astype(np.int8), ring_m=result.spec.ring_m, lanes=result.spec.lanes,
                        dt=result.spec.dt)
    return buffer.getvalue()


def space_time(result: TrafficResult, lane: int) -> bytes:
    """Lane ``lane``'s space-time diagram."""
    from cbfgen.output.plots import figure_png, plt  # Agg, one way of writing a figure (matplotlib: only for figures)

    stride = max(1, int(np.ceil(result.p.size / MAX_POINTS)))
    t, p, v, ln = result.t[::stride], result.p[::stride], result.v[::stride], result.lane[::stride]
    T = np.broadcast_to(t[:, None], p.shape)
    here = ln == lane
    robot = here & (result.kind == ROBOT)[None, :]
    fig, ax = plt.subplots(figsize=(9, 5))
    dots = ax.scatter(T[here], p[here], c=v[here], s=2.0, cmap="RdYlGn", vmin=0.0,
                      vmax=max(1.0, float(result.v.max())), linewidths=0, rasterized=True)
    if robot.any():
        ax.scatter(T[robot], p[robot], c="black", s=1.0, linewidths=0, rasterized=True, label="robots")
        ax.legend(loc="upper right", markerscale=6)
    fig.colorbar(dots, ax=ax, label="speed (m/s)")
    ax.set(xlabel="t (s)", ylabel="position on the ring (m)", ylim=(0, result.spec.ring_m),
           title=f"lane {lane}: {result.summary['cars']} cars, {result.summary['robots']} robots, "
                 f"ring {result.spec.ring_m:g} m")
    return figure_png(fig)


def _speeds_of(result: TrafficResult, kind: int) -> np.ndarray:
    v = result.v[1:] if len(result.v) > 1 else result.v
    return v[:, result.kind == kind].ravel()


def speed_figure(result: TrafficResult, without: TrafficResult | None = None) -> bytes:
    """The humans' (and robots') speed distributions, and the counterfactual's humans."""
    from cbfgen.output.plots import figure_png, plt

    fig, ax = plt.subplots(figsize=(7, 4))
    series = [("humans, with robots" if result.summary["robots"] else "humans", _speeds_of(result, HUMAN), "tab:blue")]
    if result.summary["robots"]:
        series.append(("robots", _speeds_of(result, ROBOT), "tab:red"))
    if without is not None:
        series.append(("humans, without robots (same draws)", _speeds_of(without, HUMAN), "tab:gray"))
    values = np.concatenate([s for _, s, _ in series if s.size])
    bins = np.linspace(float(values.min()), float(values.max()) + 1e-6, 60)
    for label, speeds, color in series:
        if speeds.size:
            ax.hist(speeds, bins=bins, density=True, histtype="step", color=color, linewidth=1.5,
                    label=f"{label}: mean {speeds.mean():.2f}, sd {speeds.std():.2f} m/s")
    ax.set(xlabel="speed (m/s)", ylabel="density", title="speed distribution over the run (t > 0)")
    ax.legend(fontsize=8)
    return figure_png(fig)


def traffic_files(result: TrafficResult, plots: bool = True, without: TrafficResult | None = None) -> dict:
    """The files of one run (name -> content)."""
    files: dict[str, str | bytes] = {"summary.json": json.dumps(result.summary, indent=2) + "\n",
                                     "trajectory.npz": trajectory_npz(result), **result.files}
    if plots:
        for lane in range(1, result.spec.lanes + 1):
            files[f"space_time_lane{lane}.png"] = space_time(result, lane)
        files["speeds.png"] = speed_figure(result, without)
    return files


def compare_summaries(with_robots: dict, without: dict) -> dict:
    """The differences (with − without) of the headline numbers of two runs on the same draws."""
    def pick(s):
        return {"mean_speed": s["speed"]["all"]["mean"], "speed_std": s["speed"]["all"]["std"],
                "human_mean_speed": s["speed"]["humans"]["mean"], "human_speed_std": s["speed"]["humans"]["std"],
                "throughput_veh_per_h": s["throughput_veh_per_h"], "collisions": s["collisions"],
                "lane_changes": s["lane_changes"],
                "human_jerk_applied": s["human_mean_abs_jerk"]["applied"],
                "human_jerk_intended": s["human_mean_abs_jerk"]["intended"]}

    a, b = pick(with_robots), pick(without)
    return {"with_robots": a, "without_robots": b,
            "difference": {k: round(a[k] - b[k], 6) for k in a}}


def write_traffic(folder, result: TrafficResult, plots: bool = True, without: TrafficResult | None = None,
                  extra: dict | None = None) -> None:
    """Write a run (and, with ``without``, its counterfactual into ``without_robots/`` and the
    comparison into ``compare.json``) as the whole content of ``folder``, atomically, with
    ``extra`` files (name -> content: the animation) among them."""
    files = {**traffic_files(result, plots, without), **(extra or {})}
    if without is not None:
        files.update({f"without_robots/{k}": v for k, v in traffic_files(without, plots).items()})
        files["compare.json"] = json.dumps(compare_summaries(result.summary, without.summary), indent=2) + "\n"
    write_folder(folder, files)
