"""Load benchmark: two planner processes, one client sending many short requests, N at a time.

    .venv/bin/python benchmarks/bench_load.py [--requests 200] [--concurrency 20] [--planners 2]
                                              [--sampler] [--json out.json]

Starts ``pdmp serve router`` and ``--planners`` ``pdmp serve planner`` processes (client mode, own
process groups, tcp/127.0.0.1, multicast scouting off; ``--sampler`` adds a ``pdmp serve sampler``
publishing prior batches so the planners draw from their buckets), waits for them, then sends
``--requests`` short planning requests (RRT-Connect between two close collision-free
configurations of the scene: the planner work is milliseconds, so the service path dominates)
through one :class:`PlannerClient` from ``--concurrency`` threads. Checks that each request was
answered exactly once (reply ids vs sent ids, and the planners' own ``replies`` counters), prints
the latency distribution (p50, p90, p99, max) and the share per planner, and writes JSON.

The fault suite's load test (``tests/faults/test_load_fault.py``) uses :func:`run_load` and
:func:`short_query` from here on the shared deployment.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np


def short_query(robot_name: str = "panda", scene_name: str = "divider", seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Two valid configurations of ``scene_name`` whose straight edge (joint length 0.3 to 0.8)
    collides while a two-segment detour through a nearby free midpoint does not: the planners
    answer it from a few samples (milliseconds), and since the planners try the straight edge
    first, a query on a free edge would draw no sample at all."""
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    robot = load_robot(robot_name)
    sp = robot.space
    checker = CollisionChecker(robot, get_scene(scene_name, robot_name))
    rng = np.random.default_rng(seed)
    Q = sp.sample_uniform(rng, 512)
    Q = Q[checker.is_valid_batch(Q)]
    for a in Q:
        for _ in range(20):
            d = rng.normal(size=sp.dof)
            c = sp.clip(a + d / np.linalg.norm(d) * rng.uniform(0.3, 0.8))
            if not checker.is_valid(c) or checker.motion_valid(a, c):
                continue
            mid = sp.interpolate(a, c, 0.5)
            for _ in range(20):
                m = sp.clip(mid + rng.normal(scale=0.15, size=sp.dof))
                if checker.is_valid(m) and checker.motion_valid(a, m) and checker.motion_valid(m, c):
                    return a, c
    raise RuntimeError(f"no short query with a blocked straight edge and a free detour in scene {scene_name!r}")


def run_load(client: Any, robot: str, scene: str, query: tuple[np.ndarray, np.ndarray], n: int, concurrency: int,
             planner: str = "rrtc", budget: float = 2.0) -> list[dict[str, Any]]:
    """Send ``n`` requests through ``client`` (a connected :class:`PlannerClient`) from ``concurrency``
    threads; one record per request: ``i``, ``seed``, ``latency_s`` (send to reply), ``reply`` (the
    :class:`PlanReply`, or None) and ``error`` (the exception's repr, or None)."""
    start, goal = query

    def one(i: int) -> dict[str, Any]:
        t0 = time.perf_counter()
        try:
            rep = client.plan(robot, scene, start, goal, planner=planner, budget=budget, seed=1000 + i)
            return {"i": i, "seed": 1000 + i, "latency_s": time.perf_counter() - t0, "reply": rep, "error": None}
        except Exception as exc:  # recorded: the caller asserts on it
            return {"i": i, "seed": 1000 + i, "latency_s": time.perf_counter() - t0, "reply": None, "error": repr(exc)}

    with ThreadPoolExecutor(max_workers=concurrency) as pool:
        return list(pool.map(one, range(n)))


