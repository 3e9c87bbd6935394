"""Our planners (RRT-Connect, RRT*, Lazy-PRM*) and make_planner on toy validators and a real scene."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.errors import ConfigurationError, PlanningError
from pdmp.planners import PLANNER_NAMES, default_config, make_planner
from pdmp.planners.common import NearestNeighbors, max_extent, verify_path
from pdmp.space import JointSpace
from pdmp.types import PlanStatus
from planner_toys import BoxWorld, StopAfter, UniformToySampler, wall_world

OURS = ("rrtc", "rrtstar", "lazyprmstar")
CAPS = {"rrtc": 5000, "rrtstar": 600, "lazyprmstar": 3000}


def _dense_ok(world: BoxWorld, path: np.ndarray, step: float = 1e-3) -> bool:
    """Independent re-check: every point every ``step`` along the path is free."""
    sp = world.space
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(2, int(np.ceil(np.abs(sp.difference(a, b)).max() / step)))
        if not world._free(sp.interpolate(a, b, np.linspace(0, 1, n + 1))).all():
            return False
    return True


def _assert_unwrapped(sp: JointSpace, path: np.ndarray, start: np.ndarray, goal: np.ndarray) -> None:
    """A returned path: waypoint 0 is the start as given, consecutive waypoints differ by the short-way
    difference (no 2 pi jump on a continuous joint), and the last one is the goal modulo 2 pi."""
    assert np.array_equal(path[0], start)
    steps = np.diff(path, axis=0)
    assert np.allclose(steps, sp.difference(path[:-1], path[1:]), atol=1e-9)
    assert np.all(np.abs(steps[:, sp.continuous]) <= np.pi + 1e-9)
    assert float(sp.distance(path[-1], goal)) < 1e-9


def _plan(name, world, start, goal, seed=0, budget=600.0, stop=None, **cfg):
    sampler = UniformToySampler(world.space, seed, morphed_every=4)
    cfg.setdefault("max_iterations", CAPS.get(name))
    config = default_config(name, seed=seed, **cfg)
    return make_planner(name, world, sampler, config).plan(start, goal, budget, stop=stop)


def test_nearest_neighbours_match_brute_force_with_wrapping():
    sp = JointSpace(("a", "b", "c"), np.array([-1.0, -np.pi, 0]), np.array([1.0, np.pi, 2]),
                    np.array([False, True, False]))
    rng = np.random.default_rng(3)
    nn = NearestNeighbors(sp, capacity=4)
    Q = sp.sample_uniform(rng, 300)
    for q in Q[:100]:
        nn.add(q)
    nn.add_batch(Q[100:])  # grows past the initial capacity
    q = np.array([0.0, 3.1, 1.0])
    brute = sp.distance(Q, q)
    i, d = nn.nearest(q)
    assert i == int(np.argmin(brute)) and d == pytest.approx(brute.min())
    idx, dist = nn.k_nearest(q, 7)
    assert list(idx) == list(np.argsort(brute)[:7])
    assert np.all(np.diff(dist) >= 0)
    # the wrapped metric: 3.1 and -3.1 are 0.08 apart on the continuous joint
    assert sp.distance(np.array([0, 3.1, 1.0]), np.array([0, -3.1, 1.0])) == pytest.approx(2 * np.pi - 6.2)


@pytest.mark.parametrize("metric", ["l2", "l1"])
def test_nearest_neighbours_tree_answers_as_the_scan(metric):
    # small thresholds, so the kd-tree (periodic on the continuous joints) holds most points, is rebuilt
    # as they come in and after kills, and answers next to a scanned tail
    sp = JointSpace(("a", "b", "c", "d"), np.array([-1.0, -np.pi, 0.0, -np.pi]), np.array([1.0, np.pi, 2.0, np.pi]),
                    np.array([False, True, False, True]))
    rng = np.random.default_rng(7)

    class Counted(NearestNeighbors):
        TREE_MIN, TAIL, K_TREE_MIN = 64, 16, 64
        builds = 0

        def _build(self):
            self.builds += 1
            super()._build()

    nn = Counted(sp, metric=metric)
    for step in range(40):
        if step % 7 == 3:
            nn.add_batch(sp.sample_uniform(rng, 25))
        else:
            for q in sp.sample_uniform(rng, 6):
                nn.add(q)
        if step % 11 == 5:
            nn.kill(rng.integers(0, nn.n, 4))
        queries = sp.sample_uniform(rng, 3)
        queries[0, 1], queries[1, 3] = np.nextafter(np.pi, 0.0), -np.pi  # at the seam (pi - ulp wraps to -pi)
        if step == 20:
            nn.add(queries[0])  # and a stored point there
        for q in queries:
            d = nn.distances(q)  # the scan, checked against the space's own metric
            D = np.abs(sp.difference(nn.points, q))
            ref_d = D.sum(1) if metric == "l1" else np.linalg.norm(D, axis=1)
            alive = np.array([nn.alive(i) for i in range(nn.n)])
            assert np.allclose(d[alive], ref_d[alive]) and np.isinf(d[~alive]).all()
            i, di = nn.nearest(q)
            assert i == int(np.argmin(d)) and di == d.min() and nn.alive(i)
            idx, dd = nn.k_nearest(q, 9)
            ref = np.argsort(d, kind="stable")[:9]
            assert idx.tolist() == ref.tolist() and np.array_equal(dd, d[ref])
            upto = nn.n // 2  # a prefix (Lazy-PRM*'s expansion set) is scanned, tree or not
            assert np.array_equal(nn.distances(q, upto), d[:upto])
            idx, dd = nn.k_nearest(q, 5, upto)
            ref = np.argsort(d[:upto], kind="stable")[:5]
            assert idx.tolist() == ref.tolist() and np.array_equal(dd, d[ref])
    assert nn.builds > 3 and nn._tree is not None  # built, rebuilt as the set grew and after kills


def test_nearest_neighbours_l1_metric_matches_brute_force_with_wrapping():
    sp = JointSpace(("a", "b", "c"), np.array([-1.0, -np.pi, 0]), np.array([1.0, np.pi, 2]),
                    np.array([False, True, False]))
    Q = sp.sample_uniform(np.random.default_rng(4), 400)
    nn = NearestNeighbors(sp, metric="l1")
    nn.add_batch(Q)
    for q in (np.array([0.0, 3.1, 1.0]), np.array([0.9, -3.0, 0.1])):
        brute = np.abs(sp.difference(Q, q)).sum(axis=1)  # sum of per-joint short-way distances
        assert np.allclose(nn.distances(q), brute)
        idx, _ = nn.k_nearest(q, 5)
        assert list(idx) == list(np.argsort(brute)[:5])
        # and it is a different metric: the L2 ranking differs somewhere in the 400
        assert not np.allclose(nn.distances(q), sp.distance(Q, q))
    with pytest.raises(ConfigurationError, match="metric"):
        NearestNeighbors(sp, metric="linf")
    with pytest.raises(ConfigurationError, match="metric"):
        default_config("rrtc", metric="manhattan")


def test_rrtc_l1_metric_solves_and_is_deterministic():
    # the slab world of test_solves_3d_with_continuous_joint: the way round crosses the +-pi seam
    # (its straight edge is free: try_direct off, so that the trees search)
    world = BoxWorld(3, [("slab", [0.45, -2.5, -1.0], [0.55, 2.5, 2.0])], continuous=[False, True, False])
    s, g = np.array([0.1, 3.0, 0.5]), np.array([0.9, 3.0, 0.5])
    a = _plan("rrtc", world, s, g, seed=5, metric="l1", try_direct=False)
    b = _plan("rrtc", world, s, g, seed=5, metric="l1", try_direct=False)
    c = _plan("rrtc", world, s, g, seed=5, try_direct=False)
    assert a.status is PlanStatus.SOLVED and _dense_ok(world, a.path)
    assert a.extra["metric"] == "l1" and c.extra["metric"] == "l2"
    assert np.array_equal(a.path, b.path)
    # the metric changes which node each sample extends, so the search differs
    assert a.iterations != c.iterations or not np.array_equal(a.path, c.path)


@pytest.mark.parametrize("name", OURS)
def test_solves_wall_world_with_valid_path(name):
    world, s, g = wall_world(2)
    r = _plan(name, world, s, g)
    assert r.status is PlanStatus.SOLVED, r.message
    assert np.allclose(r.path[0], s) and np.allclose(r.path[-1], g)
    assert _dense_ok(world, r.path)
    # the straight line is blocked: the path must go over the wall (y > 0.8)
    assert r.path[:, 1].max() > 0.8
    assert r.cost == pytest.approx(float(world.space.distance(r.path[:-1], r.path[1:]).sum()))
    assert r.cost >= np.linalg.norm(g - s)
    assert r.time_to_solution > 0 and r.iterations > 0 and r.checks > 0
    # sample-source counts add up; validity counts are bounded by the counts
    n = r.samples_morphed + r.samples_prior
    assert n > 0 and r.samples_morphed == pytest.approx(n / 4, abs=1)
    assert 0 <= r.samples_morphed_valid <= r.samples_morphed
    assert 0 <= r.samples_prior_valid <= r.samples_prior
    assert r.sample_trace[-1][1:] == (r.samples_morphed, r.samples_prior)
    ts = [t for t, _, _ in r.sample_trace]
    assert ts == sorted(ts)


@pytest.mark.parametrize("name", OURS)
def test_solves_3d_with_continuous_joint(name):
    # A slab blocks joint 0 across j1 in [-2.5, 2.5]; the way round is through the +-pi seam of j1.
    # (The straight edge at j1 = 3 is free: try_direct off, so that the search has to go round.)
    world = BoxWorld(3, [("slab", [0.45, -2.5, -1.0], [0.55, 2.5, 2.0])], continuous=[False, True, False])
    s, g = np.array([0.1, 3.0, 0.5]), np.array([0.9, 3.0, 0.5])
    r = _plan(name, world, s, g, try_direct=False)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path)
    _assert_unwrapped(world.space, r.path, s, g)


@pytest.mark.parametrize("name", OURS)
def test_deterministic_with_fixed_seed(name):
    paths = []
    for _ in range(2):
        world, s, g = wall_world(2)
        r = _plan(name, world, s, g, seed=7, max_iterations=400, budget=60.0)
        paths.append((r.status, r.path, r.iterations, r.samples_prior, r.checks))
    assert paths[0][0] == paths[1][0]
    assert np.array_equal(paths[0][1], paths[1][1])
    assert paths[0][2:] == paths[1][2:]
    world, s, g = wall_world(2)
    other = _plan(name, world, s, g, seed=8, max_iterations=400, budget=60.0)
    assert not (other.path.shape == paths[0][1].shape and np.array_equal(other.path, paths[0][1]))


@pytest.mark.parametrize("name", OURS)
def test_bad_start_and_goal_get_typed_statuses(name):
    world, s, g = wall_world(2)
    cases = [
        (np.array([0.1]), g, PlanStatus.INVALID_START, "expected 2 joint values"),
        (np.array([0.1, np.nan]), g, PlanStatus.INVALID_START, "'j1'"),
        (s, np.array([1.5, 0.1]), PlanStatus.INVALID_GOAL, "'j0'"),
        (np.array([0.5, 0.5]), g, PlanStatus.INVALID_START, "robot vs wall"),
        (s, np.array([0.5, 0.2]), PlanStatus.INVALID_GOAL, "robot vs wall"),
    ]
    for start, goal, status, text in cases:
        r = _plan(name, world, start, goal)
        assert r.status is status
        assert text in r.message
        assert r.path.shape == (0, 2)


@pytest.mark.parametrize("name", OURS)
def test_unsolvable_times_out_without_hanging(name):
    # the goal corner [0.8, 1]^2 is walled off from the rest of the unit square
    world = BoxWorld(2, [("left", [0.7, 0.7], [0.8, 1.1]), ("bottom", [0.7, 0.7], [1.1, 0.8])])
    s, g = np.array([0.1, 0.1]), np.array([0.9, 0.9])
    r = _plan(name, world, s, g, budget=0.3, max_iterations=None)
    assert r.status is PlanStatus.TIMEOUT
    assert "budget" in r.message and r.path.shape == (0, 2)
    assert r.planning_time < 5.0  # stopped near the budget (not a speed goal: a hang guard)


@pytest.mark.parametrize("name", OURS)
def test_a_stop_signal_ends_a_search_without_a_path_as_cancelled(name):
    world = BoxWorld(2, [("left", [0.7, 0.7], [0.8, 1.1]), ("bottom", [0.7, 0.7], [1.1, 0.8])])
    s, g = np.array([0.1, 0.1]), np.array([0.9, 0.9])
    stop = StopAfter(300)
    r = _plan(name, world, s, g, budget=600.0, max_iterations=None, stop=stop)  # would run 10 minutes
    assert r.status is PlanStatus.CANCELLED and "stop signal" in r.message, r.message
    assert r.path.shape == (0, 2) and stop.looks > 300 and r.iterations <= 301
    already = _plan(name, world, s, g, budget=600.0, max_iterations=None, stop=StopAfter(0))
    assert already.status is PlanStatus.CANCELLED and already.iterations == 0
    with pytest.raises(PlanningError, match="is_set"):
        _plan(name, world, s, g, stop=True)


@pytest.mark.parametrize("name", OURS)
def test_a_stop_set_after_the_search_ended_on_its_own_is_not_called_cancelled(name):
    """Only a search the stop ended is CANCELLED: a shutdown just after the iteration cap (or budget)
    ran out leaves it TIMEOUT (a cancelled reply would be resent for nothing)."""
    world = BoxWorld(2, [("left", [0.7, 0.7], [0.8, 1.1]), ("bottom", [0.7, 0.7], [1.1, 0.8])])
    s, g = np.array([0.1, 0.1]), np.array([0.9, 0.9])
    probe = StopAfter(10**9)
    _plan(name, world, s, g, max_iterations=200, stop=probe)
    r = _plan(name, world, s, g, max_iterations=200, stop=StopAfter(probe.looks))  # set from the next look on
    assert r.status is PlanStatus.TIMEOUT and "iteration cap" in r.message, r.message


@pytest.mark.parametrize("name, extra", [("rrtstar", {}), ("lazyprmstar", {"anytime": True})])
def test_a_stop_signal_ends_an_anytime_search_with_its_best_path(name, extra):
    world, s, g = wall_world(2)
    r = _plan(name, world, s, g, budget=600.0, max_iterations=None, stop=StopAfter(1500), **extra)
    assert r.status is PlanStatus.SOLVED and _dense_ok(world, r.path), r.message


def test_rrtstar_is_anytime_and_improves():
    world, s, g = wall_world(2)
    r = _plan("rrtstar", world, s, g, max_iterations=1500)
    assert r.status is PlanStatus.SOLVED
    costs = [c for _, c in r.cost_history]
    assert len(costs) >= 2 and costs == sorted(costs, reverse=True) and costs[-1] < costs[0]
    assert r.cost == pytest.approx(costs[-1])
    assert r.time_to_solution == pytest.approx(r.cost_history[0][0])


@pytest.mark.parametrize("bidirectional", [False, True])
def test_rrtstar_both_modes_solve_and_stay_deterministic(bidirectional):
    runs = []
    for _ in range(2):
        world, s, g = wall_world(2)
        runs.append(_plan("rrtstar", world, s, g, seed=3, max_iterations=1500, bidirectional=bidirectional))
    r = runs[0]
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path) and r.path[:, 1].max() > 0.8
    assert r.extra.get("bidirectional", False) is bidirectional
    assert np.array_equal(runs[0].path, runs[1].path) and runs[0].checks == runs[1].checks
    costs = [c for _, c in r.cost_history]
    assert costs == sorted(costs, reverse=True) and r.cost == pytest.approx(costs[-1])


def test_rrtstar_single_tree_reaches_the_goal_region_without_goal_samples():
    # goal_bias 0: only new nodes within range of the goal can link it (the goal region)
    world, s, g = wall_world(2)
    r = _plan("rrtstar", world, s, g, max_iterations=3000, bidirectional=False, goal_bias=0.0, stop_on_first=True)
    assert r.status is PlanStatus.SOLVED, r.message
    assert r.extra["goal_samples"] == 0 and np.allclose(r.path[-1], g)
    off = _plan("rrtstar", world, s, g, max_iterations=3000, bidirectional=False, goal_bias=0.0,
                goal_connect=False)
    assert off.status is PlanStatus.TIMEOUT  # without the goal region a sample never lands on it


def test_range_default_is_a_fraction_of_the_extent():
    world, _, _ = wall_world(2)
    p = make_planner("rrtc", world, UniformToySampler(world.space))
    assert p.range == pytest.approx(0.05 * np.sqrt(2.0)) == pytest.approx(0.05 * max_extent(world.space))
    q = make_planner("rrtc", world, UniformToySampler(world.space), default_config("rrtc", range_fraction=0.2))
    assert q.range == pytest.approx(0.2 * max_extent(world.space))


def test_verify_path_names_the_failing_segment():
    world, s, g = wall_world(2)
    ok, msg = verify_path(world, world.space, np.stack([s, g]), 0.01)
    assert not ok and "segment 0->1" in msg
    ok, msg = verify_path(world, world.space, np.stack([s, [0.5, 0.5], g]), 0.01)
    assert not ok and "waypoint 1" in msg and "wall" in msg


def test_make_planner_rejects_unknown_and_missing_sampler():
    world, _, _ = wall_world(2)
    with pytest.raises(PlanningError, match="unknown planner"):
        make_planner("rrt-foo", world, UniformToySampler(world.space))
    with pytest.raises(PlanningError, match="Sampler"):
        make_planner("rrtc", world, None)
    with pytest.raises(PlanningError, match="LazyPRMstar"):
        make_planner("ompl-lazyprmstar", world)
    with pytest.raises(PlanningError, match="budget"):
        make_planner("rrtc", world, UniformToySampler(world.space)).plan(np.zeros(2), np.ones(2), -1)
    assert set(OURS) <= set(PLANNER_NAMES)


# ---- the real checker on a built-in scene (jaco) ----

def _jaco_query():
    pytest.importorskip("pdmp.collision")
    from pdmp.collision import CollisionChecker
    from pdmp.inprocess import resolve_query
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene

    robot = load_robot("jaco")
    scene = builtin_scene("cupboard", "jaco")
    checker = CollisionChecker(robot, scene)
    s, g = resolve_query(scene, robot, checker, seed=0, use_scene=False)
    return robot, checker, s, g


@pytest.mark.slow
@pytest.mark.parametrize("name", OURS)
def test_jaco_cupboard_solved_and_rechecked(name):
    from pdmp.bucket import UniformSampler

    robot, checker, s, g = _jaco_query()
    cfg = default_config(name, seed=0, **({"stop_on_first": True} if name == "rrtstar" else {}))
    p = make_planner(name, checker, UniformSampler(robot.space, np.random.default_rng(0)), cfg)
    r = p.plan(s, g, 60.0)
    assert r.status is PlanStatus.SOLVED, r.message
    fine = checker.config.resolution / 10
    ok, msg = verify_path(checker, robot.space, r.path, fine)
    assert ok, msg
    assert r.samples_prior > 0 and r.samples_morphed == 0


def test_jaco_start_in_collision_names_the_pair():
    pytest.importorskip("pdmp.collision")
    from pdmp.bucket import UniformSampler
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene

    robot = load_robot("jaco")
    checker = CollisionChecker(robot, builtin_scene("cupboard", "jaco"))
    rng = np.random.default_rng(1)
    Q = robot.space.sample_uniform(rng, 200)
    bad = Q[~checker.is_valid_batch(Q)][0]
    good = Q[checker.is_valid_batch(Q)][0]
    p = make_planner("rrtc", checker, UniformSampler(robot.space, rng))
    r = p.plan(bad, good, 5.0)
    assert r.status is PlanStatus.INVALID_START
    pair = checker.first_collision(bad)
    assert f"{pair[0]} vs {pair[1]}" in r.message


class _CoarseOnlyWorld(BoxWorld):
    """Motion checks at the planner's resolution see nothing; only fine re-validation sees the wall."""

    def motion_valid(self, q1, q2, resolution=None):
        if resolution is None or resolution >= self.resolution:
            return True
        return super().motion_valid(q1, q2, resolution)


