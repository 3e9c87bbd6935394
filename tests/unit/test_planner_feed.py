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


def test_a_later_trainer_epoch_is_newer_whatever_its_version(st):
    """A map-trainer restarted without its state counts from version 1 again under a later epoch."""
    st.accept(_q(0.5), M, 7, now=1.0, map_epoch=100)
    assert st.accept(_q(0.1), M, 1, now=1.5, hold_s=5.0, map_epoch=200) == (FeedOutcome.NEW_VERSION, 4)
    assert (st.version, st.epoch, len(st.bucket)) == (1, 200, 4)
    # the old epoch's version 7, still arriving from a sampler not yet swapped, is the older one now
    assert st.accept(_q(0.5), M, 7, now=2.0, hold_s=5.0, map_epoch=100) == (FeedOutcome.STALE, 0)
    assert st.accept(_q(0.1), M, 2, now=2.5, hold_s=5.0, map_epoch=200) == (FeedOutcome.NEW_VERSION, 4)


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


# -- the planner service's table of feeds, and what a request's reply says of them (no zenoh: the
# service is built on a stand-in session and given what its setup would have given it)

def _service(*extra: str):
    import argparse
    import threading
    from collections import deque

    from pdmp.robots import load_robot
    from pdmp_services.planner import PlannerService, register_args

    p = argparse.ArgumentParser()
    register_args(p)
    svc = PlannerService(p.parse_args(["--instance", "p1", "--defensive", "off", *extra]), session=object())
    svc.robots = {"panda": load_robot("panda")}
    svc.streams, svc.streams_lock = {}, threading.Lock()
    svc.scene_sources = {"divider": "divider"}
    svc.recent_share, svc.defensive = deque(maxlen=100), None
    svc._rate_t0, svc._rate_n, svc.in_flight, svc.in_flight_lock = 0.0, 0, 0, threading.Lock()
    svc.checkers, svc.checkers_lock = {}, threading.Lock()
    svc.jobs = __import__("queue").Queue()
    return svc


def test_silent_feeds_make_room_at_the_cap_but_live_ones_are_kept():
    import time

    from pdmp_services.planner import MAX_STREAMS

    svc = _service("--feed-silent-s", "2", "--feed-forget-s", "0")
    now = time.monotonic()
    for i in range(MAX_STREAMS):
        svc._stream("panda", f"m{i}").last_t = now - 10.0 - i  # stray one-batch feeds, long quiet
    assert svc._stream("panda", "cupboard") is not None  # the stalest stray one gave way
    assert ("panda", f"m{MAX_STREAMS - 1}") not in svc.streams and svc.counters.counts["feeds_forgotten"] == 1
    for st in svc.streams.values():
        st.last_t = now  # every feed live: a new one is refused, none is dropped
    assert svc._stream("panda", "lab") is None and len(svc.streams) == MAX_STREAMS


def test_a_feed_silent_past_the_forget_time_is_forgotten_with_its_gauges():
    import time

    svc = _service("--feed-silent-s", "1", "--feed-forget-s", "30")
    now = time.monotonic()
    svc._stream("panda", "divider").last_t = now
    svc._stream("panda", "stray").last_t = now - 20.0
    svc.update_gauges()
    assert {"feed_age_s_panda_stray", "feed_age_s_panda_divider"} <= set(svc.counters.gauges)
    assert svc.counters.gauges["feeds_silent"] == 1
    svc.streams[("panda", "stray")].last_t = now - 31.0
    svc.update_gauges()
    assert list(svc.streams) == [("panda", "divider")] and svc.counters.counts["feeds_forgotten"] == 1
    assert "feed_age_s_panda_stray" not in svc.counters.gauges and svc.counters.gauges["feeds_silent"] == 0


class _FakePlanner:
    """Stands in for a planner: draws from the bucket, while ``during`` runs (a map update arriving)."""

    def __init__(self, sampler, during, status):
        self.sampler, self.during, self.status = sampler, during, status

    def plan(self, start, goal, budget_s, stop=None):
        from pdmp.types import PlanResult

        self.stop = stop
        drawn = [self.sampler.sample() for _ in range(3)]
        self.during()
        drawn += [self.sampler.sample() for _ in range(3)]
        return PlanResult(status=self.status, path=np.zeros((0, len(start))), planner="fake",
                          samples_morphed=len(drawn), message="")


