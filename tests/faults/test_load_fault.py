"""Load: two planner processes and one client sending short requests 20 at a time (full: 200, CI:
50): each request answered exactly once (one reply per request id, and the planners' own reply
counters add up to the number sent), none lost, no typed error, both planners used. Latency
percentiles are printed here; ``benchmarks/bench_load.py`` reports them (print + JSON) on its own
deployment."""

from __future__ import annotations

import time

import pytest
from faultlib import ROBOT, SCENE, FaultSystem, bench_load, count, wait_for
from pdmp.types import PlanStatus
from pdmp_services.client import PlannerClient

pytestmark = [pytest.mark.faults, pytest.mark.integration]

N_REQUESTS = count(50, 200)
CONCURRENCY = 20


def test_two_planners_answer_each_request_exactly_once(system: FaultSystem, easy_query):
    with PlannerClient(system.session, namespace="faults", grace=20.0) as client:
        assert client.wait_for_planners(2, timeout=30) == ["pA", "pB"]
        before = {p: system.fresh_stats("planner", p).counters for p in system.PLANNERS}
        t0 = time.perf_counter()
        records = bench_load.run_load(client, ROBOT, SCENE, easy_query, N_REQUESTS, CONCURRENCY)
        summary = bench_load.summarize(records, time.perf_counter() - t0)
    print(f"load: {summary}")
    assert summary["errors"] == [], summary["errors"]  # no client error: none lost, none timed out
    assert summary["answered"] == N_REQUESTS and summary["duplicate_ids"] == 0
    reps = [r["reply"] for r in records]
    assert all(r.ok and r.status is PlanStatus.SOLVED for r in reps), summary["statuses"]
    assert len({r.request_id for r in reps}) == N_REQUESTS
    assert set(summary["per_instance"]) == {"pA", "pB"}, summary["per_instance"]  # load spreads over both

    def replies_counted():
        now = {p: system.stats("planner", p).counters for p in system.PLANNERS}
        d = {p: now[p].get("replies", 0) - before[p].get("replies", 0) for p in system.PLANNERS}
        return sum(d.values()) >= N_REQUESTS and (now, d)

    now, d = wait_for(replies_counted, 15, "the planners' reply counters", system.procs)
    busy = sum(now[p].get("errors_busy", 0) - before[p].get("errors_busy", 0) for p in system.PLANNERS)
    # every reply a planner sent reached us once: replies = requests (+ busy refusals the client resent)
    assert sum(d.values()) == N_REQUESTS + busy, (d, busy)
    assert d == {p: summary["per_instance"][p] + now[p].get("errors_busy", 0) - before[p].get("errors_busy", 0)
                 for p in system.PLANNERS}
