"""Certified motions: the per-pair motion bound holds, a collision between sampled states is caught,
certified motions pass a much finer check, and a near miss within the tolerance is not certified."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from pdmp.certify import CertificateStatus, motion_rates
from pdmp.collision import EXACT, CheckerConfig, CollisionChecker
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene
from pdmp.scenes.model import Obstacle, Pose, Scene


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


# the arm reaching forward; joint 1 swings it 0.3 rad: 6 steps at the search resolution 0.05
QA = np.array([0.0, 0.5, 0.0, -1.0, 0.0, 1.5, 0.785])
QB = QA + np.array([0.3, 0, 0, 0, 0, 0, 0])


def _geometry_centre(robot, q, name):
    data, gd = robot.model.createData(), pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gd, robot.to_pin(q))
    return gd.oMg[robot.collision_model.getGeometryId(name)].translation.copy()


def _pin_scene(centre, radius):
    return Scene("pin", (Obstacle("pin", "sphere", (float(radius),), Pose(tuple(float(x) for x in centre))),))


def _pair_distances(checker, q):
    gd = pin.GeometryData(checker.gmodel)
    pin.computeDistances(checker.model, checker.model.createData(), checker.gmodel, gd, checker.robot.to_pin(q))
    return np.array([r.min_distance for r in gd.distanceResults])


@pytest.mark.parametrize("robot_name", ["panda", "jaco"])
def test_motion_bound_holds_and_is_not_vacuous(robot_name):
    robot = load_robot(robot_name)
    checker = CollisionChecker(robot, builtin_scene("cupboard", robot_name))
    joint_ids = np.array([robot.model.getJointId(n) for n in robot.space.names])
    W = motion_rates(robot.model, checker.gmodel, joint_ids)
    assert W.shape == (len(checker.gmodel.collisionPairs), robot.dof) and (W >= 0).all()
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(6):
        q1 = robot.space.sample_uniform(rng, 1)[0]
        dq = rng.normal(size=robot.dof) * 0.4
        lam = W @ np.abs(dq)
        ts = np.linspace(0.0, 1.0, 21)
        D = np.array([_pair_distances(checker, robot.space.normalize(q1 + t * dq)) for t in ts])
        apart = (D > 0).all(axis=0)  # penetration depths need not follow the bound
        for i in range(len(ts) - 1):
            change = np.abs(D[i + 1] - D[i])[apart]
            bound = lam[apart] * (ts[i + 1] - ts[i])
            assert (change <= bound + 1e-9).all(), "a pair's distance changed faster than its motion bound"
            moving = bound > 1e-6
            if moving.any():
                worst = max(worst, float((change[moving] / bound[moving]).max()))
    assert worst > 0.2, f"the bound is far looser than the motion ({worst:.3f} of it at most)"


def test_a_pin_between_sampled_states_is_caught(panda):
    # a 2 mm pin where a finger is half-way between the first two states of the search resolution
    centre = _geometry_centre(panda, QA + (QB - QA) / 12, "panda_leftfinger_2")
    checker = CollisionChecker(panda, _pin_scene(centre, 0.002), CheckerConfig(resolution=0.05))
    assert checker.is_valid(QA) and checker.is_valid(QB)
    assert checker.motion_valid(QA, QB), "premise: the search resolution steps over the pin"
    cert = checker.certify_motion(QA, QB)
    assert cert.status is CertificateStatus.COLLIDES
    assert cert.pair == ("panda_leftfinger_2", "pin") and 0 < cert.t < 1 / 6
    assert not checker.motion_valid(QA, QB, resolution=EXACT)
    assert not checker.is_valid(QA + cert.t * (QB - QA))  # the reported state is in contact


def test_near_miss_within_tolerance_is_not_certified(panda):
    # a pin 3 cm beyond the finger (radially: the arm points along x), grown until it passes 20 um from it
    centre = _geometry_centre(panda, QA + (QB - QA) / 2, "panda_leftfinger_2") + np.array([0.03, 0.0, 0.0])
    probe = CollisionChecker(panda, _pin_scene(centre, 0.001))
    pin_pairs = [k for k, (a, b) in enumerate(probe.collision_pairs) if b == "pin"]
    gap = min(_pair_distances(probe, QA + t * (QB - QA))[pin_pairs].min() for t in np.linspace(0, 1, 3001))
    assert gap > 0.005
    scene = _pin_scene(centre, 0.001 + gap - 2e-5)
    default = CollisionChecker(panda, scene)
    assert default.motion_valid(QA, QB, resolution=0.0005)  # premise: it is free
    cert = default.certify_motion(QA, QB)
    assert cert.status is CertificateStatus.TOO_CLOSE
    assert cert.pair[1] == "pin" and 0 < cert.distance < default.config.certify_tolerance
    fine = CollisionChecker(panda, scene, CheckerConfig(certify_tolerance=1e-6))
    assert fine.certify_motion(QA, QB).ok  # a finer tolerance bisects deeper and proves it


def test_a_goal_in_near_contact_is_reached(panda):
    # a pin 2 cm ahead of the leading finger at QB (along its motion), grown until QB stops 20 um short
    # of it: the motion's own states keep more than the tolerance, only the goal itself is closer
    ahead = np.array([-np.sin(QB[0]), np.cos(QB[0]), 0.0])
    centre = _geometry_centre(panda, QB, "panda_rightfinger_2") + 0.02 * ahead
    probe = CollisionChecker(panda, _pin_scene(centre, 0.001))
    pin_pairs = [k for k, (a, b) in enumerate(probe.collision_pairs) if b == "pin"]
    gaps = np.array([_pair_distances(probe, QA + t * (QB - QA))[pin_pairs].min() for t in np.linspace(0, 1, 201)])
    assert np.argmin(gaps) == len(gaps) - 1 and gaps[-1] > 0.005  # premise: it closes in until QB
    checker = CollisionChecker(panda, _pin_scene(centre, 0.001 + gaps[-1] - 2e-5))
    assert checker.is_valid(QB) and _pair_distances(checker, QB)[pin_pairs].min() < checker.config.certify_tolerance
    cert = checker.certify_motion(QA, QB)
    assert cert.ok and cert.levels > 12, cert.describe()
    assert checker.certify_motion(QB, QA).ok  # and from it


@pytest.mark.parametrize(("robot_name", "scene"), [("panda", "divider"), ("jaco", "lab")])
def test_certified_motions_pass_a_much_finer_check(robot_name, scene):
    robot = load_robot(robot_name)
    checker = CollisionChecker(robot, builtin_scene(scene, robot_name))
    rng = np.random.default_rng(0)
    Q = robot.space.sample_uniform(rng, 400)
    Q = Q[checker.is_valid_batch(Q)]
    seen = {s: 0 for s in CertificateStatus}
    for i in range(0, 40, 2):
        a = Q[i]
        b = robot.space.normalize(a + 0.3 * robot.space.difference(a, Q[i + 1]))
        if not checker.is_valid(b):
            continue
        cert = checker.certify_motion(a, b)
        seen[cert.status] += 1
        if cert.ok:
            assert checker.motion_valid(a, b, resolution=0.0005)
        assert cert.ok == checker.motion_valid(a, b, resolution=EXACT)
    assert seen[CertificateStatus.CERTIFIED] >= 5


def test_zero_motion_and_counts(panda):
    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    assert checker.certify_motion(QA, QA).ok
    before = checker.checks
    cert = checker.certify_motion(QA, QB)
    assert cert.ok and cert.checks > 0 and checker.checks - before == cert.checks
    assert checker.clone().certify_motion(QA, QB) == cert
    # the certifier is built with the checker, not in a query's first certificate; clones share the bound
    fresh = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    assert fresh._certifier is not None
    twin = fresh.clone()
    assert twin.motion_rates() is fresh.motion_rates() and not twin.motion_rates().flags.writeable
    assert twin.certify_motion(QA, QB) == cert


def test_a_time_limit_ends_a_proof_undecided_and_forgets_it(panda):
    import time

    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    with checker.time_limit(time.perf_counter() - 1.0):  # already past: the proof gives up at once
        cert = checker.certify_motion(QA, QB)
        assert cert.status is CertificateStatus.UNDECIDED and cert.checks == 0
        assert not checker.motion_valid(QA, QB, resolution=EXACT)  # undecided is not free
    assert not checker.known_free(QA, QB)  # and not remembered
    with checker.time_limit(time.perf_counter() + 600.0):
        assert checker.certify_motion(QA, QB).ok
    checker.clear_proofs()
    assert checker.certify_motion(QA, QB).ok  # after the block, no limit


def test_simplification_proofs_give_up_at_its_backstop(panda):
    from pdmp.planners.simplify import simplify_path

    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    path = np.stack([QA, QA + [0.1, 0.2, 0, 0, 0, 0, 0], QB, QB + [0, 0.2, 0, 0, 0, 0, 0]])
    before = checker.checks
    out = simplify_path(checker, panda.space, path, max_time=0.0, seed=0, resolution=EXACT)
    assert out.truncated and out.rounds == 0
    assert checker.checks == before  # nothing tested after the backstop
    assert checker._get_certifier().deadline is None  # the limit is lifted after simplification
    out = simplify_path(checker, panda.space, path, max_time=30.0, seed=0, resolution=EXACT)
    assert not out.truncated and len(out.path) < len(path)


def test_config_validation():
    with pytest.raises(ValueError, match="certify_tolerance"):
        CheckerConfig(certify_tolerance=0.0)
    with pytest.raises(ValueError, match="certify_max_checks"):
        CheckerConfig(certify_max_checks=0)


def test_fine_resolution_certifies_with_the_checker_only(panda):
    from pdmp.planners.common import CommonConfig, fine_resolution

    class Sampled:  # a validator without certificates
        dof, resolution = 7, 0.05

    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    assert fine_resolution(checker) == EXACT == fine_resolution(checker, CommonConfig())
    assert fine_resolution(Sampled()) == pytest.approx(0.01)
    assert fine_resolution(checker, CommonConfig(verify_resolution=0.02)) == 0.02


def test_verify_path_names_the_pair_the_certificate_found(panda):
    from pdmp.planners.common import verify_path

    centre = _geometry_centre(panda, QA + (QB - QA) / 12, "panda_leftfinger_2")
    checker = CollisionChecker(panda, _pin_scene(centre, 0.002), CheckerConfig(resolution=0.05))
    ok, msg = verify_path(checker, panda.space, np.stack([QA, QB]), 0.05)
    assert ok  # premise: a sampled re-check at 0.05 rad steps over the pin
    ok, msg = verify_path(checker, panda.space, np.stack([QA, QB]), EXACT)
    assert not ok and "not certified free: collides" in msg and "pin" in msg


def test_returned_simplified_path_is_certified():
    # Jaco cupboard, seed 0: with the sampled re-check at 0.01 rad (the default before certificates)
    # the simplified path's segment 6 puts a fingertip through can1_right between two checked states
    from pdmp.inprocess import plan_once

    r = plan_once("jaco", "cupboard", planner="rrtc", sampler="uniform", budget_s=20.0, seed=0, simplify=True)
    assert r.solved and r.extra["verify_resolution"] == EXACT
    robot = load_robot("jaco")
    checker = CollisionChecker(robot, builtin_scene("cupboard", "jaco"))
    P = robot.space.normalize(np.asarray(r.path))
    certs = [checker.certify_motion(a, b) for a, b in zip(P[:-1], P[1:], strict=True)]
    assert all(c.ok for c in certs), [c.describe() for c in certs if not c.ok]


def test_unaligned_and_unsupported_joints():
    import coal
    from pdmp.errors import ConfigurationError

    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelRevoluteUnaligned(axis), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])), "j1")
    gm = pin.GeometryModel()
    box = pin.GeometryObject("box", j, j, pin.SE3(np.eye(3), np.array([0.3, 0.0, 0.0])), coal.Box(0.1, 0.2, 0.4))
    gm.addGeometryObject(box)
    gm.addGeometryObject(pin.GeometryObject("wall", 0, 0, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1)))
    gm.addCollisionPair(pin.CollisionPair(0, 1))
    corners = np.array([[x, y, z] for x in (0.25, 0.35) for y in (-0.1, 0.1) for z in (-0.2, 0.2)])
    expected = np.sqrt((corners ** 2).sum(1) - (corners @ axis) ** 2).max()
    assert motion_rates(model, gm, np.array([j])) == pytest.approx(np.array([[expected]]))
    helical = pin.Model()
    h = helical.addJoint(0, pin.JointModelHelicalUnaligned(np.array([0.0, 0.0, 1.0]), 0.01), pin.SE3.Identity(), "h")
    gm2 = pin.GeometryModel()
    gm2.addGeometryObject(pin.GeometryObject("box", h, h, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1)))
    gm2.addGeometryObject(pin.GeometryObject("wall", 0, 0, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1)))
    gm2.addCollisionPair(pin.CollisionPair(0, 1))
    with pytest.raises(ConfigurationError, match="cannot bound"):
        motion_rates(helical, gm2, np.array([h]))


def test_bad_inputs_get_clear_errors(panda):
    from pdmp.errors import ConfigurationError
    from pdmp.planners.common import CommonConfig, fine_resolution

    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    assert checker.certifies_motions
    with pytest.raises(ConfigurationError, match="non-finite"):
        checker.certify_motion(np.full(7, np.nan), QB)
    assert not checker.motion_valid(np.full(7, np.nan), QB, resolution=EXACT)

    class Sampled:
        dof, resolution = 7, 0.05

    with pytest.raises(ConfigurationError, match="verify_resolution=0"):
        fine_resolution(Sampled(), CommonConfig(verify_resolution=EXACT))


def test_prismatic_without_limits_and_a_first_level_past_the_cap(panda):
    import coal
    from pdmp.errors import ConfigurationError

    model = pin.Model()  # pinocchio's default prismatic limits are +-1.8e308: no travel bound
    j = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide")
    gm = pin.GeometryModel()
    gm.addGeometryObject(pin.GeometryObject("box", j, j, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1)))
    gm.addGeometryObject(pin.GeometryObject("wall", 0, 0, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1)))
    gm.addCollisionPair(pin.CollisionPair(0, 1))
    assert motion_rates(model, gm, np.array([j])).tolist() == [[1.0]]  # a slide alone moves its link at rate 1
    turn = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "turn")  # a slide below a turn: how far
    slide = model.addJoint(turn, pin.JointModelPX(), pin.SE3.Identity(), "slide2")  # out is unbounded
    gm.addGeometryObject(pin.GeometryObject("arm", slide, slide, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1)))
    gm.addCollisionPair(pin.CollisionPair(2, 1))
    with pytest.raises(ConfigurationError, match="no finite position limits"):
        motion_rates(model, gm, np.array([j, turn, slide]))
    capped = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05), CheckerConfig(certify_max_checks=4))
    cert = capped.certify_motion(QA, QB)
    assert cert.status is CertificateStatus.UNDECIDED and cert.checks == 0
    assert not capped.motion_valid(QA, QB, resolution=EXACT)


def test_proofs_are_remembered_either_way_round(panda):
    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    assert not checker.known_free(QA, QB)
    cert = checker.certify_motion(QA, QB)
    assert cert.ok and checker.known_free(QA, QB) and checker.known_free(QB, QA)
    before = checker.checks
    assert checker.certify_motion(QB, QA) is cert and checker.motion_valid(QA, QB, EXACT)
    assert checker.checks == before  # nothing tested again
    assert not checker.clone().known_free(QA, QB)  # a clone starts with no proofs
    # a motion that is not certified is not remembered: it is tested again
    centre = _geometry_centre(panda, QA + (QB - QA) / 12, "panda_leftfinger_2")
    pinned = CollisionChecker(panda, _pin_scene(centre, 0.002))
    assert pinned.certify_motion(QA, QB).status is CertificateStatus.COLLIDES
    before = pinned.checks
    assert not pinned.known_free(QA, QB) and not pinned.certify_motion(QA, QB).ok and pinned.checks > before


def test_proof_cache_size_and_off(panda):
    scene = _pin_scene((0.0, 0.0, 2.0), 0.05)
    qc = QA + np.array([0, 0, 0.3, 0, 0, 0, 0])
    one = CollisionChecker(panda, scene, CheckerConfig(proof_cache=1))
    one.certify_motion(QA, QB)
    one.certify_motion(QA, qc)
    assert one.known_free(QA, qc) and not one.known_free(QA, QB)  # the least recently used went
    off = CollisionChecker(panda, scene, CheckerConfig(proof_cache=0))
    first = off.certify_motion(QA, QB)
    before = off.checks
    assert not off.known_free(QA, QB) and off.certify_motion(QA, QB) == first and off.checks - before == first.checks
    with pytest.raises(ValueError, match="proof_cache"):
        CheckerConfig(proof_cache=-1)


def test_a_half_turn_of_a_continuous_joint_is_remembered_one_way_only():
    # joint 6 of the Jaco (the wrist, continuous) turning by pi: the short way round is a tie, so
    # 0 -> -pi and -pi -> 0 go round opposite halves of the circle: different motions
    jaco = load_robot("jaco")
    checker = CollisionChecker(jaco, _pin_scene((0.0, 0.0, 3.0), 0.05))
    q1 = np.array([0.0, 2.9, 1.3, -2.07, 1.4, 0.0])
    q2 = q1.copy()
    q2[5] = -np.pi
    assert checker.is_valid(q1) and checker.is_valid(q2)
    assert checker.certify_motion(q1, q2).ok and checker.known_free(q1, q2)
    assert not checker.known_free(q2, q1)
    q3 = q1.copy()
    q3[5] = -3.0  # less than half a turn: one motion either way round
    assert checker.certify_motion(q1, q3).ok and checker.known_free(q3, q1)


def test_simplification_uses_proofs_and_gives_the_same_path(panda):
    # pieces of a proved segment need no new certificate; the result is the one without the cache
    from pdmp.inprocess import plan_once
    from pdmp.planners.simplify import simplify_path

    r = plan_once("panda", "lab", planner="rrtc", sampler="uniform", budget_s=20.0, seed=1, simplify=False)
    assert r.solved
    P = panda.space.normalize(np.asarray(r.path, dtype=float))
    out = {}
    for size in (0, 4096):
        checker = CollisionChecker(panda, builtin_scene("lab", "panda"), CheckerConfig(proof_cache=size))
        assert all(checker.certify_motion(a, b).ok for a, b in zip(P[:-1], P[1:], strict=True))  # as the search did
        before = checker.checks
        s = simplify_path(checker, panda.space, P, max_time=1e9, seed=1)
        assert not s.truncated and s.shortcuts > 0
        out[size] = (s.path, checker.checks - before, checker)
    np.testing.assert_array_equal(out[0][0], out[4096][0])
    assert out[4096][1] < out[0][1]
    fresh = CollisionChecker(panda, builtin_scene("lab", "panda"))
    assert all(fresh.certify_motion(a, b).ok for a, b in zip(out[4096][0][:-1], out[4096][0][1:], strict=True))


def test_pieces_of_a_proved_motion_are_remembered_only_when_they_lie_on_it(panda):
    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    mid, quarter = QA + 0.5 * (QB - QA), QA + 0.25 * (QB - QA)
    assert not checker.remember_piece(QA, QB, QA, mid)  # the parent is not proved yet
    checker.certify_motion(QA, QB)
    before = checker.checks
    assert checker.remember_piece(QA, QB, QA, mid) and checker.remember_piece(QA, QB, quarter, QB)
    assert checker.known_free(QA, mid) and checker.known_free(quarter, QB) and checker.checks == before
    assert not checker.remember_piece(QA, QB, mid, quarter)  # against the parent's direction
    off = mid + np.array([0, 1e-6, 0, 0, 0, 0, 0])
    assert not checker.remember_piece(QA, QB, QA, off) and not checker.known_free(QA, off)
    beyond = QA + 1.5 * (QB - QA)
    assert not checker.remember_piece(QA, QB, QA, beyond)
    checker.clear_proofs()
    assert not checker.known_free(QA, QB) and not checker.known_free(QA, mid)


def test_each_query_starts_without_remembered_proofs(panda):
    from pdmp.planners.common import check_query

    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    checker.certify_motion(QA, QB)
    assert checker.known_free(QA, QB)
    assert not isinstance(check_query(panda.space, checker, QA, QB), type(None))
    assert not checker.known_free(QA, QB)


def test_a_curve_that_gives_bad_states_is_refused(panda):
    from pdmp.errors import ConfigurationError

    checker = CollisionChecker(panda, _pin_scene((0.0, 0.0, 2.0), 0.05))
    with pytest.raises(ConfigurationError, match="finite"):
        checker.certify_curve(lambda t: np.full((len(t), 7), np.nan), np.ones(7))
    with pytest.raises(ConfigurationError, match="finite"):
        checker.certify_curve(lambda t: np.zeros((len(t), 3)), np.ones(7))
