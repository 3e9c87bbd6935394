"""Scenes: YAML round trip, malformed files name the file/obstacle/field, built-in scenes and queries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from pdmp.collision import CollisionChecker
from pdmp.errors import SceneError
from pdmp.robots import load_robot
from pdmp.scenes import (
    BUILTIN_SCENES,
    Obstacle,
    Pose,
    Scene,
    builtin_scene,
    get_scene,
    load_scene,
    save_scene,
)

ROBOTS = ("panda", "ur5", "jaco")


@pytest.fixture(scope="module")
def robots():
    return {name: load_robot(name) for name in ROBOTS}


def _sample_scene(tmp_path: Path) -> Scene:
    mesh_file = tmp_path / "meshes" / "tet.stl"
    mesh_file.parent.mkdir()
    trimesh.creation.icosphere(subdivisions=1, radius=0.1).export(mesh_file)
    return Scene(
        "sample",
        (
            Obstacle("table", "box", (1.0, 1.2, 0.05), Pose((0.6, 0.0, -0.03))),
            Obstacle("ball", "sphere", (0.1,), Pose((0.4, 0.3, 0.2))),
            Obstacle("post", "cylinder", (0.05, 0.8), Pose((0.5, -0.3, 0.4), (0.0, 0.0, 0.3826834, 0.9238795))),
            Obstacle("bar", "capsule", (0.03, 0.4), Pose((0.3, 0.0, 0.9), (0.7071068, 0.0, 0.0, 0.7071068))),
            Obstacle("rock", "mesh", (), Pose((0.7, 0.2, 0.1)), str(mesh_file), (1.0, 2.0, 0.5)),
        ),
        workspace=((-1.0, -1.0, -0.1), (1.0, 1.0, 1.2)),
        robot="panda",
        start=(0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8),
        goal=(1.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8),
        description="a bit of everything",
    )


def test_round_trip(tmp_path):
    scene = _sample_scene(tmp_path)
    path = save_scene(scene, tmp_path / "s.yaml")
    text = path.read_text()
    assert "meshes/tet.stl" in text  # mesh path stored relative to the YAML file
    back = load_scene(path)
    assert back == scene
    # the mesh loads through coal too, scaled
    g = back.obstacle("rock").coal_geometry()
    assert g.num_tris == 80
    tm = back.obstacle("rock").trimesh()
    np.testing.assert_allclose(tm.extents, [0.2, 0.4, 0.1], atol=0.02)


def test_round_trip_all_builtins(tmp_path):
    for name in BUILTIN_SCENES:
        scene = builtin_scene(name, "jaco")
        back = load_scene(save_scene(scene, tmp_path / f"{name}.yaml"), "jaco")
        assert back == scene


def test_query_selection(tmp_path, robots):
    p = tmp_path / "q.yaml"
    p.write_text(
        "name: q\nobstacles: []\nqueries:\n"
        "  panda: {start: [0, 0, 0, -1, 0, 1, 0], goal: [1, 0, 0, -1, 0, 1, 0]}\n"
        "  ur5: {start: [0, -1, 1, 0, 0, 0], goal: [1, -1, 1, 0, 0, 0]}\n"
    )
    s = load_scene(p, "ur5")
    assert s.robot == "ur5" and s.start == (0.0, -1.0, 1.0, 0.0, 0.0, 0.0)
    s = load_scene(p, robots["panda"])
    assert s.robot == "panda" and len(s.goal) == 7
    assert load_scene(p).start is None  # two queries and no robot named: no default
    with pytest.raises(SceneError, match=r"queries\.jaco\.start: expected 6 joint values"):
        p2 = tmp_path / "bad.yaml"
        p2.write_text("name: q\nobstacles: []\nqueries:\n  jaco: {start: [0, 1], goal: [0, 1]}\n")
        load_scene(p2, robots["jaco"])


BAD = [
    ("name: x\nobstacles: [\n", "not valid YAML"),
    ("- 1\n- 2\n", "mapping at the top level"),
    ("obstacles: []\n", "'name'"),
    ("name: x\n", "'obstacles'"),
    ("name: x\nobstacle: []\nobstacles: []\n", "unknown top-level field.*obstacle"),
    ("name: x\nobstacles:\n  - {shape: box, size: [1, 1, 1]}\n", r"obstacles\[0\].*'name'"),
    ("name: x\nobstacles:\n  - {name: a, shape: cone, size: [1, 1]}\n", "obstacle 'a'.*'shape'.*cone"),
    ("name: x\nobstacles:\n  - {name: a, shape: box}\n", "obstacle 'a'.*'size' is required"),
    ("name: x\nobstacles:\n  - {name: a, shape: box, size: [1, 1]}\n", "obstacle 'a'.*'size'.*3 numbers"),
    ("name: x\nobstacles:\n  - {name: a, shape: box, size: [1, 1, -1]}\n", "obstacle 'a'.*'size' must be positive"),
    ("name: x\nobstacles:\n  - {name: a, shape: box, size: [1, 1, .nan]}\n", "obstacle 'a'.*'size'.*not finite"),
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1], position: [0, 0, .inf]}\n",
     "obstacle 'a'.*'position'.*not finite"),
    # far beyond any cell: coal's bounding volumes break down (an inline scene once gave an internal error)
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1], position: [1.0e+20, 0, 0]}\n",
     "obstacle 'a'.*over 1000 m from the origin"),
    ("name: x\nobstacles:\n  - {name: a, shape: box, size: [1, 5000, 1]}\n", "obstacle 'a'.*over 2000 m"),
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1], position: [0, 0]}\n",
     "obstacle 'a'.*'position'.*3 numbers"),
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1], position: [0, zero, 0]}\n",
     "obstacle 'a'.*'position'.*not a number"),
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1], orientation: [0, 0, 0, 0]}\n",
     "obstacle 'a'.*'orientation'.*zero quaternion"),
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1], postion: [0, 0, 0]}\n",
     "obstacle 'a'.*unknown field.*postion"),
    ("name: x\nobstacles:\n  - {name: a, shape: mesh}\n", "obstacle 'a'.*'mesh'.*required"),
    ("name: x\nobstacles:\n  - {name: a, shape: mesh, mesh: nowhere.stl}\n", "obstacle 'a'.*file not found"),
    ("name: x\nobstacles:\n  - {name: a, shape: sphere, size: [0.1]}\n  - {name: a, shape: sphere, size: [0.2]}\n",
     "'a' appears twice"),
    ("name: x\nobstacles: {a: 1}\n", "'obstacles' must be a list"),
    ("name: x\nworkspace: {lower: [0, 0, 0], upper: [1, -1, 1]}\nobstacles: []\n", "'workspace'.*below"),
    ("name: x\nobstacles: []\nqueries: {panda: {start: [0]}}\n", r"queries\.panda.*'start' and 'goal'"),
]


@pytest.mark.parametrize("text,pattern", BAD)
def test_malformed_files(tmp_path, text, pattern):
    p = tmp_path / "bad_scene.yaml"
    p.write_text(text)
    with pytest.raises(SceneError, match=pattern) as info:
        load_scene(p)
    assert "bad_scene.yaml" in str(info.value)  # every message names the file


def test_missing_file(tmp_path):
    with pytest.raises(SceneError, match="nope.yaml"):
        load_scene(tmp_path / "nope.yaml")


def test_get_scene(tmp_path):
    s = get_scene("divider", "kinova")
    assert s.robot == "jaco" and s.start is not None
    p = save_scene(builtin_scene("lab", "ur5"), tmp_path / "lab.yaml")
    assert get_scene(str(p), "ur5") == builtin_scene("lab", "ur5")
    with pytest.raises(SceneError, match="divider, cupboard, lab"):
        get_scene("kitchen", "panda")
    with pytest.raises(SceneError, match="divider, cupboard, lab"):
        builtin_scene("kitchen", "panda")
    with pytest.raises(SceneError, match="not found"):
        get_scene(str(tmp_path / "absent.yaml"), "panda")
    with pytest.raises(SceneError, match="robots panda, ur5, jaco"):
        builtin_scene("divider", "kuka")


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("scene_name", BUILTIN_SCENES)
def test_builtin_queries(robots, scene_name, robot_name):
    """Every built-in (scene, robot): start and goal valid, their straight segment collides."""
    robot = robots[robot_name]
    scene = builtin_scene(scene_name, robot_name)
    assert scene.robot == robot_name
    assert scene.start is not None and scene.goal is not None
    assert len(scene.start) == robot.dof and len(scene.goal) == robot.dof
    c = CollisionChecker(robot, scene)
    start, goal = np.array(scene.start), np.array(scene.goal)
    assert c.is_valid(start), c.explain(start)
    assert c.is_valid(goal), c.explain(goal)
    assert not c.motion_valid(start, goal)
    assert c.ignored_pairs == ()  # nothing touches the base link
    # the obstacles cover a real part of the workspace: uniform samples do collide with them
    rng = np.random.default_rng(0)
    Q = robot.space.sample_uniform(rng, 64)
    free = CollisionChecker(robot, Scene("empty", ()))
    assert (free.is_valid_batch(Q) & ~c.is_valid_batch(Q)).any()


def test_obstacles_inside_workspace():
    for name in BUILTIN_SCENES:
        for r in ROBOTS:
            s = builtin_scene(name, r)
            lo, hi = np.array(s.workspace[0]), np.array(s.workspace[1])
            b = s.trimesh().bounds
            assert (b[0] >= lo - 1e-9).all() and (b[1] <= hi + 1e-9).all(), (name, r, b)


def _ee_position(robot, q) -> np.ndarray:
    import pinocchio as pin

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.to_pin(np.asarray(q, float)))
    return data.oMf[robot.model.getFrameId(robot.ee_frame)].translation.copy()


def test_hard_queries_reach_deep_into_the_shelves(robots):
    """The hard queries put the hand deep inside the compartments, not at their front edge."""
    z = -0.015  # table top
    s = builtin_scene("cupboard", "panda")  # cupboard x 0.45-0.85, boards at z + 0.30 / 0.60
    a, b = _ee_position(robots["panda"], s.start), _ee_position(robots["panda"], s.goal)
    assert a[0] > 0.65 and z < a[2] < z + 0.27, a  # deep in the bottom compartment
    assert b[0] > 0.65 and z + 0.30 < b[2] < z + 0.57, b  # deep in the middle one
    for r in ("panda", "jaco"):  # lab shelf x 0.25-0.75, y -0.85..-0.45 open to +y, board at z + 0.30
        g = _ee_position(robots[r], builtin_scene("lab", r).goal)
        assert 0.25 < g[0] < 0.75 and -0.85 < g[1] < -0.60 and z < g[2] < z + 0.27, (r, g)


def test_lab_clutter_options():
    names = {r: {o.name for o in builtin_scene("lab", r).obstacles} for r in ROBOTS}
    assert {"jar", "can", "shelf_can_entrance"} <= names["panda"]
    assert "shelf_can_near" not in names["panda"]  # the Panda's wide hand would not fit between them
    assert {"jar", "can", "shelf_can_near", "shelf_can_far", "shelf_can_entrance"} <= names["jaco"]
    assert not {"jar", "can", "shelf_can_entrance"} & names["ur5"]


@pytest.mark.parametrize("shape,size,grown", [("box", (0.2, 0.4, 0.6), (0.3, 0.5, 0.7)), ("sphere", (0.1,), (0.15,)),
                                              ("cylinder", (0.1, 0.5), (0.15, 0.6)), ("capsule", (0.1, 0.5), (0.15, 0.5))])
def test_inflated_obstacles_grow_by_the_margin_on_every_side(shape, size, grown):
    from pdmp.scenes.model import Obstacle, Pose

    o = Obstacle("o", shape, size, Pose((0.1, 0.2, 0.3)))
    g = o.inflated(0.05)
    assert g.size == pytest.approx(grown) and g.pose == o.pose and g.name == "o"
    assert o.inflated(0.0) is o
