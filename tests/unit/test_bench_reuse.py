"""``bench planners`` reuses one wiring (and producer) per variant across runs: per-run seeds, reset counts.

The map is an untrained-but-valid occupancy net (morphing only needs a valid map), so no test here
learns one; the process producer, which spawns real workers, is in an integration-marked test.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from pdmp import inprocess
from pdmp.bench import planners as bench
from pdmp.inprocess import InProcessConfig, InProcessPDMP
from pdmp.types import PlanStatus


@pytest.fixture(scope="module")
def jaco_cupboard():
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene

    robot = load_robot("jaco")
    scene = builtin_scene("cupboard", "jaco")
    return robot, scene, CollisionChecker(robot, scene)


def _random_net(scene, seed=0):
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(seed)
    lo, hi = scene.workspace
    return OccupancyNet(np.array(lo), np.array(hi), hidden=(16, 16))


def test_reused_instance_with_seed_plans_like_a_fresh_one(jaco_cupboard):
    """Uniform runs are deterministic given the seed: ``plan(seed=s)`` on a reused instance equals a
    fresh instance built with seed ``s`` (planner, sampler and its generator all re-seeded)."""
    robot, scene, checker = jaco_cupboard
    start, goal = inprocess.resolve_query(scene, robot, checker)
    base = InProcessConfig(planner="rrtc", sampler="uniform", seed=100)
    reused = InProcessPDMP(robot, scene, None, base, checker=checker)
    for s in (3, 4):
        a = reused.plan(start, goal, 30.0, seed=s)
        fresh = InProcessPDMP(robot, scene, None, InProcessConfig(planner="rrtc", sampler="uniform", seed=s),
                              checker=checker)
        b = fresh.plan(start, goal, 30.0)
        assert a.status is PlanStatus.SOLVED and b.status is PlanStatus.SOLVED
        assert a.iterations == b.iterations and a.samples_prior == b.samples_prior
        np.testing.assert_array_equal(a.path, b.path)
    assert reused.seed == 4 and reused.queries == 2
    # different seeds search differently (the re-seed is not a no-op)
    c = reused.plan(start, goal, 30.0, seed=3)
    d = reused.plan(start, goal, 30.0, seed=5)
    assert c.iterations != d.iterations or not np.array_equal(c.path, d.path)


def test_run_planners_builds_one_wiring_per_variant_with_per_run_seeds(jaco_cupboard, monkeypatch):
    robot, scene, _ = jaco_cupboard
    net = _random_net(scene)
    monkeypatch.setattr("pdmp.maps.learn_or_load_map", lambda sc, **kw: (net, {"cached": True}))
    built, seeds, warmed = [], [], []

    class Spy(InProcessPDMP):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            built.append(self)

        def plan(self, *a, seed=None, **kw):
            seeds.append((self.config.sampler, seed))
            r = super().plan(*a, seed=seed, **kw)
            assert self.seed == seed and self.planner.config.seed == seed
            return r

        def warm_up(self, timeout_s=120.0):
            warmed.append(self.config.sampler)
            return super().warm_up(timeout_s)

    monkeypatch.setattr(inprocess, "InProcessPDMP", Spy)
    r = bench.run_planners(robot="jaco", scenes=("cupboard",), planners=("rrtc",), runs=3, budget=0.5, seed=7,
                           warmup_s=0.3, cache=False)
    # one instance per (planner, variant), not one per run; the producer is warmed once
    assert [p.config.sampler for p in built] == ["uniform", "pdmp"]
    assert warmed == ["pdmp"]
    assert seeds == [("uniform", 7), ("uniform", 8), ("uniform", 9), ("pdmp", 7), ("pdmp", 8), ("pdmp", 9)]
    assert r["transport"] == "inproc" and r["producer"] == "process"
    # the host's stolen CPU time over the run, where the platform reports it (Linux guests do)
    from pdmp.bench.planners import cpu_steal_seconds
    if cpu_steal_seconds() is None:
        assert r["cpu_steal_seconds"] is None
    else:
        assert 0.0 <= r["cpu_steal_seconds"] <= r["wall_seconds"] * (os.cpu_count() or 1)
    pd = {e["sampler"]: e for e in r["results"]}
    assert pd["pdmp"]["producer_warm_up"]["ok"] is True
    for e in r["results"]:
        assert [x["seed"] for x in e["per_run"]] == [7, 8, 9]
        assert e["iterations_per_s"]["mean"] > 0 and e["checks_per_s"]["mean"] > 0
    for x in pd["pdmp"]["per_run"]:
        # the bucket's counters were reset for each run: they match that run's draws, not a running sum
        b = x["bucket"]
        assert b["popped_morphed"] + b["popped_prior"] == x["morphed"] + x["prior"]
        assert b["popped_morphed"] == x["morphed"]
        assert x["iterations_per_s"] == pytest.approx(x["iterations"] / x["search_time"])
        assert x["search_time"] <= x["planning_time"]  # the rates leave out simplification and the re-check
    # the thread producer ran during the runs (warmup 0.3 s fills the bucket before each)
    assert sum(x["morphed"] for x in pd["pdmp"]["per_run"]) > 0
    assert not built[1].producer.running


def test_zenoh_transport_without_a_feed_says_what_is_missing():
    from pdmp.errors import PlanningError

    with pytest.raises(PlanningError, match="bucket_feed"):
        bench.run_planners(scenes=("cupboard",), planners=("rrtc",), runs=1, budget=0.1, transport="zenoh")


@pytest.mark.integration
def test_process_producer_is_spawned_once_and_warmed(jaco_cupboard):
    """The process producer's workers outlive the queries (paused between them), and after
    ``warm_up`` the first query already gets morphed samples."""
    robot, scene, checker = jaco_cupboard
    start, goal = inprocess.resolve_query(scene, robot, checker)
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", producer="process", seed=0, batch_size=200,
                          bucket_capacity=1000, warmup_s=0.2)
    from pdmp.morph import MorphConfig

    with InProcessPDMP(robot, scene, _random_net(scene), cfg, checker=checker,
                       morph_config=MorphConfig(device="cpu")) as pd:
        assert pd.warm_up(120.0) and len(pd.bucket) == 0
        pids = [p.pid for p in pd.producer._procs]
        for s in (1, 2):
            r = pd.plan(start, goal, 5.0, seed=s)
            assert r.samples_morphed > 0, r.extra["bucket"]
            assert r.extra["bucket"]["popped_morphed"] == r.samples_morphed
            assert pd.producer.paused and [p.pid for p in pd.producer._procs] == pids
        procs = list(pd.producer._procs)
    assert not any(p.is_alive() for p in procs)


def test_planner_overrides_reach_both_variants_and_bad_ones_fail_first(jaco_cupboard, monkeypatch):
    from pdmp.errors import ConfigurationError, PlanningError

    robot, scene, _ = jaco_cupboard
    net = _random_net(scene)
    learned = []

    def fake_map(sc, **kw):
        learned.append(sc.name)
        return net, {"cached": True}

    monkeypatch.setattr("pdmp.maps.learn_or_load_map", fake_map)
    metrics = []

    class Spy(InProcessPDMP):
        def plan(self, *a, **kw):
            r = super().plan(*a, **kw)
            metrics.append((self.config.sampler, self.planner.config.metric, r.extra["metric"]))
            return r

    monkeypatch.setattr(inprocess, "InProcessPDMP", Spy)
    r = bench.run_planners(robot="jaco", scenes=("cupboard",), planners=("rrtc",), runs=1, budget=0.3,
                           producer="thread", cache=False, planner_overrides={"rrtc": {"metric": "l1"}})
    assert metrics == [("uniform", "l1", "l1"), ("pdmp", "l1", "l1")]
    assert r["planner_overrides"] == {"rrtc": {"metric": "l1"}}
    learned.clear()
    with pytest.raises(ConfigurationError, match="metric"):
        bench.run_planners(scenes=("cupboard",), planners=("rrtc",), runs=1, budget=0.1,
                           planner_overrides={"rrtc": {"metric": "cosine"}})
    with pytest.raises(PlanningError, match="not among the planners"):
        bench.run_planners(scenes=("cupboard",), planners=("rrtstar",), runs=1, budget=0.1,
                           planner_overrides={"rrtc": {"metric": "l1"}})
    assert learned == []  # both failed before any map was learned
