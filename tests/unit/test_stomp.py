"""STOMP on a toy world with a smooth stand-in occupancy cost, and its smoothness matrices."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pdmp.errors import PlanningError
from pdmp.planners import make_planner
from pdmp.planners.stomp import Stomp, StompConfig, smoothness_matrices
from pdmp.types import PlanStatus
from planner_toys import BoxWorld


def _disc_world():
    # a square block in the middle of the unit square; start and goal on either side
    world = BoxWorld(2, [("block", [0.35, 0.3], [0.65, 0.7])], resolution=0.005)
    s, g = np.array([0.1, 0.45]), np.array([0.9, 0.55])
    return world, s, g


def _soft_cost(Q: torch.Tensor) -> torch.Tensor:
    """Smooth cost of the block: softplus of a log-odds-like bump around its centre, (B, 2) -> (B,)."""
    c = torch.tensor([0.5, 0.5], dtype=Q.dtype)
    r = torch.linalg.norm((Q - c) / torch.tensor([0.15, 0.2], dtype=Q.dtype), dim=-1)
    return torch.nn.functional.softplus(8.0 * (1.3 - r))


def test_smoothness_matrices():
    A, Rinv, M = smoothness_matrices(10)
    assert A.shape == (12, 10)
    assert np.allclose(Rinv @ (A.T @ A), np.eye(10), atol=1e-8)
    assert np.allclose(M.max(axis=0), 1 / 10)
    # a straight line has zero interior acceleration: A maps a linear ramp to boundary terms only
    ramp = np.arange(1, 11, dtype=float)
    acc = A @ ramp
    assert np.allclose(acc[2:-2], 0)


def test_stomp_bends_around_the_obstacle():
    world, s, g = _disc_world()
    assert not world.motion_valid(s, g)
    r = Stomp(world, _soft_cost, StompConfig(seed=0, waypoints=20, rollouts=24, max_iterations=300)).plan(s, g, 30.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert np.allclose(r.path[0], s) and np.allclose(r.path[-1], g)
    assert r.path.shape == (22, 2)
    # independently re-checked, densely
    for a, b in zip(r.path[:-1], r.path[1:], strict=True):
        pts = world.space.interpolate(a, b, np.linspace(0, 1, 50))
        assert world._free(pts).all()
    assert r.iterations >= 2 and r.checks > 0


def test_stomp_deterministic_and_typed_failures():
    world, s, g = _disc_world()
    cfg = StompConfig(seed=3, waypoints=16, rollouts=16, max_iterations=40)
    a = Stomp(world, _soft_cost, cfg).plan(s, g, 30.0)
    b = Stomp(world, _soft_cost, cfg).plan(s, g, 30.0)
    assert a.status == b.status and np.array_equal(a.path, b.path) and a.iterations == b.iterations
    bad = Stomp(world, _soft_cost, cfg).plan(np.array([0.5, 0.5]), g, 5.0)
    assert bad.status is PlanStatus.INVALID_START and "block" in bad.message
    with pytest.raises(PlanningError, match="cost"):
        make_planner("stomp", world, None, StompConfig())
    # no cost can push the path out of a wall spanning the whole square: times out, typed
    wall = BoxWorld(2, [("wall", [0.45, -1.0], [0.55, 2.0])])
    r = Stomp(wall, _soft_cost, StompConfig(max_iterations=6, waypoints=8, rollouts=8)).plan(
        np.array([0.1, 0.5]), np.array([0.9, 0.5]), 5.0)
    assert r.status is PlanStatus.TIMEOUT and "iteration cap" in r.message
    r = Stomp(wall, _soft_cost, StompConfig(waypoints=8, rollouts=8)).plan(
        np.array([0.1, 0.5]), np.array([0.9, 0.5]), 600.0, stop=_Set())
    assert r.status is PlanStatus.CANCELLED and r.iterations == 0


class _Set:
    def is_set(self) -> bool:
        return True


def test_stomp_path_is_unwrapped_across_the_seam():
    # j1 continuous; start and goal either side of +-pi, the block far from the straight line
    world = BoxWorld(2, [("block", [0.35, -0.5], [0.65, 0.5])], continuous=[False, True], resolution=0.005)
    sp = world.space
    s, g = np.array([0.1, 3.0 + 2 * np.pi]), np.array([0.9, -3.0])
    r = Stomp(world, _soft_cost, StompConfig(seed=0, waypoints=8, rollouts=8, max_iterations=20)).plan(s, g, 30.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert np.array_equal(r.path[0], s)  # the start as given, not wrapped
    steps = np.diff(r.path, axis=0)
    assert np.allclose(steps, sp.difference(r.path[:-1], r.path[1:]), atol=1e-9)
    assert np.abs(steps[:, 1]).max() < 0.1  # the short way across the seam, no 2 pi jump
    assert float(sp.distance(r.path[-1], g)) < 1e-9
