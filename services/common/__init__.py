"""Shared plumbing of the pdmp services: zenoh session from the common flags, counters and the periodic
stats publisher, the liveliness token, and a run loop with graceful SIGINT/SIGTERM shutdown.

Zenoh rules learned the hard way (eclipse-zenoh 1.10 Python): every subscriber/queryable/token is
undeclared and the session closed in ``finally`` (a callback subscriber still declared at exit hangs
the process); never ``fork`` after opening a session; use ``RingChannel`` handlers (a full FIFO
stalls the whole session); large payloads need ``CongestionControl.BLOCK``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import zenoh
from pdmp.errors import PdmpError
from pdmp.protocol import DEFAULT_LIMITS, Keys, ProtocolError, Stats, encode, sanitize_id, validate_id
from pdmp.ratelimit import log_sparingly  # the services' policy: first 20, then every 1000th

log = logging.getLogger("pdmp_services")

MODES = ("peer", "client", "router")
# zenoh's connect retry schedule for --connect endpoints (unless a --config file sets its own)
RECONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 1.5}
JOIN_TIMEOUT_S = 8.0  # how long close() waits for all service threads together


def add_zenoh_args(parser: argparse.ArgumentParser, connect_timeout: float = -1.0) -> argparse.ArgumentParser:
    """Add the zenoh examples' flags (and ``--namespace``, ``--connect-timeout``) to ``parser``; every
    serve/request command uses it. ``connect_timeout``: default seconds to wait for ``--connect``
    endpoints at start (-1: keep retrying, so a service may start before its router)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", choices=MODES, default=os.environ.get("PDMP_ZENOH_MODE") or None,
                   help="zenoh session mode (default: peer; env PDMP_ZENOH_MODE)")
    g.add_argument("--connect", "-e", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; env PDMP_ZENOH_CONNECT, comma separated)")
    g.add_argument("--listen", "-l", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; env PDMP_ZENOH_LISTEN, comma separated)")
    g.add_argument("--no-multicast-scouting", action="store_true",
                   default=os.environ.get("PDMP_NO_MULTICAST_SCOUTING", "") not in ("", "0", "false"),
                   help="disable multicast scouting (env PDMP_NO_MULTICAST_SCOUTING=1)")
    g.add_argument("--config", "-c", default=os.environ.get("PDMP_ZENOH_CONFIG") or None, metavar="FILE",
                   help="zenoh JSON5 configuration file (flags override it; env PDMP_ZENOH_CONFIG)")
    g.add_argument("--namespace", "--ns", default=os.environ.get("PDMP_NAMESPACE", "default"),
                   help="deployment namespace: keys live under pdmp/<ns>/ (default 'default'; env PDMP_NAMESPACE)")
    g.add_argument("--connect-timeout", type=float, default=connect_timeout, metavar="S",
                   help=f"seconds to wait for the --connect endpoints at start, -1 = retry forever (default {connect_timeout:g})")
    return parser


def _env_list(name: str) -> list[str] | None:
    v = os.environ.get(name, "").strip()
    return [x.strip() for x in v.split(",") if x.strip()] or None


class ServiceConfigError(PdmpError, ValueError):
    """The zenoh flags / configuration file are unusable (bad endpoint, unreadable file, ...)."""


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """A ``zenoh.Config`` from the common flags (file first, then flags override).

    Raises :class:`ServiceConfigError` naming the flag that zenoh refused."""
    try:
        return _zenoh_config(args)
    except zenoh.ZError as exc:
        raise ServiceConfigError(f"zenoh configuration refused (--mode/--connect/--listen/--config): {exc}") from None


