"""Hostile input on every key and queryable the services expose (``PDMP_FAULTS_FULL=1``: 10,000
messages; CI: 1,000): random bytes, truncated msgpack, wrong types, wrong schema versions, wrong dof,
NaN and infinities, huge declared shapes, pickles, msgpack extensions, deep nesting, oversize payloads.

Shown: zero crashes (every process alive, no worker thread died); every rejection counted in the
published stats (``Stats.rejected`` by key, exactly one per message); every hostile query answered
with exactly one typed error reply; resident memory of each service within a stated bound; and valid
requests afterwards answered correctly (a collision-free path from start to goal, checked here with
the exact checker) from morphed samples of the same map as before.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np
import psutil
import pytest
import zenoh
from faultlib import KEYS, ROBOT, SCENE, FaultSystem, count, wait_for
from hostile import Hostile, oversize
from pdmp.protocol import DEFAULT_LIMITS, MapWeights, PlanReply, decode
from pdmp.types import PlanStatus
from pdmp_services.client import PlannerClient

pytestmark = [pytest.mark.faults, pytest.mark.integration]

N_TOTAL = count(1000, 10000)
# resident memory bound of each service process during and after the flood (the oversize payloads
# of up to 64 MiB are each held a few times over while they are refused)
RSS_PEAK_GROWTH = 400 << 20
RSS_AFTER_GROWTH = 160 << 20
BLOCK = zenoh.CongestionControl.BLOCK


class RssMonitor:
    """Samples psutil RSS of the service processes every 0.1 s in a thread."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.procs = {n: psutil.Process(p) for n, p in pids.items()}
        self.base = {n: p.memory_info().rss for n, p in self.procs.items()}
        self.peak = dict(self.base)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            for n, p in self.procs.items():
                try:
                    self.peak[n] = max(self.peak[n], p.memory_info().rss)
                except psutil.NoSuchProcess:
                    pass

    def __enter__(self) -> RssMonitor:
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()


def _delta(now: dict, before: dict, key: str) -> int:
    return now.get(key, 0) - before.get(key, 0)


