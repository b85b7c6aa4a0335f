"""``view.html``: one self-contained page that plays a run back — no server, no CDN, no network.

The page is Jinja2's rendering of ``templates/view/`` (its HTML, CSS and the small script that
draws on canvases); the run's data are embedded in it as JSON, the long arrays as base64 of
little-endian float32/int8, which the script reads into typed arrays. What a picture is better
made by a library is made here by matplotlib: the traffic's space-time diagrams (PNG images in
the page) and the speed colour map.
"""
from __future__ import annotations

import base64
import io
import json
from functools import lru_cache
from importlib import resources

import numpy as np

from cbfgen.output.fields import COST_FIELDS
from cbfgen.output.frames import KIND_COLORS, MIN_LANE_PX, MODE_COLORS, SPEED_CMAP, camera_window, space_time_grid
from cbfgen.output.rundata import KINDS, LANE_WIDTH_M, MODE_NAMES, ScenarioRun, TrafficRun

__all__ = ["view_page", "page_data", "summary_rows", "CANVAS_WIDTH"]

#: Width (CSS pixels) of the page's road canvas; its layout is in the data (``layout``).
CANVAS_WIDTH = 960
_ROAD_MARGIN = 10  # pixels left and right of the road


def _b64(array: np.ndarray, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode()


def summary_rows(summary: dict, prefix: str = "") -> list[tuple[str, str]]:
    """The summary as (key, value) rows for the page's table: nested objects flattened with
    dotted keys, long lists cut to their length, without the fields that measure the run's cost
    (:data:`cbfgen.output.fields.COST_FIELDS`: the same run writes the same page)."""
    rows = []
    for key, value in summary.items():
        if key in COST_FIELDS:
            continue
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value and len(value) <= 12:
            rows += summary_rows(value, f"{name}.")
        elif isinstance(value, list) and (len(value) > 6 or any(isinstance(v, (dict, list)) for v in value)):
            text = json.dumps(value, separators=(", ", ": "))
            rows.append((name, text if len(text) <= 160 else f"{len(value)} entries (see summary.json)"))
        elif isinstance(value, float):
            rows.append((name, f"{value:.6g}"))
        else:
            rows.append((name, json.dumps(value) if not isinstance(value, str) else value))
    return rows


def _scenario_data(run: ScenarioRun) -> dict:
    S, N = run.p.shape
    window = camera_window(run.p, run.ell)
    sx = (CANVAS_WIDTH - 2 * _ROAD_MARGIN) / window
    return {"type": "scenario", "name": run.name, "samples": S, "cars": N, "names": run.names, "kinds": run.kinds,
            "lanes": run.lanes, "ell": run.ell, "t": _b64(run.t, "f4"), "p": _b64(run.p, "f4"),
            "v": _b64(run.v, "f4"), "lane": _b64(run.lane, "i1"), "psi": _b64(run.psi, "f4"),
            "constraints": run.constraint_names, "mode": _b64(run.mode, "i1"), "lane_changes": run.lane_changes,
            # the road's geometry (what the browser test recomputes from trajectory.csv)
            "layout": {"width": CANVAS_WIDTH, "margin": _ROAD_MARGIN, "window_m": window, "px_per_m": sx,
                       "lane_px": max(LANE_WIDTH_M * sx, MIN_LANE_PX), "lane_width_m": LANE_WIDTH_M, "top": 24,
                       "car_width_m": 1.8}}


@lru_cache(maxsize=1)
def _speed_colors() -> list[str]:
    """The speed colour map as 256 CSS colours (red slow, green fast), as the figures."""
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    cmap = colormaps[SPEED_CMAP]
    return [to_hex(cmap(i / 255)) for i in range(256)]


def _space_time_png(run: TrafficRun, lane: int, vmax: float) -> str:
    """Lane ``lane``'s space-time diagram as a PNG data URI: time left to right, position on the
    ring bottom to top, each cell the mean speed of its cars."""
    from matplotlib import colormaps
    from PIL import Image

    grid = space_time_grid(run, lane)[::-1]  # row 0 at the top: the end of the ring
    rgba = colormaps[SPEED_CMAP](np.clip(grid / vmax, 0.0, 1.0), bytes=True)
    rgba[~np.isfinite(grid)] = (255, 255, 255, 255)
    buffer = io.BytesIO()
    Image.fromarray(rgba).save(buffer, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def _traffic_data(run: TrafficRun) -> dict:
    S, N = run.p.shape
    vmax = max(1.0, float(np.nanmax(run.v)) if run.v.size else 1.0)
    robots, humans = run.kind == 0, run.kind == 1
    mean = lambda mask: np.nanmean(run.v[:, mask], axis=1) if mask.any() else np.full(S, np.nan)  # noqa: E731
    return {"type": "traffic", "name": run.name, "samples": S, "cars": N, "kind": run.kind.tolist(),
            "lanes": run.lanes, "ring_m": run.ring_m, "ell": run.ell, "t": _b64(run.t, "f4"),
            "p": _b64(run.p, "f4"), "v": _b64(run.v, "f4"), "lane": _b64(run.lane, "i1"),
            "controlled": _b64(run.controlled, "u1"), "vmax": vmax,
            "speed": {"all": _b64(mean(np.ones(N, dtype=bool)), "f4"), "humans": _b64(mean(humans), "f4"),
                      "robots": _b64(mean(robots), "f4")},
            "space_time": [_space_time_png(run, lane, vmax) for lane in range(1, run.lanes + 1)]}


def page_data(runs: list) -> dict:
    """What the page's script reads: every run's arrays and layout, and the colours."""
    return {"runs": [_traffic_data(r) if isinstance(r, TrafficRun) else _scenario_data(r) for r in runs],
            "colors": {"kinds": KIND_COLORS, "modes": MODE_COLORS, "speed": _speed_colors()},
            "kinds": list(KINDS), "modes": {str(k): v for k, v in MODE_NAMES.items()}}


@lru_cache(maxsize=1)
def _environment():
    import jinja2

    root = resources.files("cbfgen.templates")
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(root)), autoescape=True,
                              undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                              keep_trailing_newline=True)


def view_page(runs: list, title: str) -> str:
    """The HTML of ``view.html`` for ``runs`` (one, or several to choose from).

    Parameters
    ----------
    runs : list of ScenarioRun or TrafficRun
    title : str
        The page's title (the folder's name).
    """
    from markupsafe import Markup

    # JSON inside <script>: "<" escaped, so that no "</script>" in a name can end the element
    data = json.dumps(page_data(runs), separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    tables = [{"name": r.name, "rows": summary_rows(r.summary)} for r in runs]
    return _environment().get_template("view/page.html.j2").render(title=title, data=Markup(data), tables=tables,
                                                                   runs=[r.name for r in runs])
