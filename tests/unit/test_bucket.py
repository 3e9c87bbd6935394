"""Bucket: prior fallback, FIFO + drop-oldest, contention without loss or duplicates, producers."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
import torch
from pdmp.bucket import Bucket, BucketProducer, BucketSampler, ProcessBucketProducer, UniformSampler
from pdmp.errors import ConfigurationError
from pdmp.morph import MorphConfig, Morpher
from pdmp.robots import load_robot
from pdmp.space import JointSpace
from pdmp.types import Sampler, SampleSource
from torch import nn


def _id_space(dof: int = 2) -> JointSpace:
    """A box wide enough to carry integer sample ids in joint 0."""
    return JointSpace(tuple(f"j{i}" for i in range(dof)), np.zeros(dof), np.full(dof, 1e9), np.zeros(dof, bool))


def _ids(n0: int, n: int, dof: int = 2) -> np.ndarray:
    Q = np.zeros((n, dof))
    Q[:, 0] = np.arange(n0, n0 + n)
    return Q


def _wait_until(pred, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def test_pop_on_empty_returns_prior_at_once():
    space = load_robot("panda").space
    b = Bucket(8, space, np.random.default_rng(0))
    out = []
    th = threading.Thread(target=lambda: out.extend(b.pop() for _ in range(100)))
    th.start()
    th.join(10.0)
    assert not th.is_alive(), "pop() blocked on an empty bucket"
    assert all(s is SampleSource.PRIOR for _, s in out)
    Q = np.stack([q for q, _ in out])
    assert Q.shape == (100, 7) and space.within_limits(Q).all()
    assert len(np.unique(Q[:, 0])) == 100  # fresh prior draws, not one repeated sample
    st = b.stats()
    assert st.prior_fallback == 100 and st.popped_prior == 100 and st.popped_morphed == 0


def test_fifo_and_drop_oldest():
    b = Bucket(5, _id_space(), np.random.default_rng(0))
    assert b.push_batch(_ids(0, 3)) == 0
    assert b.push_batch(_ids(3, 4)) == 2  # ids 0 and 1 dropped
    assert len(b) == 5 and b.full
    got = [b.pop() for _ in range(5)]
    assert [int(q[0]) for q, _ in got] == [2, 3, 4, 5, 6]
    assert all(s is SampleSource.MORPHED for _, s in got)
    q, s = b.pop()
    assert s is SampleSource.PRIOR
    # a batch larger than the capacity keeps its newest rows
    assert b.push_batch(_ids(100, 12)) == 7
    Q, src = b.pop_many(8)
    assert Q[:5, 0].tolist() == [107, 108, 109, 110, 111]
    assert (src[:5] == SampleSource.MORPHED).all() and (src[5:] == SampleSource.PRIOR).all()
    st = b.stats()
    assert st.pushed == 19 and st.dropped == 9 and st.popped_morphed == 10 and st.prior_fallback == 4


def test_sources_kept_and_trace():
    b = Bucket(10, _id_space(), np.random.default_rng(0), trace_interval=0.0)
    b.push_batch(_ids(0, 4), np.array([1, 0, 1, 1], dtype=np.uint8))
    srcs = [b.pop()[1] for _ in range(6)]
    assert srcs == [SampleSource.MORPHED, SampleSource.PRIOR, SampleSource.MORPHED, SampleSource.MORPHED,
                    SampleSource.PRIOR, SampleSource.PRIOR]
    st = b.stats()
    assert (st.popped_morphed, st.popped_prior, st.prior_fallback) == (3, 3, 2)
    tr = b.trace()
    assert tr[0] == (0.0, 0, 0) and tr[-1][1:] == (3, 3)
    t, m, p = map(np.array, zip(*tr, strict=True))
    assert (np.diff(t) >= 0).all() and (np.diff(m) >= 0).all() and (np.diff(p) >= 0).all()
    b.reset_counts()
    assert b.stats().popped == 0 and b.trace()[-1][1:] == (0, 0)


def test_bad_input():
    with pytest.raises(ConfigurationError, match="capacity"):
        Bucket(0, _id_space(), np.random.default_rng(0))
    b = Bucket(4, _id_space(), np.random.default_rng(0))
    with pytest.raises(ConfigurationError, match=r"\(n, 2\)"):
        b.push_batch(np.zeros((3, 3)))
    with pytest.raises(ConfigurationError, match="NaN"):
        b.push_batch(np.full((1, 2), np.nan))
    with pytest.raises(ConfigurationError, match="sources"):
        b.push_batch(np.zeros((2, 2)), np.zeros(3))
    assert len(b) == 0


@pytest.mark.parametrize("capacity", [1_000_000, 64])
def test_contention_loses_and_duplicates_nothing(capacity):
    b = Bucket(capacity, _id_space(), np.random.default_rng(0))
    n_prod, per_prod, batch = 4, 5000, 50
    popped: list[list[int]] = [[] for _ in range(4)]
    done = threading.Event()

    def producer(k):
        for s in range(0, per_prod, batch):
            b.push_batch(_ids(k * per_prod + s, batch))

    def consumer(k):
        while True:
            finished = done.is_set()
            q, src = b.pop()
            if src is SampleSource.MORPHED:
                popped[k].append(int(q[0]))
            elif finished:
                return

    cons = [threading.Thread(target=consumer, args=(k,)) for k in range(4)]
    prods = [threading.Thread(target=producer, args=(k,)) for k in range(n_prod)]
    for t in cons + prods:
        t.start()
    for t in prods:
        t.join()
    done.set()
    for t in cons:
        t.join(30)
    assert not any(t.is_alive() for t in cons)
    ids = [i for p in popped for i in p]
    assert len(ids) == len(set(ids)), "a sample was handed out twice"
    total = n_prod * per_prod
    assert set(ids) <= set(range(total))
    st = b.stats()
    assert st.pushed == total and st.popped_morphed == len(ids) and st.size == 0
    assert len(ids) + st.dropped == total  # every sample popped or counted as dropped
    if capacity >= total:
        assert st.dropped == 0 and sorted(ids) == list(range(total))


def test_samplers_implement_protocol():
    space = load_robot("ur5").space
    b = Bucket(4, space, np.random.default_rng(0))
    bs, us = BucketSampler(b), UniformSampler(space, np.random.default_rng(1))
    assert isinstance(bs, Sampler) and isinstance(us, Sampler)
    assert bs.dof == us.dof == 6
    q0 = space.sample_uniform(np.random.default_rng(2), 1)
    b.push_batch(q0)
    q, s = bs.sample()
    assert s is SampleSource.MORPHED and np.array_equal(q, q0[0])
    q, s = us.sample()
    assert s is SampleSource.PRIOR and space.within_limits(q[None]).all()


def test_uniform_sampler_blocks_match_single_draws():
    """Drawing in blocks hands out exactly the samples single draws from the same seed give."""
    space = load_robot("kinova").space
    us = UniformSampler(space, np.random.default_rng(7), block=5)
    got = np.array([us.sample()[0] for _ in range(13)])  # crosses two block refills
    rng = np.random.default_rng(7)
    want = np.array([space.sample_uniform(rng, 1)[0] for _ in range(13)])
    assert np.array_equal(got, want)
    with pytest.raises(ValueError, match="block"):
        UniformSampler(space, np.random.default_rng(0), block=0)


def test_bucket_prior_fallback_is_the_single_draw_stream_across_pop_pop_many_and_reseed():
    """The fallback draws in blocks, yet pop and pop_many hand out exactly the prior stream of single
    draws from the bucket's generator, morphed samples first; reseed starts a fresh stream."""
    space = load_robot("kinova").space
    rng = np.random.default_rng(3)
    want = np.array([space.sample_uniform(rng, 1)[0] for _ in range(700)])
    b = Bucket(16, space, np.random.default_rng(3))
    got = [b.pop()[0] for _ in range(5)]
    b.push_batch(np.zeros((2, space.dof)))
    Q, src = b.pop_many(300)  # 2 morphed, then 298 prior crossing block refills
    assert (src[:2] == SampleSource.MORPHED).all() and np.array_equal(Q[:2], np.zeros((2, space.dof)))
    got += list(Q[2:]) + [b.pop()[0] for _ in range(397)]
    assert np.array_equal(np.array(got), want)
    b.reseed(np.random.default_rng(3))
    assert np.array_equal(b.pop()[0], want[0])
    st = b.stats()
    assert st.popped_morphed == 2 and st.prior_fallback == 701


