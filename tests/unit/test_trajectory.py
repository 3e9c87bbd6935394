"""Time parameterisation: stop mode follows the checked segments exactly, at rest at every waypoint,
inside the limits; blend mode passes the waypoints without stopping, is re-checked, and falls back."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.collision import CollisionChecker
from pdmp.errors import ConfigurationError
from pdmp.robots import load_robot
from pdmp.scenes.model import Scene
from pdmp.trajectory import TimingConfig, joint_limits, time_parameterize


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


def _path(robot, n=6, seed=0):
    rng = np.random.default_rng(seed)
    mid = 0.5 * (robot.space.lower + robot.space.upper)
    return mid + 0.25 * robot.space.extent * rng.uniform(-1, 1, size=(n, robot.dof))


def _on_segments(traj, path, s) -> float:
    worst = 0.0
    for t, q in zip(s["t"], s["q"], strict=True):
        i = min(int(np.searchsorted(traj.waypoint_times, t, side="right")) - 1, len(path) - 2)
        a, d = path[i], path[i + 1] - path[i]
        u = np.clip(np.dot(q - a, d) / np.dot(d, d), 0.0, 1.0)
        worst = max(worst, float(np.linalg.norm(q - (a + u * d))))
    return worst


def test_stop_mode_follows_each_segment_at_rest_at_every_waypoint_inside_the_limits(panda):
    path = _path(panda)
    traj = time_parameterize(panda, path)
    s = traj.sample()
    assert traj.mode == "stop" and traj.duration > 0 and np.all(np.diff(traj.waypoint_times) > 0)
    assert _on_segments(traj, path, s) < 1e-9  # exactly the checked straight segments
    for i, t in enumerate(traj.waypoint_times):
        q, qd, qdd = traj.at(t)
        np.testing.assert_allclose(q, path[i], atol=1e-9)
        np.testing.assert_allclose(qd, 0.0, atol=1e-9)
    lim = joint_limits(panda)
    assert np.all(np.abs(s["qd"]) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(s["qdd"]) <= lim.acceleration * (1 + 1e-6))
    assert np.isclose(np.max(np.abs(s["qd"]) / lim.velocity), 1.0, atol=1e-3)  # time-optimal: some joint at full speed
    m = panda.model
    np.testing.assert_allclose(lim.velocity, [m.velocityLimit[m.idx_vs[m.getJointId(n)]] for n in panda.joint_names])
    slow = time_parameterize(panda, path, TimingConfig(velocity_scale=0.25, acceleration_scale=0.25))
    assert slow.duration > 2.0 * traj.duration  # a quarter of the speed and acceleration: a slower motion
    d = traj.to_dict(dt=0.05)
    assert d["mode"] == "stop" and len(d["t"]) == len(d["q"]) and d["t"][-1] == pytest.approx(traj.duration)


def test_stop_mode_stays_on_the_segments_with_limits_out_of_proportion(panda):
    """Datasheet-like limits, not proportional from joint to joint (Ruckig's own phase synchronisation
    then gives up the straight line): still exactly on the segments, still inside every limit."""
    cfg = TimingConfig(max_acceleration=(15, 7.5, 10, 12.5, 15, 20, 20), max_jerk=(7500, 3750, 5000, 6250, 7500, 10000, 10000))
    path = _path(panda, 8, seed=4)
    traj = time_parameterize(panda, path, cfg)
    s = traj.sample(0.002)
    assert _on_segments(traj, path, s) < 1e-9
    lim = joint_limits(panda, cfg)
    assert np.all(np.abs(s["qd"]) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(s["qdd"]) <= lim.acceleration * (1 + 1e-6))
    jerk = np.abs(np.diff(s["qdd"], axis=0)) / np.diff(s["t"])[:, None]  # finite differences: a bound, roughly
    assert np.all(jerk <= lim.jerk * 1.05)


def test_degenerate_paths_are_timed_not_refused(panda):
    q = _path(panda, 1)[0]
    one = time_parameterize(panda, q[None])
    assert one.duration == 0.0 and np.array_equal(one.at(5.0)[0], q)
    two = time_parameterize(panda, np.stack([q, q, q + 0.1]))  # a repeated waypoint: a segment of no length
    assert two.waypoint_times[1] == 0.0 and np.allclose(two.at(two.duration)[0], q + 0.1)


def test_blend_passes_the_waypoints_without_stopping_faster_and_checked(panda):
    free = CollisionChecker(panda, Scene("empty", ()))
    path = _path(panda, 6, seed=3)
    assert all(free.motion_valid(a, b) for a, b in zip(path[:-1], path[1:], strict=True))
    stop = time_parameterize(panda, path)
    traj = time_parameterize(panda, path, TimingConfig(mode="blend"), validator=free)
    assert traj.mode == "blend" and traj.duration < stop.duration, traj.note
    s = traj.sample()
    lim = joint_limits(panda)
    assert np.all(np.abs(s["qd"]) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(s["qdd"]) <= lim.acceleration * (1 + 1e-6))
    assert traj.waypoint_times.shape == (len(path),) and np.all(np.diff(traj.waypoint_times) > 0)
    for i in (1, 2, 3, 4):
        q, qd, _ = traj.at(traj.waypoint_times[i])
        assert np.linalg.norm(q - path[i]) < 1e-6  # through the waypoint, at the time said...
        assert np.linalg.norm(qd) > 1e-2  # ...still moving
    for t in (0.0, traj.duration):
        np.testing.assert_allclose(traj.at(t)[1], 0.0, atol=1e-6)  # at rest at both ends
    assert free.is_valid_batch(s["q"]).all()


class _OnlyTheSegments:
    """A validator for which only the polyline itself is free: every blend collides."""

    def __init__(self, robot, path):
        self.dof, self.path, self.resolution = robot.dof, path, 0.05

    def is_valid_batch(self, Q):
        d = [min(np.linalg.norm(q - (a + np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0, 1) * (b - a)))
                 for a, b in zip(self.path[:-1], self.path[1:], strict=True)) for q in Q]
        return np.asarray(d) < 1e-9


class _NearTheSegments(_OnlyTheSegments):
    """Free within ``tol`` rad of the polyline: a first spline strays further, a densified one does not."""

    def __init__(self, robot, path, tol):
        super().__init__(robot, path)
        self.tol = tol

    def is_valid_batch(self, Q):
        d = [min(np.linalg.norm(q - (a + np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0, 1) * (b - a)))
                 for a, b in zip(self.path[:-1], self.path[1:], strict=True)) for q in Q]
        return np.asarray(d) < self.tol


def test_a_blend_that_collides_is_densified_where_it_did_and_else_falls_back_to_stopping(panda):
    path = _path(panda, 5, seed=1)
    near = _NearTheSegments(panda, path, 0.05)
    assert not near.is_valid_batch(time_parameterize(panda, path, TimingConfig(mode="blend", blend_attempts=1),
                                                     _NearTheSegments(panda, path, 1e9)).sample()["q"]).all()
    traj = time_parameterize(panda, path, TimingConfig(mode="blend"), near)
    assert traj.mode == "blend" and "midpoints inserted" in traj.note, traj.note
    assert near.is_valid_batch(traj.sample(0.01)["q"]).all() and traj.waypoint_times.shape == (len(path),)
    for i, t in enumerate(traj.waypoint_times):
        np.testing.assert_allclose(traj.at(t)[0], path[i], atol=1e-6)  # the path's own waypoints, not the inserted
    traj = time_parameterize(panda, path, TimingConfig(mode="blend", blend_attempts=2), _OnlyTheSegments(panda, path))
    assert traj.mode == "stop" and "collides" in traj.note and "round 2" in traj.note
    assert _on_segments(traj, path, traj.sample()) < 1e-9


def test_bad_paths_and_settings_raise_typed_errors(panda):
    for bad, match in ((np.zeros((3, 6)), "shape"), (np.zeros((0, 7)), "shape"),
                       (np.full((2, 7), np.nan), "finite")):
        with pytest.raises(ConfigurationError, match=match):
            time_parameterize(panda, bad)
    with pytest.raises(ConfigurationError, match="validator"):
        time_parameterize(panda, _path(panda), TimingConfig(mode="blend"))
    for kw in (dict(velocity_scale=0.0), dict(velocity_scale=1e-6), dict(acceleration_scale=1.5), dict(mode="spline"),
               dict(dt=0), dict(dt=1e-6), dict(max_acceleration=-1.0), dict(max_acceleration=1e-300),
               dict(max_jerk=(1.0, float("nan")))):
        with pytest.raises(ConfigurationError):
            TimingConfig(**kw)
    with pytest.raises(ConfigurationError, match="1 or 7 values"):
        joint_limits(panda, TimingConfig(max_acceleration=(1.0, 2.0)))
    lim = joint_limits(panda, TimingConfig(max_acceleration=3.0, max_jerk=30.0))
    assert np.all(lim.acceleration == 3.0) and np.all(lim.jerk == 30.0)


def test_spline_piece_bounds_are_exact():
    from pdmp.trajectory import _piece_bounds
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(7)
    x = np.r_[0.0, np.sort(rng.uniform(0.0, 1.0, 5)), 1.0]
    cs = CubicSpline(x, rng.normal(size=(len(x), 3)), bc_type="clamped")
    rates, lo, hi = _piece_bounds(cs)
    d = cs.derivative()
    for i in range(len(x) - 1):
        u = np.linspace(x[i], x[i + 1], 20001)
        h = x[i + 1] - x[i]
        speed = np.abs(d(u)).max(axis=0) * h
        assert np.all(rates[i] >= speed) and np.allclose(rates[i], speed, rtol=1e-6, atol=1e-9)  # a bound, and tight
        q = cs(u)
        assert np.all(lo[i] <= q.min(axis=0) + 1e-12) and np.allclose(lo[i], q.min(axis=0), atol=1e-7)
        assert np.all(hi[i] >= q.max(axis=0) - 1e-12) and np.allclose(hi[i], q.max(axis=0), atol=1e-7)


class _SampledOnly:
    """The checker without certificates: a blend re-checked at sampled states only."""

    certifies_motions = False

    def __init__(self, checker):
        self.config, self.space, self._checker = checker.config, checker.space, checker

    def is_valid_batch(self, Q):
        return self._checker.is_valid_batch(Q)


def test_a_blend_through_an_obstacle_between_its_sampled_states_is_caught(panda):
    # a 1 mm pin where link 7 is at a state of the blend that cuts the corner of a two-segment path;
    # the straight segments are certified free, the sampled states of the blend miss the pin
    import pinocchio as pin
    from pdmp.collision import CheckerConfig
    from pdmp.scenes.model import Obstacle, Pose
    from pdmp.trajectory import certify_trajectory

    qa = np.array([0.0, 0.5, 0.0, -1.0, 0.0, 1.5, 0.785])
    path = np.stack([qa, qa + [1.6, 0, 0, 0, 0, 0, 0], qa + [1.6, 0, 0, -1.0, 0, 0, 0]])
    cfg = CheckerConfig(resolution=0.5)  # blend samples 0.1 rad apart
    empty = CollisionChecker(panda, Scene("empty", ()), cfg)
    spline = time_parameterize(panda, path, TimingConfig(mode="blend"), _SampledOnly(empty)).geometric
    data, gd = panda.model.createData(), pin.GeometryData(panda.collision_model)
    pin.updateGeometryPlacements(panda.model, data, panda.collision_model, gd, panda.to_pin(spline(0.35)))
    centre = gd.oMg[panda.collision_model.getGeometryId("panda_link7_0")].translation
    pinned = CollisionChecker(panda, Scene("pin", (Obstacle("pin", "sphere", (0.001,), Pose(tuple(map(float, centre)))),)), cfg)
    assert all(pinned.certify_motion(a, b).ok for a, b in zip(path[:-1], path[1:], strict=True))  # premise
    sampled = time_parameterize(panda, path, TimingConfig(mode="blend"), _SampledOnly(pinned))
    assert sampled.mode == "blend" and "sampled" in sampled.note  # premise: sampling finds nothing
    ok, why = certify_trajectory(sampled, pinned)
    assert not ok and "collides" in why and "pin" in why
    proved = time_parameterize(panda, path, TimingConfig(mode="blend"), pinned)
    assert proved.mode == "blend" and "midpoints inserted" in proved.note and "certified free" in proved.note
    assert certify_trajectory(proved, pinned) == (True, "")
    stop = time_parameterize(panda, path)
    assert certify_trajectory(stop, pinned) == (True, "")  # stop mode: the certified segments themselves
    with pytest.raises(ConfigurationError, match="certifies motions"):
        certify_trajectory(stop, _SampledOnly(pinned))
    with pytest.raises(ConfigurationError, match="rates"):
        pinned.certify_curve(lambda t: np.tile(qa, (len(t), 1)), np.ones(3))


def test_spline_piece_extremes_survive_ill_conditioned_coefficients():
    # q(u) = 1e-17 u^3 + u^2 - u on [0, 2]: the textbook quadratic formula loses the root u = 0.5
    from pdmp.trajectory import _piece_bounds
    from scipy.interpolate import PPoly

    spline = PPoly(np.array([1e-17, 1.0, -1.0, 0.0]).reshape(4, 1, 1), np.array([0.0, 2.0]))
    rates, lo, hi = _piece_bounds(spline)
    assert lo[0, 0] == pytest.approx(-0.25, abs=1e-12) and hi[0, 0] == pytest.approx(2.0, abs=1e-12)
    assert rates[0, 0] >= 2.0 * 3.0  # |q'| is largest at u = 2: 3, times the piece's length


def test_stop_mode_is_certified_along_the_motion_it_executes():
    # the Jaco's wrist (continuous) turning 4 rad as plain numbers: stop mode goes the long way round,
    # through a pin that the short way (2.28 rad the other way) misses; the pin sits where finger 1 is at
    # +3.6 rad, so finger 2 (half a turn round) meets it at +0.46 rad, on the long way too
    import pinocchio as pin
    from pdmp.scenes.model import Obstacle, Pose
    from pdmp.trajectory import certify_trajectory

    jaco = load_robot("jaco")
    q1 = np.array([0.0, 2.9, 1.3, -2.07, 1.4, 0.0])
    q2 = q1 + np.array([0, 0, 0, 0, 0, 4.0])
    via = q1 + np.array([0, 0, 0, 0, 0, 3.6])
    data, gd = jaco.model.createData(), pin.GeometryData(jaco.collision_model)
    pin.updateGeometryPlacements(jaco.model, data, jaco.collision_model, gd, jaco.to_pin(via))
    tip = gd.oMg[jaco.collision_model.getGeometryId("j2s6s200_link_finger_tip_1_0")].translation
    checker = CollisionChecker(jaco, Scene("pin", (Obstacle("pin", "sphere", (0.002,), Pose(tuple(map(float, tip)))),)))
    assert checker.is_valid(q1) and checker.is_valid(q2) and checker.certify_motion(q1, q2).ok  # the short way
    traj = time_parameterize(jaco, np.stack([q1, q2]))
    assert traj.at(traj.duration / 2)[0][5] == pytest.approx(2.0, abs=1e-6)  # premise: the long way
    ok, why = certify_trajectory(traj, checker)
    assert not ok and "pin" in why