@pytest.mark.parametrize("name", ["rrtc", "rrtstar"])
def test_edges_failing_dense_revalidation_are_cut_and_the_search_goes_on(name):
    # a thin wall invisible to coarse checks, with a gap above y = 0.8: the first paths cross the
    # wall and fail the fine check; the planner must cut those edges and find the way round.
    world = _CoarseOnlyWorld(2, [("thin", [0.49, -1.0], [0.51, 0.8])], resolution=0.01)
    s, g = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    over = {"stop_on_first": True} if name == "rrtstar" else {}
    r = _plan(name, world, s, g, max_iterations=20000, **over)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path) and r.path[:, 1].max() > 0.8
    assert r.extra["repairs"] > 0 and r.extra["dead_nodes"] > 0


@pytest.mark.parametrize("name", ["rrtc", "rrtstar"])
def test_path_failing_dense_revalidation_is_never_solved(name):
    world = _CoarseOnlyWorld(2, [("thin", [0.49, -1.0], [0.51, 2.0])], resolution=0.01)
    s, g = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    r = _plan(name, world, s, g, max_iterations=300)
    assert r.status is PlanStatus.TIMEOUT and r.path.shape == (0, 2)
    assert "iteration cap" in r.message
    assert r.extra["repairs"] > 0


def test_nearest_neighbours_skip_dead_points():
    from pdmp.planners.common import NearestNeighbors

    w = BoxWorld(2)
    nn = NearestNeighbors(w.space, capacity=4)
    nn.add_batch(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.9, 0.9]]))
    nn.add(np.array([0.5, 0.5]))  # grows the arrays past the initial capacity
    nn.kill([0, 1])
    nn.kill(1)  # killing twice counts once
    assert nn.n_dead == 2 and not nn.alive(0) and nn.alive(2)
    assert nn.nearest(np.zeros(2))[0] == 2
    idx, d = nn.k_nearest(np.zeros(2), 10)
    assert idx.tolist() == [2, 4, 3] and np.isfinite(d).all()


