"""Router (``pdmp serve router``) SIGKILLed and restarted on the same port: the services, all in zenoh
client mode, reconnect by themselves and serve again soon after the new router listens (their
liveliness tokens, stats, sample batches and planning requests all come back) without restarting
any service. The 5 s target is printed; the assertion bounds it loosely (a loaded CI machine)."""

from __future__ import annotations

import time

import pytest
from faultlib import SCENE, FaultSystem, wait_for
from pdmp.types import PlanStatus
from pdmp_services.client import PlannerClient

pytestmark = [pytest.mark.faults, pytest.mark.integration]

RECONNECT_S = 5.0  # the target, reported
RECONNECT_BOUND_S = 20.0


def test_router_restart_services_reconnect_and_serve(system: FaultSystem, easy_query):
    pids = {n: system.pid(n) for n in ("mt", "s1", *system.PLANNERS)}
    batches0 = {p: system.stats("planner", p).counters.get("sample_batches", 0) for p in system.PLANNERS}
    system.close_session()  # the test's own session is a client of the router too: start a fresh one after
    n_up = system.procs.log_text("router").count("router listening")  # the log file is appended to
    system.kill("router")
    time.sleep(2.0)  # services notice the loss and start retrying
    system.start("router")
    wait_for(lambda: system.procs.log_text("router").count("router listening") > n_up, 60, "the new router", system.procs)
    t_up = time.monotonic()
    system.open_session()
    marks: dict[str, float] = {"test_session": time.monotonic() - t_up}
    with PlannerClient(system.session, namespace="faults", grace=5.0) as client:
        def all_back() -> bool:
            now = time.monotonic() - t_up
            for n, svc in (("mt", "map-trainer"), ("s1", "sampler"), ("pA", "planner"), ("pB", "planner")):
                s = system.stats(svc, n)
                if s is not None and f"stats_{n}" not in marks:
                    marks[f"stats_{n}"] = now
            for p in system.PLANNERS:
                s = system.stats("planner", p)
                # batches resume: the planner's batch counter moves on from where it was
                if s is not None and s.counters.get("sample_batches", 0) > batches0[p] and f"batches_{p}" not in marks:
                    marks[f"batches_{p}"] = now
            alive = client.planners(refresh=True, timeout=0.3)
            if alive == ["pA", "pB"] and "alive" not in marks:
                marks["alive"] = now
            return len(marks) == 8

        wait_for(all_back, 30, "services back after the router restart", system.procs)
        for p in system.PLANNERS:
            rep = client.plan("panda", SCENE, *easy_query, budget=2.0, seed=3, instance=p)
            assert rep.ok and rep.status is PlanStatus.SOLVED and rep.instance == p
            assert rep.morphed_share > 0.5, "the planner is fed morphed batches again"
        marks["requests"] = time.monotonic() - t_up
    print(f"router restart: seconds after the new router listened: {marks} (target {RECONNECT_S:g} s)")
    assert max(marks.values()) <= RECONNECT_BOUND_S, marks
    assert pids == {n: system.pid(n) for n in pids}, "no service was restarted"
