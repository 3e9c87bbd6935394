"""The services over real zenoh on loopback (tcp/127.0.0.1, multicast scouting off), each service a
separate process (``python -m pdmp_services.cli serve ...``, own process group, always killed).

The test process itself is the zenoh router; services run in client mode against it. Weights are
published by the test (a small untrained-but-valid occupancy net: morphing only needs a valid map),
except in the map-trainer test where a sensor process feeds a real trainer process.
"""

from __future__ import annotations

import time
import uuid

import msgpack
import numpy as np
import pytest
import torch
import zenoh
from pdmp.occupancy import OccupancyNet, map_to_bytes
from pdmp.protocol import (
    SCHEMA_VERSION,
    ErrorKind,
    Keys,
    MapWeights,
    PlanReply,
    PlanRequest,
    PointBatch,
    SampleBatch,
    SampleTag,
    decode,
    encode,
)
from pdmp.types import PlanStatus
from pdmp_services.client import PlannerClient, PlanRequestError
from pdmp_services.demo import ProcessGroup, StatsWatcher, demo_query, free_port, loopback_session

pytestmark = pytest.mark.integration

NS = "itest"
KEYS = Keys(NS)
ROBOT, SCENE = "panda", "divider"


def _zflags(ep: str) -> list[str]:
    return ["--mode", "client", "--connect", ep, "--no-multicast-scouting", "--namespace", NS, "--stats-period", "0.3"]


def _weights(version: int, seed: int = 0) -> bytes:
    torch.manual_seed(seed)
    net = OccupancyNet((-1.0, -1.0, -0.2), (1.0, 1.0, 1.5), hidden=(16, 16))
    return encode(MapWeights(map_id=SCENE, version=version, weights=map_to_bytes(net), metrics={"accuracy": 0.5}))


def _wait(cond, timeout: float, what: str, procs: ProcessGroup | None = None):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        if procs is not None:
            for name, p in procs.procs.items():
                assert p.poll() is None, f"{name} exited ({p.returncode}):\n{procs.log_text(name)[-3000:]}"
        time.sleep(0.1)
    logs = "" if procs is None else "\n".join(f"--- {n}\n{procs.log_text(n)[-1500:]}" for n in procs.procs)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{logs}")


