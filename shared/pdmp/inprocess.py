"""In-process PDMP: robot + scene + exact checker + occupancy map + Morpher + Bucket + producer + planner.

One machine, no transport: the paper's setup (sec. 3.3) where producers morph prior samples
(eq. 5) into a bounded bucket while the planner pops from it, falling back to the uniform prior
when the bucket is empty. The producer is started before each query and stopped after it, also on
exceptions and early returns (a ``try/finally``), and restarts for the next query with a cleared
bucket and fresh counters -- the two runtime bugs of the original code not repeated.

``producer="process"`` (default) uses :class:`pdmp.bucket.ProcessBucketProducer` (spawned workers,
built-in robots only; other robots get the thread producer), whose batches the planner's own thread
takes off the pipes as it pops (pull delivery: no drain thread in this process); ``"thread"`` uses
:class:`pdmp.bucket.BucketProducer` (torch releases the GIL in its kernels, but the Python between
them still competes with the planner: on 2 cores the planner kept 0.64-0.91 of its iteration rate
with a thread producer against 0.94-1.12 with a process one, ``producer_overhead``, issue 4's bound
being 0.9); ``producer_factory`` plugs in any other feed of
the bucket (e.g. a subscriber to a sampler service in another process, which this package does not
know). One :class:`InProcessPDMP` serves query after query: ``plan(..., seed=s)`` re-seeds the
planner and the prior fallback per query, and :meth:`InProcessPDMP.warm_up` starts a persistent
producer ahead of the first query so its startup is not charged to it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .bucket import DELIVERIES
from .errors import PlanningError
from .mixture import DEFAULT, DefensiveMixture, coin_rng
from .planners import PLANNER_NAMES, default_config, make_planner
from .planners.common import check_budget, max_extent
from .robots import BUILTIN_ROBOTS
from .types import PlanResult, PoseGoal, StopSignal

log = logging.getLogger(__name__)

SAMPLERS = ("pdmp", "uniform")


def resolve_query(scene, robot, checker, seed: int = 0, min_fraction: float = 0.25,
                  tries: int = 4000, use_scene: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The scene's ``start``/``goal`` (when ``use_scene`` and it has them, unchecked: the planner
    reports an invalid one), else a seeded query: two valid configurations at least
    ``min_fraction x`` the max extent apart whose straight motion collides.

    Raises PlanningError when no such pair turns up in ``tries`` samples.
    """
    if use_scene and scene.start is not None and scene.goal is not None:
        return np.asarray(scene.start, dtype=float), np.asarray(scene.goal, dtype=float)
    sp = robot.space
    rng = np.random.default_rng(seed)
    Q = sp.sample_uniform(rng, tries)
    Q = Q[np.asarray(checker.is_valid_batch(Q), dtype=bool)]
    dmin = min_fraction * max_extent(sp)
    for i in range(0, len(Q) - 1, 2):
        a, b = Q[i], Q[i + 1]
        if float(sp.distance(a, b)) >= dmin and not checker.motion_valid(a, b):
            return a, b
    raise PlanningError(f"scene {scene.name!r}: no start/goal given and no seeded query found in {tries} samples")


@dataclass(frozen=True)
class InProcessConfig:
    """Wiring of one in-process PDMP planner.

    ``planner``: a name of :data:`pdmp.planners.PLANNER_NAMES` (not ``stomp``); ``sampler``: ``pdmp``
    (bucket) or ``uniform``; ``producer``: ``thread`` | ``process``; ``delivery``: how a process
    producer's batches reach the bucket, ``pull`` (the popping thread reads them) or ``thread`` (a
    drain thread; see :class:`pdmp.bucket.ProcessBucketProducer`); ``warmup_s``: wait after
    starting the producer before planning (the paper's bucket warms in ~0.2 s); ``defensive``: the
    :class:`pdmp.mixture.DefensiveMixture` of a PDMP query (the prior's share as the query's time goes on;
    :data:`pdmp.mixture.OFF` is the paper's sampler, :data:`~pdmp.mixture.DEFAULT` the default);
    ``planner_overrides``: fields of the planner's config (``simplify``, ``max_iterations``...).
    """

    planner: str = "rrtc"
    sampler: str = "pdmp"
    seed: int = 0
    bucket_capacity: int = 4096
    batch_size: int = 400
    producer: str = "process"
    delivery: str = "pull"
    n_producers: int = 1
    torch_threads: int = 1
    warmup_s: float = 0.0
    defensive: DefensiveMixture = DEFAULT
    planner_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.planner not in PLANNER_NAMES or self.planner == "stomp":
            raise PlanningError(f"InProcessConfig.planner {self.planner!r}: one of "
                                f"{', '.join(n for n in PLANNER_NAMES if n != 'stomp')}")
        if self.sampler not in SAMPLERS:
            raise PlanningError(f"InProcessConfig.sampler {self.sampler!r}: one of {', '.join(SAMPLERS)}")
        if self.producer not in ("thread", "process"):
            raise PlanningError(f"InProcessConfig.producer {self.producer!r}: 'thread' or 'process'")
        if self.delivery not in DELIVERIES:
            raise PlanningError(f"InProcessConfig.delivery {self.delivery!r}: one of {', '.join(DELIVERIES)}")
        if not isinstance(self.defensive, DefensiveMixture):
            raise PlanningError(f"InProcessConfig.defensive: a pdmp.mixture.DefensiveMixture, "
                                f"got {type(self.defensive).__name__}")