def summarize(records: list[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    """Latency percentiles (ms), per-instance counts, errors, duplicates."""
    lat = np.array([r["latency_s"] for r in records if r["reply"] is not None]) * 1e3
    reps = [r["reply"] for r in records if r["reply"] is not None]
    ids = Counter(r.request_id for r in reps)
    pct = (lambda q: float(np.percentile(lat, q))) if len(lat) else (lambda q: float("nan"))
    return {
        "requests": len(records), "answered": len(reps), "errors": [r["error"] for r in records if r["error"]],
        "typed_errors": Counter(r.error_kind.value for r in reps if not r.ok),
        "statuses": Counter(r.status.value for r in reps), "duplicate_ids": sum(c - 1 for c in ids.values()),
        "per_instance": dict(Counter(r.instance for r in reps)),
        "latency_ms": {"p50": pct(50), "p90": pct(90), "p99": pct(99), "max": float(lat.max()) if len(lat) else None,
                       "mean": float(lat.mean()) if len(lat) else None},
        "wall_s": wall_s, "requests_per_s": len(reps) / wall_s if wall_s > 0 else None,
    }


def main(argv: list[str] | None = None) -> int:
    import torch
    import zenoh  # noqa: F401 - fail early when missing
    from pdmp.protocol import Keys
    from pdmp_services.client import PlannerClient
    from pdmp_services.demo import ProcessGroup, StatsWatcher, free_port, loopback_session

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--concurrency", type=int, default=20)
    ap.add_argument("--planners", type=int, default=2)
    ap.add_argument("--planner-concurrency", type=int, default=2, help="worker threads per planner process")
    ap.add_argument("--planner", default="rrtc")
    ap.add_argument("--budget", type=float, default=2.0)
    ap.add_argument("--sampler", action="store_true", help="also run a sampler publishing prior batches")
    ap.add_argument("--robot", default="panda")
    ap.add_argument("--scene", default="divider")
    ap.add_argument("--json", default="bench_load.json")
    ap.add_argument("--logs", default=None, help="service logs directory (default: next to --json)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)

    ns = "bench-load"
    ep = f"tcp/127.0.0.1:{free_port()}"
    z = ["--mode", "client", "--connect", ep, "--no-multicast-scouting", "--namespace", ns, "--stats-period", "0.5"]
    logs = Path(a.logs or Path(a.json).resolve().parent / "bench_load_logs")
    procs = ProcessGroup(logs)
    session = watcher = None
    names = [f"load{i + 1}" for i in range(a.planners)]
    try:
        procs.start("router", ["serve", "router", "--listen", ep, "--no-multicast-scouting"])
        for n in names:
            procs.start(n, ["serve", "planner", *z, "--instance", n, "--robots", a.robot, "--scenes", a.scene,
                            "--warm", "--concurrency", str(a.planner_concurrency), "--queue", "64"])
        if a.sampler:
            procs.start("sampler", ["serve", "sampler", *z, "--robots", a.robot, "--scenes", a.scene,
                                    "--publish-prior", "--threads", "1", "--max-rate", "20000"])
        query = short_query(a.robot, a.scene)
        session = loopback_session(ep, connect_timeout=120.0)
        watcher = StatsWatcher(session, Keys(ns))
        with PlannerClient(session, namespace=ns, grace=10.0) as client:
            client.wait_for_planners(a.planners, timeout=180)
            t_end = time.monotonic() + 60
            while len(watcher.of("planner")) < a.planners and time.monotonic() < t_end:
                time.sleep(0.2)
            before = {s.instance: s.counters.get("replies", 0) for s in watcher.of("planner")}
            run_load(client, a.robot, a.scene, query, min(a.concurrency, 10), a.concurrency)  # warm-up, not counted
            time.sleep(1.0)
            before = {s.instance: s.counters.get("replies", 0) for s in watcher.of("planner")}
            t0 = time.perf_counter()
            records = run_load(client, a.robot, a.scene, query, a.requests, a.concurrency, a.planner, a.budget)
            wall = time.perf_counter() - t0
        time.sleep(1.5)  # let the stats catch up
        after = {s.instance: s.counters.get("replies", 0) for s in watcher.of("planner")}
        summary = summarize(records, wall)
        summary["planner_replies"] = {k: after.get(k, 0) - before.get(k, 0) for k in after}
        summary["exactly_once"] = (summary["answered"] == a.requests and summary["duplicate_ids"] == 0
                                   and sum(summary["planner_replies"].values()) == a.requests)
        summary.update({"concurrency": a.concurrency, "planners": a.planners, "planner": a.planner,
                        "budget_s": a.budget, "sampler": a.sampler, "platform": platform.platform(),
                        "python": sys.version.split()[0], "stamp": time.time()})
        lat = summary["latency_ms"]
        print(f"bench_load: {a.requests} requests, {a.concurrency} at a time, {a.planners} planners: "
              f"answered {summary['answered']}, exactly once: {summary['exactly_once']}, per planner "
              f"{summary['per_instance']}; latency p50 {lat['p50']:.1f} ms, p90 {lat['p90']:.1f} ms, "
              f"p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms; {summary['requests_per_s']:.1f} requests/s")
        Path(a.json).write_text(json.dumps(summary, indent=2, default=str))
        print(f"wrote {a.json}")
        return 0 if summary["exactly_once"] and not summary["errors"] else 1
    finally:
        if watcher is not None:
            watcher.close()
        if session is not None:
            session.close()
        procs.stop_all(timeout=15.0)


if __name__ == "__main__":
    threading.current_thread().name = "bench_load"
    sys.exit(main())
