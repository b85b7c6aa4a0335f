"""``report.md``: every result of ``cbfgen reproduce`` next to the paper's, from the files the
runs wrote (so it can be rebuilt at any time from them)."""
from __future__ import annotations

import json
import math
from pathlib import Path

from cbfgen.codegen.render import render_template
from cbfgen.output.atomic import atomic_write_text
from cbfgen.studies.engines_highway import ENGINE_NAMES
from cbfgen.studies.scenarios import lane_change_text
from cbfgen.studies.waves_report import waves_answers
from cbfgen.version import __version__

__all__ = ["write_report"]


def _load(path: Path):
    return json.loads(path.read_text()) if path.exists() else None


def _f(value, digits: int = 3) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _g(value) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.2g}"


def _ci(block: dict, digits: int = 3) -> str:
    lo, hi = block["ci95"]
    return f"{block['mean_diff']:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]"


def write_report(out: Path) -> Path:
    """Write ``out/report.md`` from ``out/scenarios/``, ``out/flow/``, ``out/aggressive_*/`` and,
    when ``cbfgen reproduce sumo``, ``engines``, ``sweep``, ``traffic`` or ``waves`` has run,
    ``out/sumo/``, ``out/engines/``, ``out/sweep/``, ``out/traffic/`` and ``out/waves/``.

    Each section is there only when its study's JSON is; the waves section's answers are
    :func:`cbfgen.studies.waves_report.waves_answers` of ``out/waves/waves.json``, as in waves.md.

    Parameters
    ----------
    out : Path
        The folder ``cbfgen reproduce`` wrote to (``--out``).

    Returns
    -------
    Path
        ``out/report.md``.
    """
    out = Path(out)
    aggressive = [s for s in (_load(out / f"aggressive_{p}" / "aggressive.json") for p in ("safe", "paper")) if s]
    waves = _load(out / "waves" / "waves.json")
    text = render_template("report/report.md.j2", version=__version__,
                           scenarios=_load(out / "scenarios" / "scenarios.json"), changes=lane_change_text,
                           flow=_load(out / "flow" / "flow.json"), aggressive=aggressive,
                           designs=_load(out / "aggressive_designs" / "designs.json"),
                           sumo=_load(out / "sumo" / "engines.json"), mismatch=_load(out / "sumo" / "mismatch.json"),
                           engines=_load(out / "engines" / "engines.json"),
                           sweep=_load(out / "sweep" / "sweep.json"),
                           traffic=_load(out / "traffic" / "traffic.json"),
                           waves=waves, waves_answers=waves_answers(waves) if waves else [],
                           views=sorted(p.parent.name for p in (out / "scenarios").glob("*/view.html")),
                           engine_names=ENGINE_NAMES, f=_f, g=_g, ci=_ci, pct=lambda x: f"{100 * x:.0f} %")
    path = out / "report.md"
    atomic_write_text(path, text)
    return path