def test_lazyprmstar_drops_edges_failing_the_fine_check_and_still_solves():
    # thin wall with a gap above y = 0.8: invisible to coarse checks, so only the fine pass prunes
    world = _CoarseOnlyWorld(2, [("thin", [0.49, -1.0], [0.51, 0.8])], resolution=0.01)
    s, g = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    r = _plan("lazyprmstar", world, s, g, max_iterations=3000)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path) and r.path[:, 1].max() > 0.8
    wall = _CoarseOnlyWorld(2, [("thin", [0.49, -1.0], [0.51, 2.0])], resolution=0.01)
    r = _plan("lazyprmstar", wall, s, g, max_iterations=300)
    assert r.status is PlanStatus.TIMEOUT and r.path.shape == (0, 2)


def test_lazyprmstar_expands_out_of_a_pocket():
    # the start sits at the closed end of a 0.02-wide slot: its first lazy edges fail, start and goal
    # fall apart, and expansion samples (steered from the cut-off component) grow out of the slot
    world = BoxWorld(2, [("top", [-1, 0.51], [0.3, 2]), ("bottom", [-1, -1], [0.3, 0.49])], resolution=0.01)
    s, g = np.array([0.02, 0.5]), np.array([0.9, 0.5])
    r = _plan("lazyprmstar", world, s, g, seed=0, max_iterations=3000)
    assert r.status is PlanStatus.SOLVED, r.message
    assert _dense_ok(world, r.path) and r.extra["expansions"] > 0
    assert r.samples_morphed + r.samples_prior == r.iterations  # expansions draw from the Sampler too