def process_producer(bucket, robot_name: str, net, config: InProcessConfig, morph_config=None):
    """The :class:`pdmp.bucket.ProcessBucketProducer` an :class:`InProcessPDMP` with ``config`` wires
    (its batch size, worker count, torch threads, seed and delivery; low-water refills)."""
    from .bucket import ProcessBucketProducer

    return ProcessBucketProducer(bucket, robot_name, net, morph_config=morph_config, batch_size=config.batch_size,
                                 n_procs=config.n_producers, torch_threads=config.torch_threads, seed=config.seed,
                                 low_water=True, delivery=config.delivery)


class InProcessPDMP:
    """Plans queries on one scene with the bucket filled by in-process producers.

    ``net``: the occupancy map (an ``OccupancyNet``; None = no map, so the bucket serves prior
    samples only). ``checker``: a :class:`pdmp.collision.CollisionChecker` (built when None).
    Use as a context manager or call :meth:`close`.

    ``producer_factory``: ``bucket -> producer`` replacing the built-in producers of ``sampler='pdmp'``
    (an object with ``start``/``stop``, and ``pause``/``resume`` when it stays alive between queries,
    as :class:`pdmp.bucket.ProcessBucketProducer` does; ``resume`` starts it when not running).
    """

    def __init__(self, robot, scene, net=None, config: InProcessConfig | None = None, checker=None,
                 morph_config=None, producer_factory=None) -> None:
        from .bucket import Bucket, BucketSampler
        from .collision import CollisionChecker

        self.robot, self.scene, self.net = robot, scene, net
        self.config = cfg = config or InProcessConfig()
        self.checker = checker or CollisionChecker(robot, scene)
        self.bucket = None
        self.producer = None
        self._thread_producer = False
        if cfg.sampler == "pdmp":
            self.bucket = Bucket(cfg.bucket_capacity, robot.space, np.random.default_rng(cfg.seed))
            self.sampler = BucketSampler(self.bucket, cfg.defensive, rng=coin_rng(cfg.seed))
            if producer_factory is not None:
                self.producer = producer_factory(self.bucket)
            elif cfg.producer == "thread" or robot.name not in BUILTIN_ROBOTS:
                from .morph import Morpher

                if cfg.producer != "thread":  # spawned workers rebuild the robot by name
                    log.warning("InProcessPDMP: robot %r is not built in; thread producer instead of process",
                                robot.name)

                self.morpher = Morpher(robot, net, config=morph_config)
                self._thread_producer = True
                self.producer = self._make_thread_producer(cfg.seed)
            else:
                self.producer = process_producer(self.bucket, robot.name, net, cfg, morph_config)
        self.seed = cfg.seed
        self._make_planner(cfg.seed)
        self.queries = 0

    def _make_thread_producer(self, seed: int):
        from .bucket import BucketProducer

        cfg = self.config
        return BucketProducer(self.bucket, self.morpher, batch_size=cfg.batch_size, n_threads=cfg.n_producers,
                              torch_threads=cfg.torch_threads, seed=seed, low_water=True)

    def _make_planner(self, seed: int) -> None:
        from .bucket import UniformSampler

        cfg = self.config
        if self.bucket is None:
            self.sampler = UniformSampler(self.robot.space, np.random.default_rng(seed))
        pcfg = default_config(cfg.planner, seed=seed, **cfg.planner_overrides)
        sampler = None if cfg.planner.startswith("ompl-") else self.sampler
        self.planner = make_planner(cfg.planner, self.checker, sampler, pcfg)

    def reseed(self, seed: int) -> None:
        """Seed the next queries as a fresh instance with ``config.seed = seed`` would be: a new planner
        (its config seed), a new uniform sampler or the bucket's prior fallback re-seeded, and a thread
        producer's generators. Process producers and ``producer_factory`` feeds keep their streams (they
        are spawned once; what the planner pops from them depends on timing anyway)."""
        seed = int(seed)
        if self.bucket is not None:
            self.bucket.reseed(np.random.default_rng(seed))
            self.sampler.reset(coin_rng(seed))
            if self._thread_producer:  # stopped between queries: a new one costs nothing (the Morpher is kept)
                self.producer.stop()
                self.producer = self._make_thread_producer(seed)
        self._make_planner(seed)
        self.seed = seed

    def warm_up(self, timeout_s: float = 120.0) -> bool:
        """Start a persistent producer (one with ``pause``: process workers, a ``producer_factory``
        feed) before the first query and wait until its first batch reaches the bucket, then pause it
        and empty the bucket, so its startup (seconds: spawn, imports, map load) is charged to no
        query. Returns whether a batch arrived within ``timeout_s`` (True at once for thread
        producers, which start in milliseconds, and without a producer)."""
        if self.producer is None or not hasattr(self.producer, "pause"):
            return True
        self.producer.resume()
        try:
            got = self.bucket.wait_for(float(timeout_s), until=len, step_s=0.05)
        finally:
            self.producer.pause()
        self.bucket.clear()
        if not got:
            log.warning("InProcessPDMP.warm_up: no batch from the producer within %.0f s", timeout_s)
        return got

    def plan(self, start=None, goal=None, budget_s: float = 5.0, seed: int | None = None,
             stop: StopSignal | None = None) -> PlanResult:
        """One query (the scene's own / a seeded one when ``start``/``goal`` are None). ``seed``: re-seed
        first (:meth:`reseed`), so query ``i`` of a reused instance can use its own seed. ``stop``: a
        signal that ends the search early (:class:`~pdmp.types.Planner`)."""
        if seed is not None:
            self.reseed(seed)
        if start is None or goal is None:
            s, g = resolve_query(self.scene, self.robot, self.checker, seed=self.seed)
            start = s if start is None else start
            goal = g if goal is None else goal
        self.queries += 1
        if self.producer is None:
            r = self.planner.plan(start, goal, budget_s, stop=stop)
            r.sampler = self.config.sampler
            return r
        self.bucket.clear()
        self.bucket.reset_counts()
        persistent = hasattr(self.producer, "pause")  # process workers: spawn once, pause between queries
        nf0 = getattr(self.producer, "nonfinite_dropped", None)
        if persistent:
            self.producer.resume()
        else:
            self.producer.start()
        try:
            if self.config.warmup_s > 0:  # the bucket fills (a pulling producer delivers on request)
                self.bucket.wait_for(self.config.warmup_s, until=lambda b: stop is not None and stop.is_set())
            self.sampler.reset()  # the defensive mixture's clock starts with the planner's
            r = self.planner.plan(start, goal, budget_s, stop=stop)
        finally:
            if persistent:
                self.producer.pause()
            else:
                self.producer.stop()
        r.sampler = "pdmp"
        r.extra["bucket"] = self.bucket.stats().to_dict()
        if nf0 is not None:  # morphed rows that came out NaN/inf, dropped by the producer (its log says more)
            r.extra["nonfinite_dropped"] = int(self.producer.nonfinite_dropped) - int(nf0)
        r.extra["map"] = self.net is not None
        return r

    def close(self) -> None:
        if self.producer is not None:
            self.producer.stop()

    def __enter__(self) -> InProcessPDMP:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _PopThenUniform:
    """Sampler that pops the bucket (keeping the producer busy, as a real planner does) but returns
    a seeded uniform sample, so runs with and without the producer search identically."""

    def __init__(self, bucket, space, seed: int) -> None:
        from .bucket import UniformSampler

        self.bucket, self.dof = bucket, space.dof
        self.uniform = UniformSampler(space, np.random.default_rng(seed))

    def sample(self):
        self.bucket.pop()
        return self.uniform.sample()