@pytest.mark.parametrize("change", [False, True])
def test_a_reply_names_the_map_version_its_samples_came_from(monkeypatch, change):
    import pdmp.planners
    from pdmp.protocol import PlanRequest
    from pdmp.types import PlanStatus

    svc = _service()
    dof = svc.robots["panda"].dof
    st = svc._stream("panda", "divider")
    st.accept(np.zeros((10, dof)), M, 3, now=1.0)
    during = (lambda: st.accept(np.zeros((10, dof)), M, 4, now=2.0)) if change else (lambda: None)
    monkeypatch.setattr(pdmp.planners, "make_planner", lambda name, checker, sampler, cfg:
                        _FakePlanner(sampler, during, PlanStatus.TIMEOUT))
    q = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])
    req = PlanRequest(request_id="r", robot="panda", start=q, goal=q + 0.1, scene="divider", budget_s=1.0, seed=1)
    rep = svc.handle(req, {("panda", "divider", 0.0): object()})
    assert rep.ok and rep.map_version == (4 if change else 3)
    assert ("changed from version 3 to 4" in rep.error_message) is change
    assert svc.counters.counts["requests_across_map_change"] == int(change)


def test_a_planner_error_is_a_typed_error_reply(monkeypatch):
    import pdmp.planners
    from pdmp.protocol import ErrorKind, PlanRequest
    from pdmp.types import PlanStatus

    svc = _service()
    monkeypatch.setattr(pdmp.planners, "make_planner", lambda name, checker, sampler, cfg:
                        _FakePlanner(sampler, lambda: None, PlanStatus.ERROR))
    q = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])
    req = PlanRequest(request_id="r", robot="panda", start=q, goal=q + 0.1, scene="divider", budget_s=1.0, seed=1)
    rep = svc.handle(req, {("panda", "divider", 0.0): object()})
    assert not rep.ok and rep.error_kind is ErrorKind.INTERNAL  # e.g. a path that failed the dense re-check


class _Query:
    key_expr = "pdmp/default/plan/p1"

    def __init__(self, replies):
        self.replies = replies

    def reply(self, key, payload):
        from pdmp.protocol import PlanReply, decode

        self.replies.append(decode(payload, PlanReply))

    def drop(self):
        pass


def test_stopping_answers_the_queued_requests_at_once_and_waits_for_threads_together(monkeypatch):
    import threading
    import time

    import pdmp_services.common as common
    from pdmp.protocol import ErrorKind, PlanRequest
    from pdmp_services.planner import _Job

    svc = _service()
    replies: list = []
    q = np.zeros(7)
    for i in range(3):
        svc.jobs.put(_Job(_Query(replies), PlanRequest(request_id=f"r{i}", robot="panda", start=q, goal=q), 0.0))
    # three workers busy with long plans: close() must neither wait 5 s for each nor leave the queue unanswered
    busy = threading.Event()
    for i in range(3):
        svc.start_thread(lambda: busy.wait(30), f"worker{i}")
    monkeypatch.setattr(common, "JOIN_TIMEOUT_S", 0.5)
    t0 = time.monotonic()
    svc.close()
    took = time.monotonic() - t0
    busy.set()
    assert sorted(r.request_id for r in replies) == ["r0", "r1", "r2"]
    assert all(r.error_kind is ErrorKind.SHUTTING_DOWN for r in replies)
    assert took < 5.0  # one shared deadline (0.5 s here); the old 5 s per thread took 15 s


