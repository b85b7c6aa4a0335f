"""The one tick (cbfgen.sim.tick) and the engine registry (cbfgen.sim.engine): every run steps
through the tick, engines are found by name and loaded on first use, a user's engine runs like
the built-in ones, and the acceleration-noise stream serves every shape."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cbfgen.authoring.loader import load_objective_file
from cbfgen.engines.builtin import BuiltinEngine
from cbfgen.engines.external import ExternalEngine, add_speed_noise, stop_not_reverse
from cbfgen.errors import ObjectiveError
from cbfgen.sim import NoiseConfig, RunOptions, simulate
from cbfgen.sim import engine as registry
from cbfgen.sim.engine import EngineSetting, make_engine, register_engine
from cbfgen.sim.noise import NoiseBlocks, NoiseStream
from cbfgen.sim.tick import LatestStep, Tick, WholeRun

from support.paths import REPO


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """One compile cache for this module's runs (none of them tests the cache)."""
    return tmp_path_factory.mktemp("cache")


def _scenario(name: str):
    (sc,) = load_objective_file(str(REPO / "objectives" / f"{name}.py")).scenarios
    return sc


class PythonEngine(ExternalEngine):
    """A user's engine, one class: the core's motion written again in numpy (the same operations
    in the same order as core.c's cbf_integrate, so the numbers are the built-in engine's to the
    bit), docs/design.md §2's lane changes applied by the shared external step."""

    name = "python-motion"
    rule_lane_changes = True

    def __init__(self, setting: EngineSetting):
        self.setting, self.steps = setting, 0

    def start(self, traffic, names) -> None:
        self.names = list(names)

    def move(self, traffic, t: float, noise) -> int:
        dt, present = traffic.dt, traffic.kind != -1
        v = traffic.v.copy()
        a = stop_not_reverse(v, traffic.acc, dt)
        traffic.p[present] = (traffic.p + v * dt + 0.5 * a * dt * dt)[present]
        traffic.v[present] = (v + a * dt)[present]
        traffic.a[present] = a[present]
        self.steps += 1
        return int(np.count_nonzero(traffic.changed))

    def info(self, b: int) -> dict:
        return {"engine": self.name, "python_motion_steps": self.steps}

    def files(self, b: int) -> dict:
        return {}

    def close(self) -> None:
        pass


def test_the_registry_names_the_engines_and_refuses_an_unknown_one():
    assert registry.engine_names()[:3] == ["builtin", "sumo", "highway-env"]
    setting = EngineSetting("s1", 0.01, 1.0)
    assert isinstance(make_engine("builtin", setting), BuiltinEngine)
    with pytest.raises(ObjectiveError, match=r"^unknown engine 'warp': use builtin, sumo or highway-env$"):
        make_engine("warp", setting)
    # the engines' own checks, with the messages of the command line
    with pytest.raises(ObjectiveError, match="--lane-change sumo needs --engine sumo"):
        make_engine("builtin", EngineSetting("s1", 0.01, 1.0, lane_change="sumo"))
    with pytest.raises(ObjectiveError, match="--sumo-api traci needs --engine sumo"):
        make_engine("builtin", EngineSetting("s1", 0.01, 1.0, sumo_api="traci"))
    with pytest.raises(ValueError):
        register_engine("", lambda s: None)
    with pytest.raises(ValueError):
        register_engine("x", "no colon")


