"""Role objectives (cbfgen.authoring.roles) and their matching in traffic (cbfgen.roles.matching, .role_control).

The matcher is checked on hand-built traffic on the real core (the instances expected, and the
new ones after a lane change), against a second implementation that finds the roles from the
positions rather than the leader array, and on a ring across its seam. The batched controller
is checked against the single-instance path: the same objective written with fixed cars
(R1, H1, B1) at the instance's state, θ set by name, solved by Clarabel (docs/design.md §4's reference).
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cbfgen import IDM, ObjectiveError, RoleScenario, Scenario
from cbfgen.authoring.loader import load_objective_file
from cbfgen.build import CompiledObjective, compile_objective
from cbfgen.roles.control import NOT_CONTROLLED, RoleControl
from cbfgen.roles.matching import RoleMatcher, followers, match_roles
from cbfgen.sim.controller import CbfController
from cbfgen.sim.core import BACKGROUND, HUMAN, ROBOT, Traffic
from cbfgen.sim.world import World

from support.paths import REPO
from support.qp import QpCase
from support.states import random_states, random_theta

ELL = 5.0


@pytest.fixture(scope="module")
def harmonize():
    (sc,) = load_objective_file(str(REPO / "objectives" / "harmonize.py")).scenarios
    return sc


def follow_objective() -> RoleScenario:
    """A second role objective: a robot keeps its own gap to the car ahead (required)."""
    sc = RoleScenario("follow", dt=0.01, cost="nominal")
    R = sc.role("R", robot=True, v=30.0)
    L = sc.role("L", ahead_of=R, v=30.0)
    sc.require("own_gap", L.p - R.p - sc.ell - 10.0, poles=[1.0, 2.0, 3.0])
    return sc


def traffic_of(cars, lanes=2, params=None):
    """A core of one trial from (kind, lane, p, v) tuples; humans normal IDM."""
    kind = np.array([[c[0] for c in cars]])
    lane, p, v = (np.array([[c[k] for c in cars]]) for k in (1, 2, 3))
    human = dict(v0=35.0, T=1.5, s0=2.0, a_max=1.4, b_max=2.0, delta=4.0, s_min=7.0, dv_th=3.0, idm=True)
    human.update(params or {})
    t = Traffic(kind, lane, p, v, lanes, ELL, 0.01, human)
    t.observe()
    return t


# -- the DSL -------------------------------------------------------------------------------
def test_shapes_and_the_objective_of_each(harmonize):
    assert harmonize.shapes() == [("R", "H", "L"), ("R", "H")]
    full = harmonize.shape_objective(("R", "H", "L"))
    assert full == harmonize.build() and full.leaders == {"R": "L", "H": "R", "L": None}
    small = harmonize.shape_objective(["H", "R"])
    assert small.name == "harmonize_no_L" and [c.name for c in small.cars] == ["R", "H"]
    assert [c.name for c in small.constraints] == ["gap", "speed", "accel_min", "accel_max"]  # own_gap reads L
    assert small.leaders == {"R": None, "H": "R"}
    assert [c.kind.value for c in full.cars] == ["robot", "human", "background"]  # L: constant speed


@pytest.mark.parametrize("declare, message", [
    (lambda sc, R: sc.role("X", behind=R, robot=True), "anchor"),
    (lambda sc, R: sc.role("X"), "exactly one of behind= or ahead_of="),
    (lambda sc, R: sc.role("X", ahead_of=R, kind="human"), "human role must be behind="),
    (lambda sc, R: sc.role("X", behind="Q"), "not a role declared before it"),
    (lambda sc, R: sc.role("X", behind=sc.role("Y", ahead_of=R)), "is R itself"),
    (lambda sc, R: (sc.role("X", behind=R), sc.role("Y", behind=R)), "is role X already"),
    (lambda sc, R: sc.role("X", behind=R, kind="lorry"), "kind must be"),
    (lambda sc, R: sc.role("X", ahead_of=R, model=IDM.normal()), "only a human role has a model"),
    (lambda sc, R: sc.robot("X", lane=1, p=5.0), "sc.role"),
])
def test_bad_role_declarations_are_one_line_errors(declare, message):
    sc = RoleScenario("bad")
    R = sc.role("R", robot=True)
    with pytest.raises(ObjectiveError, match=message) as info:
        declare(sc, R)
    assert "\n" not in str(info.value) and info.value.where.file == __file__


def test_the_anchor_comes_first_and_positions_must_give_the_relations():
    sc = RoleScenario("bad")
    with pytest.raises(ObjectiveError, match="declare the robot"):
        sc.role("H", behind="R")
    R = sc.role("R", robot=True, v=1.0)
    sc.role("H", behind=R, kind="human", p=10.0, v=1.0)  # ahead of R, not behind it
    sc.require("gap", R.p - sc._handles["H"].p, poles=[1.0, 2.0, 3.0])
    with pytest.raises(ObjectiveError, match="does not put it behind R"):
        sc.build()


def test_the_shipped_file_compiles_to_the_committed_code(harmonize, cache_dir):
    compiled = compile_objective(harmonize, backend="python", cache_dir=cache_dir)
    committed = (REPO / "generated" / "harmonize" / "harmonize.py").read_text()
    assert (compiled.folder / "harmonize.py").read_text() == committed


# -- matching ------------------------------------------------------------------------------
#         kind        lane  p      v
CARS = [(BACKGROUND, 1, 200.0, 30.0),  # 0 B1
        (ROBOT, 1, 180.0, 30.0),  # 1 R1: H = 2, L = 0
        (HUMAN, 1, 160.0, 30.0),  # 2 H1
        (ROBOT, 1, 140.0, 30.0),  # 3 R2: a robot behind it, no instance
        (ROBOT, 1, 120.0, 30.0),  # 4 R3: H = 5, L = 3
        (HUMAN, 1, 100.0, 30.0),  # 5 H2
        (ROBOT, 2, 200.0, 30.0),  # 6 R4: H = 7, no L
        (HUMAN, 2, 180.0, 30.0),  # 7 H3
        (HUMAN, 2, 130.0, 30.0)]  # 8 H4


def test_matching_finds_the_expected_instances_and_rematches_after_a_lane_change(harmonize):
    t = traffic_of(CARS)
    matcher = RoleMatcher([harmonize])
    assert matcher.update(t.leader, t.kind)
    full, small = ("R", "H", "L"), ("R", "H")
    assert matcher.match.instances() == [(0, full, 0, {"R": 1, "H": 2, "L": 0}),
                                         (0, full, 0, {"R": 4, "H": 5, "L": 3}),
                                         (0, small, 0, {"R": 6, "H": 7})]
    assert [(g.shape, len(g)) for g in matcher.match.groups] == [(full, 2), (small, 1)]
    assert not matcher.update(t.leader, t.kind)  # nothing changed: no re-match
    t.lane[0, 8] = 1  # H4 moves in between R2 (140 m) and R3 (120 m)
    t.observe()
    assert t.topology[0] == 1 and matcher.update(t.leader, t.kind) and matcher.rematches == 2
    assert matcher.match.instances() == [(0, full, 0, {"R": 1, "H": 2, "L": 0}),
                                         (0, full, 0, {"R": 3, "H": 8, "L": 2}),
                                         (0, full, 0, {"R": 4, "H": 5, "L": 8}),
                                         (0, small, 0, {"R": 6, "H": 7})]


def test_two_objectives_share_no_robot_and_the_first_has_priority(harmonize):
    t = traffic_of(CARS)
    follow = follow_objective()
    first = match_roles(t.leader, t.kind, [harmonize, follow])
    # harmonize takes R1, R3, R4; follow gets only R2 (R4 leads its lane: no L)
    assert first.owner[0, [1, 3, 4, 6]].tolist() == [0, 1, 0, 0]
    assert first.candidates == (4, 1)
    second = match_roles(t.leader, t.kind, [follow, harmonize])
    assert second.owner[0, [1, 3, 4, 6]].tolist() == [0, 0, 0, 1]  # follow first: every robot with a leader
    assert [i[3]["R"] for i in second.instances() if i[0] == 1] == [6]
    claimed = np.zeros(t.kind.shape, dtype=bool)
    claimed[0, 1] = True
    assert 1 not in [i[3]["R"] for i in match_roles(t.leader, t.kind, [harmonize], claimed).instances()]


def naive_instances(kind, lane, p):
    """The harmonize instances of one trial found from the positions, car by car."""
    out = []
    n = len(kind)
    for r in range(n):
        if kind[r] != ROBOT:
            continue
        same = [j for j in range(n) if j != r and lane[j] == lane[r]]
        behind = [j for j in same if p[j] < p[r]]
        ahead = [j for j in same if p[j] > p[r]]
        if not behind:
            continue
        h = max(behind, key=lambda j: p[j])
        if kind[h] != HUMAN:
            continue
        roles = {"R": r, "H": h}
        if ahead:
            roles["L"] = min(ahead, key=lambda j: p[j])
        out.append(roles)
    return out


def random_traffic(rng, B=3, N=90, lanes=3, spacing=25.0):
    kind = np.where(rng.random((B, N)) < 0.4, ROBOT, np.where(rng.random((B, N)) < 0.9, HUMAN, BACKGROUND))
    lane = rng.integers(1, lanes + 1, (B, N))
    p = np.empty((B, N))
    for b in range(B):  # distinct positions per lane, at least 15 m apart
        for ln in range(1, lanes + 1):
            cars = np.flatnonzero(lane[b] == ln)
            p[b, cars] = -np.cumsum(rng.uniform(spacing - 10.0, spacing + 10.0, cars.size))
    v = rng.uniform(22.0, 32.0, (B, N))
    params = dict(v0=rng.uniform(28.0, 38.0, (B, N)), T=rng.uniform(1.0, 1.8, (B, N)),
                  s0=rng.uniform(1.0, 3.0, (B, N)), a_max=rng.uniform(1.0, 2.0, (B, N)),
                  b_max=rng.uniform(1.5, 3.0, (B, N)), delta=4.0, s_min=7.0, dv_th=3.0, idm=True)
    t = Traffic(kind, lane, p, v, lanes, ELL, 0.01, params)
    t.observe()
    return t


def test_matching_equals_a_search_by_positions(harmonize, rng):
    t = random_traffic(rng)
    match = match_roles(t.leader, t.kind, [harmonize])
    for b in range(t.B):
        mine = [i[3] for i in match.instances() if i[2] == b]
        expected = naive_instances(t.kind[b], t.lane[b], t.p[b])
        assert sorted(map(sorted_items, mine)) == sorted(map(sorted_items, expected))
        assert len(mine) > 5


def sorted_items(d):
    return tuple(sorted(d.items()))


def test_followers_invert_the_leaders(rng):
    t = random_traffic(rng)
    f = followers(t.leader)
    b, i = np.nonzero(f >= 0)
    assert (t.leader[b, f[b, i]] == i).all()
    assert (f >= 0).sum() == (t.leader >= 0).sum()


def test_a_ring_keeps_roles_on_their_side_of_the_anchor_across_the_seam(harmonize):
    # One lane, a ring of 300 m: L at 2 m is ahead of R at 290 m (the seam at 300 = 0), H at 270 m.
    # Leaders as a ring road computes them: R's leader is L (across the seam), L's is H.
    length = 300.0
    ring = SimpleNamespace(p=np.array([[290.0, 270.0, 2.0]]), v=np.full((1, 3), 30.0), a=np.zeros((1, 3)),
                           kind=np.array([[ROBOT, HUMAN, BACKGROUND]]), leader=np.array([[2, 0, 1]]),
                           params={k: np.full((1, 3), x) for k, x in IDM.normal().parameter_defaults().items()})
    control = RoleControl([harmonize], ring_length=length)
    control.matcher.update(ring.leader, ring.kind)
    (group,) = control.matcher.match.groups
    assert group.shape == ("R", "H", "L")
    X, _ = control.rows(group, ring)
    state = control.layout(0, group.shape).compiled.manifest["state"]
    x = dict(zip(state, X[0]))
    assert x["p_L"] - x["p_R"] == pytest.approx(12.0) and x["p_R"] - x["p_H"] == pytest.approx(20.0)


# -- the batched controller ----------------------------------------------------------------
def fixed_car_objectives(dt: float) -> dict[tuple, Scenario]:
    """harmonize written again with fixed cars R1, H1 (and B1), for the single-instance path."""
    out = {}
    for shape in (("R", "H", "L"), ("R", "H")):
        sc = Scenario("fixed_" + "".join(shape), lanes=1, dt=dt, cost="nominal")
        if "L" in shape:
            B1 = sc.background("B1", lane=1, p=20.0, v=30.0)
        R1 = sc.robot("R1", lane=1, p=0.0, v=30.0)
        H1 = sc.human("H1", lane=1, p=-20.0, v=30.0, model=IDM.normal())
        s_min, v_max = sc.param("s_min", 10.0), sc.param("v_max", 30.0)
        a_min, a_max, s_own = sc.param("a_min", -2.0), sc.param("a_max", 1.4), sc.param("s_own", 10.0)
        sc.require("gap", R1.p - H1.p - 5.0 - s_min, poles=[1.0, 2.0, 3.0])
        sc.require("speed", v_max - H1.v, poles=[1.0, 2.0])
        sc.require("accel_min", H1.f - a_min, poles=[1.0])
        sc.require("accel_max", a_max - H1.f, poles=[1.0])
        if "L" in shape:
            sc.require("own_gap", B1.p - R1.p - 5.0 - s_own, poles=[1.0, 2.0, 3.0])
        out[shape] = sc
    return out


def test_a_batched_instance_gets_the_single_instance_controllers_u(harmonize, rng, cache_dir):
    t = random_traffic(rng)
    accel = rng.uniform(-2.0, 1.5, t.kind.shape)
    u_nom = rng.uniform(-3.0, 1.5, t.kind.shape)
    control = RoleControl([harmonize], cache_dir=cache_dir, params=[{"v_max": 28.0}])
    step = control.step(t, u_nom=u_nom, accel=accel)
    assert step.calls == 2 and step.match.count() == int(step.controlled.sum()) > 20
    assert (step.status[~step.controlled] == NOT_CONTROLLED).all()
    fixed = fixed_car_objectives(harmonize.dt)
    single = {shape: CbfController(sc, backend="python", cache_dir=cache_dir, qp="clarabel")
              for shape, sc in fixed.items()}
    worlds = {shape: World.from_objective(sc.build()) for shape, sc in fixed.items()}
    compared = {"hard": 0, "relaxed": 0}
    for _, shape, b, roles in step.match.instances():
        controller, world = single[shape], worlds[shape]
        names = {"R1": roles["R"], "H1": roles["H"], **({"B1": roles["L"]} if "L" in roles else {})}
        for k, name in enumerate(world.names):
            world.p[k], world.v[k], world.a[k] = t.p[b, names[name]], t.v[b, names[name]], accel[b, names[name]]
        theta = {p.name: p.default for p in controller.objective.params}
        theta["v_max"] = 28.0
        theta.update({f"{base}_H1": t.params[base][b, roles["H"]] for base in ("v0", "T", "s0", "a_max", "b_max")})
        controller.theta[:] = [theta[p.name] for p in controller.objective.params]
        controller.load_state(world)
        v_robot, u_nom_robot = np.array([t.v[b, roles["R"]]]), np.array([u_nom[b, roles["R"]]])
        result = controller.control(v_robot, u_nom_robot)
        status = step.status[b, roles["R"]]
        assert (status, result.mode) in ((0, "hard"), (1, "relaxed"))
        # Judged by cost and feasibility on the instance's QP (tests/support/qp.py), not by u's last digits
        case = QpCase.of(controller.A.reshape(controller.nc, controller.nu), controller.b, *controller.qp.box(v_robot),
                         u_nom_robot)
        problem = case.check_no_worse(np.array([step.u[b, roles["R"]]]), result.u, relaxed=result.mode == "relaxed")
        assert problem is None, (b, problem)
        compared[result.mode] += 1
    assert compared["hard"] >= 5, compared


def test_control_batch_theta_equals_control_state_by_state(generated_copy, rng):
    c = CompiledObjective(generated_copy("m1"), "c")
    X = random_states(c.manifest, 200, rng)
    theta = np.array([random_theta(c.manifest, rng) for _ in range(200)])
    U_nom = rng.uniform(-4.0, 2.0, (200, c.nu))
    U, status = c.control_batch(X, theta, U_nom)
    for k in range(200):
        u, code, _ = c.control(X[k], theta[k], U_nom[k])
        assert code == status[k] and np.array_equal(u, U[k])
    same, _ = c.control_batch(X, np.repeat(theta[:1], 200, axis=0), U_nom)
    assert np.array_equal(same, c.control_batch(X, theta[0], U_nom)[0])  # one θ for all, the old call
    with pytest.raises(ValueError, match="theta rows"):
        c.control_batch(X, theta[:5], U_nom)


def test_values_are_each_instances_psi(harmonize, rng, cache_dir):
    t = random_traffic(rng, B=2, N=40)
    control = RoleControl([harmonize], cache_dir=cache_dir, params=[{"s_min": 12.0}])
    groups = control.values(t)
    assert sum(len(g) for g, _, _ in groups) == control.matcher.match.count() > 3
    for group, names, psi in groups:
        R, H = group.cars[:, 0], group.cars[:, 1]
        b = group.trial
        assert names[:2] == ["gap", "speed"]
        np.testing.assert_allclose(psi[:, 0], t.p[b, R] - t.p[b, H] - ELL - 12.0, atol=1e-9)
        np.testing.assert_allclose(psi[:, 1], 30.0 - t.v[b, H], atol=1e-9)
        if "L" in group.shape:  # own_gap: the robot's bumper gap to L beyond s_own = 10 m
            np.testing.assert_allclose(psi[:, 4], t.p[b, group.cars[:, 2]] - t.p[b, R] - ELL - 10.0, atol=1e-9)


def test_the_objectives_dt_must_be_the_traffics(harmonize, rng):
    t = random_traffic(rng, B=1, N=20)
    with pytest.raises(ValueError, match="variant"):
        RoleControl([harmonize.variant(dt=0.1)]).step(t)


def test_a_closed_loop_on_the_core_rematches_whenever_leaders_change(harmonize, rng, cache_dir):
    """200 steps of 90 cars: humans by IDM and the lane-change rule, robots by harmonize where
    it matches and IDM elsewhere; a re-match exactly on the steps whose leaders changed."""
    t = random_traffic(rng, B=2, N=90)
    robots = np.where(t.kind == ROBOT, np.arange(t.N)[None, :], -1)
    idm = t.bind_idm_cars(robots, 33.0, 1.5, 2.0, 1.4, 2.0)
    control = RoleControl([harmonize], cache_dir=cache_dir)
    changed, controlled = 0, []
    for k in range(200):
        u_idm = np.clip(idm(), -4.0, 2.0)
        step = control.step(t, u_nom=u_idm, accel=np.where(t.kind == HUMAN, t.human_idm(), t.a))
        assert (step.status[step.controlled] <= 2).all()
        controlled.append(int(step.controlled.sum()))
        u = np.where(step.controlled, step.u, u_idm)
        f = t.human_idm()
        t.acc[:] = np.where(t.kind == HUMAN, f, np.where(t.kind == ROBOT, u, 0.0))
        if t.decide(k * t.dt):
            t.apply((k + 1) * t.dt)
        assert t.integrate() == 0
        changed += t.observe() > 0
    control.step(t)  # the last observe's leaders
    assert changed > 0 and control.matcher.rematches == changed + 1
    assert min(controlled) > 10 and len(set(controlled)) > 1  # instances come and go
