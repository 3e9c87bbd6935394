"""In-process PDMP wiring: producer lifecycle per query, morphed samples reach the planner."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pdmp.errors import PlanningError
from pdmp.inprocess import InProcessConfig, InProcessPDMP, resolve_query
from pdmp.types import PlanStatus


@pytest.fixture(scope="module")
def jaco_cupboard():
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene

    return load_robot("jaco"), builtin_scene("cupboard", "jaco")


def _random_net(scene, seed=0):
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(seed)
    lo, hi = scene.workspace
    return OccupancyNet(np.array(lo), np.array(hi), hidden=(16, 16))


def test_resolve_query_is_seeded_valid_and_nontrivial(jaco_cupboard):
    from pdmp.collision import CollisionChecker

    robot, scene = jaco_cupboard
    checker = CollisionChecker(robot, scene)
    a = resolve_query(scene, robot, checker, seed=3, use_scene=False)
    b = resolve_query(scene, robot, checker, seed=3, use_scene=False)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    s, g = a
    assert checker.is_valid(s) and checker.is_valid(g) and not checker.motion_valid(s, g)


def test_producer_runs_only_during_queries_and_restarts(jaco_cupboard):
    robot, scene = jaco_cupboard
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", producer="thread", seed=0, warmup_s=0.3,
                          batch_size=64, bucket_capacity=512)
    with InProcessPDMP(robot, scene, _random_net(scene), cfg) as pd:
        assert not pd.producer.running
        morphed = []
        s, g = resolve_query(scene, robot, pd.checker, seed=0, use_scene=False)
        for _ in range(2):
            r = pd.plan(s, g, budget_s=30.0)
            assert not pd.producer.running  # stopped after the query
            assert r.status is PlanStatus.SOLVED, r.message
            assert r.samples_morphed + r.samples_prior == r.extra["bucket"]["popped_morphed"] + \
                r.extra["bucket"]["popped_prior"]
            morphed.append(r.samples_morphed)
        # the producer restarted for the second query: its samples reached the planner both times
        # (how large a share depends on the machine's speed against the fixed warm-up: not asserted)
        assert min(morphed) > 0, morphed


def test_producer_stopped_when_the_planner_raises(jaco_cupboard):
    robot, scene = jaco_cupboard
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", producer="thread", seed=0, batch_size=32,
                          bucket_capacity=64)
    pd = InProcessPDMP(robot, scene, _random_net(scene), cfg)

    def boom(*a, **k):
        assert pd.producer.running
        raise RuntimeError("planner failed")

    pd.planner.plan = boom
    with pytest.raises(RuntimeError, match="planner failed"):
        pd.plan(budget_s=1.0)
    assert not pd.producer.running
    pd.close()


def test_process_producer_is_the_default_and_other_robots_fall_back_to_threads(jaco_cupboard):
    from dataclasses import replace

    from pdmp.bucket import BucketProducer, ProcessBucketProducer

    robot, scene = jaco_cupboard
    assert InProcessConfig().producer == "process"
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", batch_size=32, bucket_capacity=64)
    pd = InProcessPDMP(robot, scene, _random_net(scene), cfg)
    assert isinstance(pd.producer, ProcessBucketProducer) and not pd.producer.running  # spawned lazily
    assert pd.producer.delivery == "pull"
    pd.close()
    pd = InProcessPDMP(robot, scene, _random_net(scene), replace(cfg, delivery="thread"))
    assert pd.producer.delivery == "thread"
    pd.close()
    custom = replace(robot, name="my_arm")  # a URDF robot: spawned workers could not rebuild it by name
    pd = InProcessPDMP(custom, scene, _random_net(scene), cfg)
    assert isinstance(pd.producer, BucketProducer)
    pd.close()


def test_config_rejects_unknown_names():
    with pytest.raises(PlanningError, match="planner"):
        InProcessConfig(planner="nope")
    with pytest.raises(PlanningError, match="sampler"):
        InProcessConfig(sampler="gaussian")
    with pytest.raises(PlanningError, match="delivery"):
        InProcessConfig(delivery="push")


@pytest.mark.integration
@pytest.mark.slow
def test_process_producer_spawns_once_and_pauses_between_queries(jaco_cupboard):
    robot, scene = jaco_cupboard
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", producer="process", seed=0, warmup_s=0.0,
                          batch_size=64, bucket_capacity=512)
    with InProcessPDMP(robot, scene, _random_net(scene), cfg) as pd:
        s, g = resolve_query(scene, robot, pd.checker, seed=0, use_scene=False)
        pids = None
        for _ in range(2):
            r = pd.plan(s, g, budget_s=60.0)
            assert r.status is PlanStatus.SOLVED, r.message
            assert pd.producer.running and pd.producer.paused  # kept alive, idle between queries
            now = [p.pid for p in pd.producer._procs]
            assert pids is None or now == pids  # no respawn for the second query
            pids = now
    assert not pd.producer.running


def test_paired_ratio_verdict_decides_only_when_the_interval_clears_the_bound():
    from pdmp.inprocess import paired_ratio_verdict

    rng = np.random.default_rng(0)
    without = rng.uniform(600, 1300, size=30)  # the machine's noise, shared by each pair
    close = paired_ratio_verdict(without, without * rng.normal(0.99, 0.01, 30))
    assert close["verdict"] == "met" and close["ci_low"] >= 0.9 and close["repeats"] == 30
    starved = paired_ratio_verdict(without, without * rng.normal(0.7, 0.02, 30))
    assert starved["verdict"] == "missed" and starved["ci_high"] < 0.9
    noisy = paired_ratio_verdict(without[:4], without[:4] * np.array([0.6, 1.2, 0.8, 1.1]))
    assert noisy["verdict"] == "undecided" and noisy["ci_low"] < 0.9 <= noisy["ci_high"]
    one = paired_ratio_verdict([1000.0], [950.0])
    assert one["median"] == pytest.approx(0.95) and one["verdict"] == "undecided"  # one pair bounds nothing
    with pytest.raises(ValueError, match="equal"):
        paired_ratio_verdict([1.0, 2.0], [1.0])


def test_producer_overhead_pairs_each_repeat_and_reports_cpu_share(jaco_cupboard):
    from pdmp.inprocess import producer_overhead

    robot, scene = jaco_cupboard
    d = producer_overhead(robot, scene, _random_net(scene), iterations=300, producer="thread", repeats=3,
                          capacity=400, batch_size=64)
    assert len(d["rates"]["without"]) == len(d["rates"]["with"]) == 3
    assert d["paired"]["repeats"] == 3 and d["paired"]["verdict"] in ("met", "missed", "undecided")
    assert d["paired"]["ratios"] == pytest.approx(np.array(d["rates"]["with"]) / np.array(d["rates"]["without"]))
    for mode in ("without", "with"):
        assert len(d["cpu_share"][mode]) == 3 and all(0.0 < c <= 1.05 for c in d["cpu_share"][mode])