def test_hostile_flood_counted_bounded_and_valid_traffic_continues(system: FaultSystem, easy_query, tmp_path):
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    s = system.session
    marker = tmp_path / "unpickled"
    h = Hostile(*easy_query, marker=marker)
    rng = np.random.default_rng(2026)
    n_samples, n_plan = int(N_TOTAL * 0.45), int(N_TOTAL * 0.25)
    n_maps, n_points = int(N_TOTAL * 0.12), int(N_TOTAL * 0.15)
    n_mapq = N_TOTAL - n_samples - n_plan - n_maps - n_points  # queries on the trainer's maps queryable

    svc = {"pA": "planner", "pB": "planner", "s1": "sampler", "mt": "map-trainer"}
    before = {n: system.fresh_stats(k, n) for n, k in svc.items()}
    v_sampler = before["s1"].info.get(f"map_{SCENE}")
    pids = {n: system.pid(n) for n in svc}
    t0 = time.monotonic()
    with RssMonitor(pids) as rss:
        # samples/<robot>/<map>: both planners subscribe
        for i in range(n_samples):
            s.put(KEYS.samples(ROBOT, SCENE), h.samples(rng), congestion_control=BLOCK)
            if i % 32 == 31:
                time.sleep(0.004)  # keep the planners' inboxes from dropping (they drop oldest, counted)
        for _ in range(2):
            s.put(KEYS.samples(ROBOT, SCENE), oversize((16 << 20) + 1), congestion_control=BLOCK)
        # points/<map>: the map-trainer
        for i in range(n_points):
            s.put(KEYS.points(SCENE), h.points_msg(rng), congestion_control=BLOCK)
            if i % 32 == 31:
                time.sleep(0.004)
        s.put(KEYS.points(SCENE), oversize(DEFAULT_LIMITS.max_message_bytes + 1), congestion_control=BLOCK)
        # maps/<map>: the sampler (its inbox is short: weights are few), versions far ahead so none is "stale"
        for i in range(n_maps):
            s.put(KEYS.maps(SCENE), h.maps(rng, version=10**9 + i), congestion_control=BLOCK)
            time.sleep(0.015)
        s.put(KEYS.maps(SCENE), oversize(DEFAULT_LIMITS.max_weights_bytes + (2 << 20)), congestion_control=BLOCK)
        # plan/<instance>: every query gets exactly one typed reply; 32 in flight at once
        expected_kind: dict[str, Counter] = {"pA": Counter(), "pB": Counter()}
        got_kind: dict[str, Counter] = {"pA": Counter(), "pB": Counter()}
        reply_counts = []
        jobs = [(("pA", "pB")[i % 2], *h.plan(rng)) for i in range(n_plan)]
        jobs.append(("pA", oversize(DEFAULT_LIMITS.max_message_bytes + 1), "malformed"))
        for k in range(0, len(jobs), 32):
            chunk = jobs[k:k + 32]
            handlers = [s.get(KEYS.plan(inst), payload=payload, timeout=30.0) for inst, payload, _ in chunk]
            for (inst, _, kind), hd in zip(chunk, handlers, strict=True):
                reps = [decode(r.ok.payload.to_bytes(), PlanReply) for r in hd if r.ok is not None]
                reply_counts.append(len(reps))
                expected_kind[inst][kind] += 1
                for rep in reps:
                    got_kind[inst][rep.error_kind.value] += 1
        # the trainer's latest-weights queryable: hostile payloads are ignored, the latest map still served
        mapq_ok = 0
        for _ in range(n_mapq):
            for r in s.get(KEYS.maps_all, payload=h.samples(rng), timeout=10.0):
                if r.ok is not None:
                    decode(r.ok.payload.to_bytes(), MapWeights)
                    mapq_ok += 1
        t_flood = time.monotonic() - t0
    sent = n_samples + 2 + n_points + 1 + n_maps + 1 + len(jobs) + n_mapq
    assert sent >= N_TOTAL

    assert set(reply_counts) == {1}, Counter(reply_counts)  # exactly one reply per hostile query
    assert got_kind == expected_kind, (got_kind, expected_kind)
    assert mapq_ok == n_mapq
    assert not marker.exists(), "a service unpickled received data"

    # every rejection counted in the published stats, per key
    want = {("pA", "on_samples"): n_samples + 2, ("pB", "on_samples"): n_samples + 2,
            ("pA", "on_plan"): expected_kind["pA"]["malformed"], ("pB", "on_plan"): expected_kind["pB"]["malformed"],
            ("s1", "on_maps"): n_maps + 1, ("mt", "on_points"): n_points + 1}

    last: dict = {}

    def dropped(now: dict, n: str) -> int:
        return sum(_delta(now[n].counters, before[n].counters, c) for c in now[n].counters if c.startswith("dropped_"))

    def counted():
        now = {n: system.stats(k, n) for n, k in svc.items()}
        d = {(n, key): _delta(now[n].rejected, before[n].rejected, key) for n, key in want}
        drops = {n: dropped(now, n) for n in svc}
        last.update(d, drops=drops)
        return all(d[x] + drops[x[0]] >= want[x] for x in want) and (now, d, drops)

    try:
        now, d, drops = wait_for(counted, 30, "every rejection in the published stats", system.procs)
    except AssertionError:
        raise AssertionError(f"rejections counted {last}, sent {want}") from None
    # The receive inboxes are bounded (drop oldest, counted as dropped_<key> in the same stats), so a
    # message is either rejected or dropped, each counted: nothing vanishes uncounted. The maps key
    # carries only the flood, so there the sum is exact; the samples inboxes also hold the sampler's
    # valid batches, which a drop may hit instead.
    for (n, key), w in want.items():
        assert d[(n, key)] <= w, (n, key, d[(n, key)], w)
    assert d[("s1", "on_maps")] + drops["s1"] == want[("s1", "on_maps")]
    for n in ("pA", "pB"):
        assert d[(n, "on_plan")] == want[(n, "on_plan")]  # queries are never dropped: each one is answered
    assert d[("mt", "on_points")] + drops["mt"] == want[("mt", "on_points")]
    for inst in ("pA", "pB"):
        for kind, n in expected_kind[inst].items():
            if kind != "malformed":
                assert _delta(now[inst].counters, before[inst].counters, f"errors_{kind}") == n, (inst, kind)
    by_reason = Counter()
    for n in svc:
        for r, c in now[n].rejected.items():
            if not r.startswith("on_"):
                by_reason[r] += c - before[n].rejected.get(r, 0)
    # zero crashes: every process alive, no worker thread died, no internal error
    system.ensure_whole()
    for n in svc:
        assert now[n].counters.get("thread_crashes", 0) == 0, n
        assert now[n].counters.get("errors_internal", 0) == 0, n
    # the sampler kept its map (none of the hostile weights was swapped in)
    assert now["s1"].info.get(f"map_{SCENE}") == v_sampler
    assert _delta(now["s1"].counters, before["s1"].counters, "maps_swapped") == 0

    growth_peak = {n: rss.peak[n] - rss.base[n] for n in svc}
    growth_after = {n: psutil.Process(pids[n]).memory_info().rss - rss.base[n] for n in svc}
    print(f"hostile: {sent} messages in {t_flood:.1f} s; rejections by reason {dict(by_reason)}; dropped {drops}; "
          f"RSS base MiB {({n: rss.base[n] >> 20 for n in svc})}, peak growth MiB "
          f"{({n: g >> 20 for n, g in growth_peak.items()})}, after MiB {({n: g >> 20 for n, g in growth_after.items()})}")
    assert all(g <= RSS_PEAK_GROWTH for g in growth_peak.values()), growth_peak
    assert all(g <= RSS_AFTER_GROWTH for g in growth_after.values()), growth_after

    # valid requests afterwards are answered correctly, from morphed samples of the same map
    robot = load_robot(ROBOT)
    checker = CollisionChecker(robot, get_scene(SCENE, ROBOT))
    start, goal = easy_query
    with PlannerClient(s, namespace="faults", grace=10.0) as client:
        for inst in ("pA", "pB"):
            rep = client.plan(ROBOT, SCENE, start, goal, planner="rrtstar", budget=0.3, seed=11, instance=inst)
            assert rep.ok and rep.status is PlanStatus.SOLVED and rep.instance == inst
            assert rep.morphed_share > 0.5 and str(rep.map_version) == v_sampler
            path = rep.to_result().path
            np.testing.assert_allclose(path[0], start, atol=1e-6)
            np.testing.assert_allclose(path[-1], goal, atol=1e-6)
            assert all(checker.is_valid(q) for q in path)
            assert all(checker.motion_valid(a, b) for a, b in zip(path[:-1], path[1:], strict=True))