# ---- returned paths: unwrapped on continuous joints, from the start as given ----

def _slab_world():
    """The slab world of test_solves_3d_with_continuous_joint (j1 continuous, blocked in [-2.5, 2.5])."""
    return BoxWorld(3, [("slab", [0.45, -2.5, -1.0], [0.55, 2.5, 2.0])], continuous=[False, True, False])


@pytest.mark.parametrize("name", OURS)
def test_returned_path_is_unwrapped_from_the_start_as_given(name):
    world = _slab_world()
    # j1 = 3.5 is the angle -2.78: the path must start at 3.5 itself, and cross the seam to 2.9
    # without a 2 pi jump between waypoints
    s, g = np.array([0.1, 3.5, 0.5]), np.array([0.9, 2.9, 0.5])
    r = _plan(name, world, s, g, try_direct=False)
    assert r.status is PlanStatus.SOLVED, r.message
    _assert_unwrapped(world.space, r.path, s, g)
    assert _dense_ok(world, r.path)
    assert r.cost == pytest.approx(float(np.linalg.norm(np.diff(r.path, axis=0), axis=1).sum()))
    # validation and cost are unchanged: the wrapped path verifies as the unwrapped one does
    assert verify_path(world, world.space, world.space.normalize(r.path), 0.002)[0]
    assert verify_path(world, world.space, r.path, 0.002)[0]
    if name != "lazyprmstar":  # the direct edge (try_direct) is unwrapped the same way
        d = _plan(name, world, s, g)
        assert d.extra["direct"] and d.path.shape == (2, 3)
        _assert_unwrapped(world.space, d.path, s, g)