def producer_overhead(robot, scene, net, iterations: int = 3000, seed: int = 0, producer: str = "thread",
                      batch_size: int = 400, capacity: int = 800, repeats: int = 3,
                      low_water: bool = True, producer_factory=None, bound: float = 0.9) -> dict[str, Any]:
    """Planner iterations per second with the producer running vs not (a benchmark, not a test).

    single-tree RRT* (anytime, so it never stops early; the same search as before RRT*-Connect became the default) runs ``iterations`` iterations drawing through
    :class:`_PopThenUniform`: identical searches, the only difference is the producer morphing in the
    background (``producer``: thread | process; ``low_water``: the producer refills only when a
    whole batch fits, the producers' default and how :class:`InProcessPDMP` wires it). The process
    producer is spawned once and paused between runs. ``producer_factory``: ``bucket -> producer``
    measured instead (as in :class:`InProcessPDMP`; it must count its pushed samples in ``produced``),
    e.g. a feed from a sampler in another process. Returns rates per repeat and their medians, and
    ``valid``: whether the producer pushed anything while the planner ran (with too few iterations the
    planner never draws the bucket below its low-water mark, and an idle producer is what gets measured).

    The two modes of a repeat run back to back, in alternating order (ABBA: drift in the machine's
    speed cancels), and each repeat gives a paired ratio ``with / without``. ``paired``
    (:func:`paired_ratio_verdict`) carries their median, a bootstrap 95 % interval of it and the
    verdict against ``bound``; ``cpu_share`` the planner thread's CPU time over its wall time per
    mode (a starved planner shows it below 1, whatever the machine's noise).
    """
    from .bucket import Bucket, BucketProducer, ProcessBucketProducer
    from .collision import CollisionChecker
    from .morph import Morpher

    checker = CollisionChecker(robot, scene)
    start, goal = resolve_query(scene, robot, checker, seed=seed, use_scene=False)
    bucket = Bucket(capacity, robot.space, np.random.default_rng(seed))
    if producer_factory is not None:
        prod, producer = producer_factory(bucket), "factory"
    elif producer == "thread":
        prod = BucketProducer(bucket, Morpher(robot, net), batch_size=batch_size, n_threads=1, torch_threads=1,
                              seed=seed, low_water=low_water)
    else:
        prod = ProcessBucketProducer(bucket, robot.name, net, batch_size=batch_size, n_procs=1, torch_threads=1,
                                     seed=seed, low_water=low_water)
    persistent = hasattr(prod, "pause")
    if persistent:  # spawn the workers once (seconds of imports and loading), then pause/resume
        prod.start()
        bucket.wait_for(120.0, until=len, step_s=0.05)
        prod.pause()
    rates: dict[str, list[float]] = {"without": [], "with": []}
    cpu: dict[str, list[float]] = {"without": [], "with": []}
    produced = []
    try:
        _overhead_runs(robot, checker, bucket, prod, persistent, start, goal, seed, iterations, repeats, rates,
                       produced, cpu)
    finally:
        prod.stop()
    med = {k: float(np.median(v)) for k, v in rates.items()}
    valid = bool(np.median(produced) > 0)
    if not valid:
        log.warning("producer_overhead: the producer pushed nothing while planning; raise iterations (%d)",
                    iterations)
    return {"valid": valid, "rates": rates, "median_without": med["without"], "median_with": med["with"],
            "ratio_with_over_without": med["with"] / med["without"], "producer": producer,
            "paired": paired_ratio_verdict(rates["without"], rates["with"], bound=bound, seed=seed),
            "cpu_share": cpu, "cpu_share_median": {k: float(np.median(v)) for k, v in cpu.items()},
            "morphed_per_s_during_planning": produced, "iterations": iterations, "low_water": low_water}


