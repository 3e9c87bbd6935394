"""Wire protocol: round trips of every message, strict rejection of malformed input, key safety."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from pdmp.errors import PdmpError
from pdmp.protocol import (
    SCHEMA_VERSION,
    ErrorKind,
    Keys,
    Limits,
    MapWeights,
    PlanReply,
    PlanRequest,
    PointBatch,
    ProtocolError,
    SampleBatch,
    SamplerMode,
    SampleTag,
    Stats,
    decode,
    encode,
    sanitize_id,
    validate_id,
)
from pdmp.types import PlanResult, PlanStatus


def _rng():
    return np.random.default_rng(7)


def _samples(b=16, dof=7):
    return SampleBatch(robot="panda", map_id="divider", map_version=3, source=SampleTag.MORPHED,
                       configs=_rng().normal(size=(b, dof)).astype(np.float32), seq=5, sampler="s1", stamp=12.5)


def _request(**kw):
    d = dict(request_id="r-1", robot="panda", start=np.zeros(7), goal=np.full(7, 0.5), scene="divider",
             planner="rrtc", budget_s=2.0, seed=3, sampler=SamplerMode.UNIFORM, simplify=False)
    d.update(kw)
    return PlanRequest(**d)


def _raw(msg):
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(d):
    return msgpack.packb(d, use_bin_type=True)


def test_protocol_error_is_pdmp_error():
    assert issubclass(ProtocolError, PdmpError)


def test_sample_batch_round_trip():
    m = _samples()
    out = decode(encode(m), SampleBatch)
    assert (out.robot, out.map_id, out.map_version, out.source, out.seq, out.sampler, out.stamp) == (
        "panda", "divider", 3, SampleTag.MORPHED, 5, "s1", 12.5)
    assert out.configs.dtype == np.float32 and out.configs.shape == (16, 7)
    np.testing.assert_array_equal(out.configs, m.configs)
    m.map_epoch = 1_765_958_400_123
    assert decode(encode(m), SampleBatch).map_epoch == 1_765_958_400_123
    assert out.map_epoch == 0  # not said


def test_map_epoch_is_optional_and_orders_maps_before_the_version():
    from pdmp.protocol import compare_maps

    """An older peer's messages (no epoch) decode with epoch 0; a later epoch outranks any version."""
    raw = _raw(MapWeights(map_id="m", version=7, weights=b"w", epoch=5))
    assert raw["epoch"] == 5
    del raw["epoch"]
    old = decode(_pack(raw), MapWeights)
    assert old.epoch == 0
    assert compare_maps(200, 1, 100, 7) == 1 and compare_maps(100, 7, 200, 1) == -1  # epochs decide
    assert compare_maps(100, 3, 100, 2) == 1 and compare_maps(100, 2, 100, 2) == 0  # then versions
    # a map of a trainer of before epochs (0) is compared by version with any other
    assert compare_maps(0, 8, 100, 7) == 1 and compare_maps(100, 1, 0, 7) == -1
    raw = _raw(_samples())
    del raw["map_epoch"]
    assert decode(_pack(raw), SampleBatch).map_epoch == 0
    for bad in (-1, 2**63, 1.5, "3"):
        with pytest.raises(ProtocolError, match="epoch"):
            decode(_pack({**_raw(MapWeights(map_id="m", version=1, weights=b"w")), "epoch": bad}), MapWeights)


def test_plan_request_round_trip_scene_id_and_inline():
    out = decode(encode(_request()), PlanRequest)
    assert out.request_id == "r-1" and out.scene == "divider" and out.stream_map_id == "divider"
    assert out.sampler is SamplerMode.UNIFORM and out.simplify is False and out.seed == 3
    np.testing.assert_array_equal(out.goal, np.full(7, 0.5))
    inline = {"name": "box", "obstacles": [{"name": "b", "type": "box", "size": [0.1, 0.2, 0.3],
                                            "pose": {"position": [0.5, 0, 0.2]}}]}
    out = decode(encode(_request(scene="", scene_inline=inline, seed=None)), PlanRequest)
    assert out.scene_inline == inline and out.seed is None and out.stream_map_id == ""