class SphereNet(nn.Module):
    def logits(self, x):
        return 20.0 * (0.25 - (x - torch.tensor([0.45, 0.0, 0.45], dtype=x.dtype)).norm(dim=-1))


@pytest.fixture(scope="module")
def panda_morpher():
    robot = load_robot("panda")
    return Morpher(robot, SphereNet(), config=MorphConfig(device="cpu", epsilon=0.2))


def test_producer_fills_stops_and_restarts(panda_morpher):
    space = panda_morpher.space
    b = Bucket(2000, space, np.random.default_rng(0))
    prod = BucketProducer(b, panda_morpher, batch_size=100, n_threads=2, seed=3)
    for round_ in range(2):  # the second solve must get a working producer again
        b.clear()
        b.reset_counts()
        prod.start()
        assert prod.running
        assert _wait_until(lambda: len(b) >= 500), f"round {round_}: producer pushed nothing"
        prod.stop()
        assert not prod.running and not prod.errors
        n = len(b)
        time.sleep(0.05)
        assert len(b) == n  # nothing is pushed after stop() returned
        Q, src = b.pop_many(n)
        assert space.within_limits(Q).all()
        share = (src == SampleSource.PRIOR).mean()
        assert 0.1 < share < 0.3  # the epsilon = 0.2 mixture, tagged per sample
    # without the low-water mark it idles when full instead of spinning or dropping
    small = Bucket(150, space, np.random.default_rng(0))
    with BucketProducer(small, panda_morpher, batch_size=100, seed=4, low_water=False) as p2:
        assert _wait_until(lambda: small.full)
        time.sleep(0.1)
        assert small.stats().dropped <= 100
    assert not p2.running