def paired_ratio_verdict(without: list[float], with_: list[float], bound: float = 0.9, seed: int = 0,
                         confidence: float = 0.95, n_resamples: int = 9999) -> dict[str, Any]:
    """Median of the paired ratios ``with_[i] / without[i]`` and its bootstrap interval
    (``scipy.stats.bootstrap``, BCa, seeded), judged against a lower ``bound``: ``"met"`` when the whole
    interval lies at or above it, ``"missed"`` when it lies below, ``"undecided"`` when it straddles it
    (the machine's noise is larger than the margin; more repeats narrow the interval). Fewer than 3
    repeats bound nothing: the interval is the point and the verdict ``"undecided"``."""
    from scipy.stats import bootstrap

    a, b = np.asarray(without, dtype=float), np.asarray(with_, dtype=float)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"paired ratios need equal, non-empty lists (got {a.size} and {b.size})")
    if np.any(a <= 0):
        raise ValueError("rates without the producer must be positive")
    r = b / a
    med = float(np.median(r))
    lo = hi = med  # fewer than 3 pairs or no spread: nothing to resample, the interval is the point
    if r.size >= 3 and np.ptp(r) > 0:
        for method in ("BCa", "percentile"):  # BCa degenerates on ties: fall back to percentiles
            ci = bootstrap((r,), np.median, confidence_level=confidence, n_resamples=n_resamples,
                           method=method, rng=np.random.default_rng(seed)).confidence_interval
            lo, hi = float(ci.low), float(ci.high)
            if np.isfinite(lo) and np.isfinite(hi):
                break
    verdict = "undecided" if r.size < 3 else "met" if lo >= bound else "missed" if hi < bound else "undecided"
    return {"ratios": r.tolist(), "median": med, "ci_low": lo, "ci_high": hi, "confidence": confidence,
            "bound": bound, "verdict": verdict, "repeats": int(r.size)}


