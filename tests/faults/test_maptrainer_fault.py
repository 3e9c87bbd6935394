"""Map-trainer SIGKILLed and restarted: the sampler keeps morphing with the last good map meanwhile;
the restarted trainer resumes from its persisted state (``--state-dir``), re-announces that version
(which the sampler ignores as not newer), and on new points publishes a strictly newer version that
reaches the sampler and the planners."""

from __future__ import annotations

import time

import pytest
import zenoh
from faultlib import KEYS, SCENE, FaultSystem, training_points, wait_for
from pdmp.protocol import MapWeights, decode
from pdmp_services.client import PlannerClient

pytestmark = [pytest.mark.faults, pytest.mark.integration]


def _sampler_version(system: FaultSystem) -> int:
    s = system.stats("sampler", "s1")
    return int(s.info.get(f"map_{SCENE}", "0")) if s is not None else 0


def test_map_trainer_killed_sampler_keeps_map_restart_resumes_and_publishes_newer(system: FaultSystem, easy_query):
    v = _sampler_version(system)
    assert v >= 1
    persisted = system.state_dir / f"{SCENE}.json"
    assert persisted.exists(), "the trainer persisted its latest map"
    system.kill("mt")
    t_kill = time.time()
    # with the trainer gone the sampler keeps morphing with map v, and the planners keep using it
    before = system.fresh_stats("sampler", "s1").counters.get("configs_morphed", 0)
    time.sleep(1.5)
    s = system.fresh_stats("sampler", "s1", after=t_kill + 1.0)
    assert s.info.get(f"map_{SCENE}") == str(v)
    assert s.counters.get("configs_morphed", 0) > before, "sampler stopped morphing without its trainer"
    with PlannerClient(system.session, namespace="faults", grace=10.0) as client:
        rep = client.plan("panda", SCENE, *easy_query, planner="rrtstar", budget=0.3, seed=1)
        assert rep.ok and rep.map_version == v and rep.morphed_share > 0.5

        sub = system.session.declare_subscriber(KEYS.maps(SCENE), zenoh.handlers.RingChannel(16))
        try:
            system.start("mt")
            # resumed: it announces the persisted version again (late joiners and running samplers)
            def announced(min_v):
                def f():
                    while (x := sub.try_recv()) is not None:
                        m = decode(x.payload.to_bytes(), MapWeights)
                        if m.version >= min_v:
                            return m
                    return None
                return f

            m = wait_for(announced(v), 120, "the restarted trainer to announce its resumed map", system.procs)
            assert m.version == v and m.trainer == "mt"
            st = wait_for(lambda: (x := system.stats("map-trainer", "mt")) and x.stamp > t_kill
                          and x.gauges.get(f"version_{SCENE}") == v and x, 30, "trainer stats", system.procs)
            assert st.gauges.get(f"points_{SCENE}", 0) == 0  # resumed from the map, not from old points
            wait_for(lambda: (x := system.stats("sampler", "s1")) and x.counters.get("weights_stale", 0) >= 1, 10,
                     "sampler to ignore the re-announced (not newer) version", system.procs)
            assert _sampler_version(system) == v
            # new data: the resumed trainer warm-starts and publishes v + 1
            for blob in training_points(seed=5):
                system.session.put(KEYS.points(SCENE), blob, congestion_control=zenoh.CongestionControl.BLOCK)
            m2 = wait_for(announced(v + 1), 120, "a newer map version from the restarted trainer", system.procs)
            assert m2.version == v + 1
        finally:
            sub.undeclare()
        wait_for(lambda: _sampler_version(system) == v + 1, 30, "sampler hot swap to v+1", system.procs)
        wait_for(lambda: all(system.version_at(p) == v + 1 for p in system.PLANNERS), 30,
                 "planners fed v+1", system.procs)
        rep = client.plan("panda", SCENE, *easy_query, planner="rrtstar", budget=0.3, seed=2)
        assert rep.ok and rep.map_version == v + 1
    # the persisted state follows
    reps = [decode(r.ok.payload.to_bytes(), MapWeights) for r in system.session.get(KEYS.maps_all, timeout=5.0)
            if r.ok is not None]
    assert [r.version for r in reps] == [v + 1]
