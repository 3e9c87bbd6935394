"""pdmp_services.common: the zenoh flags (and their environment defaults) become the zenoh config;
rejection counters; the instance id is always a valid key chunk."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from pdmp.protocol import validate_id
from pdmp_services.common import (
    BoundedInbox,
    Counters,
    ServiceConfigError,
    add_service_args,
    add_zenoh_args,
    default_instance,
    zenoh_config,
)

REPO = Path(__file__).resolve().parents[2]


def _parse(argv, env=None, monkeypatch=None):
    if monkeypatch is not None:
        for k, v in (env or {}).items():
            monkeypatch.setenv(k, v)
    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    return p.parse_args(argv)


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_flags_make_the_zenoh_config():
    a = _parse(["--mode", "client", "--connect", "tcp/127.0.0.1:7000", "--connect", "tcp/127.0.0.1:7001",
                "--listen", "tcp/127.0.0.1:7002", "--no-multicast-scouting", "--namespace", "lab1"])
    c = zenoh_config(a)
    assert _get(c, "mode") == "client"
    assert _get(c, "connect/endpoints") == ["tcp/127.0.0.1:7000", "tcp/127.0.0.1:7001"]
    assert _get(c, "listen/endpoints") == ["tcp/127.0.0.1:7002"]
    assert _get(c, "scouting/multicast/enabled") is False
    assert _get(c, "connect/timeout_ms")["client"] == -1  # services wait for their router
    assert _get(c, "transport/link/rx/max_message_size") < 1 << 30
    assert a.namespace == "lab1"


def test_environment_gives_the_defaults(monkeypatch):
    a = _parse([], {"PDMP_ZENOH_MODE": "client", "PDMP_ZENOH_CONNECT": "tcp/router:7447,tcp/backup:7447",
                    "PDMP_NO_MULTICAST_SCOUTING": "1", "PDMP_NAMESPACE": "cell3"}, monkeypatch)
    c = zenoh_config(a)
    assert a.mode == "client" and a.no_multicast_scouting and a.namespace == "cell3"
    assert _get(c, "connect/endpoints") == ["tcp/router:7447", "tcp/backup:7447"]


def test_config_file_then_flags(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7100"] } }')
    c = zenoh_config(_parse(["--config", str(f), "--mode", "client"]))
    assert _get(c, "mode") == "client" and _get(c, "listen/endpoints") == ["tcp/127.0.0.1:7100"]


def test_bad_mode_and_bad_endpoint_are_refused():
    with pytest.raises(SystemExit):
        _parse(["--mode", "satellite"])
    with pytest.raises(ServiceConfigError, match="connect"):  # zenoh validates the endpoint syntax
        zenoh_config(_parse(["--connect", "not an endpoint"]))


def test_counters_count_rejections_by_reason_and_key():
    c = Counters()
    for _ in range(3):
        c.reject("bad_version", "samples", "v=9")
    c.reject("not_finite", "plan")
    c.inc("requests", 2)
    c.set("queue_depth", 4)
    counts, rejected, gauges, _ = c.snapshot()
    assert rejected == {"bad_version": 3, "on_samples": 3, "not_finite": 1, "on_plan": 1}
    assert counts == {"requests": 2} and gauges == {"queue_depth": 4.0}


def test_service_args_and_instance_id():
    p = argparse.ArgumentParser()
    add_service_args(p, "planner")
    a = p.parse_args(["--instance", "p-1", "--stats-period", "0.5"])
    assert a.instance == "p-1" and a.stats_period == 0.5
    validate_id(default_instance("map-trainer"))


class _Payload:
    def __init__(self, b: bytes) -> None:
        self.b = b

    def __len__(self) -> int:
        return len(self.b)

    def to_bytes(self) -> bytes:
        return self.b


class _Sample:
    def __init__(self, key: str, b: bytes) -> None:
        self.key_expr, self.payload = key, _Payload(b)


def test_bounded_inbox_drops_oldest_and_refuses_oversize():
    c = Counters()
    box = BoundedInbox(c, "samples", max_items=3, max_bytes=1000, max_item_bytes=600)
    for i in range(5):
        box.on_sample(_Sample(f"k/{i}", bytes([i]) * 10))
    assert len(box) == 3 and box.dropped == 2
    assert [box.pop(0)[0] for _ in range(3)] == ["k/2", "k/3", "k/4"]  # FIFO of the newest
    assert box.pop(0.01) is None
    box.on_sample(_Sample("big", b"x" * 601))  # refused before queueing
    assert len(box) == 0 and c.snapshot()[1]["oversize"] == 1
    for i in range(3):  # byte bound: 3 x 400 > 1000 keeps the newest two
        box.on_sample(_Sample(f"m/{i}", b"y" * 400))
    assert len(box) == 2 and box.pop(0)[0] == "m/1"
    assert c.snapshot()[0]["dropped_samples"] == 3


def test_planner_service_defensive_flag_and_its_sampler(monkeypatch):
    import numpy as np
    from pdmp.bucket import Bucket
    from pdmp.mixture import DEFAULT, DefensiveMixture
    from pdmp.space import JointSpace
    from pdmp.types import SampleSource
    from pdmp_services.planner import make_bucket_sampler, register_args

    monkeypatch.delenv("PDMP_DEFENSIVE", raising=False)
    p = argparse.ArgumentParser()
    register_args(p)
    assert p.parse_args([]).defensive is None  # the service then uses pdmp.mixture.DEFAULT
    assert DefensiveMixture.parse(p.parse_args(["--defensive", "0.5,1,0.25"]).defensive) == DefensiveMixture(0.5, 1, 0.25)
    monkeypatch.setenv("PDMP_DEFENSIVE", "off")
    p = argparse.ArgumentParser()
    register_args(p)
    assert not DefensiveMixture.parse(p.parse_args([]).defensive).enabled
    assert DEFAULT.enabled

    space = JointSpace(("a", "b"), np.zeros(2), np.ones(2), np.zeros(2, bool))
    b = Bucket(16, space, np.random.default_rng(0))
    b.push_batch(np.full((16, 2), 0.5), np.full(16, SampleSource.MORPHED, dtype=np.uint8))
    s = make_bucket_sampler(b, DefensiveMixture(0.0, 0.0, 1.0), seed=3)  # every draw the prior's, at once
    assert all(s.sample()[1] is SampleSource.PRIOR for _ in range(10))
    assert len(b) == 16 and b.stats().prior_defensive == 10
    s = make_bucket_sampler(b, None, seed=3)  # no mixture: the bucket's samples
    assert s.sample()[1] is SampleSource.MORPHED


def test_router_keeps_a_config_files_tls_endpoints_and_the_environments(monkeypatch):
    from pdmp_services.router import DEFAULT_LISTEN, default_listen
    from pdmp_services.router import register_args as router_args

    p = argparse.ArgumentParser()
    router_args(p)
    a = p.parse_args(["--config", str(REPO / "docker" / "zenoh-tls-router.json5")])
    default_listen(a)
    assert json.loads(zenoh_config(a).get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]  # was tcp: TLS off
    monkeypatch.setenv("PDMP_ZENOH_LISTEN", "tcp/127.0.0.1:7999")
    a = p.parse_args([])
    default_listen(a)
    assert json.loads(zenoh_config(a).get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    monkeypatch.delenv("PDMP_ZENOH_LISTEN")
    a = p.parse_args([])
    default_listen(a)
    assert a.listen == [DEFAULT_LISTEN]


def test_a_clients_connect_timeout_bounds_a_config_files_endpoints_too():
    from pdmp_services.commands import request

    p = argparse.ArgumentParser()
    request.register(p.add_subparsers())
    cfg = str(REPO / "docker" / "zenoh-tls-client.json5")
    a = p.parse_args(["request", "stats", "--config", cfg])  # the request commands wait 10 s by default
    assert json.loads(zenoh_config(a).get_json("connect/timeout_ms"))["client"] == 10000
    a = p.parse_args(["request", "stats", "--config", cfg, "--connect-timeout", "-1"])  # as the file says
    assert json.loads(zenoh_config(a).get_json("connect/timeout_ms")) in (-1, {"router": -1, "peer": -1, "client": -1})


def test_request_plan_exit_code_says_whether_a_path_came_back():
    import numpy as np
    from pdmp.protocol import ErrorKind, PlanReply
    from pdmp.types import PlanStatus
    from pdmp_services.commands.request import plan_exit_code

    path = np.zeros((2, 7))
    assert plan_exit_code(PlanReply(request_id="r", status=PlanStatus.SOLVED, path=path)) == 0
    for st in (PlanStatus.TIMEOUT, PlanStatus.INVALID_START, PlanStatus.INVALID_GOAL):  # were all exit 0
        assert plan_exit_code(PlanReply(request_id="r", status=st, path=np.zeros((0, 7)))) == 4
    assert plan_exit_code(PlanReply.error("r", ErrorKind.BUSY, "busy")) == 1


def test_sensor_observes_the_robot_the_deployment_serves(monkeypatch):
    from pdmp_services.sensor import register_args as sensor_args

    def robot() -> str:
        p = argparse.ArgumentParser()
        sensor_args(p)
        return p.parse_args([]).robot

    monkeypatch.delenv("PDMP_ROBOT", raising=False)
    monkeypatch.setenv("PDMP_ROBOTS", "jaco")  # compose's variable: the sensor used to ignore it (panda)
    assert robot() == "jaco"
    monkeypatch.setenv("PDMP_ROBOT", "ur5")
    assert robot() == "ur5"
    monkeypatch.delenv("PDMP_ROBOT")
    monkeypatch.delenv("PDMP_ROBOTS")
    assert robot() == "panda"


def test_stats_are_attributed_by_their_key_not_their_payload():
    from pdmp.protocol import Keys, Stats, encode
    from pdmp_services.common import stats_from_sample

    class _Sample:
        def __init__(self, key, data):
            self.key_expr, self.payload = key, type("P", (), {"to_bytes": lambda _self: data})()

    keys = Keys("ns")
    st = Stats(service="planner", instance="p1", uptime_s=1.0)
    assert stats_from_sample(keys, _Sample(keys.stats("planner", "p1"), encode(st))).instance == "p1"
    # a sensor's key (all the ACL lets it publish on) claiming to be planner p1: ignored
    assert stats_from_sample(keys, _Sample(keys.stats("sensor", "s1"), encode(st))) is None
    assert stats_from_sample(keys, _Sample(keys.stats("planner", "p1"), b"junk")) is None
