"""External engines run B trials at once (one road per trial in its own simulator): each trial of
a batch equals the run of that trial alone, to the bit, with its own files."""
from __future__ import annotations

import re

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from cbfgen.sim.run import simulate_batch

from support.paths import REPO

#: What may differ between a trial in a batch and the same trial alone: wall times, the batch's
#: size and, in SUMO, the API (several SUMO runs at once need TraCI; one prefers libsumo).
_BATCH_ONLY = {"wall_s", "controller_s", "engine_s", "trials_in_batch", "sumo_api"}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


def _scenario(name: str):
    (sc,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
    return sc


def _same(batched, alone) -> None:
    for what in ("p", "v", "a", "lane", "psi", "f", "u", "mode"):
        np.testing.assert_array_equal(getattr(batched, what), getattr(alone, what), err_msg=what)
    strip = lambda s: {k: v for k, v in s.items() if k not in _BATCH_ONLY}  # noqa: E731
    assert strip(batched.summary) == strip(alone.summary)
    # the same inputs (netconvert stamps its output with the time it ran)
    stamp = lambda t: re.sub(r"<!-- generated on \S+ by", "", t)  # noqa: E731
    assert {k: stamp(v) for k, v in batched.files.items()} == {k: stamp(v) for k, v in alone.files.items()}


@pytest.mark.parametrize("engine, name, extra", [
    pytest.param("sumo", "sm3", {}, id="sumo-rule"),
    pytest.param("sumo", "s2", {"lane_change": "sumo"}, id="sumo-lc"),
    pytest.param("highway-env", "s3", {}, id="highway-env"),
])
def test_a_batch_on_an_external_engine_equals_its_trials_alone(engine, name, extra, cache):
    pytest.importorskip("libsumo" if engine == "sumo" else "highway_env")
    sc = _scenario(name)
    options = RunOptions(engine=engine, noise=NoiseConfig(), horizon_s=5.0, **extra)
    seeds = [0, 7]
    batch = simulate_batch(sc, options, seeds=seeds, cache_dir=cache)
    for seed, batched in zip(seeds, batch):
        alone = simulate(sc, RunOptions(**{**options.__dict__, "seed": seed}), cache_dir=cache, progress=False)
        _same(batched, alone)
        assert batched.summary["trials_in_batch"] == 2 and batched.summary["engine"] == engine
    assert not np.array_equal(batch[0].p, batch[1].p)  # the trials' own noise
    if engine == "sumo":
        assert batch[0].summary["sumo_api"] == "traci" and batch[0].files["sumo/run.sumocfg"] != \
            batch[1].files["sumo/run.sumocfg"]  # each trial's seed in its configuration


def test_libsumo_refuses_several_trials_at_once(cache):
    pytest.importorskip("libsumo")
    from cbfgen.engines.sumo_inputs import SumoError

    with pytest.raises(SumoError, match="libsumo runs one SUMO simulation per process"):
        simulate_batch(_scenario("s1"), RunOptions(engine="sumo", sumo_api="libsumo", horizon_s=1.0), seeds=[0, 1],
                       cache_dir=cache)