def test_low_water_producer_refills_only_whole_batches(panda_morpher):
    space = panda_morpher.space
    b = Bucket(250, space, np.random.default_rng(0))
    assert b.has_room(250) and not b.has_room(251)
    with BucketProducer(b, panda_morpher, batch_size=100, seed=4) as prod:  # low_water is the default
        assert _wait_until(lambda: len(b) == 200)
        time.sleep(0.1)
        assert len(b) == 200 and b.stats().dropped == 0  # a third batch would not fit whole
        b.pop_many(30)  # 170 + 100 still does not fit: no refill
        time.sleep(0.1)
        assert len(b) == 170
        b.pop_many(30)  # 140 + 100 fits: exactly one more batch
        assert _wait_until(lambda: len(b) == 240)
        time.sleep(0.1)
        assert len(b) == 240 and b.stats().dropped == 0
    assert prod.batches == 3


def test_producer_without_map_pushes_nothing_and_errors_are_kept(panda_morpher):
    robot = panda_morpher.robot
    b = Bucket(100, robot.space, np.random.default_rng(0))
    no_map = Morpher(robot, None, panda_morpher.kin, panda_morpher.config)
    with BucketProducer(b, no_map, batch_size=10, seed=0):
        time.sleep(0.05)
        assert len(b) == 0
        no_map.set_net(SphereNet())  # the map arrives: the producer starts morphing
        assert _wait_until(lambda: len(b) > 0)

    class Broken:
        dof, has_net = 7, True

        def sample(self, n, rng):
            raise RuntimeError("map exploded")

    b.clear()  # an empty bucket: the low-water producer asks for a batch at once
    prod = BucketProducer(b, Broken(), seed=0).start()
    assert _wait_until(lambda: not prod.running)
    prod.stop()
    assert len(prod.errors) == 1 and "exploded" in str(prod.errors[0])
    with pytest.raises(ConfigurationError, match="n_threads"):
        BucketProducer(b, Broken(), n_threads=0)


