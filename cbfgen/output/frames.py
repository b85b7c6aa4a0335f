"""Frames of a run drawn with matplotlib: the road seen from above with a strip of ψ against
time (a scenario), or the ring coloured by speed beside its space-time diagrams (traffic).

One figure is built per picture and only its artists move from frame to frame (positions,
labels, the camera, the cursor), so a frame costs one ``canvas.draw()``. The same drawing makes
the frames of ``animation.gif``/``.mp4`` (:mod:`cbfgen.output.animation`) and of the Gymnasium
environments' ``render()`` (:mod:`cbfgen.gym`).

The road is drawn to scale along it: positions, car lengths and the distance marks are metres
on one scale. Across the road the lanes keep their 3.7 m to that scale unless that would make a
lane thinner than :data:`MIN_LANE_PX` pixels; then the vertical axis is stretched and the
picture says by how much.

matplotlib is imported by the pictures themselves, when one is made: the constants and helpers
here (which :mod:`cbfgen.output.viewer` and the command line use) cost no matplotlib import.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from cbfgen.output.rundata import LANE_WIDTH_M, MODE_NAMES, ScenarioRun, TrafficRun

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["RoadPicture", "RingPicture", "road_picture", "ring_picture", "KIND_COLORS", "MODE_COLORS",
           "MIN_LANE_PX", "SPEED_CMAP", "camera_window"]

#: Robots red, humans blue, background green: the colours of the figures (``plots.COLORS``).
KIND_COLORS = {"robot": "#d62728", "human": "#1f77b4", "background": "#2ca02c"}
#: How the robots' controls were obtained, as the title shows it.
MODE_COLORS = {"hard": "#2ca02c", "relaxed": "#ff7f0e", "fallback": "#d62728"}
#: The thinnest a lane is drawn (pixels); below it the road is stretched across.
MIN_LANE_PX = 22
#: The colour map of speeds (red slow, green fast), as the space-time figures.
SPEED_CMAP = "RdYlGn"
_CAR_WIDTH_M = 1.8
_DPI = 100
_MARGIN_M = 15.0  # road shown beyond the first and last car


def camera_window(p: np.ndarray, ell: float) -> float:
    """The width (m) of the road the camera shows: the largest spread of the cars over the run,
    their length and a margin each side, so that every car is always in view."""
    spread = float(np.nanmax(np.nanmax(p, axis=1) - np.nanmin(p, axis=1))) if p.size else 0.0
    return max(spread + ell + 2 * _MARGIN_M, 60.0)


def _figure(width: int, height: int) -> Figure:
    """A figure of ``width`` x ``height`` pixels on its own Agg canvas: no pyplot, so no global
    state and never a window (a window shows these pixels, :mod:`cbfgen.output.window`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI)
    FigureCanvasAgg(fig)
    fig.patch.set_facecolor("white")
    return fig


class _Blitted:
    """A figure drawn once without its moving artists (the background, kept as pixels); a frame
    restores those pixels and draws only the moving artists on them, which is what makes a
    frame cheap (matplotlib's own blitting, on the Agg canvas)."""

    fig: Figure
    moving: list

    def _animate(self, artists) -> None:
        self.moving = list(artists)
        for artist in self.moving:
            artist.set_animated(True)
        self._background = None

    def _pixels(self) -> np.ndarray:
        canvas = self.fig.canvas
        if self._background is None:  # the first frame, or the static part changed
            canvas.draw()
            self._background = canvas.copy_from_bbox(self.fig.bbox)
        canvas.restore_region(self._background)
        for artist in self.moving:
            if artist.get_visible():
                self.fig.draw_artist(artist)
        return np.array(canvas.buffer_rgba())[..., :3]