def _overhead_runs(robot, checker, bucket, prod, persistent, start, goal, seed, iterations, repeats, rates,
                   produced, cpu) -> None:
    from .planners import RRTStar, RRTStarConfig

    for rep in range(repeats):
        for mode in ("without", "with") if rep % 2 == 0 else ("with", "without"):
            planner = RRTStar(checker, _PopThenUniform(bucket, robot.space, seed),
                              RRTStarConfig(seed=seed, max_iterations=iterations, bidirectional=False))
            bucket.clear()
            if mode == "with":
                if persistent:
                    prod.resume()
                else:
                    prod.start()
                bucket.wait_for(0.2)  # warm: the producer is busy when planning starts
            p0 = prod.produced
            c0, w0 = time.thread_time(), time.perf_counter()
            try:
                r = planner.plan(start, goal, 600.0)
                cpu[mode].append((time.thread_time() - c0) / max(time.perf_counter() - w0, 1e-9))
            finally:
                if mode == "with":
                    if persistent:
                        prod.pause()
                    else:
                        prod.stop()
            if r.search_time <= 0:
                raise PlanningError(f"producer_overhead: the query failed at once ({r.status.value}: {r.message})")
            rates[mode].append(r.iterations / r.search_time)
            if mode == "with":
                produced.append((prod.produced - p0) / r.search_time)


def load_map_for(scene, progress: bool = False):
    """The map engineer's learn-or-load (``pdmp.maps.learn_or_load_map``): ``(net, meta)``."""
    from .maps import learn_or_load_map

    return learn_or_load_map(scene, progress=progress)


