"""Sampler SIGKILLed while the planners serve a stream of requests: every request is still answered
(the planners' buckets drain, then the prior fallback takes over), no typed error; after the sampler
restarts, a reply's morphed share is back above 90% soon after its liveliness token (printed: the 2 s
target is a benchmark figure; the assertion only bounds it, since a loaded CI machine is slower)."""

from __future__ import annotations

import time

import pytest
from faultlib import FaultSystem, wait_for
from pdmp.types import PlanStatus
from pdmp_services.client import PlannerClient

pytestmark = [pytest.mark.faults, pytest.mark.integration]

RECOVERY_S = 2.0  # the target, reported; asserted only as a bound of RECOVERY_BOUND_S
RECOVERY_BOUND_S = 15.0


def _ask(client: PlannerClient, query, seed: int, instance: str | None = None):
    t0 = time.monotonic()
    # RRT* is anytime: each request keeps drawing samples for its whole budget (~450 per 0.3 s here)
    rep = client.plan("panda", "divider", *query, planner="rrtstar", budget=0.3, seed=seed, instance=instance)
    return t0, time.monotonic(), rep


def test_sampler_killed_prior_fallback_then_morphed_again(system: FaultSystem, easy_query):
    with PlannerClient(system.session, namespace="faults", grace=10.0) as client:
        assert client.wait_for_planners(2, timeout=30) == ["pA", "pB"]
        fed = [_ask(client, easy_query, seed=i)[2] for i in range(4)]
        assert all(r.ok and r.status is PlanStatus.SOLVED for r in fed)
        assert max(r.morphed_share for r in fed) > 0.9, [r.morphed_share for r in fed]

        system.kill("s1")  # SIGKILL: no goodbye, its liveliness token just disappears
        during = []
        seed = 100
        # keep serving until both planners' buckets ran dry and replies come from the prior fallback
        t_end = time.monotonic() + 180  # ~15 s here: requests draw fewer samples on a slower machine
        while time.monotonic() < t_end:
            _, _, rep = _ask(client, easy_query, seed, instance=("pA", "pB")[seed % 2])  # drain both buckets
            seed += 1
            during.append(rep)
            dry = {r.instance for r in during[-6:] if r.samples_prior > 0 and r.samples_morphed == 0}
            if dry >= {"pA", "pB"} and len(during) >= 6:
                break
        assert all(r.ok for r in during), [(r.error_kind, r.error_message) for r in during if not r.ok]
        assert all(r.status is PlanStatus.SOLVED for r in during), [r.status for r in during]
        fallback = [r for r in during if r.samples_morphed == 0]
        assert fallback and all(r.samples_prior > 0 and r.map_version == -1 for r in fallback)
        assert {r.instance for r in fallback} == {"pA", "pB"}, "both planners fell back to the prior"

        t_restart = time.monotonic()
        system.start("s1")
        t_up = wait_for(lambda: system.alive_since("sampler", "s1", t_restart), 120, "sampler s1 back", system.procs)
        after = []
        while time.monotonic() < t_up + RECOVERY_BOUND_S + 5:
            t_sent, t_done, rep = _ask(client, easy_query, seed)
            seed += 1
            assert rep.ok and rep.status is PlanStatus.SOLVED, (rep.error_kind, rep.error_message)
            after.append((t_sent - t_up, t_done - t_up, rep.morphed_share, rep.instance))
            if rep.morphed_share > 0.9 and t_sent >= t_up:
                break
        recovered = [a for a in after if a[2] > 0.9 and a[0] >= 0]
        print(f"sampler restart: token at +{t_up - t_restart:.1f} s after exec; replies after token "
              f"(sent s, done s, morphed share, instance): {after}")
        assert recovered, f"morphed share never back above 0.9 after the restart: {after}"
        print(f"recovery {recovered[0][1]:.2f} s after the token (target {RECOVERY_S:g} s)")
        assert recovered[0][1] <= RECOVERY_BOUND_S, f"morphed share back above 0.9 only {recovered[0][1]:.2f} s after restart"
        # and both planners are fed again (each sees the current map from the new sampler's batches)
        v = max(system.version_at(p) for p in system.PLANNERS)
        wait_for(lambda: all(system.version_at(p) >= v for p in system.PLANNERS), 10, "both planners fed")
        for p in system.PLANNERS:
            s = wait_for(lambda p=p: (x := system.stats("planner", p)) and x.counters.get("errors_internal", 0) == 0
                         and x, 5, f"{p} stats")
            assert s.counters.get("thread_crashes", 0) == 0