class RoadPicture(_Blitted):
    """The road seen from above, every car a box coloured by kind and labelled with its name and
    speed, the robots' mode in the title, the lane changes as they happen, and a strip of every
    ψ against time with a cursor.

    Parameters
    ----------
    names, kinds : list of str
    lanes : int
    ell : float
        Car length (m).
    constraint_names : list of str
    window_m : float
        Width of the road in view (m); the camera follows the middle of the cars.
    t_end : float
        End of the ψ strip's time axis (s).
    width : int
        Width of a frame (pixels).
    """

    def __init__(self, names, kinds, lanes: int, ell: float, constraint_names, window_m: float, t_end: float,
                 width: int = 720):
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Rectangle

        width = int(width) // 2 * 2  # even sizes: what video encoders need
        self.names, self.kinds, self.lanes = list(names), list(kinds), max(int(lanes), 1)
        self.ell, self.window = float(ell), float(window_m)
        px_per_m = (width - 20) / self.window
        self.stretch = max(1.0, MIN_LANE_PX / (LANE_WIDTH_M * px_per_m))
        road_px = int(np.ceil(self.lanes * LANE_WIDTH_M * px_per_m * self.stretch)) + 16  # + labels above the top lane
        psi_px = 120 if constraint_names else 0
        height = (road_px + 56 + psi_px + (30 if psi_px else 0)) // 2 * 2
        self.size = (height, width)
        self.fig = _figure(width, height)
        h = float(height)
        top = 24.0  # title
        # The road's axes are the camera's frame: x from 0 to the window's width; what moves on
        # it (cars, distance marks) is placed at position − camera's left edge.
        self.road = self.fig.add_axes((10 / width, 1 - (top + road_px) / h, (width - 20) / width, road_px / h))
        road_top = self.lanes * LANE_WIDTH_M + 16 / (px_per_m * self.stretch)
        self.road.set(xlim=(0.0, self.window), ylim=(0.0, road_top), xticks=[], yticks=[], facecolor="#f2f2f2")
        for edge in range(self.lanes + 1):  # lane 1 (the leftmost) on top
            self.road.axhline(edge * LANE_WIDTH_M, color="0.45", lw=1.0,
                              ls=(0, (6, 6)) if 0 < edge < self.lanes else "-")
        self.road.axhspan(self.lanes * LANE_WIDTH_M, road_top, color="white", zorder=0.5)
        stretch = f"; across the road ×{self.stretch:.1f}" if self.stretch > 1.0 else ""
        self.road.set_xlabel(f"position (m), to scale{stretch}", fontsize=7, labelpad=12)
        self.marks = LineCollection([], colors="0.35", lw=0.8, zorder=2)
        self.road.add_collection(self.marks)
        below = self.road.get_xaxis_transform()  # x in data, y in axes: just under the road
        # labelled marks at most about every 120 px (every text drawn costs most of a frame)
        self.every = next(e for e in (10.0, 25.0, 50.0, 100.0, 200.0, 500.0, 1e9) if e * px_per_m >= 120)
        self.mark_labels = [self.road.text(0, -0.02, "", transform=below, ha="center", va="top", fontsize=7,
                                           clip_on=False) for _ in range(int(self.window // self.every) + 2)]
        self.boxes, self.labels = [], []
        for kind in self.kinds:  # to scale (a stretched road draws them wider too, as its lanes)
            box = Rectangle((0, 0), self.ell, _CAR_WIDTH_M, facecolor=KIND_COLORS[kind], edgecolor="black", lw=0.6,
                            zorder=3)
            self.road.add_patch(box)
            self.boxes.append(box)
            self.labels.append(self.road.text(0, 0, "", ha="center", va="bottom", fontsize=7, zorder=4))
        self.title = self.fig.text(10 / width, 1 - 16 / h, "", fontsize=9, va="baseline")
        self.mode = self.fig.text(1 - 10 / width, 1 - 16 / h, "", fontsize=9, va="baseline", ha="right",
                                  fontweight="bold")
        self.note = self.road.text(0.01, 0.97, "", transform=self.road.transAxes, fontsize=8, va="top",
                                   color="#7f3f00", zorder=5)
        self.psi_lines, self.psi, moving = [], None, []
        if psi_px:
            self.psi = self.fig.add_axes((48 / width, 30 / h, (width - 200) / width, psi_px / h))
            self.psi.axhline(0.0, color="k", lw=0.8, ls="--")
            for name in constraint_names:
                short = name if len(name) <= 18 else name[:17] + "…"
                (line,) = self.psi.plot([], [], lw=1.2, label=f"ψ {short}")
                self.psi_lines.append(line)
            self.cursor = self.psi.axvline(0.0, color="0.2", lw=1.0)
            moving.append(self.cursor)
            self.psi.set_xlim(0.0, max(float(t_end), 1e-9))
            self.psi.tick_params(labelsize=7, pad=1, length=3)
            self.psi.set_xlabel("t (s)", fontsize=7, labelpad=1)
            self.psi.set_ylabel("ψ (holds ≥ 0)", fontsize=7, labelpad=1)
            self.psi.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False,
                            handlelength=1.2)
            self.psi.grid(alpha=0.3)
        self._psi_range, self._marks, self._mark_lines = None, [], []
        self._animate([self.marks, *self.mark_labels, *self.boxes, *self.labels, self.title, self.mode, self.note,
                       *moving])

    def set_psi(self, t: np.ndarray, psi: np.ndarray, lane_changes=(), live: bool = False) -> None:
        """The ψ strip's lines and lane-change marks: the whole run (drawn once, into the
        background) or, ``live``, the history so far (moving; the axis grows as ψ does)."""
        if self.psi is None:
            return
        for k, line in enumerate(self.psi_lines):
            line.set_data(t, psi[:, k])
            if live and not line.get_animated():
                line.set_animated(True)
                self.moving.append(line)
        finite = psi[np.isfinite(psi)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (-1.0, 1.0)
        lo, hi = min(lo, 0.0), max(hi, 0.0)
        if live and self._psi_range is not None and len(t) > 1:  # only widen in an episode: each is a redraw
            lo, hi = min(lo, self._psi_range[0]), max(hi, self._psi_range[1])
        if self._psi_range != (lo, hi):
            pad = 0.08 * (hi - lo) if hi > lo else 1.0
            self.psi.set_ylim(lo - pad, hi + pad)
            self._psi_range = (lo, hi)
            self._background = None
        marks = [float(e["t"]) for e in lane_changes]
        if marks != self._marks:  # the lane changes dotted (a new episode clears them)
            for line in self._mark_lines:
                line.remove()
            self._mark_lines = [self.psi.axvline(t, color="0.4", ls=":", lw=1.0) for t in marks]
            self._marks = marks
            self._background = None

    def draw(self, t: float, p, v, lane, mode: str = "", notes=()) -> np.ndarray:
        """The frame at time ``t``: every car at its position, speed and lane; returns RGB."""
        p, v, lane = np.asarray(p, dtype=float), np.asarray(v, dtype=float), np.asarray(lane, dtype=int)
        left = self.camera_left(p)
        marks = np.arange(np.ceil(left / 10.0) * 10.0, left + self.window + 1e-9, 10.0)
        phase = np.mod(marks, self.every)
        tall = np.isclose(phase, 0.0) | np.isclose(phase, self.every)
        self.marks.set_segments([((m - left, 0.0), (m - left, 1.2 if big else 0.6)) for m, big in zip(marks, tall)])
        for text, m in zip(self.mark_labels, [*marks[tall], *[None] * len(self.mark_labels)]):
            text.set_visible(m is not None)
            if m is not None:
                text.set_position((m - left, -0.02))
                text.set_text(f"{m:.0f}")
        for j, (box, label) in enumerate(zip(self.boxes, self.labels)):
            y = (self.lanes - lane[j] + 0.5) * LANE_WIDTH_M  # the lane's centre line
            box.set_xy((p[j] - self.ell - left, y - box.get_height() / 2))  # p is the front bumper
            label.set_position((p[j] - self.ell / 2 - left, y + box.get_height() / 2 + 0.1))
            label.set_text(f"{self.names[j]} {v[j]:.1f}")
        self.title.set_text(f"t = {t:5.2f} s")
        robots = "robot" in self.kinds
        self.mode.set_text(f"robots: {mode} QP" if robots and mode in ("hard", "relaxed")
                           else f"robots: {mode}" if robots and mode else "")
        self.mode.set_color(MODE_COLORS.get(mode, "0.3"))
        self.note.set_text("   ".join(notes))
        if self.psi is not None:
            self.cursor.set_xdata([t, t])
        return self._pixels()

    def camera_left(self, p) -> float:
        """The position (m) at the left edge of the view: the middle of the cars (rear bumper of
        the last, front bumper of the first) minus half the window."""
        return float(0.5 * (np.nanmax(p) + np.nanmin(p) - self.ell) - self.window / 2)


def road_picture(run: ScenarioRun, width: int = 720) -> RoadPicture:
    """A :class:`RoadPicture` of a whole scenario run, its ψ strip drawn."""
    picture = RoadPicture(run.names, run.kinds, run.lanes, run.ell, run.constraint_names,
                          camera_window(run.p, run.ell), float(run.t[-1]), width)
    picture.set_psi(run.t, run.psi, run.lane_changes)
    return picture


def lane_change_notes(lane_changes, t: float, last_s: float = 1.5) -> list[str]:
    """The lane changes of the last ``last_s`` seconds, as the picture notes them."""
    return [f"{e['car']} lane {e['from']}→{e['to']}" for e in lane_changes if 0.0 <= t - e["t"] < last_s]


def scenario_frame(picture: RoadPicture, run: ScenarioRun, k: int) -> np.ndarray:
    """Sample k of ``run`` drawn on ``picture``."""
    return picture.draw(float(run.t[k]), run.p[k], run.v[k], run.lane[k], MODE_NAMES.get(int(run.mode[k]), ""),
                        lane_change_notes(run.lane_changes, float(run.t[k])))


def space_time_grid(run: TrafficRun, lane: int, bins: int = 300) -> np.ndarray:
    """(bins, S): lane ``lane``'s speed field — at each sample, the speed at ``bins`` points of
    the ring interpolated between the lane's cars around the ring (NaN where the lane is empty)
    — the space-time diagram as an image: a wave is a band moving backwards, cheap to redraw."""
    S = len(run.t)
    grid = np.full((bins, S), np.nan)
    x = (np.arange(bins) + 0.5) * run.ring_m / bins
    for k in range(S):
        here = run.lane[k] == lane
        if here.any():
            p, v = run.p[k, here].astype(float), run.v[k, here].astype(float)
            order = np.argsort(p)
            grid[:, k] = np.interp(x, p[order], v[order], period=run.ring_m)
    return grid


class RingPicture(_Blitted):
    """A ``cbfgen traffic`` run: the ring drawn as a circle (lane 1 outside), every car a dot
    coloured by its speed (robots ringed in black), beside each lane's space-time diagram with a
    cursor, so that a wave shows as a red band moving backwards.

    Parameters
    ----------
    run : TrafficRun
    width : int
        Width of a frame (pixels).
    """

    def __init__(self, run: TrafficRun, width: int = 720):
        from matplotlib.colors import Normalize

        width = int(width) // 2 * 2
        height = int(width * 0.5) // 2 * 2
        self.run = run
        self.fig = _figure(width, height)
        vmax = max(1.0, float(np.nanmax(run.v)) if run.v.size else 1.0)
        self.norm = Normalize(0.0, vmax)
        ring = self.fig.add_axes((0.01, 0.04, 0.44, 0.84))
        ring.set_aspect("equal")
        ring.axis("off")
        self.radius = 1.0 - 0.12 * (np.arange(run.lanes))  # lane l's radius (lane 1 outside)
        theta = np.linspace(0, 2 * np.pi, 361)
        for r in self.radius:
            ring.plot(r * np.cos(theta), r * np.sin(theta), color="0.85", lw=6, zorder=1)
        ring.set_xlim(-1.08, 1.08)
        ring.set_ylim(-1.08, 1.08)
        robot = run.kind == 0
        self.dots = ring.scatter(np.zeros(len(run.kind)), np.zeros(len(run.kind)), c=np.zeros(len(run.kind)),
                                 cmap=SPEED_CMAP, norm=self.norm, s=14, zorder=3,
                                 edgecolors=np.where(robot[:, None], [[0, 0, 0, 1]], [[0, 0, 0, 0]]), linewidths=0.9)
        ring.text(0, 1.02, "0 m ▸", ha="center", va="bottom", fontsize=7, color="0.4")
        self.title = self.fig.text(0.01, 0.95, "", fontsize=9)
        self.cursors = []
        lanes = run.lanes
        h = 0.80 / lanes
        for lane in range(1, lanes + 1):
            ax = self.fig.add_axes((0.53, 0.12 + (lanes - lane) * h, 0.38, h - 0.04))
            ax.imshow(space_time_grid(run, lane), origin="lower", aspect="auto", cmap=SPEED_CMAP, norm=self.norm,
                      extent=(float(run.t[0]), float(run.t[-1]), 0.0, run.ring_m), interpolation="nearest")
            ax.tick_params(labelsize=6, pad=1, length=2)
            ax.set_ylabel(f"lane {lane}\np (m)", fontsize=6, labelpad=1)
            if lane != lanes:
                ax.set_xticklabels([])
            else:
                ax.set_xlabel("t (s)", fontsize=7, labelpad=1)
            self.cursors.append(ax.axvline(0.0, color="black", lw=1.0))
        bar = self.fig.add_axes((0.93, 0.12, 0.015, 0.76))
        self.fig.colorbar(self.dots, cax=bar)
        bar.tick_params(labelsize=6, pad=1, length=2)
        bar.set_ylabel("speed (m/s)", fontsize=6, labelpad=1)
        self._animate([self.dots, self.title, *self.cursors])

    def draw(self, k: int) -> np.ndarray:
        """Sample k: the cars on the ring and the cursor at its time; returns RGB."""
        run = self.run
        angle = np.pi / 2 - 2 * np.pi * run.p[k] / run.ring_m  # clockwise from the top
        r = self.radius[np.clip(run.lane[k] - 1, 0, run.lanes - 1)]
        self.dots.set_offsets(np.column_stack([r * np.cos(angle), r * np.sin(angle)]))
        self.dots.set_array(np.asarray(run.v[k], dtype=float))
        t = float(run.t[k])
        cars = f"{len(run.kind)} cars ({int((run.kind == 0).sum())} robots, ringed)"
        self.title.set_text(f"t = {t:5.1f} s   {cars} on a {run.ring_m:g} m ring"
                            f"   mean speed {float(np.mean(run.v[k])):.1f} m/s")
        for cursor in self.cursors:
            cursor.set_xdata([t, t])
        return self._pixels()


def ring_picture(run: TrafficRun, width: int = 720) -> RingPicture:
    """A :class:`RingPicture` of a traffic run."""
    return RingPicture(run, width)