def test_jaco_divider_path_has_no_2pi_jumps():
    """The reviewer's case: Jaco divider, RRT-Connect seed 0; its wrapped path jumps ~2 pi on the
    continuous joints, the returned one steps the short way (what the dense re-check checked)."""
    pytest.importorskip("pdmp.collision")
    from pdmp.bucket import UniformSampler
    from pdmp.collision import CollisionChecker
    from pdmp.inprocess import resolve_query
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene

    robot = load_robot("jaco")
    scene = builtin_scene("divider", "jaco")
    checker = CollisionChecker(robot, scene)
    s, g = resolve_query(scene, robot, checker, seed=0)
    sp = robot.space
    assert sp.continuous.any()
    s = s + np.where(sp.continuous, 2 * np.pi, 0.0)  # the same start, given one turn up
    p = make_planner("rrtc", checker, UniformSampler(sp, np.random.default_rng(0)), default_config("rrtc", seed=0))
    r = p.plan(s, g, 30.0)
    assert r.status is PlanStatus.SOLVED, r.message
    _assert_unwrapped(sp, r.path, s, g)
    assert np.abs(np.diff(sp.normalize(r.path), axis=0)).max() > np.pi  # the wrapped path does jump
    ok, msg = verify_path(checker, sp, r.path, checker.config.resolution / 5)
    assert ok, msg


