"""cbfgen.gym: the Gymnasium environment with the CBF QP as an action filter, and its vector
form on the batched core."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="cbfgen.gym needs the gym extra (gymnasium)")

from cbfgen import Scenario  # noqa: E402
from cbfgen.authoring.loader import load_objective_file  # noqa: E402
from cbfgen.build import compile_objective  # noqa: E402
from cbfgen.gym import ENV_ID, InfluenceEnv, InfluenceVectorEnv  # noqa: E402
from cbfgen.sim import NoiseConfig, RunOptions, simulate  # noqa: E402

from support.paths import OBJECTIVES, REPO  # noqa: E402

M1 = str(REPO / "objectives" / "m1.py")
S1 = str(REPO / "objectives" / "s1.py")


def test_make_registers_and_passes_the_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(ENV_ID, objective=M1, horizon_s=0.3)
    assert isinstance(env.unwrapped, InfluenceEnv)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    manifest = compile_objective(load_objective_file(M1).scenarios[0], backend="python").manifest
    assert info["state_names"] == manifest["state"] and info["control_names"] == manifest["controls"] \
        and info["constraint_names"] == [c["name"] for c in manifest["constraints"]]
    assert env.action_space.shape == (2,) and (env.action_space.low == -4).all() and (env.action_space.high == 2).all()
    assert obs[manifest["state"].index("p_H1")] == -74.3  # the declared initial state


def leaders(lanes: np.ndarray, p: np.ndarray) -> tuple:
    """Each car's leader, the nearest car ahead in its lane (−1: none), computed here."""
    out = []
    for i in range(p.size):
        ahead = [(p[j], j) for j in range(p.size) if j != i and lanes[j] == lanes[i] and p[j] > p[i]]
        out.append(min(ahead)[1] if ahead else -1)
    return tuple(out)


def check_random_episode(path, steps: int, qp: str) -> int:
    """One episode of random nominal accelerations: every applied u of a "hard" step satisfies
    A u >= b, with A, b from the generated Python of the step's topology at the step's state
    (independent of the env's C set-up and its solve), and u stays within the acceleration
    limits. Returns the number of hard steps."""
    objective = load_objective_file(str(path)).scenarios[0].build()
    names = [c.name for c in objective.cars]
    env = gymnasium.make(ENV_ID, objective=str(path), horizon_s=steps * objective.dt, qp=qp)
    env.action_space.seed(11)
    x, info = env.reset(seed=5)
    compiled: dict[tuple, object] = {}
    hard = done_steps = 0
    done = False
    while not done:
        lanes, x_before = info["lanes"], x
        action = env.action_space.sample()
        x, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        done_steps += 1
        u = info["u"]
        assert np.all(u >= -4.0 - 1e-12) and np.all(u <= 2.0 + 1e-12)
        assert reward == pytest.approx(-np.linalg.norm(u - action))
        assert not terminated  # the filter keeps the cars apart
        if info["mode"] != "hard":
            continue
        hard += 1
        key = leaders(lanes, x_before[0::3])
        if key not in compiled:
            topo = objective.for_topology(lanes={n: int(k) for n, k in zip(names, lanes)},
                                          positions={n: float(p) for n, p in zip(names, x_before[0::3])})
            compiled[key] = compile_objective(topo, backend="python")
        A, b = compiled[key].qp_setup(x_before)
        assert np.all(A @ u >= b - 1e-6), (done_steps, A @ u - b)
    assert done_steps == steps
    return hard


@pytest.mark.parametrize("path", OBJECTIVES, ids=lambda p: p.stem)
def test_random_policy_every_hard_step_satisfies_the_cbf_rows(path):
    # 300 steps: the hard QP is infeasible in the first 250 of some scenarios (docs/design.md §6)
    assert check_random_episode(path, 300, "c") > 0


@pytest.mark.parametrize("name", ["s1", "m2"])
def test_random_policy_with_clarabel(name):
    assert check_random_episode(REPO / "objectives" / f"{name}.py", 40, "clarabel") > 0


