"""Robots: loading, configuration checks naming the joint, pinocchio round trips, self-collision pairs."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from pdmp.errors import ConfigurationError, RobotError
from pdmp.robots import PANDA_FINGER_LIMIT, load_robot, load_robot_from_urdf


@pytest.fixture(scope="module", params=["panda", "ur5", "jaco"])
def robot(request):
    return load_robot(request.param)


EXPECTED_DOF = {"panda": 7, "ur5": 6, "jaco": 6}


def test_dof_and_limits(robot):
    assert robot.dof == EXPECTED_DOF[robot.name]
    assert len(robot.space.names) == robot.dof
    assert (robot.space.lower < robot.space.upper).all()
    assert robot.model.existFrame(robot.ee_frame)


def test_unknown_robot():
    with pytest.raises(RobotError, match="unknown robot 'kuka'.*panda, ur5, jaco"):
        load_robot("kuka")
    with pytest.raises(RobotError, match="URDF file not found"):
        load_robot_from_urdf("/nonexistent/robot.urdf")


def test_kinova_alias():
    r = load_robot("kinova")
    assert r.name == "jaco" and r.dof == 6
    assert r.space.continuous.tolist() == [True, False, False, True, False, True]
    assert r.model.nq == 9


def test_check_wrong_length_nan_and_limits(robot):
    sp = robot.space
    q = 0.5 * (sp.lower + sp.upper)
    np.testing.assert_allclose(sp.check(q), sp.normalize(q))
    with pytest.raises(ConfigurationError, match=f"expected {robot.dof} joint values"):
        sp.check(q[:-1])
    with pytest.raises(ConfigurationError, match="not a numeric vector"):
        sp.check(["a"] * robot.dof)
    bad = q.copy()
    bad[1] = np.nan
    with pytest.raises(ConfigurationError, match=f"joint {sp.names[1]!r} is nan"):
        sp.check(bad)
    # a bounded joint beyond its upper limit
    j = int(np.flatnonzero(~sp.continuous)[-1])
    out = q.copy()
    out[j] = sp.upper[j] + 0.1
    with pytest.raises(ConfigurationError, match=f"joint {sp.names[j]!r} .* outside its limits"):
        sp.check(out)
    assert not sp.within_limits(out[None])[0]
    assert sp.within_limits(q[None])[0]


def test_to_pin_from_pin_round_trip(robot):
    rng = np.random.default_rng(0)
    Q = robot.space.sample_uniform(rng, 50)
    Qp = robot.to_pin(Q)
    assert Qp.shape == (50, robot.model.nq)
    np.testing.assert_allclose(robot.from_pin(Qp), robot.space.normalize(Q), atol=1e-12)
    for qp in Qp[:5]:
        # every converted vector is a proper pinocchio configuration (unit (cos, sin) pairs)
        np.testing.assert_allclose(pin.normalize(robot.model, qp), qp, atol=1e-12)


def test_jaco_continuous_round_trip():
    r = load_robot("jaco")
    q = np.array([3.0, 2.0, 3.0, -3.1, 2.0, 2.5])
    qp = r.to_pin(q)
    # joint 1 is stored as (cos, sin)
    i = r._idx_q[0]
    np.testing.assert_allclose(qp[i : i + 2], [np.cos(3.0), np.sin(3.0)])
    np.testing.assert_allclose(r.from_pin(qp), q, atol=1e-12)
    # an angle beyond pi on a continuous joint maps back wrapped, to the same placement
    q2 = q.copy()
    q2[0] += 2 * np.pi
    np.testing.assert_allclose(r.from_pin(r.to_pin(q2)), q, atol=1e-12)
    np.testing.assert_allclose(r.frame_placement(q2).homogeneous, r.frame_placement(q).homogeneous, atol=1e-12)


def test_self_collision_pairs_exclude_srdf_disabled(robot):
    pairs = set(robot.self_collision_pairs)
    assert pairs, "every built-in robot has some self-collision pairs"
    gm = robot.collision_model
    link_of = {g.name: g.parentJoint for g in gm.geometryObjects}
    # pairs on one joint or on adjacent joints are never checked
    for a, b in pairs:
        ja, jb = link_of[a], link_of[b]
        assert ja != jb
        assert robot.model.parents[ja] != jb and robot.model.parents[jb] != ja
    # the SRDF's disabled pairs are absent
    import xml.etree.ElementTree as ET

    root = ET.parse(robot.srdf_path).getroot()
    disabled = {(d.get("link1"), d.get("link2")) for d in root.iter("disable_collisions")}
    assert disabled or robot.name == "jaco"  # the Jaco's SRDF disables nothing
    geom_link = {g.name: robot.model.frames[g.parentFrame].name for g in gm.geometryObjects}
    for a, b in pairs:
        la, lb = geom_link[a], geom_link[b]
        assert (la, lb) not in disabled and (lb, la) not in disabled, (a, b)


def test_panda_fingers_clamped():
    r = load_robot("panda", finger_opening=0.065)
    assert r.locked_joints == {"panda_finger_joint1": PANDA_FINGER_LIMIT, "panda_finger_joint2": PANDA_FINGER_LIMIT}
    assert r.dof == 7


def test_load_robot_from_urdf_matches_builtin():
    ref = load_robot("ur5")
    from pathlib import Path

    share = str(Path(ref.urdf_path).resolve().parents[4])  # resolves package://example-robot-data/...
    r = load_robot_from_urdf(ref.urdf_path, ref.srdf_path, [share], ee_frame="tool0", name="my_ur5")
    assert r.name == "my_ur5" and r.dof == 6
    assert set(r.self_collision_pairs) == set(ref.self_collision_pairs)
    with pytest.raises(RobotError, match="no frame 'nope'"):
        load_robot_from_urdf(ref.urdf_path, ref.srdf_path, [share], ee_frame="nope")
