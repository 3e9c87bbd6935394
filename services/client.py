"""``PlannerClient``: plan remotely through the pdmp planner services.

Discovery: planners announce themselves with liveliness tokens ``pdmp/<ns>/alive/planner/<id>`` and
publish stats on ``pdmp/<ns>/stats/planner/<id>``. Each request goes to exactly ONE live instance's
queryable ``pdmp/<ns>/plan/<id>`` (least loaded by its last stats: ``queue_depth + in_flight`` minus
what this client already has outstanding there, ties broken round-robin), so two planners never
both answer. A request is resent to another instance only when it was provably not accepted: the
query ended with no reply almost at once (no queryable matched), or the reply was a ``busy`` /
``shutting_down`` error. A request that was sent and then got no reply within ``budget + grace``
raises :class:`PlannerTimeoutError` (or :class:`PlannerLostError` when the instance's liveliness
token vanished meanwhile) -- never a hang, never a silent duplicate.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import numbers
import threading
import time
import uuid
from dataclasses import replace
from typing import Any

import numpy as np
import zenoh
from pdmp.errors import ConfigurationError, PdmpError
from pdmp.protocol import (
    MAX_MARGIN_M,
    ErrorKind,
    Keys,
    PlanReply,
    PlanRequest,
    ProtocolError,
    SamplerMode,
    decode,
    encode,
)
from pdmp.types import PoseGoal

from .common import open_session, payload_bytes, stats_from_sample

log = logging.getLogger("pdmp_services.client")

RETRYABLE = (ErrorKind.BUSY, ErrorKind.SHUTTING_DOWN)
MIN_RESEND_BUDGET_S = 0.05  # a resend with less planning time left than this is not sent


class ClientError(PdmpError):
    """Base of the client's errors."""


class NoPlannerError(ClientError):
    """No planner instance is alive (or none accepted the request)."""


class PlannerTimeoutError(ClientError, TimeoutError):
    """A planner accepted the request but gave no reply within budget + grace."""


class PlannerLostError(PlannerTimeoutError):
    """The planner handling the request disappeared (its liveliness token went away)."""


class PlanRequestError(ClientError):
    """The planner answered with a typed error (``kind``: :class:`ErrorKind`); ``reply`` is the reply."""

    def __init__(self, reply: PlanReply) -> None:
        super().__init__(f"{reply.error_kind.value}: {reply.error_message}")
        self.kind = reply.error_kind
        self.reply = reply


class MarginIgnoredError(ClientError):
    """The reply's path was planned with less clearance than the request asked for (an older planner
    ignores the field); the path is withheld."""


