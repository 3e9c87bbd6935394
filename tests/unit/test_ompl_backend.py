"""OMPL 2.0.1 baselines on our validator, PDMP-PRM* through a Python ValidStateSampler, simplification."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.errors import PlanningError
from pdmp.planners import OMPLConfig, make_planner
from pdmp.planners.common import path_cost
from pdmp.planners.ompl_backend import OMPLPlanner, OMPLSpace
from pdmp.types import PlanStatus
from planner_toys import BoxWorld, UniformToySampler, wall_world


def _dense_ok(world, path, step=1e-3):
    sp = world.space
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(2, int(np.ceil(np.abs(sp.difference(a, b)).max() / step)))
        if not world._free(sp.interpolate(a, b, np.linspace(0, 1, n + 1))).all():
            return False
    return True


@pytest.mark.parametrize("name", ["ompl-rrtc", "ompl-rrtstar", "ompl-prmstar"])
def test_ompl_uniform_baselines_solve_and_revalidate(name):
    world, s, g = wall_world(2)
    r = make_planner(name, world, None, OMPLConfig(seed=0)).plan(s, g, 10.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert np.allclose(r.path[0], s) and np.allclose(r.path[-1], g)
    assert _dense_ok(world, r.path)
    assert r.path[:, 1].max() > 0.8  # went over the wall
    assert r.checks > 0 and r.samples_morphed == r.samples_prior == 0
    assert r.cost == pytest.approx(path_cost(world.space, r.path))


def test_pdmp_prmstar_draws_from_our_sampler_and_counts_sources():
    world, s, g = wall_world(2)
    sampler = UniformToySampler(world.space, 0, morphed_every=2)
    r = make_planner("prmstar", world, sampler, OMPLConfig(seed=0)).plan(s, g, 10.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path)
    n = r.samples_morphed + r.samples_prior
    assert n == sampler.n > 0  # every draw from our sampler is counted
    assert abs(r.samples_morphed - r.samples_prior) <= 1
    assert r.samples_morphed_valid + r.samples_prior_valid <= n


def test_continuous_joints_use_so2_and_wrap():
    world = BoxWorld(2, [("slab", [0.45, -2.5], [0.55, 2.5])], continuous=[False, True])
    osp = OMPLSpace(world.space, world)
    assert osp.compound
    q = np.array([0.3, -3.0])
    assert np.allclose(osp.to_array(osp.state(q)), q)
    s, g = np.array([0.1, 3.0]), np.array([0.9, 3.0])
    r = OMPLPlanner("rrtc", world, OMPLConfig(seed=1)).plan(s, g, 10.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path)  # the slab leaves only the way through the +-pi seam


def test_typed_errors_for_unsupported_combinations():
    world, s, g = wall_world(2)
    with pytest.raises(PlanningError, match="LazyPRMstar"):
        OMPLPlanner("lazyprmstar", world)
    with pytest.raises(PlanningError, match="no sampler hook"):
        OMPLPlanner("rrtc", world, sampler=UniformToySampler(world.space))
    r = OMPLPlanner("rrtc", world).plan(np.array([0.5, 0.5]), g, 1.0)
    assert r.status is PlanStatus.INVALID_START and "wall" in r.message
    r = OMPLPlanner("rrtc", world).plan(s, np.array([2.0, 0.1]), 1.0)
    assert r.status is PlanStatus.INVALID_GOAL and "'j0'" in r.message


def test_unsolvable_returns_timeout():
    world = BoxWorld(2, [("left", [0.7, 0.7], [0.8, 1.1]), ("bottom", [0.7, 0.7], [1.1, 0.8])])
    r = OMPLPlanner("rrtc", world).plan(np.array([0.1, 0.1]), np.array([0.9, 0.9]), 0.3)
    assert r.status is PlanStatus.TIMEOUT and r.path.shape == (0, 2)


@pytest.mark.parametrize("name", ["rrtc", "prmstar"])
def test_a_stop_signal_ends_an_ompl_search_between_slices(name):
    """OMPL terminates in C++ only: with a stop signal it solves in slices and looks between them."""
    import threading

    world = BoxWorld(2, [("left", [0.7, 0.7], [0.8, 1.1]), ("bottom", [0.7, 0.7], [1.1, 0.8])])
    stop = threading.Event()
    timer = threading.Timer(0.6, stop.set)
    timer.start()
    try:
        r = OMPLPlanner(name, world).plan(np.array([0.1, 0.1]), np.array([0.9, 0.9]), 600.0, stop=stop)
    finally:
        timer.cancel()
    assert r.status is PlanStatus.CANCELLED and "stop signal" in r.message and r.path.shape == (0, 2)
    # a solvable query with a stop that never comes: sliced, it is solved as before
    world, s, g = wall_world(2)
    r = OMPLPlanner(name, world, config=OMPLConfig(seed=0)).plan(s, g, 10.0, stop=threading.Event())
    assert r.status is PlanStatus.SOLVED and _dense_ok(world, r.path)


@pytest.mark.parametrize("name", ["ompl-prmstar", "prmstar"])
def test_prmstar_adds_the_query_again_every_requery_period_and_keeps_its_roadmap(name):
    """OMPL's PRM joins start and goal to their k nearest only when it adds them, at the first solve;
    ``requery_s`` re-adds them (``clearQuery``) to the roadmap grown since, which it keeps."""
    world = BoxWorld(2, [("left", [0.7, 0.7], [0.8, 1.1]), ("bottom", [0.7, 0.7], [1.1, 0.8])])  # goal sealed
    s, g = np.array([0.1, 0.1]), np.array([0.9, 0.9])
    sampler = UniformToySampler(world.space) if name == "prmstar" else None
    r = make_planner(name, world, sampler, OMPLConfig(seed=0, requery_s=0.05, requery_growth=2.0)).plan(s, g, 1.0)
    assert r.status is PlanStatus.TIMEOUT and 3 <= r.extra["requeries"] <= 5  # at 0.05, 0.15, 0.35, 0.75 s
    never = make_planner(name, world, sampler, OMPLConfig(seed=0, requery_s=None)).plan(s, g, 1.0)
    assert "requeries" not in never.extra
    # the roadmap is kept: a cleared one would hold only the last slice's share of the same second
    assert r.extra["nodes"] > 0.3 * never.extra["nodes"]
    world, s, g = wall_world(2)  # re-added every 0.1 s, a solvable query is still solved
    r = make_planner(name, world, UniformToySampler(world.space) if sampler else None,
                     OMPLConfig(seed=0, requery_s=0.1)).plan(s, g, 10.0)
    assert r.status is PlanStatus.SOLVED and _dense_ok(world, r.path)
    for bad in ({"requery_s": 0.0}, {"requery_s": float("nan")}, {"requery_growth": 0.5}):
        with pytest.raises(ValueError, match="requery"):
            OMPLConfig(**bad)


def test_sliced_ompl_rrtconnect_still_returns_at_its_first_solution():
    """RRTConnect is not anytime: with ``anytime`` and a stop signal its slices end at the first
    solution, as the unsliced solve does, instead of re-solving for the whole budget."""
    import threading

    world, s, g = wall_world(2)
    r = OMPLPlanner("rrtc", world, config=OMPLConfig(seed=0, anytime=True)).plan(s, g, 600.0,
                                                                                 stop=threading.Event())
    assert r.status is PlanStatus.SOLVED and r.planning_time < 60  # not the 600 s budget


@pytest.mark.parametrize("name", ["rrtc", "ompl-rrtc"])
def test_simplify_option_shortens_and_stays_valid(name):
    world, s, g = wall_world(2)
    kw = {"max_iterations": 5000} if name == "rrtc" else {}
    cfg_cls = OMPLConfig if name.startswith("ompl") else None
    from pdmp.planners import default_config

    cfg = cfg_cls(seed=0, simplify=True) if cfg_cls else default_config(name, seed=0, simplify=True, **kw)
    sampler = UniformToySampler(world.space, 0)
    r = make_planner(name, world, None if name.startswith("ompl") else sampler, cfg).plan(s, g, 10.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path)
    assert r.cost <= r.extra["cost_unsimplified"] + 1e-9


class _CoarseWorld(BoxWorld):
    """Motion checks that really test only the states at ``resolution``: a thin wall between two
    coarse states is missed, as with the real checker, while the fine re-check (resolution / 5) sees it."""

    def motion_valid(self, q1, q2, resolution=None) -> bool:
        r = resolution or self.resolution
        n = max(1, int(np.ceil(float(np.abs(self.space.difference(q1, q2)).max()) / r)))
        if n < 2:
            return True
        self.checks += n - 1
        return bool(self._free(self.space.interpolate(q1, q2, np.arange(1, n) / n)).all())


def test_ompl_path_that_clips_a_wall_is_replanned_not_returned():
    # a 0.06 wide wall (with a gap at the top) between the query's ends: coarse 0.1 steps jump it
    world = _CoarseWorld(2, [("wall", [0.47, -1.0], [0.53, 0.8])], resolution=0.1)
    s, g = np.array([0.1, 0.1]), np.array([0.9, 0.1])
    repairs = 0
    for seed in range(6):
        r = make_planner("ompl-rrtc", world, None, OMPLConfig(seed=seed)).plan(s, g, 10.0)
        assert r.status is PlanStatus.SOLVED, r.message
        assert _dense_ok(world, r.path)
        repairs += r.extra["repairs"]
    assert repairs > 0  # some first path went through the wall and was planned again


def test_ompl_path_is_unwrapped_from_the_start_as_given():
    # j1 = 3.5 is the angle -2.78; the slab leaves only the way through the +-pi seam of j1
    world = BoxWorld(2, [("slab", [0.45, -2.5], [0.55, 2.5])], continuous=[False, True])
    sp = world.space
    s, g = np.array([0.1, 3.5]), np.array([0.9, 2.9])
    r = OMPLPlanner("rrtc", world, OMPLConfig(seed=1)).plan(s, g, 10.0)
    assert r.status is PlanStatus.SOLVED, r.message
    assert np.array_equal(r.path[0], s)
    steps = np.diff(r.path, axis=0)
    assert np.allclose(steps, sp.difference(r.path[:-1], r.path[1:]), atol=1e-9)
    assert float(sp.distance(r.path[-1], g)) < 1e-9
    assert _dense_ok(world, r.path)
    assert r.cost == pytest.approx(path_cost(sp, r.path))
