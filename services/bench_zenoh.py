"""The zenoh transport of ``pdmp bench planners --transport zenoh``: the sampler in another process.

:class:`ZenohSamplerFeeds` is the ``bucket_feed`` factory that :func:`pdmp.bench.planners.run_planners`
takes (the core library knows no zenoh). Per scene it

- opens (once per benchmark) a zenoh session in router mode listening on ``tcp/127.0.0.1:<free
  port>``, multicast scouting off, in a namespace of its own (``bench-<pid>``), so nothing else on the
  machine joins;
- publishes the benchmark's learned map the way the map-trainer does: a :class:`MapWeights` message
  (version 1, ``pdmp.occupancy.map_to_bytes``) on ``maps/<scene>`` with BLOCK congestion control,
  and a queryable on the same key answering the sampler's late-joiner query at its start;
- starts the sampler service as a separate process (``python -m pdmp_services.cli serve sampler
  --robots <robot> --scenes <scene>``, client mode against that session, one torch thread; started
  and always ended through :class:`pdmp_services.demo.ProcessGroup`);
- subscribes to ``samples/<robot>/<scene>`` exactly as the planner service does (callback into a
  :class:`pdmp_services.common.BoundedInbox`, a drain thread, then
  :meth:`pdmp_services.planner.PlannerService.on_sample`: decode, key / robot / dof / joint-limit
  checks, clip, push with the batch's tag) into the bucket of the PDMP run in progress.

A feed (one per bucket) ``resume`` s before each PDMP run: it points the subscriber at its bucket and
sends the sampler SIGUSR2 (resume, see :mod:`pdmp_services.sampler`); ``pause`` after the run
detaches the bucket (batches still in flight are dropped) and sends SIGUSR1, so the sampler takes no
CPU during the uniform runs. With ``low_water`` (default, as the in-process producers) the sampler is
also paused while the bucket has no room for a whole batch and resumed when it has: it morphs about
what the planner draws instead of a core's worth, which on a machine without a spare core would
otherwise slow the planner it feeds (measured here: 0.67x the planner's iteration rate flat out).
:class:`FlowControl` sends those signals, repeats the current one every 0.25 s (pending signals run in
number order, not in the order sent) and counts stalls: the sampler asked to run for 5 s with no batch
arriving (``stalls`` in the JSON's ``feed``). The first ``resume`` of a scene blocks until the sampler's first
batch has arrived (process start, imports, map), which :meth:`pdmp.inprocess.InProcessPDMP.warm_up`
keeps out of the planning time. :meth:`ZenohSamplerFeeds.close` (also the context manager's exit)
ends the sampler processes, undeclares every subscriber / queryable / publisher and closes the session:
call it in ``finally``.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import zenoh
from pdmp.errors import PlanningError
from pdmp.protocol import Keys, MapWeights, encode, sanitize_id

from .common import BoundedInbox, undeclare_all
from .demo import ProcessGroup, free_port, loopback_session
from .planner import PlannerService, StreamState

log = logging.getLogger("pdmp_services.bench_zenoh")

# MorphConfig fields the sampler service takes on its command line; the others must be the defaults
SAMPLER_MORPH_FLAGS = ("steps", "eta", "epsilon", "device")


def sampler_morph_flags(morph_config: Any) -> list[str]:
    """``pdmp serve sampler`` flags reproducing ``morph_config`` (a :class:`pdmp.morph.MorphConfig`).

    Raises PlanningError naming the field when the config differs from the defaults in a field the
    sampler service cannot be told (the benchmark would otherwise compare two different morphs)."""
    from pdmp.morph import MorphConfig

    cfg, default = morph_config or MorphConfig(), MorphConfig()
    odd = [f.name for f in fields(MorphConfig) if f.name not in SAMPLER_MORPH_FLAGS
           and asdict(cfg)[f.name] != asdict(default)[f.name]]
    if odd:
        raise PlanningError(f"bench planners --transport zenoh: the sampler service takes only "
                            f"{', '.join(SAMPLER_MORPH_FLAGS)} of the MorphConfig; {', '.join(odd)} differ from the defaults")
    if cfg.steps == 0 or cfg.eta == 0:  # the service reads 0 as "not given"
        raise PlanningError("bench planners --transport zenoh: MorphConfig steps = 0 or eta = 0 cannot be passed "
                            "to the sampler service")
    out = ["--eta", repr(float(cfg.eta)), "--epsilon", repr(float(cfg.epsilon)), "--device", cfg.device]
    if cfg.steps is not None:
        out += ["--steps", str(int(cfg.steps))]
    return out


class _BucketSink(PlannerService):
    """The planner service's receive path (:meth:`PlannerService.on_sample`) into one bucket at a time.

    Only the attributes ``on_sample`` uses are set (no session of its own, no queryable, no workers);
    ``target`` is the stream state of the bucket being filled, ``None`` while paused (batches dropped)."""

    def __init__(self, namespace: str, robot: Any, map_id: str) -> None:
        super().__init__(argparse.Namespace(namespace=namespace, instance=sanitize_id(f"bench-{os.getpid()}"),
                                            stats_period=1.0))
        self.robots = {robot.name: robot}
        self.map_id = map_id
        self.streams_lock = threading.Lock()
        self.target: StreamState | None = None
        self._rate_n = 0
        self.arrived = 0  # batches received, attached or not
        self.first_batch = threading.Event()
        self._delivering: StreamState | None = None  # the target one batch goes to (drain thread only)

    def _stream(self, robot: str, map_id: str, create: bool = True) -> StreamState | None:
        return self._delivering if (robot, map_id) == (next(iter(self.robots)), self.map_id) else None

    def deliver(self, key: str, data: bytes) -> None:
        """One batch from the drain thread: into the bucket attached now, or dropped (counted) while
        paused. The target is read once, so a detach during the batch's checks cannot turn it into
        a rejection."""
        self.arrived += 1
        self.first_batch.set()
        with self.streams_lock:
            target = self.target
        if target is None:
            self.counters.inc("dropped_paused")
            return
        self._delivering = target
        try:
            self.on_sample(key, data)
        finally:
            self._delivering = None


class FlowControl:
    """When to send one sampler process SIGUSR1 (pause) or SIGUSR2 (resume), and whether it stalled.

    :meth:`decide` is called every few milliseconds with whether the sampler should run now (``want``:
    a bucket attached and, with ``low_water``, room for a batch) and the number of batches arrived so far.
    It returns the signal to send, or None:

    - on a change of ``want``, the signal for the new state (counted in ``toggles``);
    - otherwise, every ``reassert_s`` seconds, the signal for the current state again: two signals
      pending at once run in signal-number order (SIGUSR1 before SIGUSR2) whatever order they were
      sent in, so a quick resume-then-pause can leave the sampler running; the repeat corrects that.

    A stall (counted in ``stalls``, once each) is ``want`` held for ``stall_s`` seconds with no batch
    arriving: the sampler is alive but not publishing, and the runs in progress draw only prior samples.
    The sampler starts running (``paused`` False), as the process does.
    """

    def __init__(self, reassert_s: float = 0.25, stall_s: float = 5.0) -> None:
        self.reassert_s, self.stall_s = float(reassert_s), float(stall_s)
        self.paused = False
        self.toggles = 0
        self.stalls = 0
        self._sent_t = -float("inf")
        self._arrived = -1
        self._quiet_since = 0.0  # since when `want` held with no new batch
        self._stalled = False

    def decide(self, now: float, want: bool, arrived: int) -> int | None:
        """The signal to send at time ``now`` (seconds, monotonic), or None (see the class docstring)."""
        sig = None
        if want == self.paused:
            self.paused = not want
            self.toggles += 1
            sig = signal.SIGUSR2 if want else signal.SIGUSR1
            self._quiet_since = now
        elif now - self._sent_t >= self.reassert_s:
            sig = signal.SIGUSR1 if self.paused else signal.SIGUSR2
        if sig is not None:
            self._sent_t = now
        if arrived != self._arrived or not want:
            self._arrived, self._quiet_since, self._stalled = arrived, now, False
        elif not self._stalled and now - self._quiet_since >= self.stall_s:
            self._stalled = True
            self.stalls += 1
            log.warning("bench zenoh: the sampler was asked to run %.0f s ago and sent no batch since", self.stall_s)
        return sig


class _SceneSampler:
    """One sampler process for one (robot, scene) with its weights publication and subscriber."""

    def __init__(self, feeds: ZenohSamplerFeeds, robot: Any, map_id: str, net: Any, seed: int,
                 morph_flags: list[str], batch_size: int) -> None:
        from pdmp.occupancy import map_to_bytes

        self.feeds, self.robot, self.map_id, self.net = feeds, robot, map_id, net
        self.seed, self.morph_flags, self.batch_size = int(seed), list(morph_flags), int(batch_size)
        self.weights = encode(MapWeights(map_id=map_id, version=1, weights=map_to_bytes(net),
                                         trainer="bench-planners", stamp=time.time()))
        self.name = f"sampler-{map_id}"
        self.instance = sanitize_id(f"bench-sampler-{os.getpid()}-{map_id}")
        self.sink = _BucketSink(feeds.keys.namespace, robot, map_id)
        self.entities: list[Any] = []
        self._stop = threading.Event()
        self._drain: threading.Thread | None = None
        self._flow: threading.Thread | None = None
        self._flow_lock = threading.Lock()
        self.started = False
        self.failed: PlanningError | None = None
        self.flow = FlowControl()
        self.startup_s = float("nan")

    @property
    def proc(self):
        return self.feeds.procs.procs.get(self.name)

    @property
    def running(self) -> bool:
        p = self.proc
        return p is not None and p.poll() is None

    def _on_maps_query(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.feeds.keys.maps(self.map_id), self.weights)
        except Exception as exc:  # the querier may be gone
            log.debug("maps query reply failed: %s", exc)
        finally:
            query.drop()

    def _drain_loop(self) -> None:
        inbox = self.inbox
        while not self._stop.is_set():
            item = inbox.pop(timeout=0.1)
            if item is not None:
                try:
                    self.sink.deliver(*item)
                except Exception:  # never let one batch end the feed
                    log.exception("bench zenoh feed: a sample batch failed")

    def start(self) -> None:
        """Declare the map queryable / publisher and the subscriber, start the sampler process and wait
        for its first batch (PlanningError, with the sampler's log, when it exits or times out)."""
        if self.failed is not None:
            raise self.failed
        if self.started:
            return
        try:
            self._start()
        except PlanningError as exc:
            self.failed = exc
            raise
        self.started = True
        self._flow = threading.Thread(target=self._flow_loop, name=f"bench-flow-{self.map_id}", daemon=True)
        self._flow.start()

    def _start(self) -> None:
        t0 = time.monotonic()
        f = self.feeds
        s = f.session()
        keys = f.keys
        self.entities.append(s.declare_queryable(keys.maps(self.map_id), self._on_maps_query))
        maps_pub = s.declare_publisher(keys.maps(self.map_id), congestion_control=zenoh.CongestionControl.BLOCK)
        self.entities.append(maps_pub)
        self.inbox = BoundedInbox(self.sink.counters, "samples", max_items=256, max_bytes=256 << 20,
                                  max_item_bytes=16 << 20)
        self.entities.append(s.declare_subscriber(keys.samples(self.robot.name, self.map_id), self.inbox.on_sample))
        self._drain = threading.Thread(target=self._drain_loop, name=f"bench-feed-{self.map_id}", daemon=True)
        self._drain.start()
        f.procs.start(self.name, [
            "serve", "sampler", "--mode", "client", "--connect", f.endpoint, "--no-multicast-scouting",
            "--namespace", keys.namespace, "--connect-timeout", "30", "--instance", self.instance,
            "--robots", self.robot.name, "--scenes", self.map_id, "--threads", "1", "--batch", str(self.batch_size),
            "--seed", str(self.seed), "--parent-pid", str(os.getpid()), *self.morph_flags])
        t_end = t0 + f.startup_timeout
        next_put = 0.0
        while not self.sink.first_batch.wait(0.1):
            p = self.proc
            if p is None or p.poll() is not None:
                raise PlanningError(f"bench zenoh: the sampler process for {self.map_id} exited "
                                    f"({None if p is None else p.returncode}):\n{f.procs.log_text(self.name)[-3000:]}")
            if time.monotonic() > t_end:
                raise PlanningError(f"bench zenoh: no sample batch from the sampler for {self.map_id} within "
                                    f"{f.startup_timeout:.0f} s:\n{f.procs.log_text(self.name)[-3000:]}")
            if time.monotonic() >= next_put:  # besides the queryable: a late subscriber still gets the map
                maps_pub.put(self.weights)
                next_put = time.monotonic() + 1.0
        self.startup_s = time.monotonic() - t0
        log.info("bench zenoh: sampler for %s publishing after %.1f s", self.map_id, self.startup_s)

    def _flow_loop(self) -> None:
        while not self._stop.wait(0.01):
            self._apply()

    @property
    def paused(self) -> bool:
        """What the sampler was last told: paused (True) or running."""
        return self.flow.paused

    def _apply(self) -> None:
        """Run the sampler iff a bucket is attached (and, with ``low_water``, a whole batch fits in it);
        :class:`FlowControl` decides the signals."""
        with self._flow_lock:
            if not self.started:
                return
            st = self.sink.target
            want = st is not None and (not self.feeds.low_water
                                       or st.bucket.has_room(min(self.batch_size, st.bucket.capacity)))
            sig = self.flow.decide(time.monotonic(), want, self.sink.arrived)
            if sig is not None:
                self._signal(sig)

    def _signal(self, sig: int) -> None:
        p = self.proc
        if p is not None and p.poll() is None:
            os.kill(p.pid, sig)

    def attach(self, st: StreamState) -> None:
        self.start()
        with self.sink.streams_lock:
            self.sink.target = st
        self._apply()

    def detach(self, st: StreamState | None = None) -> None:
        with self.sink.streams_lock:
            if st is None or self.sink.target is st:
                self.sink.target = None
        self._apply()

    def describe(self) -> dict[str, Any]:
        counts, rejected, _, _ = self.sink.counters.snapshot()
        return {"scene": self.map_id, "instance": self.instance, "startup_s": self.startup_s,
                "batches_arrived": self.sink.arrived, "batches_pushed": counts.get("sample_batches", 0),
                "configs_pushed": counts.get("sample_configs", 0), "dropped_paused": counts.get("dropped_paused", 0),
                "pause_resume_signals": self.flow.toggles, "stalls": self.flow.stalls,
                "stall_after_s": self.flow.stall_s, "rejected": rejected}

    def close(self) -> None:
        """End the sampler process (SIGTERM, then SIGKILL), the drain thread and the zenoh entities."""
        self._stop.set()
        with self.sink.streams_lock:
            self.sink.target = None
        code = self.feeds.procs.stop(self.name, timeout=10.0)
        if code not in (None, 0):
            log.warning("bench zenoh: sampler for %s ended with %s", self.map_id, code)
        for t in (self._drain, self._flow):
            if t is not None:
                t.join(5.0)
        undeclare_all(self.entities)


class ZenohBucketFeed:
    """Feeds one bucket from the sampler of its scene; the producer interface of
    :class:`pdmp.inprocess.InProcessPDMP` (``start`` / ``pause`` / ``resume`` / ``stop``)."""

    def __init__(self, sampler: _SceneSampler, bucket: Any) -> None:
        self.sampler = sampler
        self.bucket = bucket
        self._state = StreamState(bucket)
        self.attached = False

    @property
    def running(self) -> bool:
        return self.attached and self.sampler.running

    @property
    def paused(self) -> bool:
        return not self.attached

    @property
    def produced(self) -> int:
        """Configurations pushed into this bucket so far (as the producers count theirs)."""
        return self._state.configs

    def start(self) -> ZenohBucketFeed:
        self.resume()
        return self

    def resume(self) -> None:
        """Route the sampler's batches into this bucket (the first call starts the sampler process)."""
        self.sampler.attach(self._state)
        self.attached = True

    def pause(self) -> None:
        """Stop filling this bucket and idle the sampler (the process stays up)."""
        self.sampler.detach(self._state)
        self.attached = False

    def stop(self) -> None:
        self.pause()


class ZenohSamplerFeeds:
    """``bucket_feed`` factory of :func:`pdmp.bench.planners.run_planners` (see the module docstring).

    ``feeds(robot, scene, net, bucket, seed=..., morph_config=..., batch_size=...)`` returns a
    :class:`ZenohBucketFeed`; calls for the same scene and map share one sampler process, a call for
    another scene ends the previous scene's sampler first. ``startup_timeout``: seconds a sampler may
    take to deliver its first batch; ``log_dir``: where the sampler logs go (default: a temporary
    directory removed at :meth:`close`); ``sampler_args``: more ``pdmp serve sampler`` flags (e.g.
    ``("--max-rate", "5000")``); ``low_water``: pause the sampler while the bucket is full (module
    docstring).
    """

    kind = "zenoh-sampler"  # the benchmark JSON's ``producer``

    def __init__(self, startup_timeout: float = 120.0, log_dir: str | Path | None = None,
                 namespace: str | None = None, sampler_args: tuple[str, ...] = (), low_water: bool = True) -> None:
        self.startup_timeout = float(startup_timeout)
        self.low_water = bool(low_water)
        self.sampler_args = tuple(sampler_args)
        self.keys = Keys(namespace or sanitize_id(f"bench-{os.getpid()}"))
        self._tmp = None if log_dir is not None else tempfile.mkdtemp(prefix="pdmp-bench-zenoh-")
        self.procs = ProcessGroup(log_dir if log_dir is not None else self._tmp)
        self.endpoint = ""
        self._session: zenoh.Session | None = None
        self._current: _SceneSampler | None = None
        self._done: list[dict[str, Any]] = []

    def session(self) -> zenoh.Session:
        if self._session is None:
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            self._session = loopback_session(self.endpoint, mode="router", listen=True)
        return self._session

    def __call__(self, robot: Any, scene: Any, net: Any, bucket: Any, *, seed: int = 0, morph_config: Any = None,
                 batch_size: int = 400) -> ZenohBucketFeed:
        if net is None:
            raise PlanningError("bench zenoh: the sampler needs the scene's map (net is None)")
        map_id = sanitize_id(scene.name)
        cur = self._current
        if cur is None or cur.map_id != map_id or cur.robot.name != robot.name or cur.net is not net:
            if cur is not None:
                self._done.append(cur.describe())
                cur.close()
                self._current = None
            self._current = _SceneSampler(self, robot, map_id, net, seed,
                                          sampler_morph_flags(morph_config) + list(self.sampler_args), batch_size)
        return ZenohBucketFeed(self._current, bucket)

    def describe(self) -> dict[str, Any]:
        """What the JSON records about the transport: endpoint, namespace, per-scene sampler counts."""
        per = list(self._done) + ([self._current.describe()] if self._current is not None else [])
        return {"endpoint": self.endpoint, "namespace": self.keys.namespace, "low_water": self.low_water,
                "sampler_args": list(self.sampler_args), "samplers": per}

    def close(self) -> None:
        """End every sampler process and close the session (idempotent; call it in ``finally``)."""
        try:
            if self._current is not None:
                self._done.append(self._current.describe())
                self._current.close()
                self._current = None
        finally:
            self.procs.stop_all(timeout=10.0)
            if self._session is not None:
                try:
                    self._session.close()
                except Exception as exc:
                    log.debug("session close failed: %s", exc)
                self._session = None
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)
                self._tmp = None

    def __enter__(self) -> ZenohSamplerFeeds:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