def _zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    if getattr(args, "config", None):
        conf = zenoh.Config.from_file(args.config)
    else:
        conf = zenoh.Config()
        # zenoh's own reassembly cap (default 1 GiB) bounded to just above our message cap
        conf.insert_json5("transport/link/rx/max_message_size", str(DEFAULT_LIMITS.max_message_bytes + (1 << 20)))
    mode = getattr(args, "mode", None)
    if mode:
        conf.insert_json5("mode", json.dumps(mode))
    connect = getattr(args, "connect", None) or _env_list("PDMP_ZENOH_CONNECT")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        t = getattr(args, "connect_timeout", -1.0)
        ms = -1 if t is None or t < 0 else int(t * 1000)
        conf.insert_json5("connect/timeout_ms", json.dumps({"router": ms, "peer": ms, "client": ms}))
        # keep trying (and reconnecting after a router restart) instead of exiting
        conf.insert_json5("connect/exit_on_failure", json.dumps({"router": False, "peer": False, "client": False}))
        if conf.get_json("connect/retry") in ("null", ""):
            # retry every <= 1 s (zenoh's default backs off to 4 s): back within ~1 s of a router restart
            conf.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    elif getattr(args, "config", None):
        # endpoints from the file: a finite --connect-timeout (the request commands' default, or given)
        # still bounds the wait, else a client would block in zenoh.open while the router is down
        t = getattr(args, "connect_timeout", -1.0)
        if t is not None and t >= 0:
            ms = int(t * 1000)
            conf.insert_json5("connect/timeout_ms", json.dumps({"router": ms, "peer": ms, "client": ms}))
    listen = getattr(args, "listen", None) or _env_list("PDMP_ZENOH_LISTEN")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if getattr(args, "no_multicast_scouting", False):
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """Open a zenoh session from the common flags (logs the mode and endpoints)."""
    conf = zenoh_config(args)
    log.info("opening zenoh session mode=%s connect=%s listen=%s", getattr(args, "mode", None) or "peer",
             getattr(args, "connect", None), getattr(args, "listen", None))
    return zenoh.open(conf)


def default_instance(service: str) -> str:
    """``<service>-<host>-<pid>``, a valid id unique per process."""
    return sanitize_id(f"{service}-{socket.gethostname()}-{os.getpid()}")


def undeclare_all(entities: list[Any]) -> None:
    """Undeclare zenoh subscribers / queryables / publishers in reverse declaration order, then empty
    the list; a failing undeclare is logged and the others still go (teardown must finish)."""
    for e in reversed(entities):
        try:
            e.undeclare()
        except Exception as exc:
            log.debug("undeclare failed: %s", exc)
    entities.clear()


def payload_bytes(x: Any) -> bytes:
    """Bytes of a zenoh sample/query payload (``b''`` when absent)."""
    p = getattr(x, "payload", None)
    return p.to_bytes() if p is not None else b""


def stats_from_sample(keys: Keys, sample: Any) -> Stats | None:
    """The :class:`Stats` a ``stats/<service>/<instance>`` sample carries, or None when it does not
    decode or its payload names another service or instance than its key: the key is what zenoh's
    access control checks, so it is trusted and the payload is not."""
    from pdmp.protocol import decode

    try:
        st = decode(payload_bytes(sample), Stats)
        origin = keys.parse_stats(str(sample.key_expr))
    except ProtocolError:
        return None
    return st if origin == (st.service, st.instance) else None


