"""Planner service (``pdmp serve planner``): answers :class:`~pdmp.protocol.PlanRequest` s on its own
queryable ``plan/<instance>`` from local sample buckets fed by ``samples/<robot>/<map_id>``.

Data path: a callback subscriber on ``samples/*/*`` into a :class:`BoundedInbox` (items and bytes bounded,
drop oldest, oversize refused before queueing); a drain thread decodes each
batch, checks it (key agrees with the fields, robot served, dof and joint limits) and pushes it into
the bounded bucket of its (robot, map) stream (``pdmp.bucket.Bucket``: drop oldest, prior fallback
when empty, so a planner with no sampler still plans from the prior). A bucket holds one map
version (:class:`StreamState`): another version's first batch flushes it; an older version's batch
is dropped while the newer one still arrives.
A feed silent for ``--feed-silent-s`` is logged and counted (``feeds_silent``).

Requests: the queryable callback only decodes and enqueues (a bounded queue); ``--concurrency``
worker threads, each with its own collision-checker clones, run the planners. A full queue is
answered with a typed ``busy`` error, a malformed request with ``malformed``, an unknown robot /
scene / planner or a bad start/goal with its kind: every query gets exactly one reply. Anything a
peer sends is counted (``rejected`` by reason in the stats) and never kills the process.
"""

from __future__ import annotations

import argparse
import enum
import logging
import math
import os
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from pdmp.errors import ConfigurationError, PdmpError, PlanningError, SceneError
from pdmp.mixture import add_defensive_argument
from pdmp.protocol import (
    DEFAULT_LIMITS,
    ErrorKind,
    PlanReply,
    PlanRequest,
    ProtocolError,
    SampleBatch,
    SamplerMode,
    SampleTag,
    TimedTrajectory,
    compare_maps,
    encode,
)
from pdmp.types import PlanStatus, SampleSource

from ..common import BoundedInbox, Service, add_service_args, env_list, log_sparingly, payload_bytes

log = logging.getLogger("pdmp_services.planner")

DEFAULT_ROBOTS = ("panda", "ur5", "jaco")
DEFAULT_SCENES = ("divider", "cupboard", "lab")
# planners a remote request may ask for (stomp needs a cost object, not expressible on the wire)
SERVED_PLANNERS = ("rrtc", "rrtstar", "lazyprmstar", "prmstar", "ompl-rrtc", "ompl-rrtstar", "ompl-prmstar")
MAX_STREAMS = 64  # bound on (robot, map) buckets a peer can make us create
# (robot, scene, margin) checkers kept beyond one per served (robot, scene), in the shared cache and
# in each worker's: requests pick margins
CHECKERS_CACHED = 32


def effective_margin(floor: float, requested: float | None) -> float:
    """The clearance (m) a request is planned with: the service's ``--margin`` is the least, a request
    may ask for more; rounded up to whole millimetres so that requests share checkers."""
    if requested is None:
        return float(floor)
    return max(float(floor), math.ceil(float(requested) * 1000.0 - 1e-6) / 1000.0)


def _lru_get(cache: dict, key: Any) -> Any:
    """``cache[key]`` moved to the most recent end (None when absent)."""
    v = cache.pop(key, None)
    if v is not None:
        cache[key] = v
    return v


def _lru_put(cache: dict, key: Any, value: Any, cap: int = CHECKERS_CACHED) -> Any:
    cache[key] = value
    while len(cache) > cap:
        cache.pop(next(iter(cache)))
    return value


class FeedOutcome(enum.Enum):
    """What :meth:`StreamState.accept` did with one checked batch."""

    PUSHED = "pushed"  # into the bucket, same map version as the samples held
    NEW_VERSION = "new_version"  # another map version: the held samples were dropped first, then pushed
    STALE = "stale"  # morphed under an older map than the one still arriving: dropped


# how long a map version's batches keep older ones out after its last batch (seconds)
VERSION_HOLD_S = 5.0


