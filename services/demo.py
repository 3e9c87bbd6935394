"""``pdmp demo``: the whole system on loopback, as separate processes.

Starts a router (``pdmp serve router``), a sensor feeder, the map-trainer, a sampler and two planners
(each ``python -m pdmp_services.cli serve ...`` in its own process group, client mode against the
router, multicast scouting off), waits until every built-in scene has a trained map and morphed
batches reach the planners, plans each scene through :class:`PlannerClient`, prints a table
(scene, planner, status, time to solution, morphed share, map version) and stops everything
(SIGTERM to each process group, SIGKILL after a grace period) in ``finally``: no orphan survives.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from pdmp.protocol import Keys, Stats

from .common import stats_from_sample

log = logging.getLogger("pdmp_services.demo")


def free_port() -> int:
    """A currently free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_session(endpoint: str, mode: str = "client", listen: bool = False,
                     connect_timeout: float = 30.0) -> zenoh.Session:
    """A zenoh session connecting to (waiting up to ``connect_timeout`` s) or, ``listen=True``,
    listening on ``endpoint``; multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", f'"{mode}"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", f'["{endpoint}"]')
    if not listen:
        ms = int(connect_timeout * 1000)
        conf.insert_json5("connect/timeout_ms", f'{{"router": {ms}, "peer": {ms}, "client": {ms}}}')
        conf.insert_json5("connect/exit_on_failure", '{"router": false, "peer": false, "client": false}')
    return zenoh.open(conf)


class ProcessGroup:
    """Service processes started as ``python -m pdmp_services.cli serve ...``, each in its own session
    (process group) with its log in ``log_dir``; :meth:`stop_all` ends them all, always."""

    def __init__(self, log_dir: str | Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                        **(env or {}))

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        logf = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - kept open for the child's life
        cmd = [sys.executable, "-m", "pdmp_services.cli", *argv]
        log.info("starting %s: %s", name, " ".join(cmd))
        p = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=self.env, start_new_session=True)
        logf.close()
        self.procs[name] = p
        return p

    def log_text(self, name: str) -> str:
        p = self.log_dir / f"{name}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    def stop(self, name: str, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        p = self.procs.pop(name, None)
        if p is None:
            return None
        return _end(p, sig, timeout)

    def kill(self, name: str) -> None:
        """SIGKILL one service's process group (fault injection)."""
        p = self.procs.pop(name)
        _end(p, signal.SIGKILL, 5.0)

    def stop_all(self, timeout: float = 10.0) -> dict[str, int | None]:
        """SIGTERM every process group, wait up to ``timeout`` s in total, then SIGKILL what is left."""
        for p in self.procs.values():
            _signal_group(p, signal.SIGTERM)
        t_end = time.monotonic() + timeout
        codes = {}
        for name, p in list(self.procs.items()):
            try:
                codes[name] = p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", name, timeout)
                _signal_group(p, signal.SIGKILL)
                codes[name] = p.wait(5.0)
            _signal_group(p, signal.SIGKILL)  # stray children of the group, if any
        self.procs.clear()
        return codes

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop_all()


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _end(p: subprocess.Popen, sig: int, timeout: float) -> int | None:
    _signal_group(p, sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        _signal_group(p, signal.SIGKILL)
        return p.wait(5.0)


class StatsWatcher:
    """Latest :class:`Stats` of every service instance (subscriber on ``stats/**``)."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.latest: dict[tuple[str, str], Stats] = {}
        self._keys = keys
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(f"{keys.prefix}/stats/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        st = stats_from_sample(self._keys, sample)
        if st is None:
            return
        with self._lock:
            self.latest[(st.service, st.instance)] = st

    def of(self, service: str | None = None) -> list[Stats]:
        """The latest stats of every instance of ``service`` (None: of every service)."""
        with self._lock:
            return [s for (svc, _), s in self.latest.items() if service in (None, svc)]

    def close(self) -> None:
        self._sub.undeclare()


def health_problems(stats: Stats) -> list[str]:
    """What one service's :class:`~pdmp.protocol.Stats` shows to be wrong, in words (empty: nothing).

    A crashed worker thread (``thread_crashes``) for every service; for a planner, sample feeds
    silent for longer than its ``feed_silent_s`` (from the ``feed_age_s_<robot>_<map>`` gauges); for
    a sampler, maps it ignored as older than its own (``weights_older``: maps are ordered by trainer
    epoch, then version, so this is a map of an earlier trainer run, or a peer's)."""
    out = []
    crashes = stats.counters.get("thread_crashes", 0)
    if crashes:
        out.append(f"{crashes} worker thread(s) crashed (see its log)")
    older = stats.counters.get("weights_older", 0)
    if older:
        out.append(f"ignored {older} map(s) older than its installed one (an earlier trainer epoch, or a "
                   "lower version of the same): two map-trainers for one map, or a peer replaying old maps?")
    after = stats.gauges.get("feed_silent_s", 0.0)
    if stats.service == "planner" and after > 0:
        quiet = sorted((k.removeprefix("feed_age_s_"), v) for k, v in stats.gauges.items()
                       if k.startswith("feed_age_s_") and v > after)
        if quiet:
            out.append(f"sample feed(s) silent for more than {after:g} s: "
                       + ", ".join(f"{name} ({age:.1f} s)" for name, age in quiet))
    return out


def demo_query(scene_name: str, robot_name: str, seed: int = 0) -> tuple[Any, Any]:
    """The scene's default start/goal for the robot; when the scene defines none, two valid
    configurations far apart, drawn (seeded) from the prior and checked with the exact checker."""
    import numpy as np
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    sc = get_scene(scene_name, robot_name)
    if sc.start is not None and sc.goal is not None:
        return np.asarray(sc.start, dtype=float), np.asarray(sc.goal, dtype=float)
    robot = load_robot(robot_name)
    checker = CollisionChecker(robot, sc)
    rng = np.random.default_rng(seed)
    Q = robot.space.sample_uniform(rng, 256)
    Q = Q[checker.is_valid_batch(Q)]
    if len(Q) < 2:
        raise RuntimeError(f"no valid query found for scene {scene_name!r}")
    d = robot.space.distance(Q[:, None, :], Q[None, :, :])
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return Q[i], Q[j]


def _fmt(x: float | None, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def run_demo(args: argparse.Namespace) -> int:
    from .client import ClientError, PlannerClient

    t_start = time.monotonic()
    port = args.port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    ns = args.namespace
    z = ["--mode", "client", "--connect", ep, "--no-multicast-scouting", "--namespace", ns]
    scenes, robot = list(args.scenes), args.robot
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="pdmp-demo-"))
    print(f"pdmp demo: router on {ep}, logs in {work}")
    procs = ProcessGroup(work / "logs")
    session = watcher = client = None
    rows: list[tuple[str, ...]] = []
    notes: list[str] = []
    ok = True
    try:
        procs.start("router", ["serve", "router", "--listen", ep, "--no-multicast-scouting"])
        time.sleep(0.5)
        procs.start("map-trainer", ["serve", "map-trainer", *z, "--state-dir", str(work / "maps"), "--epochs",
                                    str(args.epochs), "--hidden", "32", "32", "--threads", "1", "--debounce", "0.5"])
        procs.start("sampler", ["serve", "sampler", *z, "--robots", robot, "--scenes", *scenes, "--threads", "1",
                                "--batch", "400", "--max-rate", str(args.sampler_rate)])
        for i in (1, 2):
            procs.start(f"planner{i}", ["serve", "planner", *z, "--instance", f"planner{i}", "--robots", robot,
                                        "--scenes", *scenes, "--concurrency", "1", "--warm"])
        session = loopback_session(ep)
        keys = Keys(ns)
        # The sensor publishes once: start it only when the trainer's token (declared after its
        # subscribers) is up, so its points are not published into the void.
        t_end = time.monotonic() + args.startup_timeout
        while not any(r.ok is not None for r in session.liveliness().get(keys.alive_all("map-trainer"), timeout=1.0)):
            p = procs.procs["map-trainer"]
            if p.poll() is not None:
                raise RuntimeError(f"map-trainer exited with {p.returncode}:\n{procs.log_text('map-trainer')[-2000:]}")
            if time.monotonic() > t_end:
                raise RuntimeError(f"the map-trainer did not come up within {args.startup_timeout:.0f} s")
            time.sleep(0.2)
        procs.start("sensor", ["serve", "sensor", *z, "--scene", *scenes, "--robot", robot, "--count", "1",
                               "--width", "64", "--height", "48"])
        watcher = StatsWatcher(session, keys)
        client = PlannerClient(session, namespace=ns, grace=10.0).connect()
        print("waiting for two planners, trained maps and morphed batches ...")
        client.wait_for_planners(2, timeout=args.startup_timeout)
        t_end = time.monotonic() + args.startup_timeout

        def ready() -> bool:
            pl = watcher.of("planner")
            return len(pl) >= 2 and all(p.gauges.get(f"version_{robot}_{s}", 0) >= 1 for p in pl for s in scenes)

        while not ready():
            for name, p in procs.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode}:\n{procs.log_text(name)[-2000:]}")
            if time.monotonic() > t_end:
                raise RuntimeError(f"no trained maps reached both planners within {args.startup_timeout:.0f} s")
            time.sleep(0.3)
        print(f"ready after {time.monotonic() - t_start:.1f} s: maps trained, sampler publishing")
        for sname in scenes:
            start, goal = demo_query(sname, robot, args.seed)
            for planner in args.planners:
                try:
                    rep = client.plan(robot, sname, start, goal, planner=planner, budget=args.budget,
                                      seed=args.seed, raise_errors=False)
                    rows.append((sname, planner, rep.instance, rep.status.value, _fmt(rep.time_to_solution),
                                 f"{rep.morphed_share:.2f}", str(rep.map_version)))
                    if rep.status.value != "solved":
                        notes.append(f"{sname}/{planner}: {rep.error_kind.value or rep.status.value}: {rep.error_message}")
                    ok &= rep.ok  # a transport/typed error fails the demo; a planner outcome is reported
                except ClientError as exc:
                    rows.append((sname, planner, "-", f"error: {exc}", "-", "-", "-"))
                    ok = False
        head = ("scene", "planner", "instance", "status", "time to solution [s]", "morphed share", "map version")
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        print()
        for r in [head, tuple("-" * w for w in widths), *rows]:
            print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
        for n in notes:
            print(f"note: {n}")
        heard = watcher.of()
        problems = [f"{s.service}/{s.instance}: {p}" for s in heard for p in health_problems(s)]
        print(f"health: {len(heard)} services heard, " + (f"{len(problems)} problem(s)" if problems else "no problems"))
        for p in problems:
            print(f"problem: {p}")
        ok &= not problems
        print()
    except (RuntimeError, ClientError, zenoh.ZError) as exc:
        print(f"pdmp demo: failed: {exc}", file=sys.stderr)
        ok = False
    finally:
        for x in (client, watcher):
            if x is not None:
                x.close()
        if session is not None:
            session.close()
        codes = procs.stop_all(timeout=15.0)
        bad = {k: v for k, v in codes.items() if v not in (0, -signal.SIGTERM)}
        print(f"stopped {len(codes)} processes" + (f" (unclean: {bad})" if bad else " cleanly")
              + f"; total {time.monotonic() - t_start:.1f} s")
    return 0 if ok else 1


def register_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="panda")
    p.add_argument("--scenes", nargs="+", default=["divider", "cupboard", "lab"])
    p.add_argument("--planners", nargs="+", default=["rrtc"], help="planners to request per scene")
    p.add_argument("--budget", type=float, default=10.0, help="planning budget per request (s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--epochs", type=int, default=12, help="map training epochs")
    p.add_argument("--sampler-rate", type=float, default=20000.0, help="sampler cap in configs/s (shared CPU)")
    p.add_argument("--startup-timeout", type=float, default=120.0)
    p.add_argument("--port", type=int, default=0, help="router port (default: a free one)")
    p.add_argument("--namespace", default="demo")
    p.add_argument("--work-dir", default=None, help="logs and map state (default: a temp dir)")