class Counters:
    """Thread-safe counters, rejection counts by reason, and gauges (for :class:`Stats`)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.gauges: dict[str, float] = {}
        self.info: dict[str, str] = {}

    def inc(self, name: str, n: int = 1) -> int:
        """Add ``n`` to counter ``name``; returns its new value."""
        with self._lock:
            self.counts[name] += n
            return self.counts[name]

    def reject(self, reason: str, where: str, detail: str = "") -> None:
        """Count a dropped message under ``reason`` (also per key kind ``where``) and log one line."""
        with self._lock:
            self.rejected[reason] += 1
            self.rejected[f"on_{where}"] += 1
            total = sum(v for k, v in self.rejected.items() if not k.startswith("on_"))
        if log_sparingly(total):
            log.warning("rejected message on %s (%s): %s [total rejected %d]", where, reason, detail[:200], total)

    def set(self, name: str, value: float) -> None:
        with self._lock:
            self.gauges[name] = float(value)

    def unset(self, *names: str) -> None:
        """Remove gauges ``names`` (the thing they measured is gone)."""
        with self._lock:
            for n in names:
                self.gauges.pop(n, None)

    def set_info(self, name: str, value: str) -> None:
        with self._lock:
            self.info[name] = str(value)

    def snapshot(self) -> tuple[dict[str, int], dict[str, int], dict[str, float], dict[str, str]]:
        with self._lock:
            return dict(self.counts), dict(self.rejected), dict(self.gauges), dict(self.info)


class BoundedInbox:
    """Receive buffer between a zenoh callback subscriber and a worker thread, bounded in items AND
    bytes (drop oldest, counted), refusing single payloads over ``max_item_bytes`` before they are
    queued. Unlike a plain RingChannel a flood of huge payloads cannot hold gigabytes.

    Use ``session.declare_subscriber(key, inbox.on_sample)`` and ``inbox.pop(timeout)`` in the worker.
    """

    def __init__(self, counters: Counters, where: str, max_items: int = 256, max_bytes: int = 128 << 20,
                 max_item_bytes: int | None = None) -> None:
        self.counters, self.where = counters, where
        self.max_items, self.max_bytes = int(max_items), int(max_bytes)
        self.max_item_bytes = int(max_item_bytes or DEFAULT_LIMITS.max_message_bytes)
        self._q: deque[tuple[str, bytes]] = deque()
        self._bytes = 0
        self._cv = threading.Condition()
        self.dropped = 0

    def on_sample(self, sample: Any) -> None:
        """zenoh callback: size check, then enqueue (dropping the oldest beyond the bounds)."""
        p = sample.payload
        n = len(p)
        if n > self.max_item_bytes:
            self.counters.reject("oversize", self.where, f"{n} bytes > {self.max_item_bytes}")
            return
        item = (str(sample.key_expr), p.to_bytes())
        with self._cv:
            self._q.append(item)
            self._bytes += n
            while len(self._q) > self.max_items or (self._bytes > self.max_bytes and len(self._q) > 1):
                _, old = self._q.popleft()
                self._bytes -= len(old)
                self.dropped += 1
                self.counters.inc(f"dropped_{self.where}")
            self._cv.notify()

    def pop(self, timeout: float = 0.1) -> tuple[str, bytes] | None:
        """The oldest ``(key, payload)``, waiting up to ``timeout`` s; ``None`` when empty."""
        with self._cv:
            if not self._q and not self._cv.wait_for(lambda: bool(self._q), timeout):
                return None
            key, data = self._q.popleft()
            self._bytes -= len(data)
            return key, data

    def __len__(self) -> int:
        with self._cv:
            return len(self._q)


class SignalSwitch:
    """A boolean that signal handlers set (``on`` signals) and clear (``off`` signals) without a lock.

    CPython runs a Python signal handler in the main thread between two bytecodes -- also inside
    another handler, or inside threading code that holds a lock -- so a handler that takes a lock
    (``threading.Event.set`` / ``clear``, logging) can deadlock the main thread for good. Two handlers
    flipping one ``Event`` froze the sampler service that way in a storm of alternating SIGUSR1 /
    SIGUSR2 (9-16 k signals; a benchmark's sampler stopped publishing mid-run). These handlers only
    assign an attribute, which is atomic under the GIL; the main loop reads :attr:`value`.

    Signals that are pending together run in signal-number order, not in the order they were sent, so
    a sender that flips the switch quickly should re-send the state it wants now and then
    (:class:`pdmp_services.bench_zenoh.FlowControl` does).
    """

    def __init__(self, on: tuple[int, ...], off: tuple[int, ...] = (), value: bool = False) -> None:
        self.on, self.off = tuple(on), tuple(off)
        self.value = bool(value)

    def _set(self, *_: Any) -> None:
        self.value = True

    def _clear(self, *_: Any) -> None:
        self.value = False

    def install(self) -> bool:
        """Install the handlers (only the main thread can); returns whether they were installed."""
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in self.on:
            signal.signal(sig, self._set)
        for sig in self.off:
            signal.signal(sig, self._clear)
        return True


class Service:
    """Base of a service process: session, liveliness token, stats publisher, shutdown event.

    Subclasses declare their zenoh entities through :meth:`declare` (so they are undeclared in
    reverse order at shutdown), implement :meth:`setup` and optionally :meth:`step` (called in the
    main loop until shutdown) and :meth:`teardown`. :meth:`run` installs SIGINT/SIGTERM handlers that
    only set the stop event; all cleanup runs in ``finally``.
    """

    service = "service"

    def __init__(self, args: argparse.Namespace, session: zenoh.Session | None = None) -> None:
        self.args = args
        self.keys = Keys(getattr(args, "namespace", "default") or "default")
        self.instance = validate_id(getattr(args, "instance", None) or default_instance(self.service), "instance")
        self.counters = Counters()
        self.stop = threading.Event()
        self.stats_period = float(getattr(args, "stats_period", 1.0) or 1.0)
        self._own_session = session is None
        self.session: zenoh.Session | None = session
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._t0 = time.monotonic()
        self.stop_signal = SignalSwitch(on=(signal.SIGINT, signal.SIGTERM))

    # -- wiring helpers
    def declare(self, entity: Any) -> Any:
        self._entities.append(entity)
        return entity

    def start_thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        def _guard() -> None:
            try:
                target()
            except Exception:  # a worker must never die silently
                log.exception("%s thread %s crashed", self.instance, name)
                self.counters.inc("thread_crashes")

        t = threading.Thread(target=_guard, name=f"{self.instance}-{name}", daemon=True)
        t.start()
        self._threads.append(t)
        return t

    def decode_or_reject(self, data: bytes, cls: type, where: str) -> Any:
        """Decode a message of type ``cls``; on failure count + log the rejection and return ``None``."""
        from pdmp.protocol import decode

        try:
            return decode(data, cls)
        except ProtocolError as exc:
            self.counters.reject(exc.reason, where, str(exc))
            return None

    # -- stats
    def stats_message(self) -> Stats:
        counts, rejected, gauges, info = self.counters.snapshot()
        return Stats(service=self.service, instance=self.instance, counters=counts, rejected=rejected,
                     gauges=gauges, info=info, uptime_s=time.monotonic() - self._t0, stamp=time.time())

    def _stats_loop(self) -> None:
        pub = self.declare(self.session.declare_publisher(self.keys.stats(self.service, self.instance)))
        while not self.stop.wait(self.stats_period):
            try:
                self.update_gauges()
            except Exception:
                log.exception("updating gauges failed")
            try:
                pub.put(encode(self.stats_message()))
            except Exception as exc:  # session closing
                log.debug("stats publish failed: %s", exc)

    def update_gauges(self) -> None:
        """Hook: refresh gauges before each stats publication."""

    # -- lifecycle
    def setup(self) -> None:  # pragma: no cover - overridden
        pass

    def step(self) -> None:
        self.stop.wait(0.2)

    def teardown(self) -> None:
        pass

    @property
    def stopping(self) -> bool:
        """Whether the service is to stop: :attr:`stop` is set, or SIGINT / SIGTERM arrived (a long step
        checks this between its parts)."""
        return self.stop.is_set() or self.stop_signal.value

    def request_stop(self, *_: Any) -> None:
        """Stop serving (from code; SIGINT / SIGTERM only flip :attr:`stop_signal`, see :class:`SignalSwitch`)."""
        self.stop.set()

    def run(self, install_signals: bool = True) -> int:
        """Serve until SIGINT/SIGTERM (or :meth:`request_stop`); returns the exit code.

        The signal handlers only flip ``stop_signal``; the loop turns it into ``stop`` between two
        steps (each step waits at most a fraction of a second)."""
        try:
            if self.session is None:
                # before our handlers: a stop while zenoh waits for an unreachable router (inside native
                # code, where Python handlers never run) then ends the process at once, not after a SIGKILL
                self.session = open_session(self.args)
            if install_signals:
                self.stop_signal.install()
            self.setup()
            self.declare(self.session.liveliness().declare_token(self.keys.alive(self.service, self.instance)))
            self.start_thread(self._stats_loop, "stats")
            log.warning("%s %s serving in namespace %r", self.service, self.instance, self.keys.namespace)
            while not self.stopping:
                self.step()
            return 0
        finally:
            self.stop.set()
            self.close()

    def close(self) -> None:
        self.stop.set()
        try:
            self.teardown()
        except Exception:
            log.exception("teardown of %s failed", self.instance)
        # one deadline for all threads (not 5 s each): a stop must fit the container's grace period
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        for t in self._threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        if any(t.is_alive() for t in self._threads):
            log.warning("%s %s: %d threads still busy after %.0f s; stopping without them", self.service,
                        self.instance, sum(t.is_alive() for t in self._threads), JOIN_TIMEOUT_S)
        undeclare_all(self._entities)
        if self._own_session and self.session is not None:
            try:
                self.session.close()
            except Exception as exc:
                log.debug("session close failed: %s", exc)
            self.session = None
        log.warning("%s %s stopped", self.service, self.instance)


def add_service_args(parser: argparse.ArgumentParser, service: str) -> argparse.ArgumentParser:
    """Flags every service takes besides the zenoh ones."""
    parser.add_argument("--instance", default=os.environ.get("PDMP_INSTANCE") or None,
                        help=f"instance id (default {service}-<host>-<pid>; env PDMP_INSTANCE)")
    parser.add_argument("--stats-period", type=float, default=float(os.environ.get("PDMP_STATS_PERIOD", "1.0")),
                        help="seconds between stats publications (default 1)")
    return add_zenoh_args(parser)


def env_list(name: str, default: list[str]) -> list[str]:
    """A comma-separated list from the environment, else ``default`` (compose configures by env)."""
    return _env_list(name) or list(default)
