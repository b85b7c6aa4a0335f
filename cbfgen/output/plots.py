"""Figures of a run, as in the paper: a top-view illustration, positions relative to each
influenced human and velocities vs time, with the objective's bounds dashed and lane changes
dotted; snapshots of the top view over time (for M1: t = 0, 10, 20, 30 s)."""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")  # files only, never a window

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import sympy  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from cbfgen.output.fields import LANE_WIDTH_M  # noqa: E402

__all__ = ["run_figures", "topview", "figure_png", "COLORS"]

COLORS = {"robot": "tab:red", "human": "tab:blue", "background": "tab:green"}
_SHADES = {"robot": "Reds", "human": "Blues", "background": "Greens"}


def car_colors(result) -> list:
    """One colour per car: the kind's hue (robots red, humans blue, background green), a
    different shade for each car of a kind, so that lines can be told apart."""
    colors = []
    for j, kind in enumerate(result.kinds):
        same = [i for i, k in enumerate(result.kinds) if k == kind]
        rank = same.index(j)
        shade = 0.85 if len(same) == 1 else 0.95 - 0.5 * rank / (len(same) - 1)
        colors.append(plt.get_cmap(_SHADES[kind])(shade))
    return colors


def figure_png(fig) -> bytes:
    """``fig`` as PNG bytes, the one way every figure is written (no timestamp or software tag in
    the file, so the same figure gives the same bytes); the figure is closed."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def topview(result, k: int, ax, window: tuple[float, float] | None = None) -> None:
    """The cars at step k seen from above: lane 1 (leftmost) on top, speeds on the boxes."""
    p, v, lane = result.p[k], result.v[k], result.lane[k].astype(int)
    lanes = int(max(result.lane.max(), 1))
    lo, hi = window if window else (p.min() - 15.0, p.max() + 15.0)
    for edge in range(lanes + 1):  # lane boundaries; lane 1 (the leftmost) is drawn on top
        ax.axhline(edge * LANE_WIDTH_M, color="0.6", lw=0.8, ls="--" if 0 < edge < lanes else "-")
    for j, name in enumerate(result.names):
        y = (lanes - lane[j] + 0.5) * LANE_WIDTH_M  # centre of the car's lane
        box = Rectangle((p[j] - result.ell / 2, y - 0.9), result.ell, 1.8,
                        color=COLORS[result.kinds[j]], alpha=0.85)
        ax.add_patch(box)
        ax.text(p[j], y + 1.0, f"{name} {v[j]:.1f}", ha="center", va="bottom", fontsize=7)
    ax.set_xlim(lo, hi)
    ax.set_ylim(-0.2, lanes * LANE_WIDTH_M + 0.2)
    ax.set_yticks([])
    ax.set_xlabel("position (m)")
    ax.set_title(f"t = {result.t[k]:.0f} s", fontsize=9)


def _linear_terms(expr, prefix: str):
    """ψ as Σ c_k x_k + const over the symbols named prefix + car, if it is linear in them."""
    symbols = [s for s in expr.free_symbols if s.name.startswith(prefix)]
    others = expr.free_symbols - set(symbols)
    if others:
        return None
    try:
        poly = sympy.Poly(expr, *symbols) if symbols else None
    except sympy.PolynomialError:
        return None
    if poly is None or poly.total_degree() > 1:
        return None
    coeffs = {s.name[len(prefix):]: float(poly.coeff_monomial(s)) for s in symbols}
    const = float(expr.xreplace({s: 0 for s in symbols}))
    return coeffs, const


def _lane_change_lines(ax, result) -> None:
    for e in result.lane_changes:
        ax.axvline(e.t, color="0.4", ls=":", lw=1.0)


def _influenced(result) -> list[str]:
    humans = [n for n, k in zip(result.names, result.kinds) if k == "human"]
    return list(result.targets) or humans[:1]


def _positions_figure(result) -> bytes:
    targets = _influenced(result)
    fig, axes = plt.subplots(1, len(targets), figsize=(5.2 * len(targets), 3.4), squeeze=False)
    for ax, human in zip(axes[0], targets):
        h = result.names.index(human)
        for j, name in enumerate(result.names):
            if j != h:
                ax.plot(result.t, result.p[:, j] - result.p[:, h], color=car_colors(result)[j],
                        lw=1.2, label=name, alpha=0.9)
        for name, expr in zip(result.constraint_names, result.psi_exprs):
            terms = _linear_terms(expr, "p_")
            if not terms or human not in terms[0] or len(terms[0]) != 2:
                continue
            coeffs, const = terms
            other = next(c for c in coeffs if c != human)
            if abs(coeffs[other] + coeffs[human]) > 1e-12:
                continue  # not a function of the relative position alone
            ax.axhline(-const / coeffs[other], color="k", ls="--", lw=0.9)
            ax.text(result.t[-1], -const / coeffs[other], f" {name}", fontsize=7, va="center")
        _time_axes(ax, result, f"position relative to {human} (m)")
    return figure_png(fig)


def _time_axes(ax, result, ylabel: str, columns: int = 2) -> None:
    """What every time-series figure of a run has: lane changes, labels, legend and grid."""
    _lane_change_lines(ax, result)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=columns)
    ax.grid(alpha=0.3)


def _velocity_figure(result) -> bytes:
    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    for j, name in enumerate(result.names):
        ax.plot(result.t, result.v[:, j], color=car_colors(result)[j], lw=1.2, label=name)
    for name, expr, k in zip(result.constraint_names, result.psi_exprs, range(len(result.psi_exprs))):
        terms = _linear_terms(expr, "v_")
        if not terms:
            continue
        coeffs = terms[0]
        for human in _influenced(result):
            c = coeffs.get(human, 0.0)
            if c != 0.0:  # ψ = c v_H + rest: the bound is v_H − ψ / c
                h = result.names.index(human)
                ax.plot(result.t, result.v[:, h] - result.psi[:, k] / c, "k--", lw=0.9)
                ax.text(result.t[-1], result.v[-1, h] - result.psi[-1, k] / c, f" {name}", fontsize=7)
    _time_axes(ax, result, "velocity (m/s)")
    return figure_png(fig)


def _psi_figure(result) -> bytes:
    fig, ax = plt.subplots(figsize=(5.2, 3.0))
    for k, name in enumerate(result.constraint_names):
        ax.plot(result.t, result.psi[:, k], lw=1.2, label=name)
    ax.axhline(0.0, color="k", ls="--", lw=0.9)
    _time_axes(ax, result, "ψ (objective holds when ≥ 0)", columns=1)
    return figure_png(fig)


def _snapshots_figure(result, times) -> bytes:
    fig, axes = plt.subplots(len(times), 1, figsize=(7.5, 1.6 * len(times) + 0.4))
    dt = result.t[1] - result.t[0] if len(result.t) > 1 else 1.0
    for ax, t in zip(np.atleast_1d(axes), times):
        k = min(int(round(t / dt)), len(result.t) - 1)
        topview(result, k, ax)
    fig.tight_layout()
    return figure_png(fig)


def run_figures(result) -> dict[str, bytes]:
    """PNG files of a run: ``topview.png``, ``positions.png``, ``velocities.png``, ``psi.png``,
    ``snapshots.png`` (t = 0, 10, 20, 30 s for a 30 s run such as M1)."""
    fig, ax = plt.subplots(figsize=(7.5, 1.9))
    topview(result, 0, ax)
    files = {"topview.png": figure_png(fig)}
    files["positions.png"] = _positions_figure(result)
    files["velocities.png"] = _velocity_figure(result)
    files["psi.png"] = _psi_figure(result)
    horizon = result.t[-1]
    files["snapshots.png"] = _snapshots_figure(result, list(np.linspace(0.0, horizon, 4)))
    return files