def _panda_net(seed: int):
    """A small random occupancy net over the Panda's workspace (what it says does not matter here)."""
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(seed)
    return OccupancyNet([-1.0, -1.0, -0.3], [1.0, 1.0, 1.4], hidden=(16, 16))


def _filled(bucket, n, timeout):
    """Wait until ``bucket`` holds ``n`` samples, asking its feeder (a pulling producer delivers on request)."""
    return bucket.wait_for(timeout, until=lambda b: len(b) >= n)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("delivery", ["pull", "thread"])
def test_process_producer_spawn_roundtrip(delivery):
    robot = load_robot("panda")
    net = _panda_net(0)
    b = Bucket(5000, robot.space, np.random.default_rng(0))
    prod = ProcessBucketProducer(b, "panda", net, MorphConfig(device="cpu", epsilon=0.0), batch_size=200, seed=1,
                                 delivery=delivery)
    for _ in range(2):
        prod.start()
        assert _filled(b, 400, timeout=120), "worker process produced nothing"
        # pull: the popping thread reads the pipes through the bucket's feeder; no drain thread
        assert (b.feeder == prod.pull) == (delivery == "pull")
        assert any(t.name == "pdmp-producer-drain" for t in threading.enumerate()) == (delivery == "thread")
        prod.stop()
        assert not prod.running and b.feeder is None
        Q, src = b.pop_many(len(b))
        assert robot.space.within_limits(Q).all() and (src == SampleSource.MORPHED).all()
    # pause / resume keeps the same workers; the low-water mark caps the bucket at whole batches
    small = Bucket(500, robot.space, np.random.default_rng(0))
    prod = ProcessBucketProducer(small, "panda", net, MorphConfig(device="cpu", epsilon=0.0), batch_size=200,
                                 seed=1, delivery=delivery)
    try:
        prod.start()
        assert _filled(small, 400, timeout=120)
        small.wait_for(0.3)
        assert len(small) == 400  # a third batch does not fit whole
        pids = [p.pid for p in prod._procs]
        prod.pause()
        small.wait_for(0.3)
        small.pop_many(len(small))
        small.wait_for(0.3)
        assert len(small) == 0 and prod.running  # paused: alive, nothing taken
        prod.resume()
        assert _filled(small, 400, timeout=30)
        assert [p.pid for p in prod._procs] == pids and small.stats().dropped == 0
        # a terminal's Ctrl-C reaches the whole process group: the workers ignore it, the parent decides
        for pid in pids:
            os.kill(pid, signal.SIGINT)
        small.wait_for(0.5)
        small.pop_many(len(small))
        assert _filled(small, 400, timeout=30) and all(p.is_alive() for p in prod._procs)
        # a new bucket takes the feeder with it
        other = Bucket(500, robot.space, np.random.default_rng(1))
        prod.set_bucket(other)
        if delivery == "pull":
            assert other.feeder == prod.pull and small.feeder is None
        small.pop_many(len(small))
        assert _filled(other, 400, timeout=30) and len(small) == 0
    finally:
        prod.stop()
    assert not prod.running
    with pytest.raises(ConfigurationError, match="OccupancyNet"):
        ProcessBucketProducer(b, "panda", SphereNet())
    with pytest.raises(ConfigurationError, match="delivery"):
        ProcessBucketProducer(b, "panda", None, delivery="push")


