"""JointSpace: clipping (continuous joints wrapped, never clamped) and unwrapping returned paths."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.errors import ConfigurationError
from pdmp.space import TWO_PI, JointSpace


def _space() -> JointSpace:
    """Joint 0 bounded in [-1, 1], joint 1 continuous."""
    return JointSpace(("a", "b"), np.array([-1.0, -np.pi]), np.array([1.0, np.pi]), np.array([False, True]))


def test_clip_wraps_continuous_joints_and_clamps_bounded_ones():
    sp = _space()
    out = sp.clip(np.array([1.5, 3.5]))
    assert out[0] == 1.0  # bounded: clamped to its limit
    assert out[1] == pytest.approx(3.5 - TWO_PI)  # continuous: the angle -2.783, not the limit pi
    Q = sp.clip(np.array([[-2.0, -3.5], [0.3, 10.0], [0.2, 0.1]]))
    assert np.allclose(Q, [[-1.0, TWO_PI - 3.5], [0.3, 10.0 - 2 * TWO_PI], [0.2, 0.1]])
    flat = JointSpace(("a",), np.array([0.0]), np.array([1.0]), np.array([False]))
    assert np.array_equal(flat.clip(np.array([[2.0], [-1.0]])), [[1.0], [0.0]])


def test_unwrap_path_steps_the_short_way_from_the_start_as_given():
    sp = _space()
    # a wrapped path crossing the seam on joint 1: 3.0 -> -3.0 is a 0.283 step, not -6.0
    path = np.array([[0.1, 3.0], [0.2, -3.0], [0.3, -2.9], [0.4, 3.1]])
    out = sp.unwrap_path(path, path[0])
    assert np.array_equal(out[:, 0], path[:, 0])  # bounded joints unchanged
    assert np.allclose(out[:, 1], [3.0, TWO_PI - 3.0, TWO_PI - 2.9, 3.1])
    assert np.allclose(np.diff(out, axis=0), sp.difference(path[:-1], path[1:]))
    assert np.allclose(sp.normalize(out), path)  # the same configurations, modulo 2 pi
    # waypoint 0 is the caller's start exactly, not wrapped; the rest follow from it
    start = np.array([0.1, 3.0 + TWO_PI])
    out = sp.unwrap_path(path, start)
    assert np.array_equal(out[0], start)
    assert np.allclose(out[1:, 1], [2 * TWO_PI - 3.0, 2 * TWO_PI - 2.9, 3.1 + TWO_PI])
    # a step of exactly pi is taken as -pi (wrap_angle maps +pi to -pi), as interpolate does
    half = sp.unwrap_path(np.array([[0.0, -np.pi / 2], [0.0, np.pi / 2]]), np.array([0.0, -np.pi / 2]))
    assert half[1, 1] == pytest.approx(-1.5 * np.pi)
    # the way the checked segment went: -pi/2 down through the seam (-pi), not up through 0
    assert np.allclose(sp.interpolate([0.0, -np.pi / 2], [0.0, np.pi / 2], 0.5), [0.0, -np.pi])
    # many turns round the circle: continuous, no drift (each waypoint is the wrapped one plus 2 pi k)
    ang = 0.1 * np.arange(1000)
    turns = np.stack([np.zeros(1000), sp.normalize(np.stack([np.zeros(1000), ang], 1))[:, 1]], 1)
    long = sp.unwrap_path(turns, turns[0])
    assert np.allclose(long[:, 1], ang, atol=1e-9)
    k = (long[:, 1] - turns[:, 1]) / TWO_PI
    assert np.abs(k - np.round(k)).max() < 1e-12


def test_unwrap_path_edge_cases():
    sp = _space()
    assert sp.unwrap_path(np.zeros((0, 2)), np.zeros(2)).shape == (0, 2)
    assert np.array_equal(sp.unwrap_path(np.array([[0.5, 3.0]]), np.array([0.5, 3.5 - TWO_PI])),
                          [[0.5, 3.5 - TWO_PI]])
    with pytest.raises(ConfigurationError, match="unwrap_path"):
        sp.unwrap_path(np.zeros((3, 3)), np.zeros(2))
    bounded = JointSpace(("a", "b"), np.zeros(2), np.ones(2), np.zeros(2, bool))
    p = np.array([[0.1, 0.2], [0.3, 0.4]])
    assert np.array_equal(bounded.unwrap_path(p, p[0]), p)