def _stats(watcher: StatsWatcher, service: str, instance: str | None = None):
    for s in watcher.of(service):
        if instance is None or s.instance == instance:
            return s
    return None


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """Router (this process), a sampler and planner ``pA`` (one worker, queue of one)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = loopback_session(ep, mode="router", listen=True)
    procs = ProcessGroup(tmp_path_factory.mktemp("logs"))
    watcher = None
    pubs = []
    try:
        procs.start("sampler", ["serve", "sampler", *_zflags(ep), "--robots", ROBOT, "--scenes", SCENE,
                                "--threads", "1", "--batch", "256", "--max-rate", "20000", "--instance", "s1"])
        procs.start("pA", ["serve", "planner", *_zflags(ep), "--robots", ROBOT, "--scenes", SCENE, "--warm",
                           "--concurrency", "1", "--queue", "1", "--instance", "pA", "--feed-silent-s", "1"])
        watcher = StatsWatcher(router, KEYS)
        maps_pub = router.declare_publisher(KEYS.maps(SCENE), congestion_control=zenoh.CongestionControl.BLOCK)
        pubs.append(maps_pub)
        _wait(lambda: _stats(watcher, "planner", "pA") and _stats(watcher, "sampler", "s1"), 90, "services up", procs)
        yield {"ep": ep, "router": router, "procs": procs, "watcher": watcher, "maps_pub": maps_pub}
    finally:
        for p in pubs:
            p.undeclare()
        if watcher is not None:
            watcher.close()
        procs.stop_all(timeout=10)
        router.close()


@pytest.fixture(scope="module")
def query():
    return demo_query(SCENE, ROBOT, seed=1)


def _version_seen(watcher, instance: str, v: int) -> bool:
    s = _stats(watcher, "planner", instance)
    return s is not None and s.gauges.get(f"version_{ROBOT}_{SCENE}", 0) >= v


def test_request_answered_with_morphed_samples_then_new_version(system, query):
    w, procs = system["watcher"], system["procs"]
    system["maps_pub"].put(_weights(1))
    _wait(lambda: _version_seen(w, "pA", 1), 60, "planner pA to see map v1", procs)
    _wait(lambda: (s := _stats(w, "sampler", "s1")).counters.get("configs_morphed", 0) > 0
          and s.info.get(f"map_{SCENE}") == "1", 10, "sampler stats to show v1 morphing", procs)
    with PlannerClient(system["router"], namespace=NS) as client:
        assert "pA" in client.wait_for_planners(1, timeout=10)
        rep = client.plan(ROBOT, SCENE, *query, planner="rrtc", budget=10.0, seed=3)
        assert rep.ok and rep.instance == "pA" and rep.request_id
        assert rep.samples_morphed > 0 and rep.map_version == 1 and rep.map_id == SCENE
        res = rep.to_result()
        if res.solved:
            np.testing.assert_allclose(res.path[0], query[0], atol=1e-6)
            np.testing.assert_allclose(res.path[-1], query[1], atol=1e-6)
        # new weights: the version the planner sees changes
        system["maps_pub"].put(_weights(2, seed=1))
        _wait(lambda: _version_seen(w, "pA", 2), 30, "planner pA to see map v2", procs)
        rep = client.plan(ROBOT, SCENE, *query, planner="rrtc", budget=10.0, seed=4)
        assert rep.ok and rep.map_version == 2
        # uniform sampler mode uses no morphed samples
        rep = client.plan(ROBOT, SCENE, *query, planner="rrtc", budget=10.0, seed=4, sampler="uniform")
        assert rep.ok and rep.samples_morphed == 0 and rep.map_version == -1


def _mid_batch(map_id: str, version: int, n: int = 8) -> bytes:
    """A valid morphed batch of ``n`` configurations at the middle of the joint box."""
    from pdmp.robots import load_robot

    sp = load_robot(ROBOT).space
    Q = np.tile((sp.lower + sp.upper) / 2, (n, 1)).astype(np.float32)
    return encode(SampleBatch(robot=ROBOT, map_id=map_id, map_version=version, source=SampleTag.MORPHED, configs=Q,
                              seq=1, sampler="test", stamp=time.time()))


def test_bucket_keeps_one_map_version_and_a_quiet_feed_is_reported(system):
    """After v2 (the test above) pA had flushed v1's held samples; a v1 batch now is dropped as stale,
    and a version far ahead sent once rules for the hold only. A feed that delivers once and then
    nothing is reported silent (``--feed-silent-s 1``), then back."""
    router, w, procs = system["router"], system["watcher"], system["procs"]
    _wait(lambda: _version_seen(w, "pA", 2), 30, "map v2 at pA", procs)
    c = _stats(w, "planner", "pA").counters
    assert c.get("map_version_changes", 0) >= 2 and c.get("sample_configs_flushed", 0) > 0, c
    stale0 = c.get("sample_batches_stale", 0)
    router.put(KEYS.samples(ROBOT, SCENE), _mid_batch(SCENE, 1))
    _wait(lambda: _stats(w, "planner", "pA").counters.get("sample_batches_stale", 0) > stale0, 10,
          "the v1 batch counted stale", procs)
    assert _stats(w, "planner", "pA").gauges.get(f"version_{ROBOT}_{SCENE}") == 2
    # a batch far ahead, once: it holds the sampler's v2 off for VERSION_HOLD_S (5 s), not for ever
    router.put(KEYS.samples(ROBOT, SCENE), _mid_batch(SCENE, 10**9))
    _wait(lambda: _stats(w, "planner", "pA").gauges.get(f"version_{ROBOT}_{SCENE}") == 10**9, 10,
          "the stray version taken", procs)
    _wait(lambda: _version_seen(w, "pA", 2) and _stats(w, "planner", "pA").gauges[f"version_{ROBOT}_{SCENE}"] == 2,
          20, "v2 back after the hold", procs)

    router.put(KEYS.samples(ROBOT, "quiet"), _mid_batch("quiet", 1))
    _wait(lambda: _stats(w, "planner", "pA").gauges.get("feeds_silent", 0) >= 1, 15, "the quiet feed reported", procs)
    g = _stats(w, "planner", "pA").gauges
    assert g[f"feed_age_s_{ROBOT}_quiet"] > 1.0 and g[f"feed_age_s_{ROBOT}_{SCENE}"] < 1.0, g
    assert f"no sample batch for {ROBOT}/quiet" in procs.log_text("pA")
    router.put(KEYS.samples(ROBOT, "quiet"), _mid_batch("quiet", 1))
    # (the gauge drops to 0 for only a second before the feed is quiet again: the log line is the record)
    _wait(lambda: f"sample batches for {ROBOT}/quiet arrive again" in procs.log_text("pA"), 15,
          "the quiet feed reported back", procs)


def test_request_stats_reports_every_service_and_the_quiet_feed(system, capsys):
    """``pdmp request stats`` hears pA and s1; the quiet feed of the test above is pA's problem (exit 3),
    and an older map sent to the sampler becomes its problem."""
    import json

    from pdmp_services.cli import main

    # the test above fed the quiet feed last: wait until pA's own stats call it silent again
    _wait(lambda: _stats(system["watcher"], "planner", "pA").gauges.get(f"feed_age_s_{ROBOT}_quiet", 0.0) > 1.0,
          20, "the quiet feed silent again", system["procs"])
    rc = main(["request", "stats", "--json", "--wait", "1.5", "--mode", "client", "--connect", system["ep"],
               "--no-multicast-scouting", "--namespace", NS])
    got = {(d["service"], d["instance"]): d for d in json.loads(capsys.readouterr().out)}
    assert {("planner", "pA"), ("sampler", "s1")} <= set(got), list(got)
    assert rc == 3 and any(f"{ROBOT}_quiet" in p for p in got[("planner", "pA")]["problems"])
    assert got[("sampler", "s1")]["problems"] == [] and got[("planner", "pA")]["gauges"]["feed_silent_s"] == 1.0
    rc = main(["request", "stats", "--service", "sampler", "--wait", "1.5", "--mode", "client",
               "--connect", system["ep"], "--no-multicast-scouting", "--namespace", NS])
    out = capsys.readouterr().out
    assert rc == 0 and out.startswith("sampler/s1") and "planner/" not in out and "PROBLEM" not in out
    rc = main(["request", "stats", "--wait", "0.5", "--mode", "client", "--connect", system["ep"],
               "--no-multicast-scouting", "--namespace", "nobody-here"])
    assert rc == 1 and "no service published stats" in capsys.readouterr().err
    # a container's healthcheck (docker/compose.yaml): one instance only
    zf = ["--mode", "client", "--connect", system["ep"], "--no-multicast-scouting", "--namespace", NS]
    rc = main(["request", "stats", "--service", "planner", "--instance", "pA", "--wait", "1.5", *zf])
    out = capsys.readouterr().out
    assert rc == 3 and out.startswith("planner/pA") and f"{ROBOT}_quiet" in out
    rc = main(["request", "stats", "--service", "planner", "--instance", "pZ", "--wait", "0.8", *zf])
    assert rc == 1 and "no planner pZ published stats" in capsys.readouterr().err
    # a map older than the installed v2 (a trainer restarted without its state): ignored, and said so
    system["maps_pub"].put(_weights(1, seed=3))
    w, procs = system["watcher"], system["procs"]
    _wait(lambda: _stats(w, "sampler", "s1").counters.get("weights_older", 0) >= 1, 10, "the older map counted", procs)
    assert "ignored map divider version 1" in procs.log_text("sampler")
    assert _stats(w, "sampler", "s1").info.get(f"map_{SCENE}") == "2"
    rc = main(["request", "stats", "--service", "sampler", "--wait", "1.5", "--mode", "client",
               "--connect", system["ep"], "--no-multicast-scouting", "--namespace", NS])
    assert rc == 3 and "PROBLEM   ignored 1 map(s) older" in capsys.readouterr().out


def _garbage_samples(dof: int) -> list[bytes]:
    good = SampleBatch(robot=ROBOT, map_id=SCENE, map_version=9, source=SampleTag.MORPHED,
                       configs=np.zeros((8, dof), np.float32))
    raw = msgpack.unpackb(encode(good), raw=False)
    out = [np.random.default_rng(0).bytes(300), encode(good)[:-7], b""]
    d = dict(raw, v=SCHEMA_VERSION + 5)
    out.append(msgpack.packb(d, use_bin_type=True))
    bad_dof = SampleBatch(robot=ROBOT, map_id=SCENE, map_version=9, source=SampleTag.MORPHED,
                          configs=np.zeros((8, dof + 2), np.float32))
    out.append(encode(bad_dof))
    d = dict(raw)
    d["configs"] = dict(raw["configs"], data=np.full(8 * dof, np.nan, np.float32).tobytes())
    out.append(msgpack.packb(d, use_bin_type=True))
    d = dict(raw)
    d["configs"] = dict(raw["configs"], shape=[10**6, 10**6])
    out.append(msgpack.packb(d, use_bin_type=True))
    far = SampleBatch(robot=ROBOT, map_id=SCENE, map_version=9, source=SampleTag.MORPHED,
                      configs=np.full((8, dof), 50.0, np.float32))
    out.append(encode(far))
    return out


def test_every_service_survives_garbage(system, query):
    router, w, procs = system["router"], system["watcher"], system["procs"]
    system["maps_pub"].put(_weights(2, seed=1))  # idempotent: stale/duplicate versions are ignored
    _wait(lambda: _version_seen(w, "pA", 2), 30, "map v2", procs)
    before_p = dict(_stats(w, "planner", "pA").rejected)
    before_s = dict(_stats(w, "sampler", "s1").rejected)
    before_drops = {k: v for k, v in _stats(w, "planner", "pA").counters.items() if k.startswith("dropped_")}
    # samples key (planner)
    garbage = _garbage_samples(7)
    for g in garbage:
        router.put(KEYS.samples(ROBOT, SCENE), g)
    # maps key (sampler): random bytes, a valid envelope with a garbage blob, NaN metrics, wrong version
    bad_blob = encode(MapWeights(map_id=SCENE, version=50, weights=b"\x93garbage"))
    nan_metrics = msgpack.unpackb(_weights(51), raw=False)
    nan_metrics["metrics"] = {"accuracy": float("nan")}
    wrong_v = dict(msgpack.unpackb(_weights(52), raw=False), v=0)
    for g in (np.random.default_rng(1).bytes(999), bad_blob, msgpack.packb(nan_metrics, use_bin_type=True),
              msgpack.packb(wrong_v, use_bin_type=True)):
        system["maps_pub"].put(g)
    # plan queryable: every query gets exactly one typed reply
    key = KEYS.plan("pA")

    def ask(payload: bytes) -> list[PlanReply]:
        return [decode(r.ok.payload.to_bytes(), PlanReply) for r in router.get(key, payload=payload, timeout=15.0)
                if r.ok is not None]

    for junk in (np.random.default_rng(2).bytes(200), b"", msgpack.packb({"v": 1, "type": "PlanRequest"})):
        reps = ask(junk)
        assert len(reps) == 1 and reps[0].error_kind is ErrorKind.MALFORMED
    start, goal = query

    def req(**kw):
        d = dict(request_id=uuid.uuid4().hex, robot=ROBOT, scene=SCENE, start=start, goal=goal, budget_s=2.0)
        d.update(kw)
        return encode(PlanRequest(**d))

    cases = [
        (req(robot="ur5", start=start[:6], goal=goal[:6]), ErrorKind.UNKNOWN_ROBOT),
        (req(scene="nowhere"), ErrorKind.UNKNOWN_SCENE),
        (req(planner="teleport"), ErrorKind.UNKNOWN_PLANNER),
        (req(start=start[:5], goal=goal[:5]), ErrorKind.BAD_CONFIGURATION),
        (req(start=np.full(7, 9.0)), ErrorKind.BAD_CONFIGURATION),
        (req(scene="", scene_inline={"name": "x", "obstacles": [{"name": "m", "shape": "mesh", "mesh": "/etc/passwd"}]}),
         ErrorKind.UNKNOWN_SCENE),
    ]
    for payload, kind in cases:
        reps = ask(payload)
        assert len(reps) == 1 and reps[0].error_kind is kind, (kind, reps)
    # rejections are counted in the published stats; the good map survived
    n_bad_samples = len(garbage)

    last: list = []

    def counted():
        p, s = _stats(w, "planner", "pA"), _stats(w, "sampler", "s1")
        dp = p.rejected.get("on_samples", 0) - before_p.get("on_samples", 0)
        # under load the bounded samples inbox may drop the oldest payloads (the sampler keeps
        # publishing): those are counted as drops, not rejections, and still lost to nobody's crash
        drops = sum(v - before_drops.get(k, 0) for k, v in p.counters.items() if k.startswith("dropped_"))
        dq = p.rejected.get("on_plan", 0) - before_p.get("on_plan", 0)
        ds = s.rejected.get("on_maps", 0) - before_s.get("on_maps", 0)
        last[:] = [dp, drops, dq, ds]
        return dp + drops >= n_bad_samples and dp >= 1 and dq >= 3 and ds >= 3 and (dp, dq, ds)

    try:
        _wait(counted, 60, "rejections in stats", procs)
    except AssertionError as exc:
        raise AssertionError(f"(rejected on samples, dropped, rejected on plan, rejected on maps) = {last}, "
                             f"expected >= ({n_bad_samples} together, 3, 3)\n{exc}") from None
    p = _stats(w, "planner", "pA")
    assert p.rejected.get("bad_version", 0) >= 1 and p.rejected.get("bad_dof", 0) >= 1
    assert p.rejected.get("not_finite", 0) >= 1 and p.rejected.get("out_of_limits", 0) >= 1
    assert _stats(w, "sampler", "s1").rejected.get("bad_weights", 0) >= 1
    assert _stats(w, "sampler", "s1").info.get(f"map_{SCENE}") == "2"  # kept the last good map
    # valid traffic continues
    with PlannerClient(router, namespace=NS) as client:
        rep = client.plan(ROBOT, SCENE, start, goal, budget=10.0, seed=5, instance="pA")
        assert rep.ok and rep.map_version == 2 and rep.samples_morphed > 0
        with pytest.raises(PlanRequestError) as ei:
            client.plan(ROBOT, "nowhere", start, goal, budget=1.0, instance="pA")
        assert ei.value.kind is ErrorKind.UNKNOWN_SCENE
    for name, proc in procs.procs.items():
        assert proc.poll() is None, f"{name} died"


def test_busy_overflow_is_answered_not_dropped(system, query):
    """pA runs one request and queues one: a third concurrent one gets a typed busy reply."""
    router = system["router"]
    start, goal = query
    payloads = [encode(PlanRequest(request_id=f"busy-{i}", robot=ROBOT, scene=SCENE, start=start, goal=goal,
                                   planner="rrtstar", budget_s=1.5, seed=i)) for i in range(4)]
    handlers = [router.get(KEYS.plan("pA"), payload=p, timeout=20.0) for p in payloads]
    replies = []
    for h in handlers:
        got = [decode(r.ok.payload.to_bytes(), PlanReply) for r in h if r.ok is not None]
        assert len(got) == 1  # exactly one reply each, none dropped
        replies.append(got[0])
    kinds = [r.error_kind for r in replies]
    # one runs, at most one waits (when the worker took the first before the second arrived): the rest are busy
    assert ErrorKind.BUSY in kinds and 1 <= kinds.count(ErrorKind.NONE) <= 2, kinds
    assert set(kinds) <= {ErrorKind.BUSY, ErrorKind.NONE}, kinds
    assert sorted(r.request_id for r in replies) == [f"busy-{i}" for i in range(4)]


def test_a_resent_request_gets_the_time_left_not_its_whole_budget(system, query, monkeypatch):
    """After a ``shutting_down`` (or busy) reply the client resends with what is left of its wait, so the
    second planner does not plan past the moment the client gives up."""
    with PlannerClient(system["router"], namespace=NS, grace=2.0) as client:
        assert "pA" in client.wait_for_planners(1, timeout=10)
        sent: list[PlanRequest] = []
        real = client._query

        def first_one_stopping(inst, payload, timeout):
            req = decode(payload, PlanRequest)
            sent.append(req)
            if len(sent) == 1:
                time.sleep(1.5)  # it ran a while before its planner stopped
                return PlanReply.error(req.request_id, ErrorKind.SHUTTING_DOWN, "stopping", instance=inst), 1.5
            return real(inst, payload, timeout)

        monkeypatch.setattr(client, "_query", first_one_stopping)
        monkeypatch.setattr(client, "_choose", lambda tried: "pA" if len(tried) < 2 else None)
        rep = client.plan(ROBOT, SCENE, *query, budget=4.0, seed=3)
        assert rep.ok and rep.instance == "pA", rep
        first, again = sent
        assert first.budget_s == 4.0 and first.wait_s == 6.0 and again.request_id == first.request_id
        assert again.budget_s <= 4.0 + 2.0 - 1.5 - 2.0 + 1e-6 and again.wait_s <= 6.0 - 1.5 + 1e-6, again
        # too little left to plan (0.5 s of wait, less the 2 s slack): the stopping planner's reply is the answer
        sent.clear()

        def always_stopping(inst, payload, timeout):
            req = decode(payload, PlanRequest)
            sent.append(req)
            time.sleep(2.0)
            return PlanReply.error(req.request_id, ErrorKind.SHUTTING_DOWN, "stopping", instance=inst), 2.0

        monkeypatch.setattr(client, "_query", always_stopping)
        with pytest.raises(PlanRequestError, match="stopping"):
            client.plan(ROBOT, SCENE, *query, budget=0.5, seed=3)
        assert len(sent) == 1


def test_namespaces_isolate_deployments(system, query):
    """A client in another namespace on the same router sees no planner and reaches none."""
    from pdmp_services.client import NoPlannerError

    with PlannerClient(system["router"], namespace="elsewhere") as other:
        assert other.planners(refresh=True, timeout=1.0) == []
        with pytest.raises(NoPlannerError):
            other.plan(ROBOT, SCENE, *query, budget=1.0, instance="pA")
    with PlannerClient(system["router"], namespace=NS) as mine:
        assert "pA" in mine.planners(refresh=True, timeout=2.0)


def test_a_request_gets_the_clearance_it_asks_for_and_the_client_checks_it(system, query, monkeypatch):
    """``margin`` per request: the reply says what it was planned with; a reply with less (an older
    planner ignores the field) never hands its path back."""
    from pdmp.collision import CheckerConfig, CollisionChecker
    from pdmp.inprocess import resolve_query
    from pdmp.robots import load_robot
    from pdmp.scenes import get_scene
    from pdmp_services.client import MarginIgnoredError

    robot, scene = load_robot(ROBOT), get_scene(SCENE, ROBOT)
    # a short move free with 2 cm of clearance (the scene's own start sits 5 mm from the divider): its
    # straight edge is the path, so the test does not hang on how hard the margin makes a search
    roomy_checker = CollisionChecker(robot, scene, CheckerConfig(margin=0.02))
    q0 = resolve_query(scene, robot, roomy_checker, seed=0, use_scene=False)[0]
    roomy = (q0, q0 + np.r_[0.05, np.zeros(robot.dof - 1)])
    assert roomy_checker.motion_valid(*roomy)
    with PlannerClient(system["router"], namespace=NS) as client:
        rep = client.plan(ROBOT, SCENE, *roomy, budget=10.0, seed=5, margin=0.0104, instance="pA")
        assert rep.ok and rep.status is PlanStatus.SOLVED and rep.margin == pytest.approx(0.011), rep
        plain = client.plan(ROBOT, SCENE, *roomy, budget=10.0, seed=5, instance="pA")
        assert plain.ok and plain.margin == 0.0
        rep = client.plan(ROBOT, SCENE, *query, budget=2.0, seed=5, margin=0.02, instance="pA")
        assert rep.ok and rep.status is PlanStatus.INVALID_START and "0.02 m margin" in rep.error_message, rep
        real = client._query

        def old_planner(inst, payload, timeout):
            reply, elapsed = real(inst, payload, timeout)
            reply.margin = 0.0
            return reply, elapsed

        monkeypatch.setattr(client, "_query", old_planner)
        with pytest.raises(MarginIgnoredError, match="0.02 m asked"):
            client.plan(ROBOT, SCENE, *roomy, budget=10.0, seed=5, margin=0.02, instance="pA")


def test_a_pose_goal_travels_to_the_planner_and_comes_back_planned(system, monkeypatch):
    """``client.plan(..., goal=PoseGoal, timing=...)``: the request crosses zenoh with its pose, the path
    ends where the hand is at that pose (pinocchio FK) and comes back timed; a planner of before pose goals (it refuses the empty
    goal as malformed) is passed over, and its refusal, said as such, is the answer when none is left."""
    import pinocchio as pin
    from pdmp.collision import CollisionChecker
    from pdmp.errors import ConfigurationError
    from pdmp.inprocess import resolve_query
    from pdmp.robots import load_robot
    from pdmp.scenes import get_scene
    from pdmp.trajectory import TimingConfig

    robot, scene = load_robot(ROBOT), get_scene(SCENE, ROBOT)
    q0 = resolve_query(scene, robot, CollisionChecker(robot, scene), seed=2, use_scene=False)[0]
    pose = robot.pose_goal(q0 + np.r_[0.0, 0.05, np.zeros(robot.dof - 2)])
    with PlannerClient(system["router"], namespace=NS) as client:
        rep = client.plan(ROBOT, SCENE, q0, pose, budget=20.0, seed=5, instance="pA",
                          timing=TimingConfig(mode="blend", velocity_scale=0.5))
        assert rep.ok and rep.status is PlanStatus.SOLVED and "IK: " in rep.error_message, rep
        tr = rep.trajectory  # asked for: timed on the planner, sampled, over the wire
        assert tr is not None and tr.mode == "blend" and tr.duration > 0 and len(tr.t) == len(tr.q) > 2, tr
        assert tr.waypoint_times.shape == (len(rep.path),)
        np.testing.assert_allclose(tr.q[-1], rep.path[-1], atol=1e-6)
        M = robot.frame_placement(robot.space.normalize(rep.path[-1]))
        assert np.linalg.norm(M.translation - pose.position) <= pose.position_tolerance
        R = pin.Quaternion(pose.orientation).toRotationMatrix()
        assert np.linalg.norm(pin.log3(R.T @ M.rotation)) <= pose.orientation_tolerance
        with pytest.raises(ConfigurationError, match="start"):
            client.plan(ROBOT, SCENE, np.zeros(0), pose, budget=1.0)
        from pdmp.protocol import ErrorKind, PlanReply

        def old_planner(inst, payload, timeout):  # one of before pose goals: the empty goal is malformed
            return PlanReply.error("x", ErrorKind.MALFORMED, "start (7,) and goal (0,) must both be (dof,)",
                                   instance=inst), 0.01

        monkeypatch.setattr(client, "_query", old_planner)
        rep = client.plan(ROBOT, SCENE, q0, pose, budget=5.0, raise_errors=False)
        assert rep.error_kind is ErrorKind.MALFORMED and "predates pose goals" in rep.error_message


def test_request_plan_cli_sends_a_pose_and_prints_the_timed_reply(system, capsys):
    """``pdmp request plan --goal-pose ... --timing stop --json``: exit 0, the JSON reply with its
    trajectory; a pose out of reach is exit 4 (no path), bad pose arguments exit 2."""
    import json

    import pinocchio as pin
    from pdmp.robots import load_robot
    from pdmp.scenes import get_scene
    from pdmp_services.cli import main

    robot, scene = load_robot(ROBOT), get_scene(SCENE, ROBOT)
    start = np.asarray(scene.start, dtype=float)
    xyzq = pin.SE3ToXYZQUAT(robot.frame_placement(start + np.r_[0.05, np.zeros(robot.dof - 1)]))
    zf = ["--mode", "client", "--connect", system["ep"], "--no-multicast-scouting", "--namespace", NS,
          "--robot", ROBOT, "--scene", SCENE, "--instance", "pA"]
    pose = "--goal-pose=" + ",".join(map(str, xyzq))
    rc = main(["request", "plan", *zf, pose, "--timing", "stop", "--budget", "10", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["status"] == "solved" and d["trajectory"]["mode"] == "stop"
    np.testing.assert_allclose(d["trajectory"]["q"][0], start)  # the scene's start, as no --start was given
    rc = main(["request", "plan", *zf, "--goal-pose", "3,0,0.5", "--budget", "1"])
    assert rc == 4 and "invalid_goal" in capsys.readouterr().out
    rc = main(["request", "plan", *zf, "--goal-pose", "0.5,0"])
    assert rc == 2 and "expected 3 values" in capsys.readouterr().err


def test_late_planner_gets_current_map_and_two_planners_share_load(system, query):
    w, procs, ep = system["watcher"], system["procs"], system["ep"]
    system["maps_pub"].put(_weights(3, seed=2))
    _wait(lambda: _version_seen(w, "pA", 3), 30, "map v3 at pA", procs)
    procs.start("pB", ["serve", "planner", *_zflags(ep), "--robots", ROBOT, "--scenes", SCENE, "--warm",
                       "--concurrency", "2", "--instance", "pB"])
    # the late planner sees the current map from the shared sampler's batches
    _wait(lambda: _version_seen(w, "pB", 3), 90, "late planner pB to see map v3", procs)
    with PlannerClient(system["router"], namespace=NS) as client:
        assert client.wait_for_planners(2, timeout=20) == ["pA", "pB"]
        before = {i: _stats(w, "planner", i).counters.get("replies", 0) for i in ("pA", "pB")}
        instances = []
        for k in range(6):
            rep = client.plan(ROBOT, SCENE, *query, budget=10.0, seed=10 + k)
            assert rep.ok and rep.map_version == 3
            instances.append(rep.instance)
        assert set(instances) == {"pA", "pB"}, instances  # load spreads

        def replies_counted():
            now = {i: _stats(w, "planner", i).counters.get("replies", 0) for i in ("pA", "pB")}
            return sum(now.values()) - sum(before.values()) >= 6 and now

        now = _wait(replies_counted, 10, "reply counters")
        assert sum(now.values()) - sum(before.values()) == 6  # each request answered exactly once
    procs.stop("pB")


def test_sensor_feeds_map_trainer_with_persistence(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = loopback_session(ep, mode="router", listen=True)
    procs = ProcessGroup(tmp_path / "logs")
    sub = None
    state = tmp_path / "state"
    trainer = ["serve", "map-trainer", *_zflags(ep), "--state-dir", str(state), "--epochs", "3", "--hidden", "16",
               "--threads", "1", "--debounce", "0.3", "--min-new-points", "100", "--instance", "mt"]
    try:
        sub = router.declare_subscriber(KEYS.maps_all, zenoh.handlers.RingChannel(16))
        procs.start("mt", trainer)

        def trainer_alive():
            # the token is declared after the trainer's subscribers: the sensor's single batch is not lost
            return any(r.ok is not None for r in router.liveliness().get(KEYS.alive("map-trainer", "mt"), timeout=1.0))

        _wait(trainer_alive, 90, "the map-trainer's liveliness token", procs)
        procs.start("sensor", ["serve", "sensor", *_zflags(ep), "--scene", SCENE, "--count", "1", "--width", "24",
                               "--height", "18", "--instance", "cam"])

        def got_version(v):
            def f():
                while (s := sub.try_recv()) is not None:
                    m = decode(s.payload.to_bytes(), MapWeights)
                    if m.version >= v:
                        return m
                return None
            return f

        m1 = _wait(got_version(1), 90, "weights v1 from the trainer", procs)
        assert m1.map_id == SCENE and m1.trainer == "mt" and 0.0 <= m1.metrics["accuracy"] <= 1.0
        # late joiner: the queryable returns the latest weights
        reps = [decode(r.ok.payload.to_bytes(), MapWeights) for r in router.get(KEYS.maps_all, timeout=5.0)
                if r.ok is not None]
        assert [r.version for r in reps] == [m1.version]
        # garbage on the points key is counted, not fatal
        for g in (b"\x00\x01", encode(PointBatch(map_id=SCENE, xyz=np.zeros((3, 3), np.float32),
                                                 labels=np.zeros(3, np.uint8)))[:-3]):
            router.put(KEYS.points(SCENE), g)
        # the first trainer logs them before it is stopped (the restarted one never sees them)
        _wait(lambda: "rejected message on points" in procs.log_text("mt"), 20, "the garbage counted", procs)
        procs.stop("sensor")
        procs.stop("mt")
        assert (state / f"{SCENE}.json").exists()
        # restart: resumes from the persisted state and publishes a strictly newer version on new data
        procs.start("mt", trainer)
        m_again = _wait(got_version(m1.version), 60, "resumed weights", procs)
        assert m_again.version == m1.version
        rng = np.random.default_rng(0)
        xyz = rng.uniform(-0.5, 0.5, (2000, 3)).astype(np.float32)
        router.put(KEYS.points(SCENE), encode(PointBatch(map_id=SCENE, xyz=xyz, labels=(xyz[:, 2] < 0).astype(np.uint8))))
        m2 = _wait(got_version(m1.version + 1), 60, "a newer version after restart", procs)
        assert m2.version == m1.version + 1 and m2.epoch == m1.epoch > 0  # the same count, resumed
    finally:
        if sub is not None:
            sub.undeclare()
        procs.stop_all(timeout=10)
        router.close()


def test_client_timeout_and_no_planner_are_typed_errors():
    """A planner that accepts and never answers -> PlannerTimeoutError after budget + grace, not a hang;
    no planner at all -> NoPlannerError."""
    from pdmp_services.client import NoPlannerError, PlannerTimeoutError

    ep = f"tcp/127.0.0.1:{free_port()}"
    a = loopback_session(ep, mode="peer", listen=True)
    b = loopback_session(ep, mode="peer")
    held = []
    entities = []
    try:
        with PlannerClient(b, namespace=NS, grace=0.5) as client:
            with pytest.raises(NoPlannerError):
                client.plan(ROBOT, SCENE, np.zeros(7), np.zeros(7), budget=0.2)
            entities.append(a.declare_queryable(KEYS.plan("mute"), held.append))  # holds queries, never replies
            entities.append(a.liveliness().declare_token(KEYS.alive("planner", "mute")))
            assert client.wait_for_planners(1, timeout=10) == ["mute"]
            t0 = time.monotonic()
            with pytest.raises(PlannerTimeoutError):
                client.plan(ROBOT, SCENE, np.zeros(7), np.zeros(7), budget=0.5)
            assert time.monotonic() - t0 < 0.5 + 0.5 + 2.0
            assert len(held) == 1  # sent once, not resent elsewhere
    finally:
        for q in held:
            q.drop()
        for e in entities:
            e.undeclare()
        b.close()
        a.close()


@pytest.mark.slow
def test_demo_exits_cleanly_without_orphans(tmp_path):
    """``pdmp demo``: a table row per built-in scene, exit 0, and no service process left behind."""
    import re
    import subprocess
    import sys

    import psutil

    # --epochs 6 (default 12): maps good enough to plan with, in half the training time of the suite
    out = subprocess.run([sys.executable, "-m", "pdmp_services.cli", "demo", "--work-dir", str(tmp_path), "--epochs", "6"],
                         capture_output=True, text=True, timeout=300, start_new_session=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    rows = [ln.split() for ln in out.stdout.splitlines() if ln.split()[:1] in (["divider"], ["cupboard"], ["lab"])]
    assert [r[0] for r in rows] == ["divider", "cupboard", "lab"]
    statuses = [r[3] for r in rows]
    assert set(statuses) <= {"solved", "timeout", "error", "invalid_start", "invalid_goal"}, out.stdout
    assert "solved" in statuses, out.stdout
    for r in rows:
        if r[3] == "solved":  # answered from morphed samples of a trained map
            # any share > 0: past the defensive mixture's start (1 s) a query draws more and more from
            # the prior by design, so a slow machine's long query legitimately ends well below 0.5
            assert float(r[5]) > 0.0 and int(r[6]) >= 1, out.stdout
    assert "cleanly" in out.stdout
    # the map-trainer, the sampler and both planners heard (the sensor too if it lived a stats period), none with a problem
    health = re.search(r"health: (\d+) services heard, no problems", out.stdout)
    assert health and int(health.group(1)) >= 4, out.stdout

    ep = re.search(r"router on (tcp/127\.0\.0\.1:\d+)", out.stdout).group(1)  # every service's --connect/--listen
    leftovers = [p for p in psutil.process_iter(["cmdline"]) if ep in " ".join(p.info["cmdline"] or [])]
    assert not leftovers, leftovers


def test_client_reports_a_planner_lost_mid_request():
    """The planner's session goes away while it holds the request: PlannerLostError at once, no hang."""
    import threading

    from pdmp_services.client import PlannerLostError

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = loopback_session(ep, mode="router", listen=True)
    planner = loopback_session(ep)
    me = loopback_session(ep)
    held = []
    try:
        # keep the handles: a dropped zenoh entity is undeclared
        entities = [planner.declare_queryable(KEYS.plan("doomed"), held.append),
                    planner.liveliness().declare_token(KEYS.alive("planner", "doomed"))]
        with PlannerClient(me, namespace=NS, grace=5.0) as client:
            client.wait_for_planners(1, timeout=10)
            killer = threading.Timer(1.0, planner.close)  # closing the session undeclares its entities
            killer.start()
            t0 = time.monotonic()
            with pytest.raises(PlannerLostError, match="doomed"):
                client.plan(ROBOT, SCENE, np.zeros(7), np.zeros(7), budget=5.0)
            assert time.monotonic() - t0 < 5.0  # well before budget + grace
            killer.join()
            assert len(held) == 1 and len(entities) == 2
    finally:
        held.clear()
        me.close()
        router.close()
