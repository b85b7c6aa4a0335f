"""objectives/chain_cap.py in closed loop, as a user runs it: the robot slows the second human
behind it below 25 m/s with chain influence (docs/design.md §3.3), and without influence it does not.

The start is a real test: the three cars drive 30 m/s at the normal driver's equilibrium gaps,
so with the robot holding its speed nobody slows down, and the only way to the cap is through
H1, whose model is the only one that reads the robot.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

from support.paths import REPO

V_MAX = 25.0


def simulate(tmp_path, *extra):
    out = tmp_path / ("alone" if extra else "influenced")
    env = {**os.environ, "CBFGEN_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "-m", "cbfgen.cli", "simulate", str(REPO / "objectives" / "chain_cap.py"),
                           "--out", str(out), "--no-plots", *extra], capture_output=True, text=True, env=env,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    return proc.stdout, json.loads((out / "summary.json").read_text()), rows


def test_chain_cap_is_met_only_with_influence(tmp_path):
    stdout, s, rows = simulate(tmp_path)
    assert stdout.startswith("chain_cap: objective met at"), stdout
    assert s["objective_met"] and s["collisions"] == 0 and s["infeasible_steps"] == 0, s
    assert float(rows[0]["v_H2"]) == 30.0 and float(rows[0]["psi_speed"]) < 0
    met = s["met_at_s"]
    assert 10.0 < met < 50.0  # through two drivers' lags, not at once
    # after="continue": the cap keeps holding, with the robot within its limits
    after = [r for r in rows if float(r["t"]) >= met]
    assert max(float(r["v_H2"]) for r in after) <= V_MAX + 1e-3
    assert min(float(r["a_R1"]) for r in rows) >= -4.0 - 1e-9

    stdout, alone, rows = simulate(tmp_path, "--no-influence")
    assert "objective NOT met" in stdout
    assert not alone["objective_met"] and alone["collisions"] == 0
    assert min(float(r["v_H2"]) for r in rows) > 29.9
