"""The files of ``cbfgen reproduce waves`` beyond the CSV and JSON: ring (a)'s space-time diagrams
side by side (the first seed), the across-car speed sd over time per controller (mean over the
seeds), and ``waves.md``, the report section, rendered from the summary's numbers
(``templates/report/waves.md.j2``)."""
from __future__ import annotations

import numpy as np

from cbfgen.codegen.render import render_template
from cbfgen.output.plots import figure_png, plt  # Agg, one way of writing a figure

__all__ = ["waves_answers", "space_time_figure", "speed_sd_figure", "waves_markdown"]


def space_time_figure(rows: list) -> bytes:
    """Ring (a)'s space-time diagram of every controller, first seed, side by side."""
    runs = [r for r in rows if r["ring"] == "a" and "trajectory" in r]
    fig, axes = plt.subplots(1, len(runs), figsize=(3.2 * len(runs), 4.2), sharey=True, squeeze=False)
    vmax = max(max(max(row) for row in r["trajectory"]["v"]) for r in runs) or 1.0
    for ax, r in zip(axes[0], runs):
        tr = r["trajectory"]
        t, p, v = np.asarray(tr["t"]), np.asarray(tr["p"]), np.asarray(tr["v"])
        T = np.broadcast_to(t[:, None], p.shape)
        dots = ax.scatter(T.ravel(), p.ravel(), c=v.ravel(), s=0.6, cmap="RdYlGn", vmin=0.0, vmax=vmax,
                          linewidths=0, rasterized=True)
        robot = np.asarray(tr["kind"]) == 0
        if robot.any():
            ax.scatter(T[:, robot].ravel(), p[:, robot].ravel(), c="black", s=0.4, linewidths=0, rasterized=True)
        ax.set(title=r["controller"], xlabel="t (s)", ylim=(0, tr["ring_m"]))
    axes[0][0].set_ylabel("position on the ring (m)")
    fig.colorbar(dots, ax=axes[0].tolist(), label="speed (m/s)")
    return figure_png(fig)


def speed_sd_figure(summary: dict, ring: str = "a") -> bytes:
    """The across-car speed sd over time after the warm-up, per controller (mean over the seeds)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for entry in summary["rings"].get(ring, []):
        series = entry["speed_sd_over_time"]
        label = entry["controller"] + (f" ({100 * entry['share']:.0f} %)" if ring == "b" else "")
        ax.plot(series["t"], series["mean_sd"], linewidth=1.2, label=label)
    ax.axhline(0.5, color="gray", linestyle=":", linewidth=1, label="dissipated below 0.5 m/s")
    ax.set(xlabel="t (s)", ylabel="across-car speed sd (m/s)",
           title=f"ring ({ring}): speed sd over time, mean over seeds")
    ax.legend(fontsize=7)
    return figure_png(fig)


#: The speed-sd reduction Stern et al. 2018 report for one automated car on the ring (fraction).
PUBLISHED_CUT = {"followerstopper": (0.5, 0.8), "pi-saturation": (0.5, 0.8)}


def _cut(entry: dict) -> str:
    """The speed sd's paired difference against all human, as the answers quote it (the tables'
    last column, ``waves_section`` in templates/report/tables.md.j2, writes it the same way)."""
    block = entry["against_all_human"]["speed_std"]
    lo, hi = block["ci95"]
    base = block["mean_b"]
    return (f"{block['mean_diff']:+.3f} m/s [{lo:+.3f}, {hi:+.3f}] ({100 * block['mean_diff'] / base:+.1f} %), "
            f"p = {block['p']:.2g}")


def waves_markdown(summary: dict) -> str:
    """waves.md: ``templates/report/waves.md.j2`` of ``summary`` (waves.json), the settings and the
    tables of every ring (the ``waves_section`` macro report.md shares), then :func:`waves_answers`."""
    return render_template("report/waves.md.j2", waves=summary, answers=waves_answers(summary))


def waves_answers(summary: dict) -> list[str]:
    """The answers of waves.md and of report.md's waves section, read off ``summary`` (one
    sentence each, without the bullet the template puts before it)."""
    a = {e["controller"]: e for e in summary["rings"].get("a", [])}
    out = []
    base = a.get("all human")
    if base:
        out.append(f"The all-human ring forms waves: speed sd {base['means']['speed_std']:.2f} m/s, minimum speed "
                   f"{base['means']['min_speed']:.2f} m/s.")
    for label, e in a.items():
        if label == "all human":
            continue
        cut = -e["against_all_human"]["speed_std"]["mean_diff"] / e["against_all_human"]["speed_std"]["mean_b"]
        verdict = "dissipates the waves" if e["dissipated"] >= len(summary["seeds"]) / 2 else "does not dissipate them"
        published = ""
        if label in PUBLISHED_CUT:
            low, high = PUBLISHED_CUT[label]
            published = (f" Stern et al. 2018 report {100 * low:.0f}–{100 * high:.0f} % for this controller: "
                         + ("replicated." if cut >= low else "**not replicated** here (the same law and parameters, "
                            "on the open benchmark's ring of IDM humans instead of the experiment's drivers; on "
                            "development seeds neither weaker noise, the experiment's 260 m track nor a longer "
                            "measurement brought either law to it, so the humans' model is the likeliest cause, "
                            "untested: BENCHMARKS.md §15)."))
        out.append(f"{label}: speed sd {_cut(e)}; it {verdict} ({e['dissipated']} of {len(summary['seeds'])} "
                   f"seeds below 0.5 m/s for good); {100 * cut:.0f} % of the all-human sd removed.{published}")
    b = summary["rings"].get("b", [])
    for e in b[1:]:
        out.append(f"Ring (b), {100 * e['share']:.0f} % robots on {e['controller']}: speed sd {_cut(e)}, "
                   f"{e['collisions']} collisions.")
    out.append("Why, where the numbers alone do not say it: docs/traffic.md (the wave ring, the wave objectives) "
               "and BENCHMARKS.md §15.")
    return out