# ---- the direct edge (try_direct) ----

@pytest.mark.parametrize("name,extra", [("rrtc", {}), ("rrtstar", {}), ("rrtstar", {"bidirectional": False})])
def test_short_move_takes_the_direct_edge(name, extra):
    world, s, _ = wall_world(2)
    g = s + np.array([0.0, 0.05])  # a 0.05 move in free space
    r = _plan(name, world, s, g, **extra)
    assert r.status is PlanStatus.SOLVED, r.message
    assert np.array_equal(r.path, np.stack([s, g]))
    assert r.cost == pytest.approx(0.05)
    assert r.iterations == 0 and r.extra["direct"] and r.checks > 0
    assert 0 < r.time_to_solution <= r.planning_time
    assert r.cost_history == [(r.time_to_solution, pytest.approx(0.05))]
    # start == goal: solved at once, cost 0
    z = _plan(name, world, s, s.copy(), **extra)
    assert z.status is PlanStatus.SOLVED and np.array_equal(z.path, np.stack([s, s]))
    assert z.cost == 0.0 and z.iterations == 0


@pytest.mark.parametrize("name,extra", [("rrtc", {}), ("rrtstar", {}), ("rrtstar", {"bidirectional": False})])
def test_blocked_direct_edge_plans_as_before(name, extra):
    world, s, g = wall_world(2)
    on = _plan(name, world, s, g, seed=2, max_iterations=1500, **extra)
    world, s, g = wall_world(2)
    off = _plan(name, world, s, g, seed=2, max_iterations=1500, try_direct=False, **extra)
    assert on.status is PlanStatus.SOLVED and off.status is PlanStatus.SOLVED
    assert not on.extra["direct"] and not off.extra["direct"]
    # the same search (the direct check draws no random numbers), plus the one blocked edge's checks
    assert np.array_equal(on.path, off.path) and on.iterations == off.iterations > 0
    assert on.checks > off.checks