@dataclass
class StreamState:
    """One (robot, map) feed: its bucket, the map version it holds, and when its last batch came.

    The bucket holds the samples of one map version only: the planner pops the oldest first, so
    without a flush the first ``capacity`` draws after a map update would still be the old map's
    (morphed away from where the obstacles were). A morphed batch of another version empties the
    bucket first, except one of an older version while the held version's batches still arrive
    (within ``hold_s`` of the last): a sampler not yet swapped, or a late delivery, is dropped.
    The hold ends on its own, so a version that stops arriving (a peer that sent a version far
    ahead once, a sampler gone) blocks the others for ``hold_s`` at most. Prior batches fit every
    map and are always kept.
    """

    bucket: Any
    version: int = 0  # map version of the morphed samples held (0: none yet)
    epoch: int = 0  # its trainer epoch (MapWeights.epoch): a later epoch is newer whatever its version
    batches: int = 0
    configs: int = 0
    last_t: float = 0.0  # monotonic time of the last accepted batch (0: none yet)
    version_t: float = 0.0  # monotonic time of the last morphed batch of ``version``
    silent: bool = False  # the feed went quiet (see PlannerService.update_gauges)
    changes: int = 0  # map version changes so far (a request compares it before and after planning)

    def accept(self, Q: np.ndarray, source: SampleSource, map_version: int, now: float,
               hold_s: float = VERSION_HOLD_S, map_epoch: int = 0) -> tuple[FeedOutcome, int]:
        """Push ``Q (n, dof)`` of ``source`` morphed under ``map_version`` of trainer epoch ``map_epoch``
        at time ``now``; returns the outcome and how many held samples were flushed for the change of
        version. Versions are ordered by :func:`pdmp.protocol.compare_maps`."""
        flushed = 0
        outcome = FeedOutcome.PUSHED
        if source is SampleSource.MORPHED:
            order = compare_maps(map_epoch, map_version, self.epoch, self.version)
            if order < 0 and now - self.version_t <= hold_s:
                return FeedOutcome.STALE, 0
            if order == 0 and self.epoch == 0 < map_epoch:
                self.epoch = map_epoch  # the same map, now said with its epoch: later ones compare by it
            if order != 0:
                flushed = self.bucket.clear()
                self.version, self.epoch = map_version, map_epoch
                self.changes += 1
                outcome = FeedOutcome.NEW_VERSION
            self.version_t = now
        push_batch(self.bucket, Q, source)
        self.batches += 1
        self.configs += len(Q)
        self.last_t = now
        return outcome, flushed

    def went_silent(self, now: float, after_s: float) -> bool | None:
        """True when this feed has just gone quiet (no batch for over ``after_s`` seconds after at
        least one), False when it has just come back, None when nothing changed (or ``after_s`` <= 0)."""
        if after_s <= 0 or not self.last_t or (now - self.last_t > after_s) == self.silent:
            return None
        self.silent = not self.silent
        return self.silent


@dataclass
class _Job:
    query: Any
    request: PlanRequest
    t_in: float


def make_bucket(capacity: int, space: Any, rng: np.random.Generator) -> Any:
    """Integration point with ``pdmp.bucket``: a bounded drop-oldest bucket with prior fallback."""
    from pdmp.bucket import Bucket

    return Bucket(capacity, space, rng)


def make_bucket_sampler(bucket: Any, defensive: Any = None, seed: int = 0) -> Any:
    """A per-request sampler over ``bucket``, with the ``defensive`` mixture (``pdmp.mixture``) seeded by ``seed``."""
    from pdmp.bucket import BucketSampler
    from pdmp.mixture import coin_rng

    return BucketSampler(bucket, defensive, rng=coin_rng(seed))


def make_uniform_sampler(space: Any, rng: np.random.Generator) -> Any:
    from pdmp.bucket import UniformSampler

    return UniformSampler(space, rng)


def planner_config(req: PlanRequest, seed: int, sample_statistics: bool = False) -> Any:
    """The planner config for one request (raises PlanningError / TypeError for an unknown planner).

    Without ``sample_statistics`` the planner checks no drawn sample just to count the feasible share
    by source (``record_sample_validity``: one state check per iteration, which the reply does not
    carry); the search and its path are the same either way, only the checks differ.
    """
    from pdmp.planners import default_config

    return default_config(req.planner, seed=seed, simplify=req.simplify, record_sample_validity=sample_statistics)