@pytest.mark.integration
@pytest.mark.slow
def test_process_producer_drops_batches_of_a_replaced_map():
    """Batches morphed by the old map and still in flight when set_net sends a new one never reach the bucket."""
    robot = load_robot("panda")
    small = Bucket(500, robot.space, np.random.default_rng(0))
    prod = ProcessBucketProducer(small, "panda", _panda_net(0), MorphConfig(device="cpu", epsilon=0.0), batch_size=200,
                                 seed=1, queue_batches=3)
    try:
        prod.start()
        assert _filled(small, 400, timeout=120)
        small.wait_for(3.0)  # the workers fill the 3 slots in flight while the bucket has no room (~60 ms here)
        prod.pause()
        prod.set_net(_panda_net(1))
        small.pop_many(len(small))
        prod.resume()
        assert _filled(small, 400, timeout=60)
        # the 3 in flight, and the one the worker had morphed while it waited for a slot
        assert 3 * 200 <= prod.stale_dropped <= 4 * 200 and prod.rejected == 0
    finally:
        prod.stop()


def _garbage_then_a_batch_on_a_pipe():
    """A producer (no workers) and a closed pipe holding garbage, then a good 10-row PRIOR batch."""
    from pdmp.protocol import SampleBatch, SampleTag, encode

    space = load_robot("panda").space
    b = Bucket(100, space, np.random.default_rng(0))
    prod = ProcessBucketProducer(b, "panda", None, batch_size=10)
    ctx = prod._ctx
    prod._slots = ctx.Semaphore(0)
    recv_end, send_end = ctx.Pipe(duplex=False)
    Q = space.sample_uniform(np.random.default_rng(1), 10).astype(np.float32)
    send_end.send_bytes(b"\x93not a message")
    send_end.send_bytes(encode(SampleBatch(robot="panda", map_id="inprocess", map_version=1,
                                           source=SampleTag.PRIOR, configs=Q)))
    send_end.close()
    return b, prod, recv_end, Q


def test_process_producer_drain_counts_and_drops_undecodable_batches():
    """The drain decodes SampleBatch bytes; garbage is counted in ``rejected`` and dropped, not raised."""
    b, prod, recv_end, Q = _garbage_then_a_batch_on_a_pipe()
    stop = threading.Event()
    th = threading.Thread(target=prod._drain_loop, args=(stop, [recv_end]))
    th.start()
    th.join(10.0)  # ends at EOF: the only sender closed its end
    assert not th.is_alive()
    assert prod.rejected == 1 and prod.produced == 10 and len(b) == 10
    got, src = b.pop_many(10)
    assert np.allclose(got, Q, atol=1e-6) and (src == SampleSource.PRIOR).all()


def test_process_producer_pull_counts_and_drops_undecodable_batches():
    """The pull path (the planner's own thread, through the bucket's feeder) decodes like the drain:
    garbage is counted in ``rejected`` and dropped, a good batch lands, EOF retires the pipe."""
    b, prod, recv_end, Q = _garbage_then_a_batch_on_a_pipe()
    prod._live = [recv_end]
    b.set_feeder(prod.pull)
    q, s = b.pop()  # an empty bucket asks the feeder first
    assert prod.rejected == 1 and prod.produced == 10 and s is SampleSource.PRIOR
    assert np.allclose(q, Q[0], atol=1e-6) and len(b) == 9 and prod._live == []
    prod._paused.set()
    assert prod.pull() == 0  # paused: nothing read