@pytest.mark.parametrize("name", ["rrtc", "rrtstar"])
def test_direct_edge_failing_the_fine_check_is_not_taken(name):
    # the coarse check misses the thin wall; the fine check sees it: no direct answer, the search runs
    world = _CoarseOnlyWorld(2, [("thin", [0.49, -1.0], [0.51, 0.8])], resolution=0.01)
    s, g = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    over = {"stop_on_first": True} if name == "rrtstar" else {}
    r = _plan(name, world, s, g, max_iterations=20000, **over)
    assert r.status is PlanStatus.SOLVED and not r.extra["direct"] and r.iterations > 0
    assert _dense_ok(world, r.path)


# ---- planning_time covers the whole plan() call ----

@pytest.mark.parametrize("name", (*OURS, "ompl-rrtc"))
def test_planning_time_includes_simplification(name, monkeypatch):
    import time

    import pdmp.planners.simplify as simp

    def slow_simplify(validator, space, path, **kw):
        time.sleep(0.3)  # stands in for a slow shortcutting
        return simp.Simplified(np.asarray(path, dtype=float).copy(), 0, 0, False)

    monkeypatch.setattr(simp, "simplify_path", slow_simplify)
    world, s, g = wall_world(2)
    t = time.perf_counter()
    r = _plan(name, world, s, g, simplify=True)
    wall = time.perf_counter() - t
    assert r.status is PlanStatus.SOLVED, r.message
    assert r.planning_time >= r.extra["search_time"] + 0.3
    assert r.planning_time <= wall  # and no more than the call took (a lower bound would be a timing test)
    assert r.time_to_solution <= r.extra["search_time"]


@pytest.mark.parametrize("name", ("rrtc", "ompl-rrtc"))
def test_simplification_gets_what_the_budget_has_left(name, monkeypatch):
    import pdmp.planners.simplify as simp

    given = []
    real = simp.simplify_path

    def recording(validator, space, path, max_time, **kw):
        given.append(max_time)
        return real(validator, space, path, max_time=max_time, **kw)

    monkeypatch.setattr(simp, "simplify_path", recording)
    world, s, g = wall_world(2)
    r = _plan(name, world, s, g, budget=1.5, simplify=True, simplify_time=5.0)
    assert r.status is PlanStatus.SOLVED, r.message
    # at most the budget's rest (1.5 s less the search), below the 5 s backstop
    assert len(given) == 1 and 0 < given[0] <= 1.5 - r.extra["search_time"] + 1e-6
    given.clear()
    r = _plan(name, world, s, g, budget=1.5, simplify=True, simplify_time=5.0, simplify_within_budget=False)
    assert given == [5.0]


def test_an_anytime_search_that_spends_the_budget_or_is_stopped_is_not_simplified():
    world, s, g = wall_world(2)
    r = _plan("rrtstar", world, s, g, budget=2.0, simplify=True, max_iterations=None)
    assert r.status is PlanStatus.SOLVED, r.message
    assert r.extra["simplify_skipped"] == "the search spent the budget" and "cost_unsimplified" not in r.extra
    assert _dense_ok(world, r.path)
    r = _plan("rrtstar", world, s, g, budget=2.0, simplify=True, max_iterations=None, simplify_within_budget=False)
    assert "simplify_skipped" not in r.extra and r.cost <= r.extra["cost_unsimplified"] + 1e-9
    r = _plan("rrtstar", world, s, g, budget=600.0, simplify=True, max_iterations=None, stop=StopAfter(3000))
    assert r.status is PlanStatus.SOLVED and r.extra["simplify_skipped"] == "the stop signal was set"