def push_batch(bucket: Any, Q: np.ndarray, source: SampleSource) -> None:
    bucket.push_batch(np.asarray(Q, dtype=float), np.full(len(Q), int(source), dtype=np.uint8))


class PlannerService(Service):
    service = "planner"

    def setup(self) -> None:
        from pdmp.mixture import from_option
        from pdmp.robots import load_robot
        from pdmp.scenes.builtin import get_scene

        a = self.args
        self.defensive = from_option(a.defensive)
        self.robots = {}
        for name in a.robots:
            robot = load_robot(name)
            self.robots[robot.name] = robot
        # served scenes: id -> source (a built-in name or a file given on our own command line)
        self.scene_sources: dict[str, str] = {}
        for s in a.scenes:
            sid = get_scene(s, next(iter(self.robots))).name
            self.scene_sources[sid] = s
        self._get_scene = get_scene
        self.streams: dict[tuple[str, str], StreamState] = {}
        self.streams_lock = threading.Lock()
        self.checkers: dict[tuple[str, str, float], Any] = {}
        self.checkers_lock = threading.Lock()
        self.jobs: queue.Queue[_Job] = queue.Queue(maxsize=max(1, a.queue))
        self.in_flight = 0
        self.in_flight_lock = threading.Lock()
        self.recent_share: deque[float] = deque(maxlen=100)
        self._rate_t0, self._rate_n = time.monotonic(), 0
        # batches are many and small: bounded inbox, drop oldest; a legit batch is far below 16 MiB
        self.inbox = BoundedInbox(self.counters, "samples", max_items=max(1, a.ring), max_bytes=256 << 20,
                                  max_item_bytes=16 << 20)
        self.sub = self.declare(self.session.declare_subscriber(self.keys.samples_all, self.inbox.on_sample))
        self.start_thread(self._drain_samples, "samples")
        for i in range(max(1, a.concurrency)):
            self.start_thread(self._worker, f"worker{i}")
        if a.warm:
            for rname in self.robots:
                for sid in self.scene_sources:
                    self._shared_checker(rname, sid, float(a.margin))
        self.queryable = self.declare(self.session.declare_queryable(self.keys.plan(self.instance), self._on_query))
        self.counters.set_info("robots", ",".join(self.robots))
        self.counters.set_info("scenes", ",".join(self.scene_sources))

    # ------------------------------------------------------------------ samples
    def _drain_samples(self) -> None:
        while not self.stop.is_set():
            item = self.inbox.pop(timeout=0.1)
            if item is not None:
                self.on_sample(*item)

    def on_sample(self, key: str, data: bytes) -> bool:
        """Check one received batch and push it into its stream's bucket; False when rejected."""
        msg = self.decode_or_reject(data, SampleBatch, "samples")
        if msg is None:
            return False
        try:
            robot_k, map_k = self.keys.parse_samples(key)
        except ProtocolError as exc:
            self.counters.reject(exc.reason, "samples", str(exc))
            return False
        if (robot_k, map_k) != (msg.robot, msg.map_id):
            self.counters.reject("key_mismatch", "samples", f"{key} carries {msg.robot}/{msg.map_id}")
            return False
        robot = self.robots.get(msg.robot)
        if robot is None:
            self.counters.inc("samples_other_robots")
            return False
        if msg.configs.shape[1] != robot.dof:
            self.counters.reject("bad_dof", "samples", f"{msg.robot} has {robot.dof} dof, batch has {msg.configs.shape[1]}")
            return False
        Q = np.asarray(msg.configs, dtype=float)
        sp = robot.space
        tol = 1e-4  # float32 rounding of a sample on the limit must not reject the batch
        if not (np.all(Q >= sp.lower - tol) and np.all(Q <= sp.upper + tol)):
            self.counters.reject("out_of_limits", "samples", f"batch {msg.seq} of {key} leaves the joint limits")
            return False
        Q = np.clip(Q, sp.lower, sp.upper)
        st = self._stream(msg.robot, msg.map_id)
        if st is None:
            self.counters.reject("too_many_streams", "samples", key)
            return False
        src = SampleSource.MORPHED if msg.source is SampleTag.MORPHED else SampleSource.PRIOR
        old_version = st.version
        outcome, flushed = st.accept(Q, src, msg.map_version, time.monotonic(), map_epoch=msg.map_epoch)
        if outcome is FeedOutcome.STALE:
            self.counters.inc("sample_batches_stale")
            self.counters.inc("sample_configs_stale", len(Q))
            return False
        if outcome is FeedOutcome.NEW_VERSION:
            changes = self.counters.inc("map_version_changes")
            self.counters.inc("sample_configs_flushed", flushed)
            if old_version and log_sparingly(changes):
                log.warning("planner %s: samples of %s/%s now of map version %d; dropped %d held of version %d",
                            self.instance, msg.robot, msg.map_id, msg.map_version, flushed, old_version)
        self.counters.inc("sample_batches")
        self.counters.inc("sample_configs", len(Q))
        return True

    def _stream(self, robot: str, map_id: str, create: bool = True) -> StreamState | None:
        with self.streams_lock:
            st = self.streams.get((robot, map_id))
            if st is None and create:
                if len(self.streams) >= MAX_STREAMS and not self._evict_stalest(time.monotonic()):
                    return None
                rng = np.random.default_rng(abs(hash((robot, map_id, self.instance))) % (2**32))
                st = self.streams[(robot, map_id)] = StreamState(make_bucket(self.args.bucket, self.robots[robot].space, rng))
            return st

    def _evict_stalest(self, now: float) -> bool:
        """At the cap (``streams_lock`` held): forget the feed silent longest, if it is silent at all
        (no batch for ``--feed-silent-s``, at least 1 s), so stray feeds never lock a live one out."""
        (r, m), st = min(self.streams.items(), key=lambda kv: kv[1].last_t)
        if now - st.last_t < max(1.0, float(self.args.feed_silent_s)):
            return False
        self._forget(r, m, now - st.last_t)
        return True

    def _forget(self, robot: str, map_id: str, age: float) -> None:
        """Drop the feed ``(robot, map_id)`` (``streams_lock`` held): its bucket and its gauges. A
        request planning from it keeps its reference; the next one draws the uniform prior."""
        del self.streams[(robot, map_id)]
        self.counters.unset(f"version_{robot}_{map_id}", f"bucket_{robot}_{map_id}", f"feed_age_s_{robot}_{map_id}")
        if log_sparingly(self.counters.inc("feeds_forgotten")):
            log.warning("planner %s: forgot the sample feed %s/%s, silent for %.0f s", self.instance, robot, map_id, age)

    # ------------------------------------------------------------------ requests
    def _reply(self, query: Any, reply: PlanReply) -> None:
        try:
            query.reply(query.key_expr, encode(reply))
        except Exception as exc:  # the querier may be gone
            if log_sparingly(self.counters.inc("reply_failures")):
                log.warning("reply to %s failed: %s", reply.request_id, exc)
        finally:
            try:
                query.drop()
            except Exception:
                pass
        self.counters.inc("replies")
        if reply.error_kind is not ErrorKind.NONE:
            self.counters.inc(f"errors_{reply.error_kind.value}")

    def _on_query(self, query: Any) -> None:
        """Queryable callback (zenoh thread): decode, then enqueue or reply with a typed error at once."""
        self.counters.inc("requests")
        data = payload_bytes(query)
        try:
            from pdmp.protocol import decode

            req = decode(data, PlanRequest)
        except ProtocolError as exc:
            self.counters.reject(exc.reason, "plan", str(exc))
            self._reply(query, PlanReply.error(_raw_request_id(data), ErrorKind.MALFORMED, str(exc), instance=self.instance))
            return
        except Exception as exc:  # never let a peer kill the callback thread
            self._reply(query, PlanReply.error("-", ErrorKind.INTERNAL, str(exc), instance=self.instance))
            return
        if self.stop.is_set():
            self._reply(query, PlanReply.error(req.request_id, ErrorKind.SHUTTING_DOWN, "planner is stopping",
                                               instance=self.instance))
            return
        try:
            self.jobs.put_nowait(_Job(query, req, time.monotonic()))
        except queue.Full:
            self._reply(query, PlanReply.error(
                req.request_id, ErrorKind.BUSY,
                f"planner {self.instance} is busy: {self.args.concurrency} running, queue of {self.args.queue} full",
                instance=self.instance))

    def teardown(self) -> None:
        """Answer the queued requests at once (typed ``shutting_down``, safe to resend elsewhere): the
        workers only get to them after their current plans, which may outlast the stop grace period."""
        self._refuse_queued()

    def _refuse_queued(self) -> None:
        while True:
            try:
                job = self.jobs.get_nowait()
            except queue.Empty:
                return
            self._reply(job.query, PlanReply.error(job.request.request_id, ErrorKind.SHUTTING_DOWN,
                                                   "planner stopped before running the request", instance=self.instance))

    def _worker(self) -> None:
        local_checkers: dict[tuple[str, str, float], Any] = {}  # LRU of checkers_cap
        while not self.stop.is_set():
            try:
                job = self.jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            queue_s = time.monotonic() - job.t_in
            if job.request.wait_s and queue_s >= job.request.wait_s:
                # its client has given up: planning it would only keep the next requests waiting
                self.counters.inc("requests_expired")
                self._reply(job.query, PlanReply.error(
                    job.request.request_id, ErrorKind.BUSY, f"waited {queue_s:.1f} s in the queue of planner "
                    f"{self.instance}, past the client's {job.request.wait_s:.1f} s: not planned",
                    instance=self.instance, queue_s=queue_s))
                continue
            with self.in_flight_lock:
                self.in_flight += 1
            try:
                reply = self.handle(job.request, local_checkers, queue_s=queue_s)
            except Exception as exc:
                if log_sparingly(self.counters.inc("request_failures")):  # a peer may repeat the request
                    log.exception("request %s failed", job.request.request_id)
                reply = PlanReply.error(job.request.request_id, ErrorKind.INTERNAL, f"{type(exc).__name__}: {exc}",
                                        instance=self.instance)
            finally:
                with self.in_flight_lock:
                    self.in_flight -= 1
            self._reply(job.query, reply)
        self._refuse_queued()  # what arrived since teardown, so no querier waits for its timeout

    def _shared_checker(self, robot: str, scene_id: str, margin: float) -> Any:
        from pdmp.collision import CheckerConfig, CollisionChecker

        key = (robot, scene_id, margin)
        with self.checkers_lock:
            c = _lru_get(self.checkers, key)
            if c is None:
                scene = self._get_scene(self.scene_sources[scene_id], robot)
                c = _lru_put(self.checkers, key, CollisionChecker(self.robots[robot], scene, CheckerConfig(margin=margin)),
                             self.checkers_cap)
            return c

    @property
    def checkers_cap(self) -> int:
        """Checkers a cache keeps: every served (robot, scene) at one margin, plus ``CHECKERS_CACHED``."""
        return len(self.robots) * len(self.scene_sources) + CHECKERS_CACHED

    def handle(self, req: PlanRequest, local_checkers: dict, queue_s: float = 0.0) -> PlanReply:
        """Run one request (worker thread) and build its reply; typed errors for bad requests."""
        from pdmp.collision import CheckerConfig, CollisionChecker
        from pdmp.planners import make_planner

        def err(kind: ErrorKind, msg: str) -> PlanReply:
            return PlanReply.error(req.request_id, kind, msg, instance=self.instance, queue_s=queue_s)

        margin = effective_margin(self.args.margin, req.margin)

        robot = self.robots.get(req.robot)
        if robot is None:
            return err(ErrorKind.UNKNOWN_ROBOT, f"robot {req.robot!r} is not served here (serving {', '.join(self.robots)})")
        if req.planner not in SERVED_PLANNERS:
            return err(ErrorKind.UNKNOWN_PLANNER, f"planner {req.planner!r} unknown; one of {', '.join(SERVED_PLANNERS)}")
        if req.start.shape != (robot.dof,):
            return err(ErrorKind.BAD_CONFIGURATION, f"start/goal have {req.start.shape[0]} values, {robot.name} has {robot.dof} dof")
        try:
            robot.space.check(req.start)
            if req.goal_pose is None:
                robot.space.check(req.goal)
        except ConfigurationError as exc:
            return err(ErrorKind.BAD_CONFIGURATION, str(exc))
        map_id = req.stream_map_id
        if req.scene_inline is not None:
            from pdmp.scenes.io import scene_from_dict

            obstacles = req.scene_inline.get("obstacles") or []
            if isinstance(obstacles, list) and any(isinstance(o, dict) and ("mesh" in o or o.get("shape") == "mesh")
                                                   for o in obstacles):
                return err(ErrorKind.UNKNOWN_SCENE, "inline scenes may not reference mesh files on the planner host")
            try:
                scene = scene_from_dict(req.scene_inline, where="inline scene", robot=robot.name)
                checker = CollisionChecker(robot, scene, CheckerConfig(margin=margin))
            except (SceneError, PdmpError, ValueError, TypeError) as exc:
                return err(ErrorKind.UNKNOWN_SCENE, f"inline scene rejected: {exc}")
        else:
            if req.scene not in self.scene_sources:
                return err(ErrorKind.UNKNOWN_SCENE,
                           f"scene {req.scene!r} is not served here (serving {', '.join(self.scene_sources)})")
            key = (robot.name, req.scene, margin)
            checker = _lru_get(local_checkers, key)
            if checker is None:
                try:
                    checker = _lru_put(local_checkers, key, self._shared_checker(*key).clone(), self.checkers_cap)
                except SceneError as exc:  # a scene its checker cannot be built for
                    return err(ErrorKind.UNKNOWN_SCENE, f"scene {req.scene!r} cannot be checked here with a "
                                                        f"{margin:g} m margin: {exc}")
        seed = req.seed if req.seed is not None else int.from_bytes(os.urandom(4), "little")
        st = self._stream(robot.name, map_id, create=False) if map_id else None
        use_bucket = req.sampler is SamplerMode.PDMP and st is not None
        if use_bucket:
            sampler = make_bucket_sampler(st.bucket, self.defensive, seed)
        else:
            sampler = make_uniform_sampler(robot.space, np.random.default_rng(seed))
        try:
            cfg = planner_config(req, seed, sample_statistics=self.args.sample_statistics)
            planner = make_planner(req.planner, checker, sampler, cfg)
        except (PlanningError, TypeError) as exc:
            return err(ErrorKind.UNKNOWN_PLANNER, str(exc))
        goal, budget, ik, failure = req.goal, req.budget_s, None, None
        if req.goal_pose is not None:
            from pdmp.ik import goal_for, note_reached, resolve_pose_goal

            try:
                ik, failure = resolve_pose_goal(robot, req.goal_pose, checker, req.start, budget,
                                                np.random.default_rng(seed), planner=req.planner, stop=self.stop)
            except ConfigurationError as exc:  # e.g. a frame the robot does not have
                return err(ErrorKind.BAD_CONFIGURATION, str(exc))
            if failure is not None and self.stop.is_set():  # IK cut short by the shutdown, not unreachable
                return err(ErrorKind.SHUTTING_DOWN, f"planner {self.instance} is stopping; safe to resend")
            if failure is None:
                goal, budget = goal_for(ik, req.planner), max(1e-3, budget - ik.seconds)
        version, changes = (st.version, st.changes) if use_bucket else (-1, 0)
        # the service's stop event: a shutdown ends the search within an iteration (OMPL: a slice)
        result = failure or planner.plan(req.start, goal, budget, stop=self.stop)
        if ik is not None:
            self.counters.inc(f"ik_{ik.status.value}")
            if failure is None:
                result.add_note(ik.message)
                note_reached(result, ik)
            result.planning_time += ik.seconds  # the reply accounts for the whole request
        if not result.sampler:
            result.sampler = "pdmp" if use_bucket else "uniform"
        if use_bucket and st.changes != changes:
            # the map changed while planning: the bucket was flushed and refilled, so the samples drawn
            # came from both versions; the reply names the newer and says so
            self.counters.inc("requests_across_map_change")
            note = f"map {map_id} changed from version {version} to {st.version} while planning; samples of both"
            result.add_note(note)
            version = st.version
        timed = self._timed(req, robot, checker, result)
        self.recent_share.append(result.morphed_share)
        self.counters.inc(f"status_{result.status.value}")
        kind = {PlanStatus.ERROR: ErrorKind.INTERNAL,  # e.g. a failed dense re-check
                PlanStatus.CANCELLED: ErrorKind.SHUTTING_DOWN,  # stopped mid-search: safe to resend elsewhere
                }.get(result.status, ErrorKind.NONE)
        cancelled = result.status is PlanStatus.CANCELLED
        if cancelled:
            result.message = f"planner {self.instance} is stopping: {result.message}; safe to resend"
        reply = PlanReply.from_result(req.request_id, result, instance=self.instance, map_id=map_id,
                                      map_version=version if result.samples_morphed else -1, queue_s=queue_s,
                                      error_kind=kind, margin=margin, trajectory=timed)
        if cancelled:
            reply.status = PlanStatus.ERROR  # a typed error on the wire, as every client of schema 1 reads it
        return reply

    def _timed(self, req: PlanRequest, robot: Any, checker: Any, result: Any) -> TimedTrajectory | None:
        """The solved path timed as the request asked (``timing``), sampled within the reply's row cap;
        None without timing, unsolved, or when timing fails (the path still goes back, the message says
        why). Its time is counted in ``planning_time``."""
        if req.timing is None or not result.solved:
            return None
        from pdmp.trajectory import time_parameterize

        t0 = time.perf_counter()
        try:
            traj = time_parameterize(robot, result.path, req.timing, validator=checker)
            rows = DEFAULT_LIMITS.max_trajectory_samples - len(result.path) - 2
            timed = TimedTrajectory.of(traj, max(req.timing.dt, traj.duration / max(rows, 1)))
            self.counters.inc(f"timed_{traj.mode}")
        except Exception as exc:  # noqa: BLE001 -- whatever the timing libraries raise, the path still goes back
            if not isinstance(exc, PdmpError):
                log.exception("planner %s: timing request %s failed", self.instance, req.request_id)
            self.counters.inc("timing_failures")
            result.add_note(f"timing failed: {exc}")
            timed = None
        result.planning_time += time.perf_counter() - t0
        return timed

    def update_gauges(self) -> None:
        now = time.monotonic()
        # from the (locked) counter, read only here: the drain thread never races this thread
        n = self.counters.counts.get("sample_configs", 0)
        dt = now - self._rate_t0
        self.counters.set("sample_configs_per_s", (n - self._rate_n) / dt if dt > 0 else 0.0)
        self._rate_t0, self._rate_n = now, n
        self.counters.set("queue_depth", self.jobs.qsize())
        self.counters.set("in_flight", self.in_flight)
        self.counters.set("concurrency", self.args.concurrency)
        if self.recent_share:
            self.counters.set("morphed_share", float(np.mean(self.recent_share)))
        with self.streams_lock:
            items = list(self.streams.items())
        silent_after = float(self.args.feed_silent_s)
        forget_after = float(self.args.feed_forget_s)
        silent = 0
        for (r, m), st in items:
            if forget_after > 0 and st.last_t and now - st.last_t > forget_after:
                with self.streams_lock:
                    if self.streams.get((r, m)) is st:
                        self._forget(r, m, now - st.last_t)
                continue
            self.counters.set(f"version_{r}_{m}", st.version)
            self.counters.set(f"bucket_{r}_{m}", len(st.bucket))
            if not st.last_t:  # created, its first batch not pushed yet
                continue
            age = now - st.last_t
            self.counters.set(f"feed_age_s_{r}_{m}", round(age, 3))
            # a feed that delivered and then went quiet: the sampler died, stalled or is cut off
            change = st.went_silent(now, silent_after)
            # counted and logged sparingly: a peer may make up to MAX_STREAMS feeds and toggle them
            if change is not None and log_sparingly(self.counters.inc("feed_silence_changes")):
                if change:
                    log.warning("planner %s: no sample batch for %s/%s in %.1f s; PDMP requests draw the %d "
                                "samples held, then the uniform prior", self.instance, r, m, age, len(st.bucket))
                else:
                    log.warning("planner %s: sample batches for %s/%s arrive again", self.instance, r, m)
            silent += st.silent
        self.counters.set("feeds_silent", silent)
        self.counters.set("feed_silent_s", silent_after)


