"""Helpers and process fixtures of the fault-injection suite: real ``pdmp serve ...`` processes on loopback.

Every service is started as ``.venv/bin/pdmp serve ...`` with ``subprocess.Popen(start_new_session=True)``
(its own process group), in zenoh client mode against a ``pdmp serve router`` on a free
``tcp/127.0.0.1`` port, multicast scouting off; every group is SIGTERMed then SIGKILLed in ``finally``.

One deployment (router, map-trainer, sampler, planners ``pA`` and ``pB``) is shared by the whole
suite (``faults_system``, session scope: each ``pdmp`` start costs seconds of torch import on this
machine). A test that kills a service restarts it before it returns, so the next test finds the
deployment whole; :meth:`FaultSystem.ensure_whole` checks that.

Counts: ``PDMP_FAULTS_FULL=1`` (``make faults-full``) runs the issue's full counts (10,000 hostile
messages, 200 load requests); by default CI runs reduced counts (:func:`count`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from pdmp.protocol import Keys, PointBatch, Stats, encode
from pdmp_services.demo import ProcessGroup, StatsWatcher, free_port, loopback_session

FULL = os.environ.get("PDMP_FAULTS_FULL", "") not in ("", "0", "false")
PDMP = str(Path(sys.executable).with_name("pdmp"))  # the console script of this venv
NS = "faults"
KEYS = Keys(NS)
ROBOT, SCENE = "panda", "divider"
STATS_PERIOD = 0.25
START_TIMEOUT = 180.0  # several torch imports at once on 2 shared cores


def count(ci: int, full: int) -> int:
    """``full`` under ``PDMP_FAULTS_FULL=1``, else the reduced CI count ``ci``."""
    return full if FULL else ci


def zflags(ep: str, ns: str = NS) -> list[str]:
    """Client-mode zenoh flags of every service of the suite."""
    return ["--mode", "client", "--connect", ep, "--no-multicast-scouting", "--namespace", ns,
            "--stats-period", str(STATS_PERIOD)]


class Procs(ProcessGroup):
    """:class:`pdmp_services.demo.ProcessGroup` starting the ``pdmp`` console script itself."""

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        logf = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - the child keeps it
        p = subprocess.Popen([PDMP, *argv], stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=self.env, start_new_session=True)
        logf.close()
        self.procs[name] = p
        return p

    def logs(self, limit: int = 2000) -> str:
        return "\n".join(f"--- {n}\n{self.log_text(n)[-limit:]}" for n in sorted(self.procs))


def wait_for(cond: Callable[[], Any], timeout: float, what: str, procs: Procs | None = None,
             period: float = 0.05) -> Any:
    """Poll ``cond`` until truthy (returned); fail naming ``what`` (with the logs) after ``timeout`` s,
    or at once when a service process exited."""
    t_end = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if procs is not None:
            for name, p in procs.procs.items():
                if p.poll() is not None:
                    raise AssertionError(f"{name} exited ({p.returncode}) while waiting for {what}:\n"
                                         f"{procs.log_text(name)[-3000:]}")
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}\n"
                                 f"{procs.logs() if procs is not None else ''}")
        time.sleep(period)


def training_points(seed: int = 0, width: int = 24, height: int = 18) -> list[bytes]:
    """Encoded :class:`PointBatch` es of simulated depth points of the suite's scene."""
    from pdmp.scenes.builtin import get_scene
    from pdmp.sensing import default_cameras, simulate_depth

    scene = get_scene(SCENE, ROBOT)
    data = simulate_depth(scene, default_cameras(scene, width=width, height=height), np.random.default_rng(seed))
    return [encode(PointBatch(map_id=SCENE, xyz=data.xyz, labels=data.label, seq=seed + 1, sensor="faults"))]