@pytest.mark.parametrize("name", OURS)
def test_a_goal_set_is_planned_to_through_whichever_goal_is_reached(name):
    """A goal set ``(G, dof)`` (a pose goal's IK solutions): invalid goals are dropped, the direct edge to
    the nearest free goal wins, and a goal walled in is passed over for one the search can reach."""
    world, s, g = wall_world(2)
    x, y = g
    cage = [("cage_top", [x - 0.08, y + 0.05], [x + 0.08, y + 0.08]),  # four walls round the scene's goal
            ("cage_bottom", [x - 0.08, y - 0.08], [x + 0.08, y - 0.05]),
            ("cage_left", [x - 0.08, y - 0.08], [x - 0.05, y + 0.08]),
            ("cage_right", [x + 0.05, y - 0.08], [x + 0.08, y + 0.08])]
    sealed = BoxWorld(2, [*world.obstacles, *cage])
    inside_cage = g.copy()  # free and nearest the start, but boxed in: no path reaches it
    reachable = np.array([x, 0.95])  # behind the wall too, but open
    assert sealed.is_valid(inside_cage) and sealed.is_valid(reachable)
    in_wall = np.array([0.5, 0.4])  # inside the divider of wall_world: dropped
    assert not sealed.is_valid(in_wall)
    goals = np.stack([in_wall, inside_cage, reachable])
    r = _plan(name, sealed, s, goals, budget=60.0)
    assert r.status is PlanStatus.SOLVED and r.extra["goals"] == 2, r.message
    np.testing.assert_allclose(r.path[-1], reachable)
    assert r.extra["goal_index"] == 2  # into the caller's goal set
    assert _dense_ok(sealed, r.path)
    again = _plan(name, sealed, s, goals, budget=60.0)
    assert np.array_equal(again.path, r.path)  # seeded: deterministic with a goal set too
    near, far = s + np.array([0.05, 0.0]), s + np.array([0.0, 0.3])  # both with a free straight edge
    d = _plan(name, sealed, s, np.stack([far, reachable, near]))
    assert d.status is PlanStatus.SOLVED and np.allclose(d.path[-1], near)  # the nearer goal
    assert d.extra["goal_index"] == 2
    if name != "lazyprmstar":  # the tree planners try the direct edges first, nearest goal first
        assert d.extra["direct"] and d.iterations == 0
    bad = _plan(name, sealed, s, np.stack([in_wall, np.array([2.0, 0.5])]))
    assert bad.status is PlanStatus.INVALID_GOAL and "none of the 2 goals" in bad.message
    assert "goal 0" in bad.message and "goal 1" in bad.message


def test_single_tree_rrtstar_plans_to_the_goal_of_a_set_nearest_the_start():
    world, s, g = wall_world(2)
    near, far = np.array([0.9, 0.1]), np.array([0.9, 0.4])  # both behind the wall; near is nearer the start
    r = _plan("rrtstar", world, s, np.stack([far, near]), bidirectional=False, stop_on_first=True,
              max_iterations=20000)
    assert r.status is PlanStatus.SOLVED, r.message
    np.testing.assert_allclose(r.path[-1], near)
    assert r.extra["goal_index"] == 1 and r.extra["goals"] == 2  # the nearer of the two valid goals


@pytest.mark.parametrize("name", ["rrtc", "rrtstar"])
def test_sample_checks_after_the_search_leave_the_search_and_the_counts_alone(name):
    runs = {}
    for defer in (True, False):
        world, s, g = wall_world(2)
        runs[defer] = _plan(name, world, s, g, seed=2, defer_sample_checks=defer)
    after, inline = runs[True], runs[False]
    assert after.solved and inline.solved
    np.testing.assert_array_equal(after.path, inline.path)
    assert after.iterations == inline.iterations
    assert (after.samples_morphed, after.samples_prior) == (inline.samples_morphed, inline.samples_prior)
    assert after.samples_morphed_valid == inline.samples_morphed_valid
    assert after.samples_prior_valid == inline.samples_prior_valid > 0
    # every drawn sample checked once, after the search, and not counted as the search's
    assert after.extra["sample_checks"] == after.samples_morphed + after.samples_prior
    assert "sample_checks" not in inline.extra
    assert after.checks < inline.checks
