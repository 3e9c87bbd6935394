"""Planner SIGKILLed while it runs a request: the client gets a typed error (``PlannerLostError``)
within the request's budget plus the client's grace, never a hang; the second planner keeps serving
throughout, and takes every request once the first is gone."""

from __future__ import annotations

import threading
import time

import pytest
from faultlib import SCENE, FaultSystem, wait_for
from pdmp.types import PlanStatus
from pdmp_services.client import PlannerClient, PlannerLostError, PlannerTimeoutError

pytestmark = [pytest.mark.faults, pytest.mark.integration]

BUDGET, GRACE = 6.0, 3.0  # the client raises by budget + grace at the latest


def test_planner_killed_mid_request_typed_error_and_other_keeps_serving(system: FaultSystem, easy_query):
    with PlannerClient(system.session, namespace="faults", grace=GRACE) as client:
        assert client.wait_for_planners(2, timeout=30) == ["pA", "pB"]
        outcome: dict = {}

        def doomed() -> None:
            t0 = time.monotonic()
            try:
                # RRT* runs its whole budget: pA is certainly mid-request when it is killed
                outcome["reply"] = client.plan("panda", SCENE, *easy_query, planner="rrtstar", budget=BUDGET,
                                               seed=1, instance="pA")
            except Exception as exc:  # recorded and asserted below
                outcome["error"] = exc
            outcome["elapsed"] = time.monotonic() - t0

        th = threading.Thread(target=doomed)
        th.start()
        wait_for(lambda: (s := system.stats("planner", "pA")) and s.gauges.get("in_flight", 0) >= 1, 10,
                 "pA running the request", system.procs)
        served_by_b = []
        stop = threading.Event()

        def keep_asking_b() -> None:
            k = 0
            while not stop.is_set():
                served_by_b.append(client.plan("panda", SCENE, *easy_query, budget=2.0, seed=50 + k, instance="pB"))
                k += 1

        tb = threading.Thread(target=keep_asking_b)
        tb.start()
        t_kill = time.monotonic()
        system.kill("pA")
        th.join(BUDGET + GRACE + 5)
        assert not th.is_alive(), "the client hung past budget + grace"
        err = outcome.get("error")
        assert isinstance(err, PlannerTimeoutError), outcome  # PlannerLostError is a PlannerTimeoutError
        assert isinstance(err, PlannerLostError) and "pA" in str(err), err
        assert outcome["elapsed"] <= BUDGET + GRACE
        lost_after = time.monotonic() - t_kill
        print(f"planner killed: client raised {type(err).__name__} {outcome['elapsed']:.2f} s after sending, "
              f"{lost_after:.2f} s after the kill: {err}")
        # unpinned requests now all go to pB and are answered
        wait_for(lambda: client.planners(refresh=True, timeout=0.5) == ["pB"], 10, "pA's token gone")
        free = [client.plan("panda", SCENE, *easy_query, budget=2.0, seed=200 + k) for k in range(5)]
        stop.set()
        tb.join(30)
        assert not tb.is_alive()
        assert len(served_by_b) >= 1
        for rep in [*served_by_b, *free]:
            assert rep.ok and rep.status is PlanStatus.SOLVED and rep.instance == "pB", rep
    system.start("pA")
    system.wait_up(("pA",))


def test_planner_stopped_mid_request_answers_it_at_once(system: FaultSystem, easy_query):
    """SIGTERM while a request runs: the search sees the stop and the reply comes at once (anytime RRT*:
    its best path so far; a search with none answers ``shutting_down``, status cancelled, see the unit
    tests), not a lost query after the stop grace period."""
    import signal

    budget = 60.0  # far beyond the stop grace (8 s): only a search that sees the stop answers in time
    with PlannerClient(system.session, namespace="faults", grace=GRACE) as client:
        assert client.wait_for_planners(2, timeout=30) == ["pA", "pB"]
        outcome: dict = {}

        def running() -> None:
            try:  # anytime RRT* runs its whole budget unless stopped
                outcome["reply"] = client.plan("panda", SCENE, *easy_query, planner="rrtstar", budget=budget,
                                               seed=1, instance="pA")
            except Exception as exc:  # recorded and asserted below
                outcome["error"] = exc

        th = threading.Thread(target=running)
        th.start()
        wait_for(lambda: (s := system.stats("planner", "pA")) and s.gauges.get("in_flight", 0) >= 1, 10,
                 "pA running the request", system.procs)
        system.kill("pA", signal.SIGTERM)  # waits for pA to exit
        th.join(30)
        assert not th.is_alive(), "no reply within 30 s of the stop"
        rep = outcome.get("reply")
        assert rep is not None, outcome  # before: PlannerLostError once the 8 s stop grace ran out
        assert rep.ok and rep.status is PlanStatus.SOLVED and len(rep.path) and rep.instance == "pA", rep
        assert rep.planning_time < budget / 2
    system.start("pA")
    system.wait_up(("pA",))