def test_plan_request_wait_round_trips_and_is_optional():
    import msgpack

    assert decode(encode(_request(wait_s=7.5)), PlanRequest).wait_s == 7.5
    wire = msgpack.unpackb(encode(_request(wait_s=7.5)), raw=False)
    del wire["wait_s"]  # a client of before the field
    assert decode(msgpack.packb(wire, use_bin_type=True), PlanRequest).wait_s == 0.0
    wire["wait_s"] = -1.0
    with pytest.raises(ProtocolError, match="wait_s"):
        decode(msgpack.packb(wire, use_bin_type=True), PlanRequest)


def test_plan_request_and_reply_margin_round_trip_and_are_optional():
    assert decode(encode(_request(margin=0.03)), PlanRequest).margin == 0.03
    assert decode(encode(_request()), PlanRequest).margin is None  # the planner's own
    wire = _raw(_request(margin=0.03))
    del wire["margin"]  # a client of before the field
    assert decode(_pack(wire), PlanRequest).margin is None
    for bad in (-0.01, 1.5, float("nan"), "5cm"):
        with pytest.raises(ProtocolError, match="margin"):
            decode(_pack({**wire, "margin": bad}), PlanRequest)
    rep = PlanReply(request_id="r", status=PlanStatus.SOLVED, path=np.zeros((2, 7)), margin=0.03)
    assert decode(encode(rep), PlanReply).margin == 0.03
    wire = _raw(rep)
    del wire["margin"]  # a planner of before the field: planned with none it knew of
    assert decode(_pack(wire), PlanReply).margin == 0.0


def test_plan_request_goal_pose_round_trips_and_is_optional():
    from pdmp.types import PoseGoal

    pose = PoseGoal([0.5, -0.1, 0.4], [0.0, 0.0, 0.0, 2.0], frame="panda_hand", position_tolerance=0.002,
                    orientation_tolerance=0.05)
    got = decode(encode(_request(goal=np.zeros(0), goal_pose=pose)), PlanRequest)
    assert got.goal.shape == (0,) and got.goal_pose.frame == "panda_hand"
    np.testing.assert_array_equal(got.goal_pose.position, [0.5, -0.1, 0.4])
    np.testing.assert_array_equal(got.goal_pose.orientation, [0.0, 0.0, 0.0, 1.0])  # normalised
    assert (got.goal_pose.position_tolerance, got.goal_pose.orientation_tolerance) == (0.002, 0.05)
    free = decode(encode(_request(goal=np.zeros(0), goal_pose=PoseGoal([0.5, 0.0, 0.4]))), PlanRequest)
    assert free.goal_pose.orientation is None and free.goal_pose.frame == ""  # position only, the end effector
    wire = _raw(_request())
    del wire["goal_pose"]  # a client of before the field
    assert decode(_pack(wire), PlanRequest).goal_pose is None
    posed = _raw(_request(goal=np.zeros(0), goal_pose=pose))
    bad_poses = [
        ({"goal": _raw(_request())["goal"]}, "empty goal"),  # a goal and a pose: which one?
        ({"goal_pose": "0.5,0,0.4"}, "goal_pose"),
        ({"goal_pose": {**posed["goal_pose"], "position": [0.5, 0.0]}}, "position"),
        ({"goal_pose": {**posed["goal_pose"], "position": [0.5, 0.0, float("nan")]}}, "not finite"),
        ({"goal_pose": {**posed["goal_pose"], "orientation": [0.0, 0.0, 0.0, 0.0]}}, "quaternion"),
        ({"goal_pose": {**posed["goal_pose"], "position_tolerance": 0.0}}, "position_tolerance"),
        ({"goal_pose": {**posed["goal_pose"], "orientation_tolerance": 4.0}}, "orientation_tolerance"),
        ({"goal_pose": {**posed["goal_pose"], "frame": "hand; rm"}}, "frame"),
    ]
    for change, match in bad_poses:
        with pytest.raises(ProtocolError, match=match):
            decode(_pack({**posed, **change}), PlanRequest)
    with pytest.raises(ProtocolError, match="must both be"):  # no pose: the goal must still match the start
        decode(_pack({**posed, "goal_pose": None}), PlanRequest)