def test_a_request_its_client_gave_up_on_is_not_planned(monkeypatch):
    import threading
    import time

    import pdmp.planners
    from pdmp.protocol import ErrorKind, PlanRequest
    from pdmp.types import PlanStatus
    from pdmp_services.planner import _Job

    svc = _service()
    planned: list = []
    monkeypatch.setattr(pdmp.planners, "make_planner", lambda name, checker, sampler, cfg:
                        _FakePlanner(sampler, lambda: planned.append(1), PlanStatus.TIMEOUT))
    monkeypatch.setattr(svc, "_shared_checker", lambda robot, scene, margin: type("C", (), {"clone": lambda self: object()})())
    replies: list = []
    q = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])
    now = time.monotonic()
    for rid, wait, queued in (("gone", 5.0, 6.0), ("live", 5.0, 1.0), ("unsaid", 0.0, 100.0)):
        req = PlanRequest(request_id=rid, robot="panda", start=q, goal=q + 0.1, scene="divider", budget_s=0.5,
                          seed=1, wait_s=wait)
        svc.jobs.put(_Job(_Query(replies), req, now - queued))
    t = threading.Thread(target=svc._worker)
    t.start()
    deadline = time.monotonic() + 20
    while len(replies) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    svc.stop.set()
    t.join(5)
    by = {r.request_id: r for r in replies}
    assert by["gone"].error_kind is ErrorKind.BUSY and "not planned" in by["gone"].error_message
    assert by["live"].ok and by["unsaid"].ok and len(planned) == 2  # no wait given: planned, as before
    assert svc.counters.counts["requests_expired"] == 1


@pytest.mark.parametrize("planner, looks", [("rrtc", 20), ("ompl-rrtc", 0)])
def test_a_request_planning_when_the_service_stops_is_answered_resendable(planner, looks):
    """The planners poll the service's stop event: a shutdown ends a running search at once with a typed
    ``shutting_down`` reply (the client resends it elsewhere) instead of no reply at all. On the wire
    it is a typed error (status ``error``), as every client of schema 1 reads it."""
    from pdmp.inprocess import resolve_query
    from pdmp.protocol import ErrorKind, PlanReply, PlanRequest, decode, encode
    from pdmp.scenes import get_scene
    from pdmp.types import PlanStatus

    svc = _service()
    svc._get_scene = get_scene
    checker = svc._shared_checker("panda", "divider", 0.0).clone()
    s, g = resolve_query(checker.scene, svc.robots["panda"], checker)
    assert not checker.motion_valid(s, g)  # no direct edge: the search itself must notice the stop
    from planner_toys import StopAfter

    svc.stop = stop = StopAfter(looks)  # rrtc: a few iterations in; OMPL's first look is before its first slice
    req = PlanRequest(request_id="r", robot="panda", start=s, goal=g, scene="divider", budget_s=600.0, seed=1,
                      planner=planner)
    rep = svc.handle(req, {("panda", "divider", 0.0): checker})
    assert rep.status is PlanStatus.ERROR and rep.error_kind is ErrorKind.SHUTTING_DOWN and len(rep.path) == 0
    assert "is stopping" in rep.error_message and "cancelled" in rep.error_message
    assert "safe to resend" in rep.error_message and stop.looks > looks
    assert decode(encode(rep), PlanReply).status is PlanStatus.ERROR
    assert rep.iterations >= (10 if planner == "rrtc" else 0)
    assert rep.planning_time < 60  # not the 600 s budget (a hang guard, not a speed goal)


def test_margin_per_request_is_at_least_the_services_and_checkers_stay_bounded():
    """A request's ``margin`` raises the clearance above the service's ``--margin`` (never below it),
    in whole millimetres; the (robot, scene, margin) checkers are kept in bounded LRU caches."""
    from pdmp.protocol import PlanRequest
    from pdmp.scenes import get_scene
    from pdmp.types import PlanStatus
    from pdmp_services.planner import CHECKERS_CACHED, effective_margin

    assert effective_margin(0.0, None) == 0.0 and effective_margin(0.02, None) == 0.02
    assert effective_margin(0.02, 0.0) == 0.02  # the service's is the least
    assert effective_margin(0.0, 0.0101) == 0.011 and effective_margin(0.0, 0.011) == 0.011
    svc = _service("--margin", "0.005")
    svc._get_scene = get_scene
    q = np.asarray(get_scene("divider", "panda").start, dtype=float)  # free at contact, 5 mm from the divider
    local: dict = {}
    for i in range(CHECKERS_CACHED + 4):
        req = PlanRequest(request_id=f"r{i}", robot="panda", start=q, goal=q, scene="divider", budget_s=1.0,
                          seed=1, margin=0.1 + i / 1000)
        rep = svc.handle(req, local)
        assert rep.ok and rep.margin == pytest.approx(0.1 + i / 1000), rep
    cap = 1 + CHECKERS_CACHED  # one served (robot, scene) at one margin, plus the extra margins
    assert svc.checkers_cap == cap and len(local) == cap and len(svc.checkers) == cap
    req = PlanRequest(request_id="big", robot="panda", start=q, goal=q, scene="divider", budget_s=1.0, seed=1,
                      margin=1.0)
    rep = svc.handle(req, local)
    assert rep.ok and rep.status is PlanStatus.INVALID_START and "1 m margin" in rep.error_message, rep


