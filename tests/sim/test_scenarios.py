"""The paper's nine scenarios in closed loop (docs/design.md §6), on short horizons.

Each reaches its objective (and its lane change) with no collision, starts with the objective
violated, and does not reach it when the robots hold their initial speed; left alone, SM3's
human moves left.
"""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.sim import RunOptions, simulate
from cbfgen.studies.scenarios import SCENARIOS

from support.paths import REPO

HORIZON_S = 10.0  # every scenario meets its objective within 5 s (see out/scenarios/scenarios.md)


def scenario(name):
    (sc,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
    return sc


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_reaches_its_objective_only_with_influence(name, cache_dir):
    sc = scenario(name)
    run = simulate(sc, RunOptions(horizon_s=HORIZON_S), cache_dir=cache_dir)
    s = run.summary
    assert (run.psi[0] < 0).any(), "the objective must not hold at t = 0"
    assert s["objective_met"], s
    assert s["collisions"] == 0, s["collision_events"]
    for human, lane in sc.simulation.targets.items():
        assert any(e["car"] == human and e["to"] == lane for e in s["lane_changes"]), s["lane_changes"]
    alone = simulate(sc, RunOptions(horizon_s=sc.simulation.horizon_s, influence=False), cache_dir=cache_dir)
    assert not alone.summary["objective_met"], alone.summary
    assert np.all(alone.a[1:, [i for i, k in enumerate(alone.kinds) if k == "robot"]] == 0.0)
    if name == "sm3":
        assert any(e["car"] == "H1" and e["to"] == 1 for e in alone.summary["lane_changes"])


def test_m3_switches_derivation_when_h1_leaves(cache_dir):
    """H2 follows H1 (discrete rule) until H1 leaves; then its leader is R1 (direct rule)."""
    from cbfgen.sim.controller import CbfController
    from cbfgen.sim.world import World

    sc = scenario("m3")
    controller = CbfController(sc, cache_dir=cache_dir)
    world = World.from_objective(sc.build())
    controller.update_topology(world, world.leaders())
    before = {c["name"]: c["leader"] for c in controller.current.manifest["cars"]}
    assert before["H2"] == "H1"
    h1 = world.names.index("H1")
    world.lane[h1], world.p[h1] = 2, -100.0  # between R2 (-70) and R3 (-152)
    controller.update_topology(world, world.leaders())
    after = {c["name"]: c["leader"] for c in controller.current.manifest["cars"]}
    assert after["H2"] == "R1" and after["H1"] == "R2"
    text = (controller.current.folder / "derivation.md").read_text()
    assert "Direct-influence rule for H2 (its model depends on R1)" in text
    run = simulate(sc, RunOptions(horizon_s=HORIZON_S), cache_dir=cache_dir)
    assert run.summary["compiled_topologies"] >= 2


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_c_controller_reaches_the_same_outcomes(name, cache_dir):
    """`simulate --backend c`: the generated C controller instead of Clarabel."""
    sc = scenario(name)
    runs = {qp: simulate(sc, RunOptions(horizon_s=HORIZON_S, qp=qp), cache_dir=cache_dir).summary
            for qp in ("clarabel", "c")}
    clarabel, c = runs["clarabel"], runs["c"]
    assert c["objective_met"] and c["collisions"] == 0
    assert [(e["car"], e["to"]) for e in c["lane_changes"]] == [(e["car"], e["to"]) for e in clarabel["lane_changes"]]
    assert c["met_at_s"] == pytest.approx(clarabel["met_at_s"], abs=0.25)
