"""Seeded path simplification (:mod:`pdmp.planners.simplify`): reproducible for a seed whatever ran
before, never keeping a motion that the dense re-check refuses, and bounded by its backstop."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.planners import OMPLConfig, default_config, make_planner
from pdmp.planners.common import path_cost, verify_path
from pdmp.planners.simplify import Simplified, SimplifyConfig, simplify_path
from pdmp.types import PlanStatus
from planner_toys import BoxWorld, UniformToySampler, wall_world


def _zigzag():
    world, s, g = wall_world(2)
    path = np.array([s, [0.2, 0.5], [0.1, 0.85], [0.3, 0.9], [0.5, 0.95], [0.7, 0.85], [0.9, 0.5], g])
    assert verify_path(world, world.space, path, 0.002)[0]
    return world, path


class _CoarseWorld(BoxWorld):
    """Motion checks that test only the states at ``resolution``, as the real checker: a thin wall
    between two of them is missed at the search resolution and seen at the dense one."""

    def motion_valid(self, q1, q2, resolution=None) -> bool:
        r = resolution or self.resolution
        n = max(1, int(np.ceil(float(np.abs(self.space.difference(q1, q2)).max()) / r)))
        self.checks += max(0, n - 1)
        return n < 2 or bool(self._free(self.space.interpolate(q1, q2, np.arange(1, n) / n)).all())


def test_simplify_shortens_keeps_the_endpoints_and_stays_valid():
    world, path = _zigzag()
    out = simplify_path(world, world.space, path, max_time=5.0)
    assert isinstance(out, Simplified) and not out.truncated
    assert 0 < out.shortcuts <= out.attempts
    assert np.array_equal(out.path[0], path[0]) and np.array_equal(out.path[-1], path[-1])
    assert path_cost(world.space, out.path) < 0.9 * path_cost(world.space, path)
    assert verify_path(world, world.space, out.path, 0.002)[0]


def test_same_seed_same_path_whatever_ompl_drew_in_between():
    # OMPL's own simplifier took its seed from the process-wide stream every OMPL planner draws from
    world, path = _zigzag()
    first = simplify_path(world, world.space, path, max_time=5.0, seed=3)
    s, g = path[0], path[-1]
    assert make_planner("ompl-rrtc", world, None, OMPLConfig(seed=0)).plan(s, g, 5.0).status is PlanStatus.SOLVED
    again = simplify_path(world, world.space, path, max_time=5.0, seed=3)
    assert np.array_equal(first.path, again.path) and first.attempts == again.attempts
    others = {simplify_path(world, world.space, path, max_time=5.0, seed=k).path.tobytes() for k in range(6)}
    assert len(others) > 1  # the seed is what decides, not a fixed sweep


def test_a_shortcut_only_the_dense_check_refuses_is_not_taken():
    # x steps of 0.1 from 0.1 land on 0.5 and 0.6 and jump the wall at 0.52-0.58; steps of 0.02 hit it
    world = _CoarseWorld(2, [("wall", [0.52, -1.0], [0.58, 0.8])], resolution=0.1)
    path = np.array([[0.1, 0.1], [0.1, 0.9], [0.9, 0.9], [0.9, 0.1]])
    assert world.motion_valid(path[0], path[-1]) and not world.motion_valid(path[0], path[-1], 0.02)
    for seed in range(5):
        out = simplify_path(world, world.space, path, max_time=5.0, seed=seed)
        assert verify_path(world, world.space, out.path, 0.02)[0], seed
        assert path_cost(world.space, out.path) < path_cost(world.space, path)


def test_backstop_stops_the_work_and_says_so():
    world, path = _zigzag()
    out = simplify_path(world, world.space, path, max_time=0.0)
    assert out.truncated and out.attempts == 0 and np.array_equal(out.path, path)


def test_shortcuts_on_a_continuous_joint_go_the_short_way():
    # j1 continuous; the slab leaves only the way through its +-pi seam, which the path takes in steps
    world = BoxWorld(2, [("slab", [0.45, -2.5], [0.55, 2.5])], continuous=[False, True])
    sp = world.space
    path = np.array([[0.1, 2.8], [0.3, 3.0], [0.5, 3.1], [0.5, -3.1], [0.7, -3.0], [0.9, -2.8]])
    assert verify_path(world, sp, path, 0.002)[0]
    out = simplify_path(world, sp, path, max_time=5.0, seed=0)
    assert verify_path(world, sp, out.path, 0.002)[0]
    assert path_cost(sp, out.path) <= path_cost(sp, path)
    j1 = sp.unwrap_path(out.path, path[0])[:, 1]  # from 2.8 up through pi to -2.8 + 2 pi = 3.48
    assert np.all(np.diff(j1) >= -1e-9) and j1[-1] == pytest.approx(-2.8 + 2 * np.pi)  # never the long way


@pytest.mark.parametrize("kw", [{"rounds": 0}, {"steps_per_waypoint": 0}, {"min_steps": 0},
                                {"range_ratio": 0.0}, {"range_ratio": 1.5}, {"snap": 0.5}, {"snap": -0.1}])
def test_config_bounds(kw):
    with pytest.raises(ValueError, match="SimplifyConfig"):
        SimplifyConfig(**kw)


@pytest.mark.parametrize("name", ["rrtc", "rrtstar", "lazyprmstar"])
def test_simplified_plans_are_reproducible_for_a_seed(name):
    world, s, g = wall_world(2)
    paths = []
    for _ in range(2):
        cfg = default_config(name, seed=4, simplify=True, max_iterations=600 if name == "rrtstar" else 3000)
        r = make_planner(name, world, UniformToySampler(world.space, 4), cfg).plan(s, g, 60.0)
        assert r.status is PlanStatus.SOLVED, r.message
        assert r.extra["simplify_truncated"] is False and "simplified_rejected" not in r.extra
        assert r.cost <= r.extra["cost_unsimplified"] + 1e-9
        paths.append(r.path)
        make_planner("ompl-rrtc", world, None, OMPLConfig(seed=0)).plan(s, g, 5.0)  # OMPL draws in between
    assert np.array_equal(paths[0], paths[1])


def test_repeated_waypoints_and_no_snapping_are_handled():
    world, path = _zigzag()
    doubled = np.repeat(path, 2, axis=0)  # every waypoint twice: zero-length segments
    out = simplify_path(world, world.space, doubled, max_time=5.0, config=SimplifyConfig(snap=0.0))
    assert np.isfinite(out.path).all() and out.shortcuts > 0
    assert verify_path(world, world.space, out.path, 0.002)[0]
    assert path_cost(world.space, out.path) < path_cost(world.space, path)
    still = simplify_path(world, world.space, np.repeat(path[:1], 3, axis=0)).path  # a path that does not move
    assert len(still) >= 2 and np.array_equal(still, np.repeat(path[:1], len(still), axis=0))


def test_a_backstop_in_a_later_round_keeps_the_completed_rounds_path(monkeypatch):
    # a clock that advances with every motion check: the backstop ends round 2 wherever it runs, and
    # the result is round 1's path, the same as a one-round simplification without a backstop
    from types import SimpleNamespace

    import pdmp.planners.simplify as simp

    world, path = _zigzag()
    one = simplify_path(world, world.space, path, max_time=1e9, seed=2, config=SimplifyConfig(rounds=1))
    full = simplify_path(world, world.space, path, max_time=1e9, seed=2)
    assert full.rounds >= 2 and not full.truncated and one.rounds == 1  # premise: a second round runs

    clock = {"t": 0.0, "limit": None}

    class Clocked(type(world)):
        def motion_valid(self, q1, q2, resolution=None):
            clock["t"] += 1.0
            return super().motion_valid(q1, q2, resolution)

    timed = Clocked.__new__(Clocked)
    timed.__dict__.update(world.__dict__)
    monkeypatch.setattr(simp, "time", SimpleNamespace(perf_counter=lambda: clock["t"]))  # this module's clock only
    clock["t"] = 0.0
    simplify_path(timed, world.space, path, max_time=1e9, seed=2, config=SimplifyConfig(rounds=1))
    round1 = clock["t"]  # motion checks of round 1 (shortcuts and vertex collapsing)
    clock["t"] = 0.0
    out = simplify_path(timed, world.space, path, max_time=round1 + 2.0, seed=2)
    assert out.truncated and out.rounds == 1
    assert np.array_equal(out.path, one.path) and (out.shortcuts, out.attempts) == (one.shortcuts, one.attempts)
    # cut short in the first round, the partial path comes back
    clock["t"] = 0.0
    early = simplify_path(timed, world.space, path, max_time=3.0, seed=2)
    assert early.truncated and early.rounds == 0 and early.attempts > 0
    assert verify_path(world, world.space, early.path, 0.002)[0]