def test_a_feed_first_heard_without_an_epoch_takes_it_up_at_the_same_version(st):
    """A planner fed by a sampler of before epochs holds (0, v); the same version with its epoch
    (an upgraded sampler) is no change, but later versions then compare by epoch."""
    st.accept(_q(0.5), M, 5, now=1.0)
    assert st.accept(_q(0.5), M, 5, now=1.5, map_epoch=100) == (FeedOutcome.PUSHED, 0)
    assert st.epoch == 100
    # the trainer restarted without its state: version 1 of a later epoch replaces version 5
    assert st.accept(_q(0.1), M, 1, now=2.0, hold_s=5.0, map_epoch=200) == (FeedOutcome.NEW_VERSION, 8)


def test_a_pose_goal_is_planned_to_a_valid_ik_solution_or_answered_why_not():
    """A request with ``goal_pose`` (and no goal) is planned to the collision-free IK solution nearest
    its start; an unreachable pose is an ``invalid_goal`` reply saying so, an unknown frame a typed
    ``bad_configuration`` error; both are counted."""
    import pinocchio as pin
    from pdmp.protocol import ErrorKind, PlanRequest, decode, encode
    from pdmp.scenes import get_scene
    from pdmp.types import PlanStatus, PoseGoal

    svc = _service()
    svc._get_scene = get_scene
    robot, sc = svc.robots["panda"], get_scene("divider", "panda")
    start = np.asarray(sc.start, dtype=float)
    pose = robot.pose_goal(np.asarray(sc.goal))
    local: dict = {}

    def ask(rid, goal_pose, budget=60.0):
        req = PlanRequest(request_id=rid, robot="panda", start=start, goal=np.zeros(0), scene="divider",
                          budget_s=budget, seed=3, planner="rrtc", sampler="uniform", goal_pose=goal_pose)
        return svc.handle(decode(encode(req), PlanRequest), local)  # as it comes off the wire

    rep = ask("ok", pose)
    assert rep.ok and rep.status is PlanStatus.SOLVED, rep
    np.testing.assert_allclose(rep.path[0], start)
    M = robot.frame_placement(robot.space.normalize(rep.path[-1]))  # the path ends at the pose
    assert np.linalg.norm(M.translation - pose.position) <= pose.position_tolerance
    assert np.linalg.norm(pin.log3(pin.Quaternion(pose.orientation).toRotationMatrix().T @ M.rotation)) <= 1e-2
    assert "IK: " in rep.error_message and "valid solution" in rep.error_message  # the IK account, in the message
    far = ask("far", PoseGoal([3.0, 0.0, 0.5]), budget=0.5)
    assert far.ok and far.status is PlanStatus.INVALID_GOAL and "out of reach" in far.error_message, far
    assert len(far.path) == 0 and far.planning_time > 0  # the IK's time is the request's
    bad = ask("frame", PoseGoal([0.5, 0.0, 0.5], frame="no_such_link"))
    assert bad.error_kind is ErrorKind.BAD_CONFIGURATION and "no_such_link" in bad.error_message
    assert svc.counters.counts["ik_solved"] == 1 and svc.counters.counts["ik_unreachable"] == 1


def test_a_seeded_uniform_request_gets_the_same_simplified_path_every_time():
    """The service simplifies by default; the simplification draws from the request's seed, so a repeated
    uniform request is answered with the same path, whatever the process ran in between."""
    from pdmp.protocol import PlanRequest
    from pdmp.scenes import get_scene

    svc = _service()
    svc._get_scene = get_scene
    sc = get_scene("divider", "panda")

    def ask(rid, planner="rrtc"):
        req = PlanRequest(request_id=rid, robot="panda", start=np.asarray(sc.start), goal=np.asarray(sc.goal),
                          scene="divider", budget_s=30.0, seed=5, planner=planner, sampler="uniform")
        assert req.simplify
        return svc.handle(req, {})

    first = ask("a")
    assert first.ok and first.status.value == "solved" and len(first.path) > 2, first
    assert ask("b", planner="ompl-rrtc").ok  # OMPL draws from its process-wide random stream meanwhile
    again = ask("c")
    np.testing.assert_array_equal(again.path, first.path)


