"""Security: nothing received is unpickled or evaluated; size caps; weights checked before a hot swap;
namespaces isolate deployments; mutual TLS between a router and the services (certificates made
here with ``docker/tls/make-certs.sh``, configuration from ``docker/zenoh-tls-*.json5``)."""

from __future__ import annotations

import ast
import io
import json
import re
import subprocess
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch
import zenoh
from faultlib import KEYS, NS, ROBOT, SCENE, FaultSystem, Procs, wait_for, zflags
from hostile import pickle_payload
from pdmp.occupancy import OccupancyNet, map_to_bytes
from pdmp.protocol import (
    DEFAULT_LIMITS,
    Keys,
    MapWeights,
    PlanReply,
    PlanRequest,
    ProtocolError,
    decode,
    encode,
)
from pdmp_services.client import NoPlannerError, PlannerClient
from pdmp_services.demo import StatsWatcher, free_port

pytestmark = [pytest.mark.faults, pytest.mark.integration]

REPO = Path(__file__).resolve().parents[2]
BLOCK = zenoh.CongestionControl.BLOCK


# ---------------------------------------------------------------------------------------------- source


def _calls(tree: ast.AST) -> list[tuple[str, int, ast.Call]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else (
                f"{f.value.id}.{f.attr}" if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                else f".{f.attr}" if isinstance(f, ast.Attribute) else "")  # a method call: not a builtin
            out.append((name, node.lineno, node))
    return out


def test_no_unpickling_or_evaluation_in_the_code_that_handles_received_data():
    """The library and the services never call pickle/marshal/shelve/dill loaders, eval/exec/compile,
    ``torch.load``, unsafe YAML loaders or numpy loads with ``allow_pickle``; msgpack decoding refuses
    extension types."""
    forbidden_modules = {"pickle", "cPickle", "marshal", "shelve", "dill", "cloudpickle", "joblib"}
    forbidden_calls = {"eval", "exec", "compile", "__import__", "torch.load", "yaml.load", "yaml.unsafe_load",
                       "pickle.loads", "pickle.load", "marshal.loads", "jsonpickle.decode"}
    files = sorted((REPO / "shared" / "pdmp").rglob("*.py")) + sorted((REPO / "services").rglob("*.py"))
    assert len(files) > 20
    bad = []
    for p in files:
        src = p.read_text()
        tree = ast.parse(src, str(p))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                bad += [f"{p}:{node.lineno} import {a.name}" for a in node.names if a.name.split(".")[0] in forbidden_modules]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in forbidden_modules:
                bad.append(f"{p}:{node.lineno} from {node.module} import")
        for name, line, call in _calls(tree):
            if name in forbidden_calls:
                bad.append(f"{p}:{line} {name}(...)")
            if name.endswith("load") and any(k.arg == "allow_pickle" and not (
                    isinstance(k.value, ast.Constant) and k.value.value is False) for k in call.keywords):
                bad.append(f"{p}:{line} {name}(allow_pickle=...)")
        if re.search(r"\bunpackb\([^)]*ext_hook\s*=\s*None", src):
            bad.append(f"{p}: msgpack ext types allowed")
    assert not bad, "\n".join(bad)
    # the wire codec itself: extension types and pickles are refused
    with pytest.raises(ProtocolError) as ei:
        decode(msgpack.packb(msgpack.ExtType(1, b"x")))
    assert ei.value.reason in ("bad_type", "not_msgpack")
    with pytest.raises(ProtocolError):
        decode(pickle_payload(Path("/nonexistent/never")))


# ---------------------------------------------------------------------------------------------- live


def _rejected(system: FaultSystem, service: str, inst: str, key: str, after: float | None = None) -> int:
    return system.fresh_stats(service, inst, after=after).rejected.get(key, 0)


def test_pickles_are_refused_on_every_key_and_never_unpickled(system: FaultSystem, easy_query, tmp_path):
    marker = tmp_path / "unpickled"
    evil = pickle_payload(marker)
    buf = io.BytesIO()
    torch.save(OccupancyNet((-1.0, -1.0, -0.2), (1.0, 1.0, 1.5), hidden=(8, 8)).state_dict(), buf)  # a pickle zip
    s = system.session
    before = {n: system.fresh_stats(k, n).rejected for n, k in
              (("pA", "planner"), ("pB", "planner"), ("s1", "sampler"), ("mt", "map-trainer"))}
    s.put(KEYS.samples(ROBOT, SCENE), evil, congestion_control=BLOCK)
    s.put(KEYS.points(SCENE), evil, congestion_control=BLOCK)
    s.put(KEYS.maps(SCENE), evil, congestion_control=BLOCK)
    for blob in (evil, buf.getvalue()):  # a valid envelope carrying a pickle as the weights
        s.put(KEYS.maps(SCENE), encode(MapWeights(map_id=SCENE, version=10**9, weights=blob)), congestion_control=BLOCK)
        time.sleep(0.05)
    for inst in ("pA", "pB"):
        reps = [decode(r.ok.payload.to_bytes(), PlanReply) for r in s.get(KEYS.plan(inst), payload=evil, timeout=10)
                if r.ok is not None]
        assert len(reps) == 1 and reps[0].error_kind.value == "malformed", reps
    t = time.time()
    wait_for(lambda: all((x := system.stats(k, n)) and x.stamp > t for n, k in
                         (("pA", "planner"), ("s1", "sampler"), ("mt", "map-trainer"))), 10, "stats")

    def d(n, k, key):
        return system.stats(k, n).rejected.get(key, 0) - before[n].get(key, 0)

    wait_for(lambda: d("s1", "sampler", "bad_weights") == 2, 10, "weights pickles refused", system.procs)
    assert d("pA", "planner", "on_samples") == 1 and d("pB", "planner", "on_samples") == 1
    assert d("pA", "planner", "on_plan") == 1 and d("mt", "map-trainer", "on_points") == 1
    assert d("s1", "sampler", "on_maps") == 3
    assert not marker.exists(), "something unpickled a received payload"


def test_size_caps_refuse_oversize_messages(system: FaultSystem, easy_query):
    big = PlanRequest(request_id="big", robot=ROBOT, start=easy_query[0], goal=easy_query[1], scene=SCENE,
                      scene_inline=None)
    with pytest.raises(ProtocolError, match="cap"):  # a sender never emits what a peer refuses
        encode(MapWeights(map_id=SCENE, version=1, weights=b"\x00" * (DEFAULT_LIMITS.max_message_bytes + 1)))
    s = system.session
    before = {p: system.fresh_stats("planner", p).rejected.get("oversize", 0) for p in system.PLANNERS}
    # a plan request padded past the 64 MiB message cap: one typed reply naming the cap
    wire = msgpack.unpackb(encode(big), raw=False)
    wire["pad"] = b"\x00" * DEFAULT_LIMITS.max_message_bytes
    reps = [decode(r.ok.payload.to_bytes(), PlanReply)
            for r in s.get(KEYS.plan("pA"), payload=msgpack.packb(wire, use_bin_type=True), timeout=30) if r.ok]
    assert len(reps) == 1 and reps[0].error_kind.value == "malformed" and "cap" in reps[0].error_message
    # a sample batch past the planners' 16 MiB inbox cap is refused before it is queued or decoded
    s.put(KEYS.samples(ROBOT, SCENE), b"\x00" * ((16 << 20) + 1), congestion_control=BLOCK)
    wait_for(lambda: all(system.stats("planner", p).rejected.get("oversize", 0) - before[p] >= (2 if p == "pA" else 1)
                         for p in system.PLANNERS), 15, "oversize rejections counted", system.procs)


def _map_doc(seed: int) -> dict:
    torch.manual_seed(seed)
    return msgpack.unpackb(map_to_bytes(OccupancyNet((-1.0, -1.0, -0.2), (1.0, 1.0, 1.5), hidden=(16, 16))), raw=False)


def test_weights_are_checked_before_a_hot_swap(system: FaultSystem, easy_query):
    """Bad weights (map schema version, shapes, NaN values, infinite bounds, architecture) are each
    refused with the last good map kept; a valid newer version is then swapped in (the control)."""
    s = system.session
    st = system.fresh_stats("sampler", "s1")
    v = int(st.info[f"map_{SCENE}"])
    before = st.rejected.get("bad_weights", 0)
    good = _map_doc(3)
    names = sorted(good["tensors"])
    bad_docs = []
    d = json.loads(json.dumps({k: x for k, x in good.items() if k != "tensors"}))
    d["tensors"] = good["tensors"]
    bad_docs.append(dict(d, version=3))  # unsupported map schema version (1 and 2 are read)
    bad_docs.append(dict(d, schema="torch.nn.Module"))
    t = {k: dict(x) for k, x in good["tensors"].items()}
    t[names[0]]["shape"] = [17, 3]
    bad_docs.append(dict(d, tensors=t))  # shapes
    t = {k: dict(x) for k, x in good["tensors"].items()}
    a = np.frombuffer(t[names[1]]["data"], "<f4").copy()
    a[0] = np.nan
    t[names[1]]["data"] = a.tobytes()
    bad_docs.append(dict(d, tensors=t))  # NaN weight
    bad_docs.append(dict(d, bounds=[[0.0, 0.0, -np.inf], [1.0, 1.0, 1.0]]))  # infinite bounds
    bad_docs.append(dict(d, arch=dict(d["arch"], hidden=[16, 16, 16])))  # architecture vs tensors
    for i, doc in enumerate(bad_docs):
        s.put(KEYS.maps(SCENE), encode(MapWeights(map_id=SCENE, version=v + 1 + i, weights=msgpack.packb(doc, use_bin_type=True))),
              congestion_control=BLOCK)
        time.sleep(0.05)
    wait_for(lambda: system.stats("sampler", "s1").rejected.get("bad_weights", 0) - before == len(bad_docs), 15,
             "every bad map refused", system.procs)
    st = system.fresh_stats("sampler", "s1")
    assert st.info[f"map_{SCENE}"] == str(v) and st.counters.get("configs_morphed", 0) > 0
    with PlannerClient(s, namespace=NS, grace=10.0) as client:
        rep = client.plan(ROBOT, SCENE, *easy_query, planner="rrtstar", budget=0.3, seed=4, instance="pA")
        assert rep.ok and rep.map_version == v
        # control: the same checks pass a valid newer map, which is swapped in and reaches the planners
        s.put(KEYS.maps(SCENE), encode(MapWeights(map_id=SCENE, version=v + 100, weights=msgpack.packb(good, use_bin_type=True))),
              congestion_control=BLOCK)
        wait_for(lambda: system.stats("sampler", "s1").info.get(f"map_{SCENE}") == str(v + 100), 15, "valid swap")
        wait_for(lambda: all(system.version_at(p) == v + 100 for p in system.PLANNERS), 15, "planners see it")


def test_namespaces_isolate_deployments(system: FaultSystem, easy_query):
    """A planner of namespace ``faults-b`` on the same router: no samples, requests or discovery cross."""
    other = Keys("faults-b")
    s = system.session
    seen: list[str] = []
    sub = s.declare_subscriber(f"{other.prefix}/**", lambda x: seen.append(str(x.key_expr)))
    watcher_b = StatsWatcher(s, other)
    system.procs.start("pX", ["serve", "planner", *zflags(system.ep, ns="faults-b"), "--instance", "pX",
                              "--robots", ROBOT, "--scenes", SCENE, "--warm", "--concurrency", "1"])
    try:
        wait_for(lambda: any(x.instance == "pX" for x in watcher_b.of("planner")), 180, "pX up", system.procs)
        with PlannerClient(s, namespace="faults-b", grace=10.0) as cb, PlannerClient(s, namespace=NS, grace=10.0) as ca:
            assert cb.wait_for_planners(1, timeout=10) == ["pX"]
            assert ca.planners(refresh=True) == ["pA", "pB"]
            with pytest.raises(NoPlannerError):  # an instance of namespace A is unreachable from B
                cb.plan(ROBOT, SCENE, *easy_query, budget=1.0, instance="pA")
            rep_b = cb.plan(ROBOT, SCENE, *easy_query, planner="rrtstar", budget=0.3, seed=1)
            rep_a = ca.plan(ROBOT, SCENE, *easy_query, planner="rrtstar", budget=0.3, seed=1)
        assert rep_b.ok and rep_b.instance == "pX" and rep_b.samples_morphed == 0 and rep_b.map_version == -1
        assert rep_a.ok and rep_a.instance in ("pA", "pB") and rep_a.samples_morphed > 0
        time.sleep(1.0)  # the sampler of namespace A publishes throughout
        pX = [x for x in watcher_b.of("planner") if x.instance == "pX"][0]
        assert pX.counters.get("sample_batches", 0) == 0, "samples of namespace A reached namespace B"
        assert seen and all(k.startswith(f"{other.prefix}/") for k in seen)
        assert not [k for k in seen if "/samples/" in k or "/maps/" in k], set(seen)
        assert all(x.instance in ("pA", "pB", "s1", "mt") for sv in ("planner", "sampler", "map-trainer")
                   for x in system.watcher.of(sv))
    finally:
        system.procs.stop("pX")
        watcher_b.close()
        sub.undeclare()


# ---------------------------------------------------------------------------------------------- TLS


def _certs(out: Path, services: list[str]) -> Path:
    subprocess.run(["sh", str(REPO / "docker" / "tls" / "make-certs.sh"), str(out), *services], check=True,
                   capture_output=True, timeout=60)
    return out


def _tls_config(template: str, cert_dir: Path, out: Path, namespace: str = "tls") -> Path:
    """The shipped JSON5 configuration with ``/certs/`` pointing at ``cert_dir`` (and the access
    control rules, written for namespace ``default``, for ``namespace``)."""
    text = (REPO / "docker" / template).read_text().replace("/certs/", f"{cert_dir}/")
    out.write_text(text.replace("pdmp/default/", f"pdmp/{namespace}/"))
    return out


def _tls_session(cfg: Path, ep: str, timeout_ms: int = 30000, **overrides: str) -> zenoh.Session:
    conf = zenoh.Config.from_file(str(cfg))
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    conf.insert_json5("connect/exit_on_failure", '{"router": true, "peer": true, "client": true}')
    for k, v in overrides.items():
        conf.insert_json5(k, v)
    return zenoh.open(conf)


def test_mutual_tls_and_access_control_between_router_services_and_client(tmp_path, easy_query):
    """A ``pdmp serve router`` configured by ``docker/zenoh-tls-acl-router.json5`` (mutual TLS +
    access control by certificate common name) and a ``pdmp serve planner`` by
    ``docker/zenoh-tls-client.json5``, with certificates of a CA made here by
    ``docker/tls/make-certs.sh``: a request is answered over ``tls/``. Refused by the router: a
    plain-TCP client, a client without a certificate, one with a certificate of another CA; and,
    for a peer with the ``sensor`` certificate, publishing sample batches, querying a planner and
    posing as a planner (while the same batch from the ``sampler`` certificate goes through)."""
    from pdmp.protocol import SampleBatch, SampleTag

    ns = "tls"
    keys = Keys(ns)
    certs = _certs(tmp_path / "certs", ["planner-1", "client", "sampler", "sensor"])
    rogue = _certs(tmp_path / "rogue", ["client"])
    ep = f"tls/127.0.0.1:{free_port()}"
    router_cfg = _tls_config("zenoh-tls-acl-router.json5", certs / "router", tmp_path / "router.json5")
    cfg = {n: _tls_config("zenoh-tls-client.json5", certs / n, tmp_path / f"{n}.json5")
           for n in ("planner-1", "client", "sampler", "sensor")}
    rogue_cfg = _tls_config("zenoh-tls-client.json5", rogue / "client", tmp_path / "rogue.json5")
    procs = Procs(tmp_path / "logs")
    sessions: list[zenoh.Session] = []
    entities: list = []
    try:
        procs.start("router", ["serve", "router", "--config", str(router_cfg), "--listen", ep])
        procs.start("planner", ["serve", "planner", "--config", str(cfg["planner-1"]), "--connect", ep,
                                "--namespace", ns, "--instance", "tls-planner", "--robots", ROBOT, "--scenes", SCENE,
                                "--warm", "--concurrency", "1", "--stats-period", "0.25"])
        wait_for(lambda: "router listening" in procs.log_text("router"), 120, "TLS router", procs)
        client_s = _tls_session(cfg["client"], ep)
        sessions.append(client_s)
        watcher = StatsWatcher(client_s, keys)
        entities.append(watcher)
        with PlannerClient(client_s, namespace=ns, grace=10.0) as client:
            assert client.wait_for_planners(1, timeout=180) == ["tls-planner"]
            rep = client.plan(ROBOT, SCENE, *easy_query, budget=2.0, seed=1)
            assert rep.ok and rep.instance == "tls-planner" and rep.status.value == "solved"

            def batches() -> int | None:
                st = [x for x in watcher.of("planner") if x.instance == "tls-planner"]
                return st[0].counters.get("sample_batches", 0) if st else None

            wait_for(lambda: batches() is not None, 10, "planner stats over TLS", procs)
            # access control: the sensor's certificate may publish points only
            sensor_s = _tls_session(cfg["sensor"], ep)
            sessions.append(sensor_s)
            from pdmp.robots import load_robot

            sp = load_robot(ROBOT).space
            mid = np.tile((sp.lower + sp.upper) / 2, (4, 1)).astype(np.float32)  # a valid batch
            batch = encode(SampleBatch(robot=ROBOT, map_id=SCENE, map_version=0, source=SampleTag.PRIOR,
                                       configs=mid, seq=1))
            sensor_s.put(keys.samples(ROBOT, SCENE), batch)
            req = encode(PlanRequest(request_id="from-sensor", robot=ROBOT, start=easy_query[0], goal=easy_query[1],
                                     scene=SCENE, budget_s=1.0))
            assert [r for r in sensor_s.get(keys.plan("tls-planner"), payload=req, timeout=3.0) if r.ok is not None] == []
            entities.append(sensor_s.declare_queryable(keys.plan("rogue"), lambda q: (q.reply(q.key_expr, b"x"), q.drop())))
            entities.append(sensor_s.liveliness().declare_token(keys.alive("planner", "rogue")))
            time.sleep(1.5)
            assert batches() == 0, "a batch from the sensor's certificate reached the planner"
            assert client.planners(refresh=True, timeout=1.0) == ["tls-planner"], "a rogue planner was discovered"
            assert [r for r in client_s.get(keys.plan("rogue"), payload=req, timeout=2.0) if r.ok is not None] == []
            # control: the same batch from the sampler's certificate goes through
            sampler_s = _tls_session(cfg["sampler"], ep)
            sessions.append(sampler_s)
            sampler_s.put(keys.samples(ROBOT, SCENE), batch)
            wait_for(lambda: (batches() or 0) >= 1, 10, "the sampler's batch at the planner", procs)
        port = ep.rsplit(":", 1)[1]
        for what, cfg_, ep_, over in (
            ("plain tcp", None, f"tcp/127.0.0.1:{port}", {}),
            ("no client certificate", cfg["client"], ep, {"transport/link/tls/enable_mtls": "false",
                                                          "transport/link/tls/connect_certificate": "null",
                                                          "transport/link/tls/connect_private_key": "null"}),
            ("certificate of another CA", rogue_cfg, ep, {"transport/link/tls/root_ca_certificate":
                                                          json.dumps(str(certs / "ca.pem"))}),
        ):
            if cfg_ is None:
                conf = zenoh.Config()
                for k, v in (("mode", '"client"'), ("scouting/multicast/enabled", "false"),
                             ("connect/endpoints", json.dumps([ep_])), ("connect/timeout_ms", "2000"),
                             ("connect/exit_on_failure", '{"router": true, "peer": true, "client": true}')):
                    conf.insert_json5(k, v)
                opener = lambda conf=conf: zenoh.open(conf)  # noqa: E731
            else:
                opener = lambda cfg_=cfg_, ep_=ep_, over=over: _tls_session(cfg_, ep_, 2000, **over)  # noqa: E731
            with pytest.raises(zenoh.ZError):
                opener().close()
            assert procs.procs["router"].poll() is None, what
        assert procs.procs["planner"].poll() is None
    finally:
        for e in reversed(entities):
            try:
                (e.close if isinstance(e, StatsWatcher) else e.undeclare)()
            except Exception:
                pass
        for x in sessions:
            x.close()
        procs.stop_all(timeout=15.0)


def test_compose_tls_overlay_wires_every_service(tmp_path):
    """``docker/compose.tls.yaml``: the router loads the TLS router config, every pdmp service the TLS
    client config and its own certificate directory (as ``make-certs.sh`` names them), over ``tls/``;
    the router certificate names the compose host ``router``."""
    import yaml

    base = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())["services"]
    tls = yaml.safe_load((REPO / "docker" / "compose.tls.yaml").read_text())["services"]
    assert set(tls) == set(base)
    assert tls["router"]["command"] == ["-c", "/config/zenoh-tls-router.json5"]
    script = (REPO / "docker" / "tls" / "make-certs.sh").read_text()
    defaults = re.search(r"set -- ([a-z0-9 -]+)\n", script).group(1).split()
    for name, svc in tls.items():
        mounts = dict(v.rsplit(":", 1)[0].split(":", 1) for v in svc["volumes"])
        for host, target in mounts.items():
            if target.startswith("/config/"):
                assert (REPO / "docker" / host).is_file(), host
        if name == "router":
            assert mounts["./tls/certs/router"] == "/certs"
            continue
        env = {**base[name].get("environment", {}), **svc["environment"]}
        assert env["PDMP_ZENOH_CONNECT"] == "tls/router:7447" and env["PDMP_ZENOH_MODE"] == "client"
        assert mounts[env["PDMP_ZENOH_CONFIG"].replace("/config/", "./")] == env["PDMP_ZENOH_CONFIG"]
        assert mounts[f"./tls/certs/{name}"] == "/certs" and name in defaults
    for f in ("zenoh-tls-router.json5", "zenoh-tls-client.json5"):
        conf = zenoh.Config.from_file(str(REPO / "docker" / f))
        t = json.loads(conf.get_json("transport/link/tls"))
        assert t["root_ca_certificate"] == "/certs/ca.pem"
        assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    certs = _certs(tmp_path / "c", ["sampler"])
    san = subprocess.run(["openssl", "x509", "-in", str(certs / "router" / "router.pem"), "-noout", "-ext",
                          "subjectAltName"], capture_output=True, text=True, check=True).stdout
    assert "DNS:router" in san and "IP Address:127.0.0.1" in san
