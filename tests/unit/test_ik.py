"""Pose goals: IK solutions reach the pose (pinocchio FK is the reference), respect the limits and the
checker, come nearest the reference first, and every failure is a typed result saying why."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from pdmp.collision import CollisionChecker
from pdmp.errors import ConfigurationError, PlanningError
from pdmp.ik import IKConfig, IKStatus, _PoseResidual, resolve_pose_goal, solve_ik
from pdmp.robots import load_robot
from pdmp.scenes import get_scene
from pdmp.scenes.model import Obstacle, Pose, Scene
from pdmp.types import PlanStatus, PoseGoal


@pytest.fixture(scope="module")
def jaco():
    return load_robot("jaco")  # three continuous joints


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")  # redundant: 7 joints for a 6-D pose


def _errors(robot, q, goal: PoseGoal) -> tuple[float, float]:
    M = robot.frame_placement(q, goal.frame or None)
    pos = float(np.linalg.norm(M.translation - goal.position))
    if goal.orientation is None:
        return pos, 0.0
    R = pin.Quaternion(np.asarray(goal.orientation)).toRotationMatrix()  # (x, y, z, w)
    return pos, float(np.linalg.norm(pin.log3(R.T @ M.rotation)))


@pytest.mark.parametrize("name, scene", [("jaco", "cupboard"), ("panda", "divider")])
def test_solutions_reach_the_pose_inside_the_limits_free_and_nearest_first(name, scene, jaco, panda):
    robot = {"jaco": jaco, "panda": panda}[name]
    sc = get_scene(scene, robot.name)
    checker = CollisionChecker(robot, sc)
    goal = robot.pose_goal(np.asarray(sc.goal))
    start = np.asarray(sc.start)
    r = solve_ik(robot, goal, checker, np.random.default_rng(0), reference=start, config=IKConfig(budget_s=30.0))
    assert r.status is IKStatus.SOLVED and r.solved and r.q.shape == (robot.dof,), r.message
    assert len(r.solutions) >= 1 and r.reached >= len(r.solutions) and r.restarts >= 1
    for q in r.solutions:
        pos, rot = _errors(robot, q, goal)  # pinocchio's own FK, not the solver's residual
        assert pos <= goal.position_tolerance and rot <= goal.orientation_tolerance
        assert robot.space.within_limits(q[None])[0] and checker.is_valid(q)
    d = robot.space.distance(start, r.solutions)
    assert np.all(np.diff(d) >= 0) and np.array_equal(r.q, r.solutions[0])
    gaps = [robot.space.distance(a, b) for i, a in enumerate(r.solutions) for b in r.solutions[i + 1:]]
    assert all(g >= IKConfig().distinct for g in gaps)  # distinct solutions only
    again = solve_ik(robot, goal, checker, np.random.default_rng(0), reference=start, config=IKConfig(budget_s=30.0))
    np.testing.assert_array_equal(again.solutions, r.solutions)  # seeded: the same restarts, the same answers


def test_a_reachable_reference_is_kept_as_the_first_solution(panda):
    q = np.asarray(get_scene("divider", "panda").goal)
    r = solve_ik(panda, panda.pose_goal(q), None, np.random.default_rng(1), reference=q)
    assert r.solved and panda.space.distance(r.q, q) < 1e-6  # the reference converges where it is


def test_a_position_only_goal_leaves_the_orientation_free(jaco):
    sc = get_scene("divider", "jaco")
    goal = jaco.pose_goal(np.asarray(sc.goal), orientation=False)
    r = solve_ik(jaco, goal, None, np.random.default_rng(2), reference=np.asarray(sc.start))
    assert r.solved and r.orientation_error == 0.0
    assert _errors(jaco, r.q, goal)[0] <= goal.position_tolerance


@pytest.mark.parametrize("rotation", [True, False])
def test_the_residual_jacobian_matches_finite_differences(jaco, rotation):
    goal = jaco.pose_goal(np.full(jaco.dof, 0.3), orientation=rotation)
    res = _PoseResidual(jaco, goal, 0.5)
    q = np.array([0.4, 2.5, 1.1, -0.7, 0.9, 2.0])
    J = res.jacobian(q).copy()
    h = 1e-6
    Jn = np.stack([(res.residual(q + h * e) - res.residual(q - h * e)) / (2 * h) for e in np.eye(jaco.dof)], 1)
    np.testing.assert_allclose(J, Jn, atol=1e-6)


def test_an_out_of_reach_pose_is_unreachable_with_the_closest_error(jaco):
    goal = PoseGoal([2.5, 0.0, 0.5])  # the Jaco reaches about 0.9 m
    r = solve_ik(jaco, goal, None, np.random.default_rng(0), config=IKConfig(restarts=5))
    assert r.status is IKStatus.UNREACHABLE and not r.solved and r.q.shape == (0,) and r.solutions.shape == (0, 6)
    assert r.restarts == 5 and r.reached == 0 and r.position_error > 1.0
    assert "none of 5 restart(s) reached" in r.message and "out of reach" in r.message


def test_a_pose_inside_an_obstacle_names_the_colliding_pair(jaco):
    q = np.asarray(get_scene("divider", "jaco").goal)
    p = jaco.frame_placement(q).translation
    boxed = Scene("boxed", (Obstacle("crate", "box", (0.3, 0.3, 0.3), Pose(tuple(p))),))
    r = solve_ik(jaco, jaco.pose_goal(q, orientation=False), CollisionChecker(jaco, boxed),
                 np.random.default_rng(0), config=IKConfig(restarts=6))
    assert r.status is IKStatus.IN_COLLISION and r.reached >= 1 and len(r.solutions) == 0
    assert r.colliding is not None and "crate" in r.colliding and "crate" in r.message


def test_bad_goals_and_settings_raise_typed_errors(jaco):
    with pytest.raises(ConfigurationError, match="no frame 'nope'"):
        solve_ik(jaco, PoseGoal([0.5, 0, 0.4], frame="nope"), None, np.random.default_rng(0))
    with pytest.raises(ConfigurationError, match="IK reference"):
        solve_ik(jaco, PoseGoal([0.5, 0, 0.4]), None, np.random.default_rng(0), reference=np.zeros(3))
    for kw, match in [(dict(position=[0.5, 0.0]), "position"), (dict(position=[0.5, 0, np.nan]), "position"),
                      (dict(position=[0.5, 0, 0.4], orientation=[0, 0, 0, 0]), "quaternion norm"),
                      (dict(position=[0.5, 0, 0.4], position_tolerance=0.0), "position_tolerance"),
                      (dict(position=[0.5, 0, 0.4], position_tolerance=0.5), "position_tolerance"),
                      (dict(position=[0.5, 0, 0.4], orientation_tolerance=float("nan")), "orientation_tolerance")]:
        with pytest.raises(ConfigurationError, match=match):
            PoseGoal(**kw)
    for kw, match in [(dict(position=[150.0, 0, 0]), "over 100 m"), (dict(position=[0.5, 0, 0.4], frame="a b"), "frame"),
                      (dict(position=[0.5, 0, 0.4], frame="hand\u00e9"), "frame"),
                      (dict(position=[0.5, 0, 0.4], position_tolerance="0.01"), "position_tolerance"),
                      (dict(position=[0.5, 0, 0.4], orientation_tolerance=True), "orientation_tolerance"),
                      (dict(position=[0.5, 0, 0.4], position_tolerance=None), "position_tolerance")]:
        with pytest.raises(ConfigurationError, match=match):
            PoseGoal(**kw)
    with pytest.raises(PlanningError):
        IKConfig(restarts=0)


def test_ik_stops_when_asked_between_restarts(jaco):
    import threading

    stop = threading.Event()
    stop.set()
    r = solve_ik(jaco, PoseGoal([2.5, 0.0, 0.5]), None, np.random.default_rng(0), stop=stop)
    assert r.restarts == 1 and r.status is IKStatus.UNREACHABLE  # the first runs; then the stop is seen


def test_a_query_with_a_pose_goal_fails_typed_before_planning(jaco):
    sc = get_scene("cupboard", "jaco")
    checker, start = CollisionChecker(jaco, sc), np.asarray(sc.start)
    rng = np.random.default_rng(0)
    ik, failure = resolve_pose_goal(jaco, PoseGoal([0.5, 0, 0.4]), checker, np.zeros(4), 5.0, rng, planner="rrtc")
    assert ik is None and failure.status is PlanStatus.INVALID_START and "expected 6 joint values" in failure.message
    ik, failure = resolve_pose_goal(jaco, PoseGoal([2.5, 0, 0.4]), checker, start, 0.2, rng, planner="rrtc")
    assert failure.status is PlanStatus.INVALID_GOAL and failure.planner == "rrtc" and failure.path.shape == (0, 6)
    assert "out of reach" in failure.message and failure.extra["ik"]["status"] == "unreachable"
    assert ik.seconds < 1.0  # capped at half the query's 0.2 s (with slack), not IKConfig's 2 s


def test_a_pose_deep_in_a_compartment_gets_a_free_posture_sooner_from_restarts_near_colliding_ones(panda):
    """The Panda's cupboard goal pose: most solutions collide. Restarts near the colliding ones find a free
    one in fewer restarts than uniform ones (seeded and far from the time cap: the same count anywhere;
    over 12 seeds the median went from 72.5 to 48.5, docs/results.md)."""
    sc = get_scene("cupboard", "panda")
    checker = CollisionChecker(panda, sc)
    goal = panda.pose_goal(np.asarray(sc.goal))
    r = solve_ik(panda, goal, checker, np.random.default_rng(0), reference=np.asarray(sc.start),
                 config=IKConfig(budget_s=60.0, solutions=1))
    assert r.solved and checker.is_valid(r.q) and r.reached > 1, r.message
    uniform = solve_ik(panda, goal, checker, np.random.default_rng(0), reference=np.asarray(sc.start),
                       config=IKConfig(budget_s=60.0, solutions=1, local_share=0.0))
    assert uniform.solved and r.restarts < uniform.restarts, (r.restarts, uniform.restarts)
    with pytest.raises(PlanningError):
        IKConfig(local_share=1.5)