def test_a_pose_goals_ik_time_comes_out_of_the_planners_budget_and_into_planning_time(monkeypatch):
    import pdmp.planners
    from pdmp.protocol import PlanRequest
    from pdmp.scenes import get_scene
    from pdmp.types import PlanResult, PlanStatus

    seen = {}

    class Capture:
        def plan(self, start, goal, budget_s, stop=None):
            seen.update(goal=goal, budget=budget_s)
            return PlanResult(status=PlanStatus.TIMEOUT, path=np.zeros((0, len(start))), planner="fake",
                              planning_time=0.5)

    monkeypatch.setattr(pdmp.planners, "make_planner", lambda name, checker, sampler, cfg: Capture())
    svc = _service()
    svc._get_scene = get_scene
    robot, sc = svc.robots["panda"], get_scene("divider", "panda")
    req = PlanRequest(request_id="r", robot="panda", start=np.asarray(sc.start), goal=np.zeros(0), scene="divider",
                      budget_s=4.0, seed=1, goal_pose=robot.pose_goal(np.asarray(sc.goal)))
    rep = svc.handle(req, {})
    assert rep.ok and seen["goal"].ndim == 2 and seen["goal"].shape[1] == robot.dof  # rrtc: the IK solutions, a set
    assert len(seen["goal"]) > 1
    ik_s = rep.planning_time - 0.5  # the reply's planning time is the planner's plus the IK's
    assert ik_s > 0 and seen["budget"] == pytest.approx(4.0 - ik_s, abs=1e-6)
    from dataclasses import replace

    svc.handle(replace(req, planner="ompl-rrtc"), {})
    assert seen["goal"].shape == (robot.dof,)  # a planner without goal sets: the solution nearest the start


def test_a_request_asking_for_timing_gets_its_path_timed_or_told_why_not(monkeypatch):
    """``timing`` on a request: the solved path comes back with its trajectory (on the checked segments,
    every sample valid); a failed timing still returns the path, saying why, and is counted."""
    from pdmp.errors import ConfigurationError
    from pdmp.protocol import PlanReply, PlanRequest, decode, encode
    from pdmp.scenes import get_scene
    from pdmp.trajectory import TimingConfig

    svc = _service()
    svc._get_scene = get_scene
    checker = svc._shared_checker("panda", "divider", 0.0).clone()
    q = np.asarray(get_scene("divider", "panda").start, dtype=float)
    goal = q + np.r_[0.05, np.zeros(6)]  # a free straight move: the path is that edge
    assert checker.motion_valid(q, goal)
    local = {("panda", "divider", 0.0): checker}
    req = PlanRequest(request_id="t", robot="panda", start=q, goal=goal, scene="divider", budget_s=10.0, seed=1,
                      sampler="uniform", timing=TimingConfig(mode="stop", dt=0.005))
    rep = decode(encode(svc.handle(decode(encode(req), PlanRequest), local)), PlanReply)
    tr = rep.trajectory
    assert rep.ok and tr is not None and tr.mode == "stop" and tr.duration > 0
    np.testing.assert_allclose(tr.q[0], q)
    np.testing.assert_allclose(tr.q[-1], rep.path[-1])
    assert checker.is_valid_batch(tr.q).all() and tr.t[1] - tr.t[0] == pytest.approx(0.005)
    assert svc.counters.counts["timed_stop"] == 1

    for n, exc in enumerate((ConfigurationError("Ruckig says no"), AssertionError("a library's own assert")), 1):
        def refuse(*a, exc=exc, **k):
            raise exc

        monkeypatch.setattr("pdmp.trajectory.time_parameterize", refuse)
        rep = svc.handle(req, local)
        assert rep.ok and len(rep.path) and rep.trajectory is None and f"timing failed: {exc}" in rep.error_message
        assert svc.counters.counts["timing_failures"] == n