def test_plan_request_timing_and_reply_trajectory_round_trip_and_are_optional():
    from pdmp.protocol import TimedTrajectory
    from pdmp.trajectory import TimingConfig

    t = TimingConfig(mode="blend", velocity_scale=0.5, acceleration_scale=0.25, dt=0.02, max_acceleration=(2.0,) * 7)
    got = decode(encode(_request(timing=t)), PlanRequest).timing
    assert (got.mode, got.velocity_scale, got.acceleration_scale, got.dt) == ("blend", 0.5, 0.25, 0.02)
    assert got.max_acceleration == (2.0,) * 7 and got.max_jerk is None
    wire = _raw(_request(timing=t))
    assert decode(_pack({**wire, "timing": None}), PlanRequest).timing is None
    del wire["timing"]  # a client of before the field
    assert decode(_pack(wire), PlanRequest).timing is None
    timed = _raw(_request(timing=t))
    for change, match in (({"mode": "spline"}, "mode"), ({"velocity_scale": 0.0}, "velocity_scale"),
                          ({"dt": 5.0}, "dt"), ({"max_jerk": [1.0, -2.0]}, "max_jerk"), ({"max_jerk": "fast"}, "max_jerk")):
        with pytest.raises(ProtocolError, match=match):
            decode(_pack({**timed, "timing": {**timed["timing"], **change}}), PlanRequest)
    n = 5
    tr = TimedTrajectory("stop", 2.0, np.array([0.0, 1.0, 2.0]), np.linspace(0, 2, n), _rng().normal(size=(n, 7)),
                         np.zeros((n, 7)), np.ones((n, 7)), note="why")
    rep = PlanReply(request_id="r", status=PlanStatus.SOLVED, path=np.zeros((3, 7)), trajectory=tr)
    back = decode(encode(rep), PlanReply).trajectory
    assert back.mode == "stop" and back.note == "why" and back.duration == 2.0
    for k in ("waypoint_times", "t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(back, k), getattr(tr, k))
    wire = _raw(rep)
    del wire["trajectory"]  # a planner of before the field
    assert decode(_pack(wire), PlanReply).trajectory is None
    good = _raw(rep)
    bad_q = _raw(PlanReply(request_id="r", status=PlanStatus.SOLVED, path=np.zeros((3, 7)),
                           trajectory=TimedTrajectory("stop", 2.0, tr.waypoint_times, tr.t, np.zeros((n, 6)), tr.qd, tr.qdd)))
    for d, match in (({**good, "trajectory": {**good["trajectory"], "mode": "warp"}}, "mode"),
                     ({**good, "trajectory": {**good["trajectory"], "t": _raw(PlanReply(
                         request_id="r", status=PlanStatus.SOLVED, path=np.zeros((0, 7)), trajectory=TimedTrajectory(
                             "stop", 1.0, tr.waypoint_times, tr.t[::-1].copy(), tr.q, tr.qd, tr.qdd)))["trajectory"]["t"]}},
                      "non-decreasing"),
                     (bad_q, "q"),  # the path has 7 joints, the samples 6
                     ({**good, "trajectory": {**good["trajectory"], "duration": 3.0}}, "duration"),
                     ({**good, "path": _raw(PlanReply(request_id="r", status=PlanStatus.SOLVED,
                                                      path=np.zeros((4, 7))))["path"]}, "waypoint_times"),
                     ({**good, "path": _raw(PlanReply(request_id="r", status=PlanStatus.SOLVED,
                                                      path=np.zeros((0, 0))))["path"]}, "needs a path")):
        with pytest.raises(ProtocolError, match=match):
            decode(_pack(d), PlanReply)


def test_plan_reply_round_trip_and_result():
    res = PlanResult(status=PlanStatus.SOLVED, path=np.linspace(0, 1, 21).reshape(3, 7), planner="rrtc",
                     sampler="pdmp", time_to_solution=0.25, planning_time=0.3, cost=1.5, iterations=10,
                     checks=99, samples_morphed=30, samples_prior=10)
    rep = PlanReply.from_result("r-1", res, instance="p1", map_id="divider", map_version=4)
    out = decode(encode(rep), PlanReply)
    assert out.ok and out.status is PlanStatus.SOLVED and out.instance == "p1" and out.map_version == 4
    assert out.morphed_share == pytest.approx(0.75)
    back = out.to_result()
    assert back.solved and back.time_to_solution == 0.25 and back.cost == 1.5 and back.samples_morphed == 30
    np.testing.assert_allclose(back.path, res.path)
    # unsolved: nan/inf travel as nil and come back as nan/inf
    fail = PlanResult.failure(PlanStatus.TIMEOUT, 7, "budget spent")
    out = decode(encode(PlanReply.from_result("r-2", fail)), PlanReply).to_result()
    assert out.status is PlanStatus.TIMEOUT and math.isnan(out.time_to_solution) and out.cost == math.inf
    assert out.path.shape[0] == 0


def test_plan_reply_typed_error():
    out = decode(encode(PlanReply.error("r-3", ErrorKind.BUSY, "queue full (16)", instance="p2")), PlanReply)
    assert not out.ok and out.error_kind is ErrorKind.BUSY and out.status is PlanStatus.ERROR
    assert "queue full" in out.error_message


def test_point_batch_round_trip():
    xyz = _rng().uniform(-1, 1, (100, 3)).astype(np.float32)
    lab = (np.arange(100) % 2).astype(np.uint8)
    out = decode(encode(PointBatch(map_id="lab", xyz=xyz, labels=lab, origin=np.array([1.0, 2, 3]), seq=2)))
    assert isinstance(out, PointBatch) and out.seq == 2
    np.testing.assert_array_equal(out.xyz, xyz)
    np.testing.assert_array_equal(out.labels, lab)
    np.testing.assert_array_equal(out.origin, [1, 2, 3])


def test_map_weights_and_stats_round_trip():
    w = MapWeights(map_id="cupboard", version=2, weights=b"\x01" * 1000, metrics={"accuracy": 0.97}, n_points=5,
                   epoch=1_765_958_400_123)
    out = decode(encode(w), MapWeights)
    assert out.version == 2 and out.weights == w.weights and out.metrics == {"accuracy": 0.97}
    assert out.epoch == 1_765_958_400_123
    s = Stats(service="planner", instance="p1", counters={"requests": 4}, rejected={"bad_version": 2},
              gauges={"queue_depth": 1.0, "nan_gauge": float("nan")}, info={"maps": "divider:3"}, uptime_s=2.0)
    out = decode(encode(s), Stats)
    assert out.counters == {"requests": 4} and out.rejected == {"bad_version": 2}
    assert out.gauges == {"queue_depth": 1.0} and out.info == {"maps": "divider:3"}


def test_wrong_expected_type_rejected():
    with pytest.raises(ProtocolError) as ei:
        decode(encode(_samples()), PlanRequest)
    assert ei.value.reason == "bad_type"


@pytest.mark.parametrize("seed", range(20))
def test_random_bytes_rejected(seed):
    data = np.random.default_rng(seed).bytes(int(np.random.default_rng(seed).integers(0, 400)))
    with pytest.raises(ProtocolError):
        decode(data)


def test_truncated_rejected_at_every_length():
    data = encode(_samples(4))
    for n in range(len(data)):
        with pytest.raises(ProtocolError):
            decode(data[:n])


def test_wrong_schema_version_and_envelope():
    d = _raw(_samples())
    d["v"] = SCHEMA_VERSION + 1
    with pytest.raises(ProtocolError) as ei:
        decode(_pack(d))
    assert ei.value.reason == "bad_version"
    del d["v"]
    with pytest.raises(ProtocolError) as ei:
        decode(_pack(d))
    assert ei.value.reason == "bad_envelope"
    for junk in ([1, 2, 3], "text", 5, None):
        with pytest.raises(ProtocolError):
            decode(_pack(junk))
    d = _raw(_samples())
    d["type"] = "Pickle"
    with pytest.raises(ProtocolError, match="unknown message type"):
        decode(_pack(d))


def test_ext_types_refused():
    d = _raw(_samples())
    d["sampler"] = msgpack.ExtType(5, b"xx")
    with pytest.raises(ProtocolError):
        decode(_pack(d))


@pytest.mark.parametrize("mutate,reason", [
    (lambda c: c.update(dtype="float64"), "bad_dtype"),
    (lambda c: c.update(dtype="object"), "bad_dtype"),
    (lambda c: c.update(shape=[4, 7, 1]), "bad_shape"),
    (lambda c: c.update(shape=[5, 7]), "bad_array"),  # bytes do not match the shape
    (lambda c: c.update(shape=[10**9, 10**9]), "bad_shape"),  # huge declared shape
    (lambda c: c.update(shape=[4096, 4096]), "too_large"),  # over the element cap
    (lambda c: c.update(shape=[-4, -7]), "bad_shape"),
    (lambda c: c.update(shape=[4, 7.0]), "bad_shape"),
    (lambda c: c.update(data="notbytes"), "bad_array"),
    (lambda c: c.update(shape=[0, 7], data=b""), "bad_shape"),  # empty batch
    (lambda c: c.update(shape=[1, 0], data=b""), "bad_shape"),  # zero dof
    (lambda c: c.pop("dtype"), "bad_array"),
])
def test_bad_arrays_rejected(mutate, reason):
    d = _raw(_samples(4))
    mutate(d["configs"])
    with pytest.raises(ProtocolError) as ei:
        decode(_pack(d), limits=Limits(max_array_elements=1 << 20))
    assert ei.value.reason == reason


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rejected(bad):
    m = _samples(4)
    m.configs[2, 3] = bad
    with pytest.raises(ProtocolError) as ei:
        decode(encode(m))
    assert ei.value.reason == "not_finite"
    r = _request()
    r.start[1] = bad
    with pytest.raises(ProtocolError):
        decode(encode(r))
    d = _raw(_request())
    d["budget_s"] = float(bad)
    with pytest.raises(ProtocolError):
        decode(_pack(d))


def test_oversize_rejected_on_both_sides():
    lim = Limits(max_message_bytes=1000)
    with pytest.raises(ProtocolError) as ei:
        encode(_samples(64), lim)
    assert ei.value.reason == "oversize"
    with pytest.raises(ProtocolError) as ei:
        decode(b"\x00" * 1001, limits=lim)
    assert ei.value.reason == "oversize"
    big = MapWeights(map_id="m", version=1, weights=b"x" * 2000)
    with pytest.raises(ProtocolError) as ei:
        decode(encode(big), limits=Limits(max_weights_bytes=1000))
    assert ei.value.reason == "too_large"


@pytest.mark.parametrize("field,value", [
    ("request_id", ""), ("request_id", "a/b"), ("request_id", 5), ("robot", "pan*da"), ("robot", "a/b"),
    ("scene", "$x"), ("planner", "**"), ("budget_s", 0.0), ("budget_s", 1e9), ("budget_s", "5"),
    ("sampler", "magic"), ("simplify", 1), ("seed", -1), ("seed", 1.5), ("map_id", "x/y"),
])
def test_bad_request_fields_rejected(field, value):
    d = _raw(_request())
    d[field] = value
    with pytest.raises(ProtocolError):
        decode(_pack(d), PlanRequest)


def test_request_missing_fields_and_dof_mismatch():
    for f in ("request_id", "robot", "start", "goal", "budget_s"):
        d = _raw(_request())
        del d[f]
        with pytest.raises(ProtocolError):
            decode(_pack(d))
    with pytest.raises(ProtocolError, match="start"):
        decode(encode(_request(goal=np.zeros(6))))
    with pytest.raises(ProtocolError, match="scene"):
        decode(encode(_request(scene="")))


def test_inline_scene_must_be_plain_and_bounded():
    with pytest.raises(ProtocolError):
        decode(encode(_request(scene="", scene_inline={"o": [float("nan")]})))
    deep: dict = {}
    cur = deep
    for _ in range(20):
        cur["x"] = {}
        cur = cur["x"]
    with pytest.raises(ProtocolError, match="deeper"):
        decode(encode(_request(scene="", scene_inline=deep)))
    with pytest.raises(ProtocolError, match="items"):
        decode(encode(_request(scene="", scene_inline={"o": list(range(30000))})))
    # each string is bounded too: a queued request holds its decoded scene (a 60 MiB string once fit)
    with pytest.raises(ProtocolError, match="string of 5000 characters"):
        decode(encode(_request(scene="", scene_inline={"name": "x", "junk": "a" * 5000})))
    with pytest.raises(ProtocolError, match="key of 5000 characters"):
        decode(encode(_request(scene="", scene_inline={"k" * 5000: 1})))
    ok = decode(encode(_request(scene="", scene_inline={"name": "x", "description": "d" * 4096})))
    assert len(ok.scene_inline["description"]) == 4096


def test_points_and_weights_field_checks():
    xyz = np.zeros((5, 3), np.float32)
    with pytest.raises(ProtocolError):
        decode(encode(PointBatch(map_id="m", xyz=xyz, labels=np.full(5, 2, np.uint8))))
    with pytest.raises(ProtocolError):
        decode(encode(PointBatch(map_id="m", xyz=xyz, labels=np.zeros(4, np.uint8))))
    with pytest.raises(ProtocolError):
        decode(encode(PointBatch(map_id="m", xyz=np.zeros((5, 2), np.float32), labels=np.zeros(5, np.uint8))))
    for bad in (dict(version=0), dict(weights=b""), dict(metrics={"acc": float("nan")})):
        kw = dict(map_id="m", version=1, weights=b"w", metrics={})
        kw.update(bad)
        with pytest.raises(ProtocolError):
            decode(encode(MapWeights(**kw)))


def test_keys_layout_and_parsing():
    k = Keys("lab1")
    assert k.samples("panda", "divider") == "pdmp/lab1/samples/panda/divider"
    assert k.plan("p1") == "pdmp/lab1/plan/p1"
    assert k.maps("m") == "pdmp/lab1/maps/m" and k.points_all == "pdmp/lab1/points/*"
    assert k.alive("planner", "p1") == "pdmp/lab1/alive/planner/p1"
    assert k.alive_all("planner") == "pdmp/lab1/alive/planner/*"
    assert k.stats("sampler", "s") == "pdmp/lab1/stats/sampler/s"
    assert k.parse_samples("pdmp/lab1/samples/ur5/cupboard") == ("ur5", "cupboard")
    assert k.parse_alive("pdmp/lab1/alive/planner/p-2") == ("planner", "p-2")
    assert Keys().prefix == "pdmp/default"
    for bad in ("pdmp/other/samples/ur5/c", "pdmp/lab1/samples/ur5", "pdmp/lab1/points/a/b", "x"):
        with pytest.raises(ProtocolError):
            k.parse_samples(bad)


@pytest.mark.parametrize("bad", ["", "*", "**", "a*", "a/b", "$x", "a$*", "a#b", "..", "a..b", "-a", "x" * 65,
                                 "a b", "é", 5, None])
def test_ids_refuse_injection(bad):
    with pytest.raises(ProtocolError):
        validate_id(bad)
    with pytest.raises(ProtocolError):
        Keys().samples("panda", bad)


def test_sanitize_id_is_valid():
    for s in ("my host.local", "--x", "a/b*c", "é", "...", "h" * 100):
        validate_id(sanitize_id(s))


def test_mutated_messages_raise_only_protocol_error():
    """Byte flips, truncations and splices of valid messages: decode succeeds (and then validates) or
    raises ProtocolError -- never another exception type."""
    rng = np.random.default_rng(11)
    msgs = [encode(_samples(8)), encode(_request()), encode(PlanReply.error("r", ErrorKind.BUSY, "x")),
            encode(PointBatch(map_id="m", xyz=np.zeros((4, 3), np.float32), labels=np.zeros(4, np.uint8))),
            encode(MapWeights(map_id="m", version=1, weights=b"abc")), encode(Stats(service="planner", instance="p"))]
    ok = bad = 0
    for _ in range(3000):
        data = bytearray(msgs[int(rng.integers(len(msgs)))])
        op = int(rng.integers(3))
        if op == 0:
            for i in rng.integers(0, len(data), size=int(rng.integers(1, 4))):
                data[int(i)] = int(rng.integers(256))
        elif op == 1:
            data = data[: int(rng.integers(len(data)))]
        else:
            other = msgs[int(rng.integers(len(msgs)))]
            cut = int(rng.integers(len(data)))
            data = data[:cut] + other[cut:]
        try:
            decode(bytes(data))
            ok += 1
        except ProtocolError:
            bad += 1
    assert bad > 1000 and ok + bad == 3000