def test_the_simulator_does_not_import_an_engine_until_it_is_asked_for():
    code = ("import sys, cbfgen.sim.run, cbfgen.sim.batch, cbfgen.sim.tick\n"
            "assert not [m for m in sys.modules if m.startswith('cbfgen.engines')], sorted(sys.modules)\n"
            "from cbfgen.sim.engine import EngineSetting, make_engine\n"
            "make_engine('builtin', EngineSetting('s', 0.01, 1.0))\n"
            "assert 'cbfgen.engines.builtin' in sys.modules and 'cbfgen.engines.sumo' not in sys.modules\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("name, noise", [("s1", None), ("sm3", NoiseConfig())])
def test_a_registered_engine_runs_like_the_built_in_one(monkeypatch, cache_dir, name, noise):
    """A user's engine (one class and one register_engine call) gives the built-in engine's
    numbers to the bit: sm3's lane changes and the noise included."""
    made = []

    def factory(setting):
        made.append(PythonEngine(setting))
        return made[-1]

    monkeypatch.setitem(registry.ENGINES, "python-motion", factory)
    sc = _scenario(name)
    options = RunOptions(noise=noise, seed=4, horizon_s=6.0)
    mine = simulate(sc, RunOptions(**{**options.__dict__, "engine": "python-motion"}), cache_dir=cache_dir)
    base = simulate(sc, options, cache_dir=cache_dir)
    assert made and made[0].steps == base.summary["steps"] and made[0].setting.scenario == sc.name
    assert mine.summary["engine"] == "python-motion" and mine.summary["python_motion_steps"] == made[0].steps
    for what in ("p", "v", "a", "lane", "psi", "f", "u"):
        np.testing.assert_array_equal(getattr(mine, what), getattr(base, what), err_msg=what)
    assert mine.summary["lane_changes"] == base.summary["lane_changes"]
    assert (len(base.summary["lane_changes"]) > 0) == (name == "sm3")


def test_an_engine_registered_by_its_module_path_is_loaded_on_first_use(monkeypatch, cache_dir):
    monkeypatch.setitem(registry.ENGINES, "core-again", "cbfgen.engines.builtin:BuiltinEngine.from_setting")
    sc = _scenario("s1")
    again = simulate(sc, RunOptions(engine="core-again", horizon_s=2.0), cache_dir=cache_dir)
    base = simulate(sc, RunOptions(horizon_s=2.0), cache_dir=cache_dir)
    np.testing.assert_array_equal(again.p, base.p)
    assert callable(registry.ENGINES["core-again"])  # loaded once, kept


def test_every_run_steps_through_the_one_tick(monkeypatch, cache_dir):
    """Scenarios, batches, the gym environments, cbfgen traffic and the flow study: each step is
    a Tick.step."""
    calls = []
    step = Tick.step

    def counted(self, k):
        calls.append(type(self.robots).__name__)
        return step(self, k)

    monkeypatch.setattr(Tick, "step", counted)
    from cbfgen.sim.run import simulate_batch

    sc = _scenario("s1")
    simulate(sc, RunOptions(horizon_s=0.05), cache_dir=cache_dir)
    assert calls == ["BatchRun"] * 5
    simulate_batch(sc, RunOptions(horizon_s=0.03), seeds=[0, 1], cache_dir=cache_dir)
    assert calls[5:] == ["BatchRun"] * 3

    from cbfgen.traffic import TrafficSpec, run_traffic

    del calls[:]
    run_traffic(TrafficSpec(cars=12, lanes=2, robot_share=1 / 3, horizon_s=0.1), cache_dir=cache_dir,
                progress=False)
    assert calls == ["_Robots"] * 10

    from cbfgen.studies.flow import draw_trial
    from cbfgen.studies.flow.batch import run_flow_batch

    del calls[:]
    run_flow_batch([draw_trial(np.random.default_rng(3))], [5], horizon_s=0.03)
    assert calls == ["FlowBatch"] * 3

    pytest.importorskip("gymnasium")
    from cbfgen.gym import InfluenceEnv

    del calls[:]
    env = InfluenceEnv(sc, horizon_s=1.0, cache_dir=cache_dir)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))
    assert calls == ["BatchRun"]


def test_the_log_rows_a_step_writes():
    # step k writes row k * stride (its f) and the next row (the state after it)
    assert [k * WholeRun().stride for k in range(3)] == [0, 1, 2] and WholeRun().rows(10) == 11
    assert [k * LatestStep().stride for k in range(3)] == [0, 0, 0] and LatestStep().rows(10) == 2


def test_one_noise_stream_serves_every_shape_with_the_draws_of_before():
    steps, sd = NoiseStream.BLOCK_STEPS + 77, 0.2
    # scenarios and batches: (steps, width) per trial, step by step
    plain = NoiseStream(np.random.default_rng(1), sd, 3, steps)
    # (a row is valid until the next block: the blocks are drawn into the same buffer)
    np.testing.assert_array_equal([plain.row(k).copy() for k in range(steps)],
                                  np.random.default_rng(1).normal(0.0, sd, (steps, 3)))
    # cbfgen traffic: every car drawn, the humans' columns kept (the same draws at any robot share)
    keep = np.array([0, 2, 5])
    kept = NoiseBlocks([NoiseStream(np.random.default_rng(2), sd, 6, steps, keep=keep)], steps)
    expected = np.random.default_rng(2).normal(0.0, sd, (steps, 6))[:, keep]
    np.testing.assert_array_equal([kept.row(k)[0].copy() for k in range(steps)], expected)
    # the flow study: each trial's humans in their own slots of a (B, N) row, 0 elsewhere
    columns = [np.array([1, 3]), np.array([0])]
    placed = NoiseBlocks([NoiseStream(np.random.default_rng(s), sd, c.size, steps) for s, c in zip((3, 4), columns)],
                         steps, columns=columns, width=4)
    rows = np.array([placed.row(k).copy() for k in range(steps)])
    np.testing.assert_array_equal(rows[:, 0, [1, 3]], np.random.default_rng(3).normal(0.0, sd, (steps, 2)))
    np.testing.assert_array_equal(rows[:, 1, 0], np.random.default_rng(4).normal(0.0, sd, (steps, 1))[:, 0])
    assert not rows[:, 0, [0, 2]].any() and not rows[:, 1, 1:].any()


def test_the_noise_an_external_engine_adds_to_its_own_humans():
    """v + n Δt, never below 0, and the measured acceleration moved by the same amount."""
    from cbfgen.model import IDM, Kind
    from cbfgen.sim.world import CarSpec, World

    cars = [CarSpec("H1", Kind.HUMAN, 1, 0.0, 10.0, IDM.normal()), CarSpec("H2", Kind.HUMAN, 1, -30.0, 0.001,
                                                                           IDM.normal())]
    (world,) = World.of_cars(cars, lanes=1, ell=5.0, dt=0.01)
    traffic = world.traffic
    traffic.a[0] = [0.5, -1.0]
    v, a = add_speed_noise(traffic, 0, np.array([0, 1]), np.array([0.3, -2.0]), 0.01)
    np.testing.assert_array_equal(v, [10.0 + 0.3 * 0.01, 0.0])
    np.testing.assert_array_equal(a, [0.5 + (10.0 + 0.3 * 0.01 - 10.0) / 0.01, -1.0 + (0.0 - 0.001) / 0.01])
    np.testing.assert_array_equal(traffic.v[0], v)
    np.testing.assert_array_equal(traffic.a[0], a)
