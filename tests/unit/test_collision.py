"""Exact collision checking: obstacle hits name the pair, batch == single, motions == dense checks."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from pdmp.collision import CheckerConfig, CollisionChecker, bisection_order
from pdmp.errors import ConfigurationError
from pdmp.robots import load_robot
from pdmp.scenes.model import Obstacle, Pose, Scene
from pdmp.types import StateValidator


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


@pytest.fixture(scope="module")
def jaco():
    return load_robot("jaco")


def _wall_scene() -> Scene:
    return Scene(
        "wall",
        (
            Obstacle("divider", "box", (0.05, 1.0, 0.6), Pose((0.5, 0.0, 0.3))),
            Obstacle("table", "box", (1.0, 1.2, 0.05), Pose((0.5, 0.0, -0.03))),
        ),
    )


def _ball_at_hand(robot, q, name="ball"):
    p = robot.frame_placement(q).translation
    return Scene("ball", (Obstacle(name, "sphere", (0.08,), Pose(tuple(p))),))


def test_protocol_and_pairs(panda):
    c = CollisionChecker(panda, _wall_scene())
    assert isinstance(c, StateValidator)
    assert c.dof == 7 and c.space is panda.space and c.robot is panda
    pairs = set(c.collision_pairs)
    n_robot = len(panda.collision_model.geometryObjects)
    # every robot geometry vs each obstacle, plus the robot's own self-collision pairs
    assert len(pairs) == len(panda.self_collision_pairs) + 2 * n_robot
    assert ("panda_link5_0", "divider") in pairs
    assert set(panda.self_collision_pairs) <= pairs
    # the robot's own geometry model is untouched
    assert len(panda.collision_model.geometryObjects) == n_robot
    no_self = CollisionChecker(panda, _wall_scene(), CheckerConfig(self_collision=False))
    assert len(no_self.collision_pairs) == 2 * n_robot


def test_obstacle_hit_names_pair(panda):
    q = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.0, 0.8])
    free = CollisionChecker(panda, Scene("empty", ()))
    assert free.is_valid(q)
    assert free.first_collision(q) is None
    assert free.explain(q) == "valid"
    c = CollisionChecker(panda, _ball_at_hand(panda, q), CheckerConfig(self_collision=False))
    assert not c.is_valid(q)
    pair = c.first_collision(q)
    assert pair is not None and pair[1] == "ball" and pair[0].startswith("panda_")
    assert "ball" in c.explain(q)
    assert all(b == "ball" for _, b in c.colliding_pairs(q))
    # folded back, away from the ball at the extended hand: free
    q_far = np.array([0.0, -1.0, 0.0, -2.5, 0.0, 1.5, 0.8])
    assert c.is_valid(q_far)


def test_limits_and_bad_input(panda):
    c = CollisionChecker(panda, _wall_scene())
    q = np.array([0.0, -1.0, 0.0, -2.5, 0.0, 1.5, 0.8])
    assert c.is_valid(q)
    q_out = q.copy()
    q_out[3] = 0.5  # panda_joint4 upper limit is about -0.07
    assert not c.is_valid(q_out)
    assert "panda_joint4" in c.explain(q_out)
    q_nan = q.copy()
    q_nan[2] = np.nan
    assert not c.is_valid(q_nan)
    assert "panda_joint3" in c.explain(q_nan)
    with pytest.raises(ConfigurationError, match="7 joint values"):
        c.is_valid(q[:6])
    with pytest.raises(ConfigurationError, match="batch"):
        c.is_valid_batch(q)
    with pytest.raises(ValueError, match="resolution"):
        CheckerConfig(resolution=0.0)


def test_self_collision_detected(panda):
    c = CollisionChecker(panda, Scene("empty", ()))
    rng = np.random.default_rng(3)
    Q = panda.space.sample_uniform(rng, 400)
    v = c.is_valid_batch(Q)
    bad = np.flatnonzero(~v)
    assert bad.size > 0, "uniform Panda samples include self-collisions"
    pair = c.first_collision(Q[bad[0]])
    assert pair is not None and pair in set(panda.self_collision_pairs)


@pytest.mark.parametrize("threads", [1, 2])
def test_batch_equals_single(panda, threads):
    c = CollisionChecker(panda, _wall_scene(), CheckerConfig(num_threads=threads))
    rng = np.random.default_rng(0)
    Q = panda.space.sample_uniform(rng, 300)
    Q[::17, 1] = 5.0  # some out of limits
    single = np.array([c.is_valid(q) for q in Q])
    c.reset_counts()
    batch = c.is_valid_batch(Q)
    assert c.checks == len(Q)
    assert batch.dtype == bool and batch.shape == (300,)
    np.testing.assert_array_equal(batch, single)
    assert 0 < single.sum() < len(Q)
    assert not batch[::17].any()
    # small batches take the loop path
    np.testing.assert_array_equal(c.is_valid_batch(Q[:3]), single[:3])
    assert c.is_valid_batch(np.zeros((0, 7))).shape == (0,)


def test_batch_equals_single_continuous_joints(jaco):
    scene = Scene("j", (Obstacle("post", "cylinder", (0.08, 1.2), Pose((0.35, 0.1, 0.4))),))
    c = CollisionChecker(jaco, scene)
    rng = np.random.default_rng(1)
    Q = jaco.space.sample_uniform(rng, 40)
    single = np.array([c.is_valid(q) for q in Q])
    np.testing.assert_array_equal(c.is_valid_batch(Q), single)
    assert 0 < single.sum() < len(Q)
    # the same angle beyond pi on a continuous joint is the same configuration
    q = Q[0].copy()
    q2 = q.copy()
    q2[0] += 2 * np.pi
    assert c.is_valid(q2) == single[0]


def test_bisection_order():
    for n in (1, 2, 3, 8, 13, 64):
        o = bisection_order(n)
        assert sorted(o.tolist()) == list(range(1, n))
    assert bisection_order(8).tolist()[:3] == [4, 2, 6]


def test_motion_valid_matches_dense(panda):
    c = CollisionChecker(panda, _wall_scene(), CheckerConfig(resolution=0.05))
    rng = np.random.default_rng(5)
    Q = panda.space.sample_uniform(rng, 200)
    valid = Q[c.is_valid_batch(Q)]
    n_free = n_blocked = 0
    for k in range(0, 40, 2):
        q1, q2 = valid[k], valid[k + 1]
        n = int(np.ceil(np.max(np.abs(q2 - q1)) / 0.05))
        dense = panda.space.interpolate(q1, q2, np.arange(1, n) / n)
        expect = bool(c.is_valid_batch(dense).all())
        c.reset_counts()
        got = c.motion_valid(q1, q2)
        assert got == expect
        if got:
            n_free += 1
            assert c.checks == n - 1  # every intermediate state, each counted once
        else:
            n_blocked += 1
            assert 1 <= c.checks <= n - 1
            bad = c.first_invalid_state(q1, q2)
            assert bad is not None and not c.is_valid(bad)
    assert n_free > 0 and n_blocked > 0


def test_motion_resolution_and_count(panda):
    c = CollisionChecker(panda, Scene("empty", ()))
    q1 = np.array([0.0, -1.0, 0.0, -2.5, 0.0, 1.5, 0.8])
    q2 = q1.copy()
    q2[0] += 1.0
    assert c.motion_valid(q1, q2)
    assert c.checks == 19  # ceil(1.0 / 0.05) = 20 steps, 19 intermediate states
    c.reset_counts()
    assert c.motion_valid(q1, q2, resolution=0.25)
    assert c.checks == 3
    c.reset_counts()
    assert c.motion_valid(q1, q1)
    assert c.checks == 0
    states = c.motion_states(q1, q2, 0.25)
    np.testing.assert_allclose(states[:, 0], q1[0] + np.array([0.5, 0.25, 0.75]))


def test_motion_to_a_state_out_of_the_limits_is_invalid(panda):
    # the states of a motion are tested against the box only when an endpoint is outside it
    c = CollisionChecker(panda, Scene("empty", ()))
    q1 = np.array([0.0, -1.0, 0.0, -2.5, 0.0, 1.5, 0.8])
    q2 = q1.copy()
    q2[3] = 0.5  # panda_joint4's upper limit is about -0.07
    assert not c.motion_valid(q1, q2) and not c.motion_valid(q2, q1)
    q3 = q1.copy()
    q3[3] = -0.5
    assert c.motion_valid(q1, q3) and c.motion_valid(q3, q1)


def test_motion_through_ball_is_found_early(panda):
    # the ball sits at the hand at the midpoint of the motion: bisection order finds it first
    qa = np.array([-0.8, 0.3, 0.0, -1.8, 0.0, 2.0, 0.8])
    qb = np.array([0.8, 0.3, 0.0, -1.8, 0.0, 2.0, 0.8])
    mid = 0.5 * (qa + qb)
    scene = Scene("b", (Obstacle("ball", "sphere", (0.05,), Pose(tuple(panda.frame_placement(mid).translation))),))
    c = CollisionChecker(panda, scene)
    assert c.is_valid(qa) and c.is_valid(qb)
    c.reset_counts()
    assert not c.motion_valid(qa, qb)
    assert c.checks == 1


def test_jaco_motion_wraps(jaco):
    c = CollisionChecker(jaco, Scene("empty", ()))
    q1 = np.array([3.0, 3.5, 3.0, 0.0, 3.0, 0.0])
    q2 = q1.copy()
    q2[0] = -3.0  # 0.28 rad the short way round, not 6 rad
    states = c.motion_states(q1, q2)
    assert len(states) == int(np.ceil((2 * np.pi - 6.0) / 0.05)) - 1
    assert np.all(np.abs(states[:, 0]) > 2.9)


def test_clone_is_independent(panda):
    c = CollisionChecker(panda, _wall_scene())
    rng = np.random.default_rng(7)
    Q = panda.space.sample_uniform(rng, 64)
    expect = np.array([c.is_valid(q) for q in Q])
    clones = [c.clone() for _ in range(2)]
    results: dict[int, np.ndarray] = {}

    def work(i):
        results[i] = np.array([clones[i].is_valid(q) for q in Q])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(2):
        np.testing.assert_array_equal(results[i], expect)
        assert clones[i].checks == len(Q)
    assert c.checks == len(Q)


def test_base_touching_obstacle_is_ignored(panda):
    # a table whose top is flush with the base: the base pair is dropped, the arm still collides
    table = Obstacle("table", "box", (1.2, 1.2, 0.1), Pose((0.3, 0.0, -0.049)))
    c = CollisionChecker(panda, Scene("t", (table,)))
    assert ("panda_link0_0", "table") in c.ignored_pairs
    assert ("panda_link0_0", "table") not in set(c.collision_pairs)
    assert c.is_valid(np.array([0.0, -1.0, 0.0, -2.5, 0.0, 1.5, 0.8]))
    assert not c.is_valid(np.array([0.0, 1.7, 0.0, -0.5, 0.0, 2.0, 0.8]))  # hand down into the table


@pytest.mark.parametrize("robot_name", ["panda", "jaco"])
def test_broadphase_matches_narrow_phase(robot_name):
    from pdmp.scenes import builtin_scene

    robot = load_robot(robot_name)
    scene = builtin_scene("lab", robot_name)
    fast = CollisionChecker(robot, scene, CheckerConfig(broadphase=True, num_threads=2))
    slow = CollisionChecker(robot, scene, CheckerConfig(broadphase=False))
    assert fast._mgr is not None and slow._mgr is None
    rng = np.random.default_rng(11)
    Q = robot.space.sample_uniform(rng, 150)
    expect = np.array([slow.is_valid(q) for q in Q])
    assert 0 < expect.sum() < len(Q)
    np.testing.assert_array_equal(np.array([fast.is_valid(q) for q in Q]), expect)
    np.testing.assert_array_equal(fast.is_valid_batch(Q), expect)
    np.testing.assert_array_equal(slow.is_valid_batch(Q), expect)
    for k in range(0, 10, 2):
        assert fast.motion_valid(Q[k], Q[k + 1]) == slow.motion_valid(Q[k], Q[k + 1])


def _obstacle_clearance(checker: CollisionChecker, q: np.ndarray) -> float:
    """Smallest distance (m) at ``q`` from a moving robot geometry to an obstacle, by coal's distance
    queries on ``checker``'s margin-0 geometry (self-collision pairs and the fixed base left out: a
    base pair cannot change with ``q``, the checker drops it when it touches)."""
    import pinocchio as pin

    gm, gd = checker.gmodel, pin.GeometryData(checker.gmodel)
    pin.computeDistances(checker.model, checker.data, gm, gd, checker.robot.to_pin(q))
    obs = set(checker.obstacle_names)
    go = gm.geometryObjects
    return min(gd.distanceResults[k].min_distance for k, cp in enumerate(gm.collisionPairs)
               if (go[cp.first].name in obs) != (go[cp.second].name in obs)
               and go[cp.first].parentJoint != 0)


@pytest.mark.parametrize("broadphase", [True, False])
def test_margin_keeps_that_clearance_from_obstacles(panda, broadphase):
    scene = _wall_scene()
    exact = CollisionChecker(panda, scene, CheckerConfig(broadphase=broadphase))
    padded = CollisionChecker(panda, scene, CheckerConfig(margin=0.03, broadphase=broadphase))
    Q = panda.space.sample_uniform(np.random.default_rng(3), 600)
    v0, v1 = exact.is_valid_batch(Q), padded.is_valid_batch(Q)
    assert not (v1 & ~v0).any()  # a margin only ever removes states
    clear = np.array([_obstacle_clearance(exact, q) for q in Q])
    assert (clear[v1] >= 0.03 - 1e-6).all()  # every state kept is at least the margin away
    near = v0 & (clear < 0.03)
    assert near.sum() >= 5 and not v1[near].any()  # and states closer than that were removed
    # boxes grow by the margin on each side: states far enough from them keep their verdict
    far = clear > 0.03 * np.sqrt(3) + 1e-3
    assert (v1[far] == v0[far]).all()


@pytest.mark.parametrize("broadphase", [True, False])
def test_margin_on_a_mesh_obstacle_is_exact_and_bad_margins_are_clear_errors(panda, tmp_path, broadphase):
    import trimesh

    stl = tmp_path / "wall.stl"
    trimesh.creation.box(extents=(0.05, 1.0, 0.6)).export(stl)
    scene = Scene("m", (Obstacle("wall", "mesh", mesh_path=str(stl), pose=Pose((0.5, 0, 0.3))),))
    exact = CollisionChecker(panda, scene, CheckerConfig(broadphase=broadphase))
    padded = CollisionChecker(panda, scene, CheckerConfig(margin=0.03, broadphase=broadphase, batch_min=2))
    Q = panda.space.sample_uniform(np.random.default_rng(3), 400)
    v0, v1 = exact.is_valid_batch(Q), padded.is_valid_batch(Q)  # the batch goes through the pool
    assert [padded.is_valid(q) for q in Q[:60]] == v1[:60].tolist()  # and one by one the same
    clear = np.array([_obstacle_clearance(exact, q) for q in Q])
    free = v0 & (clear > 0)
    # a security margin is the true offset: kept exactly when farther than the margin (self-collision aside)
    assert (v1[free & (clear > 0.03 + 1e-6)] == v0[free & (clear > 0.03 + 1e-6)]).all()
    near = free & (clear < 0.03 - 1e-6)
    assert near.sum() >= 5 and not v1[near].any()
    q = Q[np.flatnonzero(near)[0]]
    assert "wall" in padded.explain(q)  # the pair inside the margin is named
    # certified motions keep the margin too, all along them; some that only graze it are refused
    kept = Q[v1]
    swept, near_miss = 0, 0
    for i in range(30):
        a, b = kept[i], kept[i + 1]
        if padded.certify_motion(a, b).ok:
            if swept < 6:
                swept += 1
                along = [_obstacle_clearance(exact, q) for q in panda.space.interpolate(a, b, np.linspace(0, 1, 41))]
                assert min(along) >= 0.03 - 1e-6
        elif exact.certify_motion(a, b).ok:
            near_miss += 1
    assert swept == 6 and near_miss >= 1
    for bad in (-0.01, float("nan"), 2.0):
        with pytest.raises(ValueError, match="margin"):
            CheckerConfig(margin=bad)
