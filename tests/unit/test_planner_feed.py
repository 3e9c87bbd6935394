"""The planner service's per-(robot, map) feed (:class:`pdmp_services.planner.StreamState`): its bucket
holds one map version (another version's first batch flushes it, an older version's batch is dropped
while the newer one still arrives, prior batches are always kept), and it notices when its sampler
goes quiet."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.bucket import Bucket
from pdmp.space import JointSpace
from pdmp.types import SampleSource
from pdmp_services.planner import FeedOutcome, StreamState

M, P = SampleSource.MORPHED, SampleSource.PRIOR


@pytest.fixture
def st() -> StreamState:
    space = JointSpace(("a", "b"), np.zeros(2), np.ones(2), np.zeros(2, bool))
    return StreamState(Bucket(64, space, np.random.default_rng(0)))


def _q(value: float, n: int = 4) -> np.ndarray:
    return np.full((n, 2), value)


def test_a_newer_map_flushes_the_old_maps_samples(st):
    assert st.accept(_q(0.1), M, 1, now=1.0) == (FeedOutcome.NEW_VERSION, 0)
    assert st.accept(_q(0.2), M, 1, now=2.0) == (FeedOutcome.PUSHED, 0)
    assert st.accept(_q(0.3, 2), P, 0, now=2.5) == (FeedOutcome.PUSHED, 0)
    assert len(st.bucket) == 10 and st.version == 1
    # version 2 arrives: the 10 held samples go, and the next pop is version 2's
    assert st.accept(_q(0.9), M, 2, now=3.0) == (FeedOutcome.NEW_VERSION, 10)
    assert st.version == 2 and len(st.bucket) == 4
    q, src = st.bucket.pop()
    assert src is M and np.allclose(q, 0.9)
    assert (st.batches, st.configs, st.last_t) == (4, 14, 3.0)


def test_an_older_maps_batch_is_dropped_while_the_newer_one_arrives(st):
    st.accept(_q(0.5), M, 3, now=1.0)
    assert st.accept(_q(0.1), M, 2, now=2.0, hold_s=5.0) == (FeedOutcome.STALE, 0)
    assert len(st.bucket) == 4 and st.version == 3 and st.last_t == 1.0  # a stale batch is no sign of life
    # a sampler with no map publishes prior batches at version 0: uniform samples fit every map
    assert st.accept(_q(0.2), P, 0, now=3.0) == (FeedOutcome.PUSHED, 0)
    assert len(st.bucket) == 8 and st.version == 3
    # version 3 goes on arriving: the hold is measured from its last batch, not from its first
    assert st.accept(_q(0.5), M, 3, now=5.5) == (FeedOutcome.PUSHED, 0)
    assert st.accept(_q(0.1), M, 2, now=10.0, hold_s=5.0) == (FeedOutcome.STALE, 0)


def test_a_version_that_stops_arriving_holds_the_others_off_for_the_hold_only(st):
    st.accept(_q(0.5), M, 2, now=1.0)
    # a stray batch far ahead (a misconfigured or hostile peer), once
    assert st.accept(_q(0.7), M, 10**12, now=2.0, hold_s=5.0) == (FeedOutcome.NEW_VERSION, 4)
    assert st.accept(_q(0.5), M, 2, now=6.9, hold_s=5.0) == (FeedOutcome.STALE, 0)
    # its hold over, the real version is taken again and the stray samples go
    assert st.accept(_q(0.5), M, 2, now=7.1, hold_s=5.0) == (FeedOutcome.NEW_VERSION, 4)
    assert st.version == 2 and len(st.bucket) == 4
    q, src = st.bucket.pop()
    assert src is M and np.allclose(q, 0.5)


def test_silence_is_reported_once_when_it_starts_and_once_when_it_ends(st):
    assert st.went_silent(100.0, 5.0) is None  # never delivered: nothing to miss
    st.accept(_q(0.5), M, 1, now=10.0)
    assert st.went_silent(14.0, 5.0) is None and not st.silent
    assert st.went_silent(15.5, 5.0) is True and st.silent
    assert st.went_silent(30.0, 5.0) is None  # still quiet: not reported again
    st.accept(_q(0.5), M, 1, now=31.0)
    assert st.went_silent(31.5, 5.0) is False and not st.silent
    assert st.went_silent(31.6, 5.0) is None
    assert st.went_silent(99.0, 0.0) is None  # 0 turns the watch off


def test_the_flag_and_its_environment_default(monkeypatch):
    import argparse

    from pdmp_services.planner import register_args

    monkeypatch.delenv("PDMP_FEED_SILENT_S", raising=False)
    p = argparse.ArgumentParser()
    register_args(p)
    assert p.parse_args([]).feed_silent_s == 5.0
    assert p.parse_args(["--feed-silent-s", "0"]).feed_silent_s == 0.0
    monkeypatch.setenv("PDMP_FEED_SILENT_S", "2.5")
    p = argparse.ArgumentParser()
    register_args(p)
    assert p.parse_args([]).feed_silent_s == 2.5


def test_stats_problems_name_silent_feeds_crashed_threads_and_ignored_older_maps():
    from pdmp.protocol import Stats
    from pdmp_services.demo import health_problems

    ok = Stats(service="planner", instance="p1", counters={"requests": 3},
               gauges={"feed_silent_s": 5.0, "feed_age_s_panda_divider": 0.2, "feeds_silent": 0.0})
    assert health_problems(ok) == []
    quiet = Stats(service="planner", instance="p1", counters={"thread_crashes": 1},
                  gauges={"feed_silent_s": 5.0, "feed_age_s_panda_divider": 0.2, "feed_age_s_jaco_lab": 12.5})
    probs = health_problems(quiet)
    assert len(probs) == 2 and "1 worker thread(s) crashed" in probs[0]
    assert "jaco_lab (12.5 s)" in probs[1] and "panda_divider" not in probs[1]
    older = Stats(service="sampler", instance="s1", counters={"weights_stale": 4, "weights_older": 2})
    assert len(health_problems(older)) == 1 and "ignored 2 map(s) older" in health_problems(older)[0]
    assert health_problems(Stats(service="sampler", instance="s1", counters={"weights_stale": 4})) == []
    # the watch turned off (--feed-silent-s 0): old feeds are no problem
    off = Stats(service="planner", instance="p1", gauges={"feed_silent_s": 0.0, "feed_age_s_jaco_lab": 99.0})
    assert health_problems(off) == []
