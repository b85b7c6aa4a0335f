"""``report.md``: every result of ``cbfgen reproduce`` next to the paper's, from the files the
runs wrote (so it can be rebuilt at any time from them)."""
from __future__ import annotations

import json
import math
from pathlib import Path

from .. import __version__
from ..codegen.render import render_template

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
    when ``cbfgen reproduce sumo`` has run, ``out/sumo/``."""
    out = Path(out)
    scenarios = (out / "scenarios" / "scenarios.md")
    table = scenarios.read_text().split("\n", 2)[2] if scenarios.exists() else ""
    aggressive = [s for s in (_load(out / f"aggressive_{p}" / "aggressive.json") for p in ("safe", "paper")) if s]
    designs = out / "aggressive_designs" / "designs.md"
    text = render_template("report/report.md.j2", version=__version__, scenarios=scenarios.exists(),
                   scenarios_table=table, flow=_load(out / "flow" / "flow.json"), aggressive=aggressive,
                   designs=designs.read_text().split("\n", 2)[2] if designs.exists() else "",
                   sumo=_load(out / "sumo" / "engines.json"), mismatch=_load(out / "sumo" / "mismatch.json"),
                   f=_f, g=_g, ci=_ci, pct=lambda x: f"{100 * x:.0f} %")
    path = out / "report.md"
    staging = path.with_name(".report.md.tmp")
    staging.write_text(text)
    staging.replace(path)  # never seen half-written
    return path