def _raw_request_id(data: bytes) -> str:
    """Best-effort request id of an undecodable request, so the error reply can be matched."""
    try:
        import msgpack

        d = msgpack.unpackb(data, raw=False, max_bin_len=len(data), max_str_len=1024, ext_hook=lambda c, b: None)
        rid = d.get("request_id") if isinstance(d, dict) else None
        if isinstance(rid, str) and 0 < len(rid) <= 128:
            return rid
    except Exception:
        pass
    return "-"


def register_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", nargs="+", default=env_list("PDMP_ROBOTS", list(DEFAULT_ROBOTS)),
                   help="robots served (default: the built-in ones; env PDMP_ROBOTS)")
    p.add_argument("--scenes", nargs="+", default=env_list("PDMP_SCENES", list(DEFAULT_SCENES)),
                   help="scenes served: built-in names or pdmp YAML files (default: built-ins; env PDMP_SCENES)")
    p.add_argument("--concurrency", type=int, default=int(os.environ.get("PDMP_CONCURRENCY", "2")),
                   help="requests planned at once (worker threads; default 2)")
    p.add_argument("--queue", type=int, default=int(os.environ.get("PDMP_QUEUE", "32")),
                   help="requests waiting beyond --concurrency; more get a typed busy reply (default 32)")
    p.add_argument("--bucket", type=int, default=20000, help="capacity of each (robot, map) bucket in configurations")
    p.add_argument("--ring", type=int, default=256, help="sample batches buffered by the subscriber (drop oldest)")
    p.add_argument("--warm", action="store_true", help="build the collision checkers at start, not on first use")
    p.add_argument("--sample-statistics", action="store_true",
                   default=os.environ.get("PDMP_SAMPLE_STATISTICS", "") not in ("", "0"),
                   help="also check every drawn sample for the feasible-share counts (one state check per "
                        "iteration; off by default, the reply does not carry them; env PDMP_SAMPLE_STATISTICS)")
    p.add_argument("--feed-silent-s", type=float, default=float(os.environ.get("PDMP_FEED_SILENT_S", "5")),
                   help="warn (log and the feeds_silent gauge) when a sample feed that delivered sends nothing "
                        "for this long; 0 turns the warning off (default 5; env PDMP_FEED_SILENT_S)")
    p.add_argument("--margin", type=float, default=float(os.environ.get("PDMP_MARGIN", "0")),
                   help="clearance in metres every path keeps from the scene's obstacles, the least a request "
                        "gets (its 'margin' may ask for more; default 0: contact; env PDMP_MARGIN)")
    p.add_argument("--feed-forget-s", type=float, default=float(os.environ.get("PDMP_FEED_FORGET_S", "600")),
                   help="forget a sample feed (its bucket and gauges) silent for this long; 0 never. At the "
                        f"cap of {MAX_STREAMS} feeds the one silent longest is forgotten for a new one "
                        "(default 600; env PDMP_FEED_FORGET_S)")
    add_defensive_argument(p, env="PDMP_DEFENSIVE")
    add_service_args(p, "planner")


def main(args: argparse.Namespace) -> int:
    import torch
    from pdmp.collision import CheckerConfig

    try:
        CheckerConfig(margin=args.margin)
    except ValueError as exc:
        log.error("planner: --margin: %s", exc)
        return 2
    torch.set_num_threads(1)  # the planner is CPU collision checking; torch threads only contend
    return PlannerService(args).run()