class FaultSystem:
    """The shared deployment: processes, the test's own zenoh session (client of the router), a
    :class:`StatsWatcher`, and helpers to start / kill / restart services."""

    PLANNERS = ("pA", "pB")

    def __init__(self, root: Path) -> None:
        self.root = root
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.state_dir = root / "state"
        self.procs = Procs(root / "logs")
        self.session: zenoh.Session | None = None
        self.watcher: StatsWatcher | None = None
        self._alive_sub: Any = None
        self.alive_events: list[tuple[float, str, str]] = []  # (monotonic t, put/delete, key)
        self._alive_lock = threading.Lock()

    # -- argv of each service
    def argv(self, name: str) -> list[str]:
        z = zflags(self.ep)
        if name == "router":
            return ["serve", "router", "--listen", self.ep, "--no-multicast-scouting"]
        if name == "mt":
            return ["serve", "map-trainer", *z, "--instance", "mt", "--maps", SCENE, "--state-dir",
                    str(self.state_dir), "--epochs", "3", "--hidden", "16", "16", "--threads", "1",
                    "--debounce", "0.2", "--min-new-points", "100"]
        if name == "s1":
            # epsilon 0.02: the share the morpher leaves unmorphed (tagged prior) is small, so a fed
            # planner's morphed share sits near 98%, far from the 90% bar of the restart test
            return ["serve", "sampler", *z, "--instance", "s1", "--robots", ROBOT, "--scenes", SCENE,
                    "--threads", "1", "--batch", "256", "--max-rate", "15000", "--epsilon", "0.02"]
        if name in self.PLANNERS:
            return ["serve", "planner", *z, "--instance", name, "--robots", ROBOT, "--scenes", SCENE, "--warm",
                    "--concurrency", "2", "--queue", "64", "--bucket", "3000"]
        raise KeyError(name)

    def start(self, *names: str) -> None:
        for n in names:
            self.procs.start(n, self.argv(n))

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs.procs.pop(name)
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass
        p.wait(10)

    def pid(self, name: str) -> int:
        return self.procs.procs[name].pid

    # -- the test's own session
    def open_session(self) -> None:
        self.session = loopback_session(self.ep, mode="client", connect_timeout=60.0)
        self.watcher = StatsWatcher(self.session, KEYS)
        self._alive_sub = self.session.liveliness().declare_subscriber(f"{KEYS.prefix}/alive/**", self._on_alive)

    def close_session(self) -> None:
        for x in (self._alive_sub, self.watcher):
            if x is not None:
                try:
                    (x.undeclare if hasattr(x, "undeclare") else x.close)()
                except Exception:
                    pass
        self._alive_sub = self.watcher = None
        if self.session is not None:
            self.session.close()
            self.session = None

    def _on_alive(self, sample: zenoh.Sample) -> None:
        kind = "delete" if sample.kind == zenoh.SampleKind.DELETE else "put"
        with self._alive_lock:
            self.alive_events.append((time.monotonic(), kind, str(sample.key_expr)))

    def alive_since(self, service: str, instance: str, t: float) -> float | None:
        """Monotonic time the token of ``service/instance`` appeared after ``t`` (None: not yet)."""
        key = KEYS.alive(service, instance)
        with self._alive_lock:
            for te, kind, k in self.alive_events:
                if te >= t and kind == "put" and k == key:
                    return te
        return None

    # -- stats
    def stats(self, service: str, instance: str) -> Stats | None:
        for s in self.watcher.of(service):
            if s.instance == instance:
                return s
        return None

    def fresh_stats(self, service: str, instance: str, after: float | None = None, timeout: float = 10.0) -> Stats:
        """Stats of ``instance`` stamped after ``after`` (wall time; default now)."""
        t = time.time() if after is None else after
        return wait_for(lambda: (s := self.stats(service, instance)) is not None and s.stamp > t and s,
                        timeout, f"fresh stats of {service} {instance}", self.procs)

    def version_at(self, planner: str) -> int:
        s = self.stats("planner", planner)
        return int(s.gauges.get(f"version_{ROBOT}_{SCENE}", 0)) if s is not None else 0

    def wait_up(self, names: tuple[str, ...], min_version: int = 1, timeout: float = START_TIMEOUT) -> None:
        """Every named service publishes stats, and every named planner sees map ``min_version``."""
        svc = {"mt": "map-trainer", "s1": "sampler", **{p: "planner" for p in self.PLANNERS}}
        t0 = time.time()
        for n in names:
            wait_for(lambda n=n: (s := self.stats(svc[n], n)) is not None and s.stamp > t0, timeout,
                     f"{n} up", self.procs, period=0.2)
        for n in names:
            if n in self.PLANNERS:
                wait_for(lambda n=n: self.version_at(n) >= min_version, timeout, f"{n} fed map v{min_version}",
                         self.procs, period=0.2)

    def ensure_whole(self) -> None:
        for name, p in self.procs.procs.items():
            assert p.poll() is None, f"{name} exited ({p.returncode}):\n{self.procs.log_text(name)[-3000:]}"
        missing = {"router", "mt", "s1", *self.PLANNERS} - set(self.procs.procs)
        assert not missing, f"services missing after a test: {missing}"

    def restore(self) -> set[str]:
        """Restart any service a (failed) test left dead or missing, so later tests are not hit by its
        failure; returns the names restarted."""
        dead = {n for n, p in self.procs.procs.items() if p.poll() is not None}
        for n in dead:
            self.procs.procs.pop(n)
        missing = {"router", "mt", "s1", *self.PLANNERS} - set(self.procs.procs)
        if "router" in missing:
            self.close_session()
            self.start("router")
            self.open_session()
        others = tuple(sorted(missing - {"router"}))
        self.start(*others)
        if others:
            self.wait_up(others)
        return missing

    def teardown(self) -> dict[str, int | None]:
        self.close_session()
        return self.procs.stop_all(timeout=15.0)


@pytest.fixture(scope="session")
def faults_system(tmp_path_factory) -> FaultSystem:
    """Router, map-trainer (fed simulated points by the test, trained to map v1), sampler and two
    planners, all ``pdmp serve`` processes in client mode; torn down (process groups killed) at the end."""
    sys_ = FaultSystem(tmp_path_factory.mktemp("faults"))
    try:
        sys_.start("router")
        sys_.open_session()  # retries until the router listens
        sys_.start("mt", "s1", *FaultSystem.PLANNERS)
        wait_for(lambda: sys_.stats("map-trainer", "mt"), START_TIMEOUT, "map-trainer up", sys_.procs, period=0.2)
        for blob in training_points():
            sys_.session.put(KEYS.points(SCENE), blob, congestion_control=zenoh.CongestionControl.BLOCK)
        sys_.wait_up(("mt", "s1", *FaultSystem.PLANNERS), min_version=1)
        yield sys_
    finally:
        sys_.teardown()


@pytest.fixture
def system(faults_system: FaultSystem) -> FaultSystem:
    """The shared deployment, checked whole before and after the test."""
    faults_system.ensure_whole()
    yield faults_system
    restarted = faults_system.restore()
    assert not restarted, f"the test left services dead or missing (restarted them): {sorted(restarted)}"


def _load_bench() -> Any:
    """``benchmarks/bench_load.py`` as a module (its query and load driver are shared with the tests)."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_load.py"
    spec = importlib.util.spec_from_file_location("bench_load", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_load", mod)
    spec.loader.exec_module(mod)
    return mod


bench_load = _load_bench()


@pytest.fixture(scope="session")
def easy_query() -> tuple[np.ndarray, np.ndarray]:
    """A short query (:func:`bench_load.short_query`): RRT-Connect solves it in a few extensions,
    so a request costs milliseconds, not seconds."""
    return bench_load.short_query(ROBOT, SCENE)
