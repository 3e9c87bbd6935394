"""Transport benchmark: sample-batch throughput sampler -> planners, and request round-trip overhead.

    .venv/bin/python benchmarks/bench_transport.py [--seconds 5] [--batch 4096] [--json out.json]

1. Throughput: one publisher process encodes ``SampleBatch`` es ``(batch, 7)`` float32 and puts them
   as fast as zenoh takes them; 1 and then 2 subscriber processes (the planner's receive path: a
   callback subscriber into a ``BoundedInbox``, drop oldest) decode each batch with full validation
   and count configurations. Reported: configs/s delivered per
   subscriber and in total. Goal: >= 1e6 configs/s delivered on loopback.
2. Round trip: a responder process with a ``plan/<id>`` queryable that decodes the ``PlanRequest``
   and replies with an encoded ``PlanReply`` (a 50-waypoint path) without planning; the client sends
   sequential requests through :class:`PlannerClient`. The time measured is what the transport and
   codec add to a request. Goal: < 5 ms.

Processes are started with the multiprocessing *spawn* context (zenoh breaks after fork); every
session is multicast-scouting off on tcp/127.0.0.1. Prints a summary and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import socket
import sys
import time
from pathlib import Path


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(endpoint: str, listen: bool):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints" if listen else "connect/endpoints", f'["{endpoint}"]')
    return zenoh.open(c)


def _publisher(endpoint: str, batch: int, seconds: float, ready, go, out) -> None:
    import numpy as np
    import torch
    import zenoh

    torch.set_num_threads(1)
    from pdmp.protocol import Keys, SampleBatch, SampleTag, encode

    s = _session(endpoint, listen=True)
    pub = s.declare_publisher(Keys("bench").samples("panda", "divider"), congestion_control=zenoh.CongestionControl.DROP)
    Q = np.random.default_rng(0).uniform(-2, 2, (batch, 7)).astype(np.float32)
    ready.set()
    go.wait()
    n, seq, t0 = 0, 0, time.perf_counter()
    try:
        while time.perf_counter() - t0 < seconds:
            seq += 1
            pub.put(encode(SampleBatch(robot="panda", map_id="divider", map_version=1, source=SampleTag.MORPHED,
                                       configs=Q, seq=seq, sampler="bench", stamp=time.time())))
            n += batch
        out.put(("pub", n, time.perf_counter() - t0))
    finally:
        pub.undeclare()
        s.close()


def _subscriber(endpoint: str, name: str, seconds: float, ready, go, out) -> None:
    from pdmp.protocol import Keys, SampleBatch, decode
    from pdmp_services.common import BoundedInbox, Counters

    s = _session(endpoint, listen=False)
    # the planner's receive path: callback subscriber -> bounded inbox (drop oldest) -> decode
    inbox = BoundedInbox(Counters(), "samples", max_items=256, max_bytes=256 << 20, max_item_bytes=16 << 20)
    sub = s.declare_subscriber(Keys("bench").samples_all, inbox.on_sample)
    ready.set()
    go.wait()
    n = b = 0
    t_first = t_last = None
    t_end = time.perf_counter() + seconds + 1.0
    try:
        while time.perf_counter() < t_end:
            item = inbox.pop(timeout=0.05)
            if item is None:
                continue
            m = decode(item[1], SampleBatch)
            now = time.perf_counter()
            t_first = t_first or now
            t_last = now
            n += m.configs.shape[0]
            b += 1
        dt = (t_last - t_first) if t_first and t_last and t_last > t_first else float("nan")
        out.put((name, n, dt, b, inbox.dropped))
    finally:
        sub.undeclare()
        s.close()


def throughput(n_subs: int, batch: int, seconds: float) -> dict:
    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{_port()}"
    go, out = ctx.Event(), ctx.Queue()
    ready = [ctx.Event() for _ in range(n_subs + 1)]
    procs = [ctx.Process(target=_publisher, args=(ep, batch, seconds, ready[0], go, out))]
    procs[0].start()
    ready[0].wait(60)
    for i in range(n_subs):
        p = ctx.Process(target=_subscriber, args=(ep, f"sub{i}", seconds, ready[i + 1], go, out))
        p.start()
        procs.append(p)
    try:
        for r in ready:
            r.wait(60)
        time.sleep(1.0)  # let the subscriptions propagate
        go.set()
        res = [out.get(timeout=seconds + 60) for _ in procs]
    finally:
        for p in procs:
            p.join(30)
            if p.is_alive():
                p.kill()
    pub = next(r for r in res if r[0] == "pub")
    subs = [r for r in res if r[0] != "pub"]
    per = [{"configs": n, "seconds": dt, "batches": b, "dropped_batches": d,
            "configs_per_s": n / dt if dt == dt and dt > 0 else 0.0} for _, n, dt, b, d in subs]
    return {"subscribers": n_subs, "batch": batch, "published_configs_per_s": pub[1] / pub[2],
            "per_subscriber": per, "delivered_total_configs_per_s": sum(p["configs_per_s"] for p in per),
            "min_per_subscriber_configs_per_s": min(p["configs_per_s"] for p in per)}


def _responder(endpoint: str, ready, stop) -> None:
    import numpy as np
    from pdmp.protocol import Keys, PlanReply, PlanRequest, decode, encode
    from pdmp.types import PlanStatus

    s = _session(endpoint, listen=True)
    keys = Keys("bench")
    path = np.zeros((50, 7))

    def on_query(q) -> None:
        req = decode(q.payload.to_bytes(), PlanRequest)
        rep = PlanReply(request_id=req.request_id, status=PlanStatus.SOLVED, path=path, planner=req.planner,
                        instance="r1", time_to_solution=0.0)
        q.reply(q.key_expr, encode(rep))
        q.drop()

    qa = s.declare_queryable(keys.plan("r1"), on_query)
    tok = s.liveliness().declare_token(keys.alive("planner", "r1"))
    ready.set()
    try:
        stop.wait(600)
    finally:
        tok.undeclare()
        qa.undeclare()
        s.close()


def round_trip(n: int) -> dict:
    import numpy as np
    from pdmp_services.client import PlannerClient

    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{_port()}"
    ready, stop = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_responder, args=(ep, ready, stop))
    p.start()
    s = None
    try:
        ready.wait(60)
        s = _session(ep, listen=False)
        with PlannerClient(s, namespace="bench") as client:
            client.wait_for_planners(1, timeout=20)
            start, goal = np.zeros(7), np.ones(7)
            for _ in range(20):  # warm-up
                client.plan("panda", "divider", start, goal, budget=1.0)
            lat = []
            for _ in range(n):
                t0 = time.perf_counter()
                client.plan("panda", "divider", start, goal, budget=1.0)
                lat.append(time.perf_counter() - t0)
        a = np.asarray(lat) * 1e3
        return {"requests": n, "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
                "mean_ms": float(a.mean()), "max_ms": float(a.max())}
    finally:
        if s is not None:
            s.close()
        stop.set()
        p.join(30)
        if p.is_alive():
            p.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="publishing time per throughput run")
    ap.add_argument("--batch", type=int, default=4096, help="configurations per batch")
    ap.add_argument("--requests", type=int, default=300, help="sequential requests for the round trip")
    ap.add_argument("--json", default="out/bench_transport.json", help="output JSON path")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    result = {"machine": {"python": platform.python_version(), "cpus": mp.cpu_count(), "node": platform.node()},
              "throughput": [throughput(k, a.batch, a.seconds) for k in (1, 2)],
              "round_trip": round_trip(a.requests)}
    for t in result["throughput"]:
        print(f"{t['subscribers']} subscriber(s), batch {t['batch']}: published {t['published_configs_per_s']:.3g} "
              f"configs/s, delivered {t['delivered_total_configs_per_s']:.3g} configs/s in total, "
              f"{t['min_per_subscriber_configs_per_s']:.3g} configs/s to the slowest subscriber (goal >= 1e6)")
    rt = result["round_trip"]
    print(f"request round trip over the transport (no planning): p50 {rt['p50_ms']:.2f} ms, p99 {rt['p99_ms']:.2f} ms "
          f"(goal < 5 ms added)")
    path = Path(a.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
