"""The sample bucket between the diffeomorphic sampler and a planner (paper sec. 3.3).

Producers morph batches of prior samples in the background and push them into a bounded
:class:`Bucket`; the planner pops one configuration at a time and never waits: an empty bucket
answers at once with a uniform prior sample. Every sample carries its :class:`~pdmp.types.SampleSource`,
and the bucket counts what it handed out by source, over time, for the benchmarks' plots.

- :class:`Bucket`: a ring buffer ``(capacity, dof)`` float64 behind one lock. ``push_batch`` drops
  the OLDEST samples when full (counted); ``pop`` / ``pop_many`` are FIFO with the prior fallback.
- :class:`BucketProducer`: background threads ``morpher.sample(batch_size) -> push_batch``. torch
  releases the GIL inside its kernels, so a planner thread keeps running; batches are moderate and
  the producer idles while the bucket is full (no busy loop). ``start``/``stop`` any number of times
  (one producer serves query after query); also a context manager, so an early return stops it.
- :class:`ProcessBucketProducer`: the same from worker processes (``multiprocessing`` *spawn*
  context) when the GIL gets in the way. Only plain data crosses the process boundary: the robot's
  name, config dicts, maps as :class:`pdmp.protocol.MapWeights` and batches as
  :class:`pdmp.protocol.SampleBatch` msgpack bytes over pipes (no pickled objects). By default the
  thread that pops takes delivery (:meth:`Bucket.set_feeder`: a non-blocking read every few pops), so
  the planner's process runs no second Python thread to hand the GIL to.
- :class:`BucketSampler` / :class:`UniformSampler` implement the :class:`~pdmp.types.Sampler` Protocol.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .errors import ConfigurationError
from .mixture import DefensiveMixture
from .ratelimit import log_sparingly
from .space import JointSpace
from .types import SampleSource

log = logging.getLogger(__name__)


@dataclass
class BucketStats:
    """Counters of a :class:`Bucket` since its creation or the last :meth:`Bucket.reset_counts`.

    ``popped_morphed`` / ``popped_prior``: samples handed out by source (``popped_prior`` includes
    ``prior_fallback``, the samples drawn because the bucket was empty, and prior samples a
    producer pushed, the epsilon-mixture). ``pushed``: samples accepted; ``dropped``: oldest samples
    overwritten (or pushed beyond capacity) before anyone popped them; ``prior_defensive``: prior
    samples a :class:`BucketSampler`'s defensive mixture drew instead of popping (counted in
    ``popped_prior`` too; :mod:`pdmp.mixture`).
    """

    capacity: int
    size: int
    pushed: int
    dropped: int
    popped_morphed: int
    popped_prior: int
    prior_fallback: int
    elapsed_s: float
    prior_defensive: int = 0

    @property
    def popped(self) -> int:
        return self.popped_morphed + self.popped_prior

    @property
    def morphed_share(self) -> float:
        return self.popped_morphed / self.popped if self.popped else 0.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["popped"] = self.popped
        d["morphed_share"] = self.morphed_share
        return d


_SOURCES = tuple(SampleSource(i) for i in range(max(SampleSource) + 1))  # uint8 -> enum without a call


class Bucket:
    """Bounded thread-safe FIFO of configurations with a uniform-prior fallback.

    ``capacity``: maximum samples held; ``space``: the :class:`~pdmp.space.JointSpace` (dof, prior);
    ``rng``: seeded generator for the prior fallback; ``trace_interval``: seconds between points of
    the ``(t, morphed, prior)`` trace (``trace()``), which holds at most ``trace_max`` points.
    """

    def __init__(
        self,
        capacity: int,
        space: JointSpace,
        rng: np.random.Generator,
        trace_interval: float = 0.01,
        trace_max: int = 100_000,
    ) -> None:
        if int(capacity) < 1:
            raise ConfigurationError(f"Bucket: capacity = {capacity} must be >= 1")
        if not isinstance(rng, np.random.Generator):
            raise ConfigurationError(f"Bucket: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.capacity = int(capacity)
        self.space = space
        self.dof = space.dof
        self._prior = UniformSampler(space, rng)  # blocks: the same samples as single draws, faster
        self._Q = np.zeros((self.capacity, self.dof))
        self._src = np.zeros(self.capacity, dtype=np.uint8)
        self._head = 0  # index of the oldest sample
        self._size = 0
        self._lock = threading.Lock()
        self._feeder = None  # called from pop (see set_feeder)
        self._feed_every = 16
        self._feed_left = 0
        self.trace_interval = float(trace_interval)
        self._trace: deque[tuple[float, int, int]] = deque(maxlen=int(trace_max))
        self._reset_counts_locked()

    # ---------------------------------------------------------------- counters
    def _reset_counts_locked(self) -> None:
        self._t0 = time.monotonic()
        self._pushed = self._dropped = 0
        self._popped_m = self._popped_p = self._fallback = self._defensive = 0
        self._trace.clear()
        self._trace.append((0.0, 0, 0))
        self._last_trace = 0.0

    def reset_counts(self) -> None:
        """Zero the counters and the trace (e.g. at the start of a planning query); keeps the samples."""
        with self._lock:
            self._reset_counts_locked()

    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` for the prior fallback from now on (e.g. a per-query seed of a reused bucket)."""
        if not isinstance(rng, np.random.Generator):
            raise ConfigurationError(f"Bucket.reseed: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        with self._lock:
            self._prior = UniformSampler(self.space, rng)

    def _note_trace_locked(self, force: bool = False) -> None:
        t = time.monotonic() - self._t0
        if force or t - self._last_trace >= self.trace_interval:
            self._trace.append((t, self._popped_m, self._popped_p))
            self._last_trace = t

    def stats(self) -> BucketStats:
        with self._lock:
            return BucketStats(self.capacity, self._size, self._pushed, self._dropped, self._popped_m,
                               self._popped_p, self._fallback, time.monotonic() - self._t0, self._defensive)

    def trace(self) -> list[tuple[float, int, int]]:
        """Cumulative ``(t seconds, popped morphed, popped prior)`` since the last reset, ending now."""
        with self._lock:
            self._note_trace_locked(force=True)
            return list(self._trace)

    def __len__(self) -> int:
        with self._lock:
            return self._size

    @property
    def full(self) -> bool:
        return len(self) >= self.capacity

    def has_room(self, n: int) -> bool:
        """True when ``n`` more samples fit without dropping any (the producers' low-water mark)."""
        return len(self) + int(n) <= self.capacity

    # ---------------------------------------------------------------- feeder
    def set_feeder(self, feeder, every: int = 16) -> None:
        """Let the popping thread take delivery: ``feeder()`` (e.g. :meth:`ProcessBucketProducer.pull`)
        is called from :meth:`pop` / :meth:`pop_many` every ``every`` pops, and at every pop while the
        bucket is empty; ``None`` removes it. A feeder must not block: it pushes what has already
        arrived and returns. This keeps a second Python thread (and its GIL hand-offs) out of the
        planner's process."""
        if feeder is not None and not callable(feeder):
            raise ConfigurationError(f"Bucket.set_feeder: a callable or None, got {type(feeder).__name__}")
        if int(every) < 1:
            raise ConfigurationError(f"Bucket.set_feeder: every = {every} must be >= 1")
        self._feed_every = int(every)
        self._feed_left = 0
        self._feeder = feeder

    @property
    def feeder(self):
        return self._feeder

    def refill(self) -> None:
        """Call the feeder now (no-op without one)."""
        f = self._feeder
        if f is not None:
            self._feed_left = self._feed_every
            f()

    def _maybe_feed(self) -> None:
        # outside the lock: the feeder pushes, which takes it
        self._feed_left -= 1
        if self._feed_left <= 0 or self._size == 0:
            self._feed_left = self._feed_every
            self._feeder()

    def wait_for(self, seconds: float, until=None, step_s: float = 0.005) -> bool:
        """Sleep up to ``seconds`` in ``step_s`` steps, calling the feeder at each (a bucket fed from
        :meth:`pop` fills only when someone asks); stop early once ``until(self)`` holds. Returns
        ``until(self)`` at the end (True without ``until``). Warm-ups use this instead of sleeping."""
        t_end = time.monotonic() + float(seconds)
        while True:
            self.refill()
            if until is not None and until(self):
                return True
            left = t_end - time.monotonic()
            if left <= 0:
                return until is None or bool(until(self))
            time.sleep(min(step_s, left))

    # ---------------------------------------------------------------- push / pop
    def push_batch(self, Q: np.ndarray, sources: np.ndarray | None = None) -> int:
        """Append ``Q (n, dof)`` (``sources (n,)``, default all MORPHED); returns how many old samples
        were dropped to make room. Rows with NaN/inf are refused (ConfigurationError)."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.dof:
            raise ConfigurationError(f"Bucket.push_batch: expected (n, {self.dof}) samples, got {Q.shape}")
        n = Q.shape[0]
        if sources is None:
            src = np.full(n, SampleSource.MORPHED, dtype=np.uint8)
        else:
            src = np.asarray(sources, dtype=np.uint8).reshape(-1)
            if src.shape[0] != n:
                raise ConfigurationError(f"Bucket.push_batch: {n} samples but {src.shape[0]} sources")
        if not np.isfinite(Q).all():
            raise ConfigurationError("Bucket.push_batch: samples contain NaN or inf")
        if n == 0:
            return 0
        with self._lock:
            over = max(0, n - self.capacity)  # rows that would be overwritten within this very batch
            if over:
                Q, src = Q[over:], src[over:]
            m = Q.shape[0]
            evict = max(0, self._size + m - self.capacity)
            if evict:
                self._head = (self._head + evict) % self.capacity
                self._size -= evict
            tail = (self._head + self._size) % self.capacity
            idx = (tail + np.arange(m)) % self.capacity
            self._Q[idx] = Q
            self._src[idx] = src
            self._size += m
            self._pushed += n
            self._dropped += evict + over
            return evict + over

    def _take_locked(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        idx = (self._head + np.arange(k)) % self.capacity
        Q, src = self._Q[idx].copy(), self._src[idx].copy()
        self._head = (self._head + k) % self.capacity
        self._size -= k
        return Q, src

    def pop(self) -> tuple[np.ndarray, SampleSource]:
        """The oldest sample and its source, or at once a uniform prior sample if empty. Never blocks
        (beyond the lock held for a copy, and a feeder's non-blocking delivery)."""
        if self._feeder is not None:
            self._maybe_feed()
        with self._lock:
            if self._size:  # one row, no index arrays: the planner's hot path
                h = self._head
                q, s = self._Q[h].copy(), _SOURCES[self._src[h]]
                self._head = (h + 1) % self.capacity
                self._size -= 1
            else:
                q, s = self._prior.sample()
                self._fallback += 1
            if s is SampleSource.MORPHED:
                self._popped_m += 1
            else:
                self._popped_p += 1
            self._note_trace_locked()
            return q, s

    def pop_prior(self) -> tuple[np.ndarray, SampleSource]:
        """A uniform prior sample from the bucket's prior stream, counted as handed out (and as
        ``prior_defensive``), leaving the held samples where they are: a defensive mixture's draw."""
        with self._lock:
            q, s = self._prior.sample()
            self._popped_p += 1
            self._defensive += 1
            self._note_trace_locked()
            return q, s

    def pop_many(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` samples: ``(Q (n, dof), sources (n,) uint8)``, from the bucket first, the rest prior."""
        if n < 0:
            raise ConfigurationError(f"Bucket.pop_many: n = {n} must be >= 0")
        if self._feeder is not None:
            self._maybe_feed()
        with self._lock:
            k = min(n, self._size)
            Q, src = self._take_locked(k)
            if k < n:
                Q = np.vstack([Q, self._prior.take(n - k)])
                src = np.concatenate([src, np.full(n - k, SampleSource.PRIOR, dtype=np.uint8)])
                self._fallback += n - k
            nm = int((src == SampleSource.MORPHED).sum())
            self._popped_m += nm
            self._popped_p += n - nm
            self._note_trace_locked()
            return Q, src

    def clear(self) -> int:
        """Drop every held sample (e.g. after the map changed); returns how many. Not counted as dropped."""
        with self._lock:
            n, self._size, self._head = self._size, 0, 0
            return n


# -------------------------------------------------------------------- samplers (pdmp.types.Sampler)
class BucketSampler:
    """:class:`~pdmp.types.Sampler` over a :class:`Bucket`: morphed samples when there are, else prior.

    ``defensive``: a :class:`~pdmp.mixture.DefensiveMixture`; a sample drawn ``t`` seconds after
    :meth:`reset` (a query's start; construction counts as one) then comes from the prior
    (:meth:`Bucket.pop_prior`) with probability ``defensive.share(t)``, decided by ``rng`` (seeded;
    required with an enabled mixture). ``clock``: seconds, monotonic (injectable for tests).
    """

    _BLOCK = 256  # uniforms drawn per generator call for the mixture's coin

    def __init__(self, bucket: Bucket, defensive: DefensiveMixture | None = None,
                 rng: np.random.Generator | None = None, clock=time.monotonic) -> None:
        self.bucket = bucket
        self.dof = bucket.dof
        self.defensive = defensive if defensive is not None and defensive.enabled else None
        if self.defensive is not None and not isinstance(rng, np.random.Generator):
            raise ConfigurationError("BucketSampler: a defensive mixture needs rng, a numpy.random.Generator")
        self._rng = rng
        self._clock = clock
        self.reset()

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Start a new query: the mixture's clock back to 0 (and its coin on ``rng`` if given)."""
        if rng is not None:
            self._rng = rng
        self._t0 = self._clock()
        self._coins = np.empty(0)
        self._next = 0

    def sample(self) -> tuple[np.ndarray, SampleSource]:
        d = self.defensive
        if d is None:
            return self.bucket.pop()
        t = self._clock() - self._t0
        if t < d.start_s:  # the paper's sampler until then: no coin drawn
            return self.bucket.pop()
        if self._next >= len(self._coins):
            self._coins = self._rng.random(self._BLOCK)
            self._next = 0
        u = self._coins[self._next]
        self._next += 1
        return self.bucket.pop_prior() if u < d.share(t) else self.bucket.pop()


class UniformSampler:
    """:class:`~pdmp.types.Sampler` of the uniform prior over the joint box (thread-safe).

    Draws ``block`` samples at a time and hands them out one by one (one generator call per block
    instead of per sample). numpy fills a ``(block, dof)`` uniform array in row order, so the
    samples are exactly those of single draws from the same generator; only how far ``rng`` has
    advanced differs (up to ``block - 1`` samples ahead).
    """

    def __init__(self, space: JointSpace, rng: np.random.Generator, block: int = 256) -> None:
        if block < 1:
            raise ValueError(f"UniformSampler.block must be >= 1, got {block!r}")
        self.space = space
        self.dof = space.dof
        self._rng = rng
        self._block = int(block)
        self._buf = np.empty((0, space.dof))
        self._next = 0
        self._lock = threading.Lock()

    def sample(self) -> tuple[np.ndarray, SampleSource]:
        with self._lock:
            if self._next >= len(self._buf):
                self._buf = self.space.sample_uniform(self._rng, self._block)
                self._next = 0
            q = self._buf[self._next]
            self._next += 1
            return q, SampleSource.PRIOR

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` samples of the same stream as :meth:`sample`, as one ``(n, dof)`` array."""
        parts = []
        with self._lock:
            while n > 0:
                if self._next >= len(self._buf):
                    self._buf = self.space.sample_uniform(self._rng, max(self._block, n))
                    self._next = 0
                k = min(n, len(self._buf) - self._next)
                parts.append(self._buf[self._next:self._next + k])
                self._next += k
                n -= k
        return np.concatenate(parts) if parts else np.empty((0, self.dof))


# -------------------------------------------------------------------- producers
def _seed_sequence(seed: int | np.random.SeedSequence | None) -> np.random.SeedSequence:
    return seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)


_NONFINITE_LOG_FIRST = 3  # batches with non-finite rows logged one by one, then every 1000th


def finite_rows(Q: np.ndarray, src: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``(Q (m, dof), src (m,), dropped)``: the rows of a batch ``Q (n, dof)`` / ``src (n,)`` whose
    values are all finite, and how many were not (:meth:`Bucket.push_batch` refuses a batch with
    any). A morph can turn rows NaN (a degenerate joint range, a map that overflows): a producer
    drops those rows and keeps the rest rather than losing the batch or its thread."""
    ok = np.isfinite(Q).all(axis=1)
    if ok.all():
        return Q, src, 0
    return Q[ok], src[ok], int((~ok).sum())


def log_nonfinite(who: str, rows: int, total_rows: int, batches: int) -> None:
    """Warn about the ``batches``-th batch with non-finite rows: the first few, then rarely."""
    if log_sparingly(batches, first=_NONFINITE_LOG_FIRST):
        log.warning("%s: dropped %d non-finite morphed row(s) (%d in %d batches so far); the rest of "
                    "each batch is kept", who, rows, total_rows, batches)


class BucketProducer:
    """Background threads filling a :class:`Bucket` with ``morpher.sample(batch_size, rng)`` batches.

    ``n_threads`` worker threads, each with its own generator spawned from ``seed``;
    ``torch_threads`` (process-wide ``torch.set_num_threads``, applied at ``start``; ``None`` leaves
    it); ``idle_s``: wait while the bucket is full or the morpher has no map (no busy loop, and no
    prior samples pushed: the bucket falls back to the prior by itself). A worker that raises stops,
    logs, and leaves the error in ``errors``; the bucket keeps answering with prior samples. Rows of
    a batch that are not finite (NaN/inf) are dropped and the rest pushed (``nonfinite_dropped``
    rows in ``nonfinite_batches`` batches; logged for the first few, then rarely): one bad row must
    not cost the batch, nor the worker its thread.

    ``low_water`` (default): a worker morphs its next batch only when a whole batch fits
    (:meth:`Bucket.has_room`). Without it a worker refills whenever the bucket is not quite full,
    so it works flat out (each pop makes room, each push drops the oldest); with it the producer
    makes about what the planner uses and leaves the cores (and the GIL) to the planner.
    """

    def __init__(
        self,
        bucket: Bucket,
        morpher,
        batch_size: int = 400,
        n_threads: int = 1,
        torch_threads: int | None = None,
        seed: int | np.random.SeedSequence | None = None,
        idle_s: float = 0.005,
        low_water: bool = True,
    ) -> None:
        if batch_size < 1 or n_threads < 1:
            raise ConfigurationError(f"BucketProducer: batch_size ({batch_size}) and n_threads ({n_threads}) "
                                     "must be >= 1")
        if torch_threads is not None and torch_threads < 1:
            raise ConfigurationError(f"BucketProducer: torch_threads = {torch_threads} must be >= 1 or None")
        if morpher.dof != bucket.dof:
            raise ConfigurationError(f"BucketProducer: morpher dof {morpher.dof} != bucket dof {bucket.dof}")
        self.bucket = bucket
        self.morpher = morpher
        self.batch_size = int(batch_size)
        self.n_threads = int(n_threads)
        self.torch_threads = torch_threads
        self.idle_s = float(idle_s)
        self.low_water = bool(low_water)
        self._seq = _seed_sequence(seed)
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._count_lock = threading.Lock()
        self.batches = 0
        self.produced = 0
        self.nonfinite_dropped = 0
        self.nonfinite_batches = 0
        self.errors: list[BaseException] = []

    @property
    def running(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def start(self) -> BucketProducer:
        """Start the workers (no-op when running). Each start uses fresh generators and a fresh stop flag."""
        with self._lock:
            if self.running:
                return self
            if self.torch_threads is not None:
                import torch

                torch.set_num_threads(self.torch_threads)
            self._stop = threading.Event()
            self.errors = []
            rngs = [np.random.default_rng(s) for s in self._seq.spawn(self.n_threads)]
            self._threads = [
                threading.Thread(target=self._run, args=(self._stop, rng), name=f"pdmp-producer-{i}", daemon=True)
                for i, rng in enumerate(rngs)
            ]
            for t in self._threads:
                t.start()
            return self

    def stop(self, timeout: float | None = 10.0) -> None:
        """Signal the workers and join them (each finishes its current batch). Idempotent."""
        with self._lock:
            self._stop.set()
            for t in self._threads:
                t.join(timeout)
            alive = [t.name for t in self._threads if t.is_alive()]
            if alive:
                log.warning("BucketProducer.stop: %s still running after %.1f s", alive, timeout)
            else:
                self._threads = []

    def __enter__(self) -> BucketProducer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self, stop: threading.Event, rng: np.random.Generator) -> None:
        try:
            while not stop.is_set():
                if not self.morpher.has_net or not self._wants_batch():
                    stop.wait(self.idle_s)
                    continue
                Q, src = self.morpher.sample(self.batch_size, rng)
                if stop.is_set():
                    break
                Q, src, bad = finite_rows(Q, src)
                if bad:
                    with self._count_lock:
                        self.nonfinite_dropped += bad
                        self.nonfinite_batches += 1
                        total, nb = self.nonfinite_dropped, self.nonfinite_batches
                    log_nonfinite("BucketProducer", bad, total, nb)
                if len(Q):
                    self.bucket.push_batch(Q, src)
                with self._count_lock:
                    self.batches += 1
                    self.produced += len(Q)
        except Exception as exc:  # keep the planner alive on the prior; say why
            log.exception("BucketProducer worker failed; the bucket falls back to prior samples")
            self.errors.append(exc)


    def _wants_batch(self) -> bool:
        if self.bucket.full:
            return False
        # a batch larger than the bucket may refill an empty one (it keeps its newest samples)
        return not self.low_water or len(self.bucket) + min(self.batch_size, self.bucket.capacity) \
            <= self.bucket.capacity


def _count_nonfinite(counter, rows: int) -> tuple[int, int]:
    """Add ``rows`` dropped rows (one batch) to a shared ``[rows, batches]`` array (None: a local
    count of this call only); returns the totals."""
    if counter is None:
        return rows, 1
    with counter.get_lock():
        counter[0] += rows
        counter[1] += 1
        return int(counter[0]), int(counter[1])


_INPROC_MAP_ID = "inprocess"  # map_id of the batches a ProcessBucketProducer's workers send back
DELIVERIES = ("pull", "thread")  # how a ProcessBucketProducer's batches reach its bucket


def _process_worker(
    robot_name: str,
    map_bytes: bytes,
    map_version: int,
    morph_cfg: dict,
    kin_cfg: dict,
    batch_size: int,
    seed_entropy: int,
    spawn_key: tuple,
    torch_threads: int,
    out_conn,
    ctrl_conn,
    slots,
    stop_ev,
    nonfinite=None,
) -> None:
    """Entry point of a :class:`ProcessBucketProducer` worker (spawned: rebuilds everything from plain data).

    Sends each morphed batch as :class:`pdmp.protocol.SampleBatch` bytes (msgpack; morphed and prior
    rows as two messages, as the sampler service publishes them) after taking one of the shared
    ``slots`` (the bound on batches in flight); maps arrive on ``ctrl_conn`` as
    :class:`pdmp.protocol.MapWeights` bytes (an empty message: no map). Rows that are not finite
    are dropped before sending (the decoder would refuse the whole batch) and counted in the shared
    ``nonfinite`` array ``[rows, batches]``. It ignores SIGINT: a terminal's Ctrl-C reaches the whole
    process group, and the parent decides when its workers stop (``stop_ev``, or its exit: a worker
    whose parent is gone, even killed, stops by itself)."""
    import os
    import signal

    if threading.current_thread() is threading.main_thread():  # a worker process (tests also run it in a thread)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # first, before the (slow) imports
    parent = os.getppid()

    import torch

    from .kinematics import KinematicsConfig, TorchKinematics
    from .morph import MorphConfig, Morpher
    from .occupancy import map_from_bytes
    from .protocol import MapWeights, SampleBatch, SampleTag, decode, encode
    from .robots import load_robot

    torch.set_num_threads(torch_threads)
    robot = load_robot(robot_name)
    if isinstance(morph_cfg.get("self_collision"), dict):  # asdict() flattened the nested dataclass
        from .selfcollision import SelfCollisionConfig

        morph_cfg = dict(morph_cfg, self_collision=SelfCollisionConfig(**morph_cfg["self_collision"]))
    mcfg = MorphConfig(**morph_cfg)
    kcfg = KinematicsConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in kin_cfg.items()})
    kin = TorchKinematics(robot, device=mcfg.device, dtype=mcfg.torch_dtype, config=kcfg)
    net = map_from_bytes(map_bytes)[0] if map_bytes else None
    morpher = Morpher(robot, net, kin, mcfg)
    rng = np.random.default_rng(np.random.SeedSequence(seed_entropy, spawn_key=spawn_key))
    seq = 0
    try:
        while not stop_ev.is_set():
            while ctrl_conn.poll():
                blob = ctrl_conn.recv_bytes()
                if blob:
                    w = decode(blob, MapWeights)
                    morpher.set_net(map_from_bytes(w.weights)[0])
                    map_version = w.version
                else:  # no map: nothing is morphed until the next map, which carries its version
                    morpher.set_net(None)
            if os.getppid() != parent:
                return  # orphaned: nobody reads the pipe
            if not morpher.has_net:
                stop_ev.wait(0.01)
                continue
            Q, src = morpher.sample(batch_size, rng)
            # after the cast: a huge finite float64 becomes inf in float32
            Q, src, bad = finite_rows(Q.astype(np.float32), src)
            if bad:
                rows_total, batches_total = _count_nonfinite(nonfinite, bad)
                log_nonfinite(f"ProcessBucketProducer worker {spawn_key[-1]}", bad, rows_total, batches_total)
            morphed = src == SampleSource.MORPHED
            for tag, rows in ((SampleTag.MORPHED, morphed), (SampleTag.PRIOR, ~morphed)):
                if not rows.any():
                    continue
                while not slots.acquire(timeout=0.05):
                    if stop_ev.is_set() or os.getppid() != parent:
                        return
                seq += 1
                out_conn.send_bytes(encode(SampleBatch(robot=robot_name, map_id=_INPROC_MAP_ID,
                                                       map_version=map_version, source=tag, configs=Q[rows],
                                                       seq=seq)))
    except (BrokenPipeError, EOFError, OSError):  # the producer closed its end: it is stopping
        return
    finally:
        out_conn.close()


class ProcessBucketProducer:
    """Worker processes (spawn context) morphing batches for a :class:`Bucket` in this process.

    ``robot_name``: a built-in robot (each worker loads it); ``net``: an
    :class:`~pdmp.occupancy.OccupancyNet` or ``None``; ``morph_config`` / ``kin_config``: dataclasses
    sent as dicts of plain values. Nothing application-level is pickled: each worker sends its
    batches back over its own pipe as :class:`pdmp.protocol.SampleBatch` msgpack bytes
    (``send_bytes``), and maps go out as :class:`pdmp.protocol.MapWeights` bytes. A drain thread
    decodes the batches and pushes them into the bucket (float32 rounding is re-clipped to the limits).
    ``set_net`` forwards a new map to every worker and bumps the map version; batches still in flight
    from an older map are dropped (``stale_dropped``), so the planner never pops samples morphed by a
    map it no longer has. Batches that fail to decode are counted in ``rejected`` and dropped; rows
    a worker morphed to NaN/inf are dropped there and the rest sent (``nonfinite_dropped``).
    ``start``/``stop`` are repeatable; a stop joins (then terminates stragglers after ``timeout``).

    ``delivery``: who reads the pipes. ``"pull"`` (default): the thread that pops does, through the
    bucket's feeder (:meth:`Bucket.set_feeder` -> :meth:`pull`: a non-blocking ``poll`` every few
    pops, a batch read when one fits), so the planner's process runs no second Python thread.
    ``"thread"``: a drain thread reads them and pushes, for buckets nobody pops from while they
    should fill. Measured (``scripts/overhead_interference.py``, Jaco cupboard): the morphing worker
    alone, held to the producer's rate, costs the planner 0.3 % of its iterations/s; the drain
    thread's GIL hand-offs cost it about 6 %.

    At most ``queue_batches`` batches are in flight (a shared semaphore: a worker takes a slot before
    it sends, the drain gives it back when it has read the batch). ``low_water`` (default): the drain
    reads a batch only when one fits whole in the bucket; the workers then wait for a slot instead of
    morphing flat out. ``pause`` / ``resume``: between queries the workers stay alive (no respawn,
    which costs seconds: torch import, robot and map load) but idle -- the drain stops reading, the
    workers wait once ``queue_batches`` are in flight; ``resume`` (or ``start``) lets them go on.
    """

    def __init__(
        self,
        bucket: Bucket,
        robot_name: str,
        net=None,
        morph_config=None,
        kin_config=None,
        batch_size: int = 400,
        n_procs: int = 1,
        torch_threads: int = 1,
        seed: int | None = None,
        queue_batches: int = 4,
        low_water: bool = True,
        idle_s: float = 0.005,
        delivery: str = "pull",
    ) -> None:
        from .kinematics import KinematicsConfig
        from .morph import MorphConfig

        if batch_size < 1 or n_procs < 1 or torch_threads < 1 or queue_batches < 1:
            raise ConfigurationError("ProcessBucketProducer: batch_size, n_procs, torch_threads and "
                                     "queue_batches must be >= 1")
        if delivery not in DELIVERIES:
            raise ConfigurationError(f"ProcessBucketProducer: delivery {delivery!r}: one of {', '.join(DELIVERIES)}")
        self.delivery = delivery
        self.bucket = bucket
        self.robot_name = robot_name
        self.morph_config = morph_config or MorphConfig()
        self.kin_config = kin_config or KinematicsConfig()
        self.batch_size, self.n_procs = int(batch_size), int(n_procs)
        self.torch_threads, self.queue_batches = int(torch_threads), int(queue_batches)
        self._seq = _seed_sequence(seed)
        self._map_version = 1
        self._map_bytes = self._to_bytes(net)
        self._ctx = mp.get_context("spawn")
        self._procs: list = []
        self._ctrl: list = []
        self._conns: list = []
        self._drain: threading.Thread | None = None
        self._live: list = []  # pull delivery: the pipes of live workers
        self._pull_lock = threading.Lock()
        self._lock = threading.Lock()
        self._starts = 0
        self.low_water = bool(low_water)
        self.idle_s = float(idle_s)
        self._paused = threading.Event()
        self.batches = 0
        self.produced = 0
        self.stale_dropped = 0
        self.rejected = 0
        self._nonfinite = self._ctx.Array("q", 2)  # [rows, batches] dropped by the workers, all starts

    @property
    def nonfinite_dropped(self) -> int:
        """Rows the workers dropped for not being finite (they push the rest of each batch)."""
        return int(self._nonfinite[0])

    @property
    def nonfinite_batches(self) -> int:
        """Batches in which the workers dropped non-finite rows."""
        return int(self._nonfinite[1])

    @staticmethod
    def _to_bytes(net) -> bytes:
        """:func:`pdmp.occupancy.map_to_bytes` of the map (b"" for no map)."""
        if net is None:
            return b""
        from .occupancy import OccupancyNet, map_to_bytes

        if not isinstance(net, OccupancyNet):
            raise ConfigurationError(f"ProcessBucketProducer: the map must be an OccupancyNet (sent as bytes), "
                                     f"got {type(net).__name__}")
        return map_to_bytes(net)

    @property
    def running(self) -> bool:
        return any(p.is_alive() for p in self._procs)

    @property
    def starts(self) -> int:
        """How many times workers were spawned (pause/resume and set_net/set_bucket spawn none)."""
        return self._starts

    def set_net(self, net) -> None:
        """Send a new map (or ``None``) to the workers; used by the next batches they morph. Batches
        of the old map still in flight are dropped (``stale_dropped``)."""
        from .protocol import MapWeights, encode

        blob = self._to_bytes(net)
        with self._lock:
            self._map_version += 1
            self._map_bytes = blob
            msg = encode(MapWeights(map_id=_INPROC_MAP_ID, version=self._map_version, weights=blob)) if blob else b""
            for c in self._ctrl:
                try:
                    c.send_bytes(msg)
                except (BrokenPipeError, OSError):  # a worker that died; start() replaces it
                    pass

    def set_bucket(self, bucket: Bucket) -> None:
        """Feed ``bucket`` (same dof) from now on, e.g. the next query's: the workers stay up."""
        if bucket.dof != self.bucket.dof:
            raise ConfigurationError(f"ProcessBucketProducer.set_bucket: dof {bucket.dof} != {self.bucket.dof}")
        with self._lock:
            old, self.bucket = self.bucket, bucket
            if self.delivery == "pull" and self._procs:
                if old is not bucket and old.feeder == self.pull:
                    old.set_feeder(None)
                bucket.set_feeder(self.pull)

    @property
    def paused(self) -> bool:
        return self._paused.is_set()

    def pause(self) -> None:
        """Keep the workers alive but idle: the drain reads no more batches (see the class docstring)."""
        self._paused.set()

    def resume(self) -> None:
        """Undo :meth:`pause`; starts the workers when they are not running."""
        self._paused.clear()
        if not self.running:
            self.start()

    def start(self) -> ProcessBucketProducer:
        """Start the workers (no-op when running, except that it ends a pause)."""
        with self._lock:
            self._paused.clear()
            if self.running:
                return self
            self._close_pipes()
            self._stop = self._ctx.Event()
            self._slots = self._ctx.Semaphore(self.queue_batches)
            mcfg, kcfg = asdict(self.morph_config), asdict(self.kin_config)
            self._starts += 1
            self._procs, self._conns, self._ctrl = [], [], []
            for i in range(self.n_procs):
                recv_end, send_end = self._ctx.Pipe(duplex=False)
                ctrl_recv, ctrl_send = self._ctx.Pipe(duplex=False)
                # a distinct, reproducible stream per worker and per start
                key = tuple(self._seq.spawn_key) + (self._starts, i)
                p = self._ctx.Process(
                    target=_process_worker,
                    args=(self.robot_name, self._map_bytes, self._map_version,
                          mcfg, kcfg, self.batch_size, self._seq.entropy, key, self.torch_threads, send_end,
                          ctrl_recv, self._slots, self._stop, self._nonfinite),
                    name=f"pdmp-producer-proc-{i}", daemon=True,
                )
                p.start()
                send_end.close()  # the worker holds it now: EOF on our side once it exits
                ctrl_recv.close()
                self._procs.append(p)
                self._conns.append(recv_end)
                self._ctrl.append(ctrl_send)
            if self.delivery == "thread":
                self._drain = threading.Thread(target=self._drain_loop, args=(self._stop, list(self._conns)),
                                               daemon=True, name="pdmp-producer-drain")
                self._drain.start()
            else:
                self._live = list(self._conns)
                self.bucket.set_feeder(self.pull)
            return self

    def _wants_batch(self) -> bool:
        return not self.low_water or self.bucket.has_room(min(self.batch_size, self.bucket.capacity))

    def pull(self) -> int:
        """Read the batches that have arrived (``"pull"`` delivery), while one fits whole in the
        bucket under ``low_water``, and push them; never blocks. Returns the samples pushed. Called
        by the bucket's feeder from the popping thread; a concurrent call returns 0 at once."""
        if self._paused.is_set() or not self._pull_lock.acquire(blocking=False):
            return 0
        n = 0
        try:
            for c in list(self._live):
                while self._wants_batch():
                    try:
                        if not c.poll(0):
                            break
                        blob = c.recv_bytes()
                    except (EOFError, OSError):  # that worker exited
                        self._live.remove(c)
                        break
                    n += self._accept(blob)
        finally:
            self._pull_lock.release()
        return n

    def _accept(self, blob: bytes) -> int:
        """One batch off a pipe: give its slot back, decode, drop stale or malformed, push."""
        from .protocol import ProtocolError, SampleBatch, SampleTag, decode

        self._slots.release()
        try:
            msg = decode(blob, SampleBatch)
        except ProtocolError as exc:
            self.rejected += 1
            log.warning("ProcessBucketProducer: dropped a batch that failed to decode (%s)", exc)
            return 0
        if msg.map_version < self._map_version:
            self.stale_dropped += len(msg.configs)
            return 0
        src = SampleSource.MORPHED if msg.source is SampleTag.MORPHED else SampleSource.PRIOR
        bucket = self.bucket  # set_bucket may swap it between batches
        Q = bucket.space.clip(msg.configs.astype(np.float64))
        bucket.push_batch(Q, np.full(len(Q), src, dtype=np.uint8))
        self.batches += 1
        self.produced += len(Q)
        return len(Q)

    def _drain_loop(self, stop, conns) -> None:
        from multiprocessing.connection import wait

        live = list(conns)
        while live and not stop.is_set():
            if self._paused.is_set() or not self._wants_batch():
                stop.wait(self.idle_s)
                continue
            for c in wait(live, timeout=0.05):
                try:
                    blob = c.recv_bytes()
                except (EOFError, OSError):  # that worker exited
                    live.remove(c)
                    continue
                self._accept(blob)

    def _close_pipes(self) -> None:
        for c in [*self._conns, *self._ctrl]:
            try:
                c.close()
            except OSError:
                pass
        self._conns, self._ctrl = [], []

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the workers and the drain thread; join, then terminate any worker still alive."""
        with self._lock:
            if not self._procs:
                return
            self._stop.set()
            if self._drain is not None:
                self._drain.join(timeout)
            if self.bucket.feeder == self.pull:
                self.bucket.set_feeder(None)
            self._live = []
            deadline = time.monotonic() + timeout
            for p, c in zip(self._procs, self._conns, strict=True):
                # read what a worker is sending so that it can see the stop flag
                while p.is_alive() and time.monotonic() < deadline:
                    try:
                        while c.poll():
                            c.recv_bytes()
                    except (EOFError, OSError):
                        pass
                    p.join(0.05)
                if p.is_alive():
                    log.warning("ProcessBucketProducer.stop: terminating %s (pid %s)", p.name, p.pid)
                    p.terminate()
                    p.join(1.0)
            self._close_pipes()

    def __enter__(self) -> ProcessBucketProducer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