def test_zero_action_is_the_simulators_run_with_the_papers_cost():
    """With J = ‖u − 0‖² the filter is the paper's controller (J = ‖u‖²): the episode is
    ``cbfgen simulate`` of the same seed, noise included (before the objective is met)."""
    noise = NoiseConfig()
    result = simulate(load_objective_file(S1).scenarios[0], RunOptions(seed=7, noise=noise, horizon_s=1.5))
    assert result.summary["handed_over_at_s"] is None
    env = InfluenceEnv(S1, horizon_s=1.5, noise=noise)
    x, _ = env.reset(seed=7)
    states = [x]
    for _ in range(150):
        x, *_ = env.step(np.zeros(1))
        states.append(x)
    states = np.array(states)
    np.testing.assert_allclose(states[:, 0::3], result.p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(states[:, 1::3], result.v, rtol=0, atol=1e-9)
    # and the noise matters: another seed is another episode
    other, _ = env.reset(seed=8)
    for _ in range(150):
        other, *_ = env.step(np.zeros(1))
    assert abs(other[4] - states[-1, 4]) > 1e-6


def test_zero_action_on_m1_changes_lanes_and_topology_as_the_simulator_does():
    """M1 with J = ‖u − 0‖² is ``cbfgen simulate`` with the QP kept on (``after="continue"``):
    the same trajectory, before and after H2's lane change (the new topology's derivation), and
    the change reported in info at the time the simulator logs."""
    scenario = load_objective_file(M1).scenarios[0]
    scenario.simulation = replace(scenario.simulation, after="continue")
    result = simulate(scenario, RunOptions(qp="c", horizon_s=6.0))
    (change,) = result.summary["lane_changes"]
    env = InfluenceEnv(scenario, horizon_s=6.0, qp="c")
    x, _ = env.reset(seed=0)
    states, changes, truncated = [x], [], False
    while not truncated:
        x, _, _, truncated, info = env.step(np.zeros(2))
        states.append(x)
        changes += [(info["t"], c) for c in info["lane_changes"]]
    assert [(round(t, 6), c["car"], c["from"], c["to"]) for t, c in changes] == [
        (change["t"], change["car"], change["from"], change["to"])]
    assert info["lanes"].tolist() == [1, 1, 2, 1] and change["t"] < 5.0
    np.testing.assert_allclose(np.array(states)[:, 0::3], result.p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(states)[:, 1::3], result.v, rtol=0, atol=1e-9)


def test_reset_options_set_the_initial_state():
    env = InfluenceEnv(S1, horizon_s=0.1)
    x, _ = env.reset(seed=0, options={"p": {"H1": -40.0}, "v": {"R1": 20.0}})
    assert x[3] == -40.0 and x[1] == 20.0
    x, _ = env.reset(seed=0)
    assert x[3] == -25.0 and x[1] == 15.0
    with pytest.raises(ValueError, match="no car 'H9'"):
        env.reset(options={"p": {"H9": 0.0}})


def test_without_the_filter_the_action_is_applied_and_the_filter_only_reported():
    on = InfluenceEnv(M1, horizon_s=0.5, qp="c")
    off = InfluenceEnv(M1, horizon_s=0.5, qp="c", filter=False)
    on.reset(seed=0)
    off.reset(seed=0)
    action = np.array([2.0, 2.0])  # R1 speeding away: not what the merge needs
    for _ in range(20):
        x_on, r_on, _, _, i_on = on.step(action)
        x_off, r_off, _, _, i_off = off.step(action)
    np.testing.assert_array_equal(i_off["u"], action)
    assert not i_off["filtered"] and i_off["correction"] > 0.1 and r_off == -i_off["correction"]
    assert np.abs(i_on["u"] - action).max() > 0.1  # the filter moved it
    assert abs(x_on[0] - x_off[0]) > 1e-3  # R1 drove differently
    # the robots' speed after 20 steps of +2 m/s² is exactly what was asked (no filter)
    assert x_off[1] == pytest.approx(30.0 + 20 * 0.01 * 2.0, abs=1e-12)


def test_reward_fn_and_bad_actions():
    seen = []

    def reward(state, u, info):
        seen.append((state.copy(), u.copy(), info["mode"]))
        return 1.5

    env = InfluenceEnv(M1, horizon_s=0.1, reward_fn=reward)
    env.reset(seed=0)
    x, r, *_ , info = env.step([0.5, -0.5])
    assert r == 1.5 and np.array_equal(seen[0][0], x) and np.array_equal(seen[0][1], info["u"])
    for bad in ([0.0], np.zeros((2, 1)), [0.0, np.nan], [np.inf, 0.0], "fast"):
        with pytest.raises(ValueError, match=r"\(2,\)"):
            env.step(bad)
    vec = InfluenceVectorEnv(3, M1, horizon_s=0.1)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(3, 2\)"):
        vec.step(np.zeros(2))


def test_an_objective_without_robots_is_one_value_error(tmp_path):
    path = tmp_path / "norobot.py"
    path.write_text("from cbfgen import IDM, Scenario\n"
                    "sc = Scenario('norobot', lanes=1)\n"
                    "B1 = sc.background('B1', lane=1, p=0.0, v=20.0)\n"
                    "H1 = sc.human('H1', lane=1, p=-30.0, v=20.0, model=IDM.normal())\n"
                    "sc.require('gap', B1.p - H1.p - 40, poles=[1.0, 2.0, 3.0])\n"
                    "sc.simulate(horizon=5.0)\n")
    with pytest.raises(ValueError, match="no robot"):
        gymnasium.make(ENV_ID, objective=str(path))


def random_actions(n: int, steps: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-4.0, 2.0, (steps, n, 2))


def test_vector_env_is_its_single_envs_in_lockstep_with_next_step_autoreset():
    """Sub-environment i is InfluenceEnv reset with seed s + i (noise on, the C QP batched);
    after the horizon, the next step resets every sub-environment."""
    n, steps = 3, 30
    vec = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", objective=M1,
                             horizon_s=steps * 0.01, noise=True, qp="c")
    assert isinstance(vec.unwrapped, InfluenceVectorEnv)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    singles = [InfluenceEnv(M1, horizon_s=steps * 0.01, noise=True, qp="c") for _ in range(n)]
    X, _ = vec.reset(seed=40)
    first = np.array([env.reset(seed=40 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_array_equal(X, first)
    actions = random_actions(n, steps, 1)
    for k in range(steps):
        X, R, term, trunc, info = vec.step(actions[k])
        for i, env in enumerate(singles):
            x, r, te, tr, inf = env.step(actions[k, i])
            np.testing.assert_allclose(X[i], x, rtol=0, atol=1e-12)
            assert R[i] == pytest.approx(r, abs=1e-12) and info["mode"][i] == inf["mode"] and te == term[i]
            assert tr == trunc[i] == (k == steps - 1)
    X, R, term, trunc, info = vec.step(actions[0])  # the autoreset step: the next episodes start
    assert not (term | trunc).any() and (R == 0).all() and (info["t"] == 0).all()
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(X[i], env.reset()[0])  # each sub-environment's generator goes on


def collision_scenario() -> Scenario:
    """A robot 12 m (centres) behind a background car at the same speed, one lane."""
    sc = Scenario("bump", lanes=1, dt=0.01)
    B1 = sc.background("B1", lane=1, p=0.0, v=20.0)
    R1 = sc.robot("R1", lane=1, p=-12.0, v=20.0)
    sc.require("gap", B1.p - R1.p - sc.ell - 2.0, poles=[1.0, 2.0, 3.0])
    sc.simulate(horizon=5.0)
    return sc


def test_a_collision_terminates_and_the_filter_prevents_it():
    off = InfluenceEnv(collision_scenario(), filter=False)
    on = InfluenceEnv(collision_scenario())
    off.reset(seed=0)
    on.reset(seed=0)
    for k in range(500):
        x, r, terminated, truncated, info = off.step([2.0])
        if terminated:
            break
        _, _, on_terminated, _, on_info = on.step([2.0])
        assert not on_terminated and on_info["psi"][0] >= -1e-6
    # closing at +2 m/s² from a 7 m bumper gap: t = √(2·7/2) ≈ 2.65 s
    assert terminated and info["collisions"] == [("B1", "R1")] and abs(k + 1 - 265) <= 1
    assert not truncated


def test_a_reset_sub_environment_leaves_the_others_running_unchanged():
    """A collision in one sub-environment (filter off) resets it the step after (NEXT_STEP);
    the other, on a rebuilt batch, goes on exactly as it would alone."""
    vec = InfluenceVectorEnv(2, collision_scenario(), filter=False, qp="c", noise=NoiseConfig(background=True))
    alone = InfluenceEnv(collision_scenario(), filter=False, qp="c", noise=NoiseConfig(background=True))
    vec.reset(seed=[9, 4])
    alone.reset(seed=4)
    ended = None
    for k in range(400):
        actions = np.array([[2.0], [np.sin(k / 30.0)]])  # sub-environment 0 rams B1
        X, R, term, trunc, info = vec.step(actions)
        x, *_ = alone.step(actions[1])
        np.testing.assert_allclose(X[1], x, rtol=0, atol=1e-9)
        if ended is not None and k == ended + 1:
            assert info["t"][0] == 0.0 and X[0][3] == -12.0  # sub-environment 0 started again
        if term[0]:
            ended = k
    assert ended is not None


def test_same_step_autoreset_reports_the_final_state():
    vec = InfluenceVectorEnv(2, M1, horizon_s=0.05, autoreset_mode="SameStep")
    X0, _ = vec.reset(seed=1)
    for _ in range(5):
        X, R, term, trunc, info = vec.step(np.zeros((2, 2)))
    assert trunc.all() and info["_final_obs"].all()
    np.testing.assert_array_equal(X, X0)  # the new episodes' first state (no noise: the declared one)
    assert info["final_obs"][0][1] != X0[0][1] and info["final_info"]["t"][0] == pytest.approx(0.05)