def test_bucket_feeder_is_called_every_n_pops_and_on_every_empty_pop():
    space = load_robot("panda").space
    b = Bucket(1000, space, np.random.default_rng(0))
    calls = []
    b.set_feeder(lambda: calls.append(len(b)), every=4)
    for _ in range(3):
        b.pop()  # empty: every pop asks
    assert len(calls) == 3
    b.push_batch(space.sample_uniform(np.random.default_rng(1), 100))
    calls.clear()
    for _ in range(12):
        b.pop()
    assert len(calls) == 3  # every 4th pop
    b.pop_many(5)  # the 13th pop: not yet
    b.refill()  # now, and the count starts again
    assert len(calls) == 4
    assert b.wait_for(10.0, until=lambda bb: len(calls) >= 7)  # wait_for asks at every step
    assert not b.wait_for(0.02, until=lambda bb: False)
    b.set_feeder(None)
    b.pop()
    b.refill()
    assert b.feeder is None
    with pytest.raises(ConfigurationError):
        b.set_feeder(42)
    with pytest.raises(ConfigurationError):
        b.set_feeder(lambda: None, every=0)


class _OneNaNRow:
    """A morpher whose batches have one NaN row (row 0): what a degenerate joint range produced."""

    has_net = True

    def __init__(self, space):
        self.space, self.dof = space, space.dof
        self.calls = 0

    def sample(self, n, rng):
        self.calls += 1
        Q = self.space.sample_uniform(rng, n)
        Q[0, 1] = np.nan
        return Q, np.full(n, SampleSource.MORPHED, dtype=np.uint8)


def test_producer_drops_nonfinite_rows_and_keeps_running(caplog):
    space = _id_space(3)
    b = Bucket(1000, space, np.random.default_rng(0))
    morpher = _OneNaNRow(space)
    prod = BucketProducer(b, morpher, batch_size=10, seed=0).start()
    try:
        assert _wait_until(lambda: len(b) >= 9)  # the batch's other 9 rows arrive
        Q, src = b.pop_many(len(b))  # room again: the worker goes on with the next batch
        assert np.isfinite(Q).all() and (src == SampleSource.MORPHED).all()
        assert _wait_until(lambda: morpher.calls >= 3 and len(b) >= 9)
        assert prod.running and not prod.errors
    finally:
        prod.stop()
    assert prod.nonfinite_dropped == prod.nonfinite_batches == prod.batches >= 2
    assert prod.produced == 9 * prod.batches and b.stats().pushed == prod.produced
    assert "non-finite" in caplog.text
    with pytest.raises(ConfigurationError, match="NaN"):  # the bucket itself still refuses garbage
        b.push_batch(np.full((1, 3), np.nan))


def test_process_worker_drops_nonfinite_rows_before_sending(monkeypatch):
    """The worker (run here in a thread) sends a batch's finite rows and counts the rest."""
    import multiprocessing as mp
    from dataclasses import asdict

    from pdmp.bucket import _process_worker
    from pdmp.kinematics import KinematicsConfig
    from pdmp.occupancy import map_to_bytes
    from pdmp.protocol import SampleBatch, decode

    robot = load_robot("panda")
    monkeypatch.setattr(Morpher, "sample", lambda self, n, rng: _OneNaNRow(robot.space).sample(n, rng))
    recv, send = mp.Pipe(duplex=False)
    ctrl_recv, _ctrl_send = mp.Pipe(duplex=False)
    slots, stop = threading.Semaphore(2), threading.Event()
    counter = mp.get_context("spawn").Array("q", 2)  # what a ProcessBucketProducer shares with its workers
    th = threading.Thread(target=_process_worker, args=(
        "panda", map_to_bytes(_panda_net(0)), 1, asdict(MorphConfig(device="cpu")), asdict(KinematicsConfig()),
        20, 0, (0,), torch.get_num_threads(), send, ctrl_recv, slots, stop, counter), daemon=True)
    th.start()
    try:
        assert recv.poll(60.0), "the worker sent nothing"
        msg = decode(recv.recv_bytes(), SampleBatch)
    finally:
        stop.set()
        th.join(10.0)
    assert not th.is_alive()
    assert msg.configs.shape == (19, robot.dof) and np.isfinite(msg.configs).all()
    assert counter[0] >= 1 and counter[0] == counter[1]  # one row in each batch morphed so far