def plan_once(robot_name: str, scene_name: str, planner: str = "rrtc", sampler: str = "uniform",
              budget_s: float = 5.0, seed: int = 0, simplify: bool = False, net=None,
              warmup_s: float = 0.0, defensive: DefensiveMixture = DEFAULT, margin: float = 0.0,
              stop: StopSignal | None = None, on_search: Any = None, start=None, goal=None,
              goal_pose: PoseGoal | None = None, timing: Any = None, **overrides: Any) -> PlanResult:
    """Plan one query on a built-in robot and scene (or a scene YAML path): the ``pdmp plan`` core.
    ``start`` / ``goal`` ``(dof,)``: the query (default: the scene's, or a seeded one); ``goal_pose``
    instead of ``goal``: a :class:`~pdmp.types.PoseGoal`, turned into valid IK solutions
    (:func:`pdmp.ik.solve_ik`, seeded by ``seed``; all of them as a goal set for our planners, the one
    nearest the start for the others, :func:`pdmp.ik.goal_for`; its time comes out of ``budget_s`` and is
    counted in ``planning_time``, and no solution is an ``INVALID_GOAL`` result saying why); ``timing``: a
    :class:`pdmp.trajectory.TimingConfig`: a solved path is also timed (``extra["trajectory"]``,
    :meth:`pdmp.trajectory.Trajectory.to_dict`; a blend is re-checked by this query's checker).
    ``defensive``: the PDMP query's :class:`pdmp.mixture.DefensiveMixture`; ``margin``: the clearance
    (metres) kept from the obstacles (:class:`pdmp.collision.CheckerConfig`); ``stop``: a signal that
    ends the search early (:class:`~pdmp.types.Planner`); ``on_search``: called with no argument
    just before the search starts (after the map, the checker and the producer are ready).

    ``planner='stomp'`` runs the STOMP baseline on the map's cost; the other planners go through
    :class:`InProcessPDMP` (``sampler='pdmp'`` learns or loads the scene's map when ``net`` is None).
    """
    from .collision import CheckerConfig, CollisionChecker
    from .robots import load_robot
    from .scenes.builtin import get_scene

    robot = load_robot(robot_name)
    scene = get_scene(scene_name, robot.name)
    if planner not in PLANNER_NAMES:
        raise PlanningError(f"unknown planner {planner!r}; one of {', '.join(PLANNER_NAMES)}")
    if sampler not in SAMPLERS:
        raise PlanningError(f"unknown sampler {sampler!r}; one of {', '.join(SAMPLERS)}")
    checker = CollisionChecker(robot, scene, CheckerConfig(margin=margin))
    if goal_pose is not None:
        if goal is not None:
            raise PlanningError("give a goal configuration or a goal pose, not both")
        from .ik import goal_for, ik_summary, note_reached, resolve_pose_goal

        if start is None:
            start = resolve_query(scene, robot, checker, seed=seed)[0]
        ik, failure = resolve_pose_goal(robot, goal_pose, checker, start, check_budget(budget_s),
                                        np.random.default_rng(seed), planner=planner, stop=stop)
        if failure is not None:
            return failure
        goal, budget_s = goal_for(ik, planner), max(1e-3, budget_s - ik.seconds)
    if planner.startswith("ompl-"):
        sampler = "uniform"  # OMPL's own sampling: no bucket, no map
    if (sampler == "pdmp" or planner == "stomp") and net is None:
        net, _ = load_map_for(scene)
    if planner == "stomp":
        from .planners.stomp import OccupancyCost, Stomp, StompConfig

        s, g = (start, goal) if start is not None and goal is not None else resolve_query(scene, robot, checker, seed=seed)
        s, g = (s if start is None else start), (g if goal is None else goal)
        cost = OccupancyCost(robot, net)
        stomp = Stomp(checker, cost, StompConfig(seed=seed, simplify=simplify, **overrides))
        if on_search is not None:
            on_search()
        r = stomp.plan(s, g, budget_s, stop=stop)
        r.sampler = "none"
        if goal_pose is not None:
            r.extra["ik"] = ik_summary(ik)
            r.planning_time += ik.seconds  # the whole query, as the planner service reports it
        return _timed(r, robot, checker, timing)  # STOMP plans to the nearest solution only
    cfg = InProcessConfig(planner=planner, sampler=sampler, seed=seed, warmup_s=warmup_s,
                          planner_overrides=dict(simplify=simplify, **overrides), defensive=defensive)
    with InProcessPDMP(robot, scene, net if sampler == "pdmp" else None, cfg, checker=checker) as pd:
        warm = pd.warm_up()  # a spawned producer's start-up (seconds) is charged to no query
        if on_search is not None:
            on_search()
        r = pd.plan(start, goal, budget_s=budget_s, stop=stop)
    r.extra["producer_warm"] = warm
    r.extra.setdefault("scene", scene.name)
    r.extra["robot"] = robot.name
    if goal_pose is not None:
        r.extra["ik"] = ik_summary(ik)
        r.planning_time += ik.seconds  # the whole query, as the planner service reports it
        note_reached(r, ik)
    return _timed(r, robot, checker, timing)


def _timed(r: PlanResult, robot, checker, timing) -> PlanResult:
    """``r`` with its solved path timed into ``extra["trajectory"]``; a timing failure keeps the path and
    says why in the message."""
    if timing is not None and r.solved:
        from .errors import PdmpError
        from .trajectory import time_parameterize

        try:
            r.extra["trajectory"] = time_parameterize(robot, r.path, timing, validator=checker).to_dict()
        except PdmpError as exc:
            r.add_note(f"timing failed: {exc}")
    return r


__all__ = ["InProcessConfig", "InProcessPDMP", "load_map_for", "paired_ratio_verdict", "plan_once", "process_producer",
           "producer_overhead", "resolve_query"]