class PlannerClient:
    """Client of the planner services.

    ``PlannerClient(session)`` uses an open zenoh session (not closed by :meth:`close`);
    ``PlannerClient(args=ns)`` opens one from the common zenoh flags. ``grace`` seconds are added to
    each request's budget for transport, queueing and reply (``timeout=`` overrides the total).
    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, session: zenoh.Session | None = None, *, args: argparse.Namespace | None = None,
                 namespace: str | None = None, grace: float = 5.0, accept_window: float = 0.05) -> None:
        self._session = session
        self._own = session is None
        self._args = args
        ns = namespace or (getattr(args, "namespace", None) if args is not None else None) or "default"
        self.keys = Keys(ns)
        self.grace = float(grace)
        self.accept_window = float(accept_window)
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._load: dict[str, tuple[float, float]] = {}  # instance -> (queue + in flight, stats stamp)
        self._last_reply: dict[str, float] = {}  # instance -> wall time of our last reply from it
        self._outstanding: dict[str, int] = {}
        self._rr = itertools.count()
        self._entities: list[Any] = []

    # -- lifecycle
    def connect(self) -> PlannerClient:
        if self._session is None:
            if self._args is None:
                raise ClientError("PlannerClient needs a zenoh session or args with the zenoh flags")
            self._session = open_session(self._args)
        s = self._session
        self._entities.append(s.liveliness().declare_subscriber(self.keys.alive_all("planner"), self._on_alive,
                                                                  history=True))
        self._entities.append(s.declare_subscriber(self.keys.stats_all("planner"), self._on_stats))
        return self

    def close(self) -> None:
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:
                pass
        self._entities.clear()
        if self._own and self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> PlannerClient:
        return self.connect() if not self._entities else self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- discovery
    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            _, inst = self.keys.parse_alive(str(sample.key_expr))
        except ProtocolError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._alive.discard(inst)
                self._load.pop(inst, None)
            else:
                self._alive.add(inst)

    def _on_stats(self, sample: zenoh.Sample) -> None:
        st = stats_from_sample(self.keys, sample)
        if st is None or st.service != "planner":
            return
        with self._lock:
            self._load[st.instance] = (st.gauges.get("queue_depth", 0.0) + st.gauges.get("in_flight", 0.0), st.stamp)

    def planners(self, refresh: bool = True, timeout: float = 1.0) -> list[str]:
        """Instance ids of the live planners (sorted). ``refresh`` asks the liveliness tokens now."""
        if refresh and self._session is not None:
            found = set()
            for r in self._session.liveliness().get(self.keys.alive_all("planner"), timeout=timeout):
                if r.ok is not None:
                    try:
                        found.add(self.keys.parse_alive(str(r.ok.key_expr))[1])
                    except ProtocolError:
                        pass
            with self._lock:
                self._alive |= found
        with self._lock:
            return sorted(self._alive)

    def wait_for_planners(self, n: int = 1, timeout: float = 30.0) -> list[str]:
        """Block until at least ``n`` planners are alive; raises :class:`NoPlannerError` on timeout."""
        t_end = time.monotonic() + timeout
        while True:
            found = self.planners(refresh=True, timeout=0.5)
            if len(found) >= n:
                return found
            if time.monotonic() > t_end:
                raise NoPlannerError(f"{len(found)} planner(s) alive after {timeout:.0f} s, wanted {n}")
            time.sleep(0.2)

    def _choose(self, exclude: set[str]) -> str | None:
        with self._lock:
            cands = sorted(self._alive - exclude)
            if not cands:
                return None
            k = next(self._rr)
            n = len(cands)

            def reported(c: str) -> float:
                load, stamp = self._load.get(c, (0.0, 0.0))
                # stats stamped before our last reply from c may still count that (finished) request
                return max(0.0, load - 1.0) if stamp <= self._last_reply.get(c, 0.0) else load

            # least (reported load + our outstanding), ties broken round-robin
            return min(((reported(c) + self._outstanding.get(c, 0), (i - k) % n, c) for i, c in enumerate(cands)))[2]

    # -- planning
    def plan(self, robot: str, scene: str | dict, start: Any, goal: Any, *, planner: str = "rrtc",
             budget: float = 5.0, seed: int | None = None, sampler: str | SamplerMode = "pdmp",
             simplify: bool = True, map_id: str = "", timeout: float | None = None, instance: str | None = None,
             raise_errors: bool = True, margin: float | None = None, timing: Any = None) -> PlanReply:
        """Plan ``start`` -> ``goal`` (``(dof,)``) for ``robot`` in ``scene`` (an id, or an inline scene
        dict in the pdmp YAML format). Returns the :class:`PlanReply` (``.to_result()`` gives the
        PlanResult). Raises :class:`PlanRequestError` for typed error replies (unless
        ``raise_errors=False``), :class:`PlannerTimeoutError` / :class:`PlannerLostError` when no
        reply came within ``timeout`` (default ``budget + grace``), :class:`NoPlannerError` when no
        planner accepted it. ``margin``: clearance (m) from the obstacles, at least the planner's own
        ``--margin`` (None: that); a reply planned with less (a planner too old to know the field)
        raises :class:`MarginIgnoredError`. ``goal`` may be a :class:`~pdmp.types.PoseGoal`: the planner
        plans to its collision-free IK solutions (``rrtc``: any; others: the one nearest ``start``), or replies
        ``invalid_goal`` saying why.
        ``timing``: a :class:`~pdmp.trajectory.TimingConfig`: a solved reply also carries the timed path
        (``reply.trajectory``; None from a planner of before timing, or when timing failed: the message says)."""
        if self._session is None or not self._entities:
            self.connect()
        goal_pose = goal if isinstance(goal, PoseGoal) else None
        for name, q in (("start", start),) + ((("goal", goal),) if goal_pose is None else ()):
            a = np.asarray(q if q is not None else np.nan, dtype=float)
            if a.ndim != 1 or a.size == 0 or not np.isfinite(a).all():
                raise ConfigurationError(f"{name} must be a finite (dof,) vector, got {q!r}")
        if goal_pose is not None:
            goal = np.zeros(0)  # the wire's empty goal beside a goal_pose
        if margin is not None and not (isinstance(margin, numbers.Real) and not isinstance(margin, bool)
                                       and 0.0 <= float(margin) <= MAX_MARGIN_M):
            raise ConfigurationError(f"margin must be a clearance of 0 to {MAX_MARGIN_M:g} m, got {margin!r}")
        budget = float(budget)
        total = float(timeout) if timeout is not None else budget + self.grace
        req = PlanRequest(
            request_id=uuid.uuid4().hex, robot=robot, start=np.asarray(start, dtype=float),
            goal=np.asarray(goal, dtype=float), scene=scene if isinstance(scene, str) else "",
            scene_inline=None if isinstance(scene, str) else dict(scene), map_id=map_id, planner=planner,
            budget_s=budget, seed=seed, sampler=SamplerMode(sampler), simplify=simplify,
            wait_s=total, margin=margin, goal_pose=goal_pose, timing=timing)  # skipped once we have given up
        payload = encode(req)
        t_end = time.monotonic() + total
        tried: set[str] = set()
        if not self._alive:
            self.planners(refresh=True, timeout=min(1.0, total))
        last_refusal: PlanReply | None = None
        attempts = 0

        def give_up(err: ClientError) -> PlanReply:
            # a busy or stopping planner's typed answer (or an old one's refusal of a pose) says more than
            # the client's own error
            if last_refusal is None:
                raise err
            if raise_errors:
                raise PlanRequestError(last_refusal)
            return last_refusal

        while True:
            inst = instance if instance is not None and not tried else self._choose(tried)
            if inst is None or (instance is not None and tried):
                return give_up(NoPlannerError(f"no live planner accepted request {req.request_id} "
                                              f"(tried {sorted(tried) or 'none'})"))
            tried.add(inst)
            attempts += 1
            left = t_end - time.monotonic()
            if left <= 0:
                return give_up(PlannerTimeoutError(f"request {req.request_id}: no time left after trying "
                                                   f"{sorted(tried)}"))
            # a resend after a busy or stopping planner gets what is left of our wait, less the same
            # slack for transport and queueing: else it plans past the moment we give up on it
            fits = min(budget, left - max(0.0, total - budget)) if attempts > 1 else budget
            if fits < budget - 1e-3:
                if fits < MIN_RESEND_BUDGET_S:
                    return give_up(PlannerTimeoutError(f"request {req.request_id}: {left:.2f} s left after "
                                                       f"trying {sorted(tried)}, too little to plan"))
                payload = encode(replace(req, budget_s=fits, wait_s=left))
            reply, elapsed = self._query(inst, payload, left)
            if reply is None:
                if elapsed < self.accept_window:  # no queryable took it: safe to send elsewhere
                    log.info("planner %s did not take request %s; trying another", inst, req.request_id)
                    continue
                if elapsed < 0.95 * left:  # the query was closed early: the planner's session went away
                    raise PlannerLostError(f"planner {inst} went away while handling request {req.request_id} "
                                           f"(query closed without a reply after {elapsed:.2f} s)")
                raise PlannerTimeoutError(f"planner {inst} gave no reply to request {req.request_id} within "
                                          f"{total:.1f} s (budget {budget} + grace {self.grace})")
            if reply.error_kind in RETRYABLE:
                last_refusal = reply
                continue
            if goal_pose is not None and reply.error_kind is ErrorKind.MALFORMED:
                # a planner of before pose goals reads the empty goal as malformed: another may know them
                last_refusal = replace(reply, error_message=f"{reply.error_message} (planner {inst} predates "
                                                            "pose goals?)")
                continue
            if not reply.ok and raise_errors:
                raise PlanRequestError(reply)
            if margin is not None and reply.ok and len(reply.path) and reply.margin < margin - 1e-9:
                # never hand back a path without the clearance asked for
                raise MarginIgnoredError(f"planner {reply.instance} planned request {req.request_id} with a "
                                         f"{reply.margin:g} m margin, not the {margin:g} m asked (a planner of "
                                         "before per-request margins); path withheld")
            return reply

    def _query(self, inst: str, payload: bytes, timeout: float) -> tuple[PlanReply | None, float]:
        t0 = time.monotonic()
        with self._lock:
            self._outstanding[inst] = self._outstanding.get(inst, 0) + 1
        try:
            replies = self._session.get(self.keys.plan(inst), payload=payload, timeout=timeout,
                                        target=zenoh.QueryTarget.ALL)
            for r in replies:
                if r.ok is None:
                    continue
                try:
                    return decode(payload_bytes(r.ok), PlanReply), time.monotonic() - t0
                except ProtocolError as exc:
                    log.warning("malformed reply from %s: %s", inst, exc)
            return None, time.monotonic() - t0
        finally:
            with self._lock:
                self._outstanding[inst] -= 1
                self._last_reply[inst] = time.time()
