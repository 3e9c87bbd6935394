"""MotionBenchMaker problems in ``<repo>/../shared/benchmarks/mbm-panda``: they load, and the exact
checker finds (almost) every start and goal valid. Skips when the folder is absent."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.collision import CollisionChecker
from pdmp.errors import SceneError
from pdmp.robots import load_robot
from pdmp.scenes import iter_problem_sets, load_moveit_problem
from pdmp.scenes.moveit import load_planning_scene

pytestmark = pytest.mark.mbm


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda", finger_opening=0.065)  # MBM's opening, clamped to the 0.04 m limit


def test_one_problem(mbm_dir, panda):
    p = load_moveit_problem(mbm_dir / "box" / "scene0001.yaml", mbm_dir / "box" / "request0001.yaml", panda)
    assert p.start.shape == (7,) and p.goal.shape == (7,)
    np.testing.assert_allclose(p.start, [0, -0.785, 0, -2.356, 0, 1.571, 0.785])
    np.testing.assert_allclose(p.goal[:2], [0.4534448383669427, 1.7628])
    names = [o.name for o in p.scene.obstacles]
    assert names == ["Can1", "base", "side_back", "side_cap", "side_front", "side_left", "side_right"]
    can = p.scene.obstacle("Can1")
    assert can.shape == "cylinder"
    assert can.size == (0.03, 0.14)  # MoveIt [length, radius] -> coal (radius, length)
    np.testing.assert_allclose(can.pose.position, [0.5408380884576693, 0.3580155146897772, -0.3762264457751537])
    np.testing.assert_allclose(can.pose.quaternion, [0, 0, 0.07406844364750122, 0.9972531602635496], atol=1e-12)
    assert p.scene.obstacle("base").size == (0.7, 0.7, 0.04)
    assert panda.locked_joints["panda_finger_joint1"] == 0.04


def test_valid_counts_per_set(mbm_dir, panda):
    counts = {}
    for set_name, problems in iter_problem_sets(mbm_dir, panda):
        valid = 0
        for p in problems:
            c = CollisionChecker(panda, p.scene)
            # the base link never rests on an MBM obstacle
            assert c.ignored_pairs == (), (p.name, c.ignored_pairs)
            valid += c.is_valid(p.start) and c.is_valid(p.goal)
        counts[set_name] = (len(problems), valid)
    print("MotionBenchMaker valid start+goal per set:", counts)
    assert set(counts) == {"bookshelf_small", "box", "table_pick"}
    for set_name, (n, valid) in counts.items():
        assert n == 100, set_name
        assert valid >= 95, (set_name, valid)


def test_single_set_folder(mbm_dir, panda):
    sets = list(iter_problem_sets(mbm_dir / "bookshelf_small", panda))
    assert [s for s, _ in sets] == ["bookshelf_small"] and len(sets[0][1]) == 100


def test_malformed_moveit(tmp_path, panda):
    scene = tmp_path / "scene0001.yaml"
    scene.write_text(
        "world:\n  collision_objects:\n    - id: c\n      primitives:\n        - {type: cone, dimensions: [1, 1]}\n"
        "      primitive_poses:\n        - {position: [0, 0, 0], orientation: [0, 0, 0, 1]}\n"
    )
    with pytest.raises(SceneError, match="object 'c'.*unsupported primitive type 'cone'"):
        load_planning_scene(scene)
    scene.write_text(
        "world:\n  collision_objects:\n    - id: b\n      primitives:\n        - {type: box, dimensions: [1, 1]}\n"
        "      primitive_poses:\n        - {position: [0, 0, 0], orientation: [0, 0, 0, 1]}\n"
    )
    with pytest.raises(SceneError, match="object 'b'.*dimensions.*3"):
        load_planning_scene(scene)
    req = tmp_path / "request0001.yaml"
    req.write_text("start_state:\n  joint_state: {name: [panda_joint1], position: [0]}\n"
                   "goal_constraints:\n  - joint_constraints: []\n")
    with pytest.raises(SceneError, match="start_state lacks planning joint.*panda_joint2"):
        from pdmp.scenes.moveit import read_request

        read_request(req, panda)
    with pytest.raises(SceneError, match="no sceneNNNN.yaml"):
        list(iter_problem_sets(_empty(tmp_path), panda))


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d
