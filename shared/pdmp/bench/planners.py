"""``pdmp bench planners``: the paper's Tables 1 and 2 and its success-rate / pct-of-morphed figures.

For each built-in scene and each planner, the **uniform** variant (every sample from the uniform
prior over the joint box) and the **PDMP** variant (samples popped from a bucket in this process
that a producer fills with morphed prior samples, paper sec. 3.3 and eq. 5, falling back to the
prior when the bucket is empty) answer the scene's query ``runs`` times; STOMP (the trajectory
optimiser of the paper's Table 2, on the map's cost) runs once per scene. The map of each scene is
learned (or loaded from the :mod:`pdmp.maps` cache) once and reused by every PDMP run and STOMP.

One :class:`pdmp.inprocess.InProcessPDMP` per (scene, planner, variant) serves all its runs: for
PDMP its producer is built once (a process producer's workers are spawned once and paused between
runs), warmed before the first run (:meth:`~pdmp.inprocess.InProcessPDMP.warm_up`: started until its
first batch arrives, then paused, so no run is charged its startup), and every run starts from an
empty bucket with zeroed counters (:meth:`~pdmp.inprocess.InProcessPDMP.plan`). Run ``i`` uses seed
``seed + i`` for the planner (its config seed), the uniform sampler or the bucket's prior fallback,
and a thread producer's generators, so uniform and PDMP run ``i`` share their planner seeds; process
producers and the zenoh sampler keep the streams of the base seed.

Transports (who fills the PDMP bucket): ``inproc`` -- a producer thread (``producer='thread'``) or
spawned worker processes (``'process'``) of :mod:`pdmp.bucket`; ``zenoh`` -- the sampler service
as a separate process publishing morphed batches over zenoh, received into the bucket by a
subscriber. This package imports no zenoh: that feed is injected as ``bucket_feed``
(:class:`pdmp_services.bench_zenoh.ZenohSamplerFeeds`, which ``pdmp bench planners --transport zenoh``
passes). Each run records the planner's iterations per second, so the cost of the producer to the
planner shows (compare PDMP-inproc, PDMP-zenoh and uniform).

Per variant it reports (means and standard deviations over runs):

- Table 1: samples drawn, their feasible share (checked once each by the exact checker, paper
  Table 1), and for PDMP the split into from-prior (epsilon-mixture and empty-bucket fallback) and
  from-morphed samples with their own feasible shares;
- Table 2: time to first solution (mean, std, median over the solved runs) and the success
  percentage within the budget;
- per run the cumulative ``(t, morphed, prior)`` sample trace (``PlanResult.sample_trace``) for the
  pct-of-morphed figure, and the time to solution for the success-rate-vs-time figure
  (:mod:`pdmp.bench.report` draws both).

Targets of issue 6 (jaco): PDMP time to solution at most half of uniform's for RRT-Connect and RRT*,
PDMP success rate at least uniform's for every planner, median PDMP-RRT-Connect time under 1 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import shlex
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PlanningError
from ..mixture import DEFAULT, DefensiveMixture, add_defensive_argument, from_option

log = logging.getLogger(__name__)

HELP = "paper Tables 1-2: uniform vs PDMP planners on built-in scenes (success, time, samples)"
PLANNERS = ("rrtc", "rrtstar", "lazyprmstar", "prmstar", "stomp")
PLANNER_LABELS = {"rrtc": "RRT-Connect", "rrtstar": "RRT*", "lazyprmstar": "Lazy-PRM*", "prmstar": "PRM*",
                  "stomp": "STOMP"}
TRANSPORTS = ("inproc", "zenoh")
# Time to *first* solution is what the tables measure: the anytime RRT* stops there (its default
# would spend the whole budget refining, which changes neither its time to solution nor success).
PLANNER_OVERRIDES: dict[str, dict[str, Any]] = {"rrtstar": {"stop_on_first": True}}
TRACE_POINTS = 200  # sample-trace points kept per run (downsampled, endpoints kept)


# ------------------------------------------------------------------------------- statistics


def stats(values, keys: tuple[str, ...] = ("mean", "std", "median")) -> dict[str, float]:
    """``{mean, std, median, ...}`` of the finite values (nan when there are none). ``std`` is the
    population standard deviation (ddof 0, defined for one run); ``p95`` the 95th percentile."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    out = {}
    for k in keys:
        if len(v) == 0:
            out[k] = float("nan")
        elif k == "mean":
            out[k] = float(v.mean())
        elif k == "std":
            out[k] = float(v.std())
        elif k == "median":
            out[k] = float(np.median(v))
        elif k == "p95":
            out[k] = float(np.percentile(v, 95))
        else:
            raise ValueError(f"unknown statistic {k!r}")
    return out


def downsample_trace(trace, n: int = TRACE_POINTS) -> list[list[float]]:
    """At most ``n`` points of a ``(t, morphed, prior)`` trace, evenly by index, first and last kept."""
    tr = [[float(t), int(m), int(p)] for t, m, p in trace]
    if len(tr) <= n:
        return tr
    idx = np.unique(np.linspace(0, len(tr) - 1, n).round().astype(int))
    return [tr[i] for i in idx]


def run_record(r, seed: int) -> dict[str, Any]:
    """The per-run fields the tables and plots need, from a :class:`pdmp.types.PlanResult`."""
    tts = r.time_to_solution if r.solved else float("nan")
    return {
        "iterations_per_s": _frac(int(r.iterations), r.search_time),
        "checks_per_s": _frac(int(r.checks), r.search_time),
        "seed": seed,
        "status": r.status.value,
        "solved": bool(r.solved),
        "time_to_solution": float(tts),
        "planning_time": float(r.planning_time),
        "search_time": r.search_time,  # the rates' denominator: the search without post-processing
        "cost": float(r.cost) if r.solved else float("nan"),
        "iterations": int(r.iterations),
        "checks": int(r.checks),
        "morphed": int(r.samples_morphed),
        "prior": int(r.samples_prior),
        "morphed_valid": int(r.samples_morphed_valid),
        "prior_valid": int(r.samples_prior_valid),
        "trace": downsample_trace(r.sample_trace),
        "bucket": r.extra.get("bucket"),
        "message": r.message,
    }


def _frac(num: int, den: int) -> float:
    return num / den if den else float("nan")


STARVED_AFTER_S = 1.0  # a PDMP run that planned this long with nothing pushed into its bucket was starved


def _starved(r: dict[str, Any]) -> bool:
    b = r.get("bucket")
    return bool(b) and int(b.get("pushed", 1)) == 0 and float(r["planning_time"]) >= STARVED_AFTER_S


def aggregate(scene: str, planner: str, sampler: str, runs: list[dict[str, Any]], budget: float) -> dict[str, Any]:
    """One ``results`` entry of the JSON from the per-run records of one (scene, planner, sampler).

    ``samples``: mean per run of the total / morphed / prior samples drawn (``samples_std`` their
    standard deviations); ``feasible_fraction``: mean per run of valid / drawn for each source (runs
    that drew none of a source are left out of that mean); ``morphed_share``: mean / std / median over
    runs of each run's morphed / drawn; ``samples_defensive``: mean per run of the prior samples the
    defensive mixture drew (:mod:`pdmp.mixture`; 0 without a bucket); ``starved_runs``: runs that planned
    for at least :data:`STARVED_AFTER_S` with nothing pushed into their bucket (a producer that died or
    hung: such a run is a uniform run under PDMP's name, and the summary says so).
    """
    tot = [r["morphed"] + r["prior"] for r in runs]
    tot_v = [r["morphed_valid"] + r["prior_valid"] for r in runs]
    f_tot = [_frac(v, n) for v, n in zip(tot_v, tot, strict=True)]
    f_m = [_frac(r["morphed_valid"], r["morphed"]) for r in runs]
    f_p = [_frac(r["prior_valid"], r["prior"]) for r in runs]
    succ = sum(r["solved"] for r in runs)
    ms = stats
    return {
        "scene": scene,
        "planner": planner,
        "sampler": sampler,
        "label": f"{'PDMP-' if sampler == 'pdmp' else ''}{PLANNER_LABELS.get(planner, planner)}",
        "budget_s": budget,
        "runs": len(runs),
        "successes": int(succ),
        "success_rate": succ / len(runs) if runs else float("nan"),
        "time_to_solution": ms([r["time_to_solution"] for r in runs]),
        "samples": {"total": ms(tot)["mean"], "morphed": ms([r["morphed"] for r in runs])["mean"],
                    "prior": ms([r["prior"] for r in runs])["mean"]},
        "samples_std": {"total": ms(tot)["std"], "morphed": ms([r["morphed"] for r in runs])["std"],
                        "prior": ms([r["prior"] for r in runs])["std"]},
        "morphed_share": ms([_frac(r["morphed"], n) for r, n in zip(runs, tot, strict=True)]),
        "samples_defensive": ms([(r.get("bucket") or {}).get("prior_defensive", 0) for r in runs])["mean"],
        "starved_runs": sum(_starved(r) for r in runs),
        "feasible_fraction": {"total": ms(f_tot)["mean"], "morphed": ms(f_m)["mean"], "prior": ms(f_p)["mean"]},
        "feasible_fraction_std": {"total": ms(f_tot)["std"], "morphed": ms(f_m)["std"], "prior": ms(f_p)["std"]},
        "path_cost": ms([r["cost"] for r in runs]),
        # planner iterations per second of planning (what a producer competing for the CPU costs it)
        "iterations_per_s": ms([r.get("iterations_per_s", _frac(r["iterations"], r["planning_time"]))
                                for r in runs]),
        "checks_per_s": ms([r.get("checks_per_s", _frac(r["checks"], r["planning_time"])) for r in runs]),
        "per_run": runs,
    }


# ------------------------------------------------------------------------------- machine info


def machine_info() -> dict[str, Any]:
    """Cores, CPU model, memory, torch version and device (``"no GPU"`` when CUDA is absent), load."""
    import torch

    from ..device import resolve_device

    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cores": os.cpu_count(),
        "cpu_model": model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_device": str(resolve_device("auto")),
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU",
    }
    try:
        import psutil

        info["memory_gb"] = round(psutil.virtual_memory().total / 2**30, 1)
        info["physical_cores"] = psutil.cpu_count(logical=False)
    except Exception:  # psutil is optional here
        pass
    if hasattr(os, "getloadavg"):
        info["load_average_at_start"] = [round(x, 2) for x in os.getloadavg()]
    return info


def cpu_steal_seconds() -> float | None:
    """CPU time the hypervisor gave other guests since boot (``psutil.cpu_times().steal``, all cores;
    None where the platform does not report it). A benchmark records the difference over its run
    (``cpu_steal_seconds``): this VM's speed drifts, and stolen time is one cause it can see."""
    try:
        import psutil

        return float(psutil.cpu_times().steal)
    except (ImportError, AttributeError, OSError):
        return None


def steal_since(start: float | None) -> float | None:
    """Stolen CPU seconds since the :func:`cpu_steal_seconds` reading ``start`` (None if either is)."""
    now = cpu_steal_seconds()
    return None if start is None or now is None else now - start


def command_line() -> str:
    """The command that is running, as a shell line (``pdmp ...`` for the console script)."""
    argv = list(sys.argv)
    if argv and os.path.basename(argv[0]) == "pdmp":
        argv[0] = "pdmp"
    return shlex.join(argv)


def json_clean(x: Any) -> Any:
    """JSON has no NaN/inf: write them as null (nested dicts, lists and tuples)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_clean(v) for v in x]
    return x


def write_json(path: str | os.PathLike, result: dict[str, Any]) -> Path:
    """Write a benchmark's ``result`` as JSON to ``path`` (folders made, NaN/inf as null); returns the path.
    Benchmarks record :func:`machine_info` and :func:`command_line` in ``result`` themselves."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(json_clean(result), indent=1) + "\n")
    return p


def add_grid_arguments(ap: argparse.ArgumentParser, json_default: str, robots=("jaco", "panda"),
                       seeds=(0, 1, 2), budget: float | None = 30.0) -> None:
    """The (robot, scene, seed) grid of the per-query scripts in ``benchmarks/``: ``--robots``,
    ``--scenes`` (the three built-in ones), ``--seeds``, ``--budget`` (seconds; left out when None) and
    ``--json``."""
    ap.add_argument("--robots", nargs="+", default=list(robots))
    ap.add_argument("--scenes", nargs="+", default=["divider", "cupboard", "lab"])
    ap.add_argument("--seeds", nargs="+", type=int, default=list(seeds))
    if budget is not None:
        ap.add_argument("--budget", type=float, default=budget)
    ap.add_argument("--json", default=json_default)


def iter_grid(args: argparse.Namespace):
    """``(robot name, Robot, scene name, CollisionChecker, seed)`` over ``args.robots x args.scenes x
    args.seeds`` (:func:`add_grid_arguments`): each robot loaded and each checker built once."""
    from ..collision import CollisionChecker
    from ..robots import load_robot
    from ..scenes.builtin import get_scene

    for rname in args.robots:
        robot = load_robot(rname)
        for sname in args.scenes:
            checker = CollisionChecker(robot, get_scene(sname, robot.name))
            for seed in args.seeds:
                yield rname, robot, sname, checker, seed


def save_benchmark(path: str | os.PathLike, name: str, fields: dict[str, Any]) -> Path:
    """Write a script benchmark's JSON: ``benchmark`` (``name``), ``date`` (UTC), ``machine``
    (:func:`machine_info`), ``command`` (:func:`command_line`), then ``fields``; prints where."""
    out = write_json(path, {"benchmark": name, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                            "machine": machine_info(), "command": command_line(), **fields})
    print(f"wrote {out}")
    return out


# ------------------------------------------------------------------------------- the benchmark


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="run", disable=not enabled, file=sys.stderr, dynamic_ncols=True,
                desc="bench planners")


def run_planners(
    robot: str = "jaco",
    scenes: tuple[str, ...] = ("divider", "cupboard", "lab"),
    planners: tuple[str, ...] = PLANNERS,
    runs: int = 30,
    budget: float = 20.0,
    seed: int = 0,
    transport: str = "inproc",
    morph_config: Any = None,
    occupancy_config: Any = None,
    warmup_s: float = 0.0,
    producer: str = "process",
    delivery: str = "pull",
    bucket_capacity: int = 4096,
    batch_size: int = 400,
    cache: Any = True,
    progress: bool = False,
    bucket_feed: Any = None,
    warmup_timeout_s: float = 120.0,
    planner_overrides: dict[str, dict[str, Any]] | None = None,
    defensive: DefensiveMixture = DEFAULT,
) -> dict[str, Any]:
    """Run the benchmark of the module docstring; returns the JSON-able result dict.

    ``scenes``: built-in names or scene files; ``planners``: names of :data:`PLANNERS`;
    ``morph_config``: a :class:`pdmp.morph.MorphConfig` (None: its defaults); ``occupancy_config``: the
    maps' :class:`pdmp.occupancy.OccupancyConfig` (None: its defaults); ``warmup_s``: the bucket
    fills this long before each PDMP run (not counted in its time); ``delivery``: a process producer's
    (``pull`` | ``thread``, :class:`pdmp.bucket.ProcessBucketProducer`); ``defensive``: the PDMP
    queries' :class:`pdmp.mixture.DefensiveMixture`; ``cache``: the map cache of
    :func:`pdmp.maps.learn_or_load_map`.

    ``bucket_feed`` (required for ``transport='zenoh'``, else optional): a factory
    ``bucket_feed(robot, scene, net, bucket, seed=, morph_config=, batch_size=) -> producer`` used
    instead of the in-process producers (``start``/``stop``/``pause``/``resume``, see
    :class:`pdmp.inprocess.InProcessPDMP`); the result's ``producer`` is its ``kind`` and, when it has
    ``describe()``, that dict goes into the result's ``feed``. The caller owns it (closes it). ``warmup_timeout_s``: how long a persistent
    producer may take to deliver its first batch before the first run. ``planner_overrides``: per
    planner, config fields set on top of :data:`PLANNER_OVERRIDES` (e.g. ``{"rrtc": {"metric": "l1"}}``),
    for both of its variants; recorded in the result.
    """
    import torch

    from ..collision import CollisionChecker
    from ..inprocess import InProcessConfig, InProcessPDMP, resolve_query
    from ..maps import learn_or_load_map
    from ..morph import MorphConfig
    from ..robots import load_robot
    from ..scenes.builtin import get_scene

    if transport not in TRANSPORTS:
        raise PlanningError(f"bench planners: transport {transport!r}: one of {', '.join(TRANSPORTS)}")
    if transport == "zenoh" and bucket_feed is None:
        raise PlanningError("bench planners: transport 'zenoh' needs a bucket_feed (the zenoh subscriber lives in "
                            "pdmp_services: pdmp_services.bench_zenoh.ZenohSamplerFeeds; or run "
                            "`pdmp bench planners --transport zenoh`)")
    bad = [p for p in planners if p not in PLANNERS]
    if bad:
        raise PlanningError(f"bench planners: unknown planner(s) {bad}; choose from {', '.join(PLANNERS)}")
    if runs < 1 or not (math.isfinite(budget) and budget > 0):
        raise PlanningError(f"bench planners: runs ({runs}) must be >= 1 and budget ({budget}) positive")
    from ..planners import default_config

    overrides = {p: dict(PLANNER_OVERRIDES.get(p, {})) for p in planners}
    for p, kv in (planner_overrides or {}).items():
        if p not in overrides:
            raise PlanningError(f"bench planners: settings for {p!r} ({kv}), which is not among the planners "
                                f"benchmarked ({', '.join(planners)})")
        overrides[p].update(kv)
    for p in planners:
        if p != "stomp" and overrides[p]:
            default_config(p, **overrides[p])  # a bad field or value fails here, before any map is learned
    torch.set_num_threads(1)
    mcfg = morph_config or MorphConfig()
    rob = load_robot(robot)
    n_variants = sum(1 if p == "stomp" else 2 for p in planners)
    total_runs = len(scenes) * n_variants * runs
    bar = _progress(total_runs, progress)
    results: list[dict[str, Any]] = []
    maps: dict[str, Any] = {}
    t_start = time.perf_counter()
    steal0 = cpu_steal_seconds()
    try:
        for scene_name in scenes:
            sc = get_scene(scene_name, rob.name)
            checker = CollisionChecker(rob, sc)
            start, goal = resolve_query(sc, rob, checker, seed=seed)
            # every variant but uniform needs the map (PDMP morphs with it, STOMP's cost is it): learn once
            t0 = time.perf_counter()
            net, meta = learn_or_load_map(sc, config=occupancy_config, cache=cache, progress=False)
            maps[sc.name] = {"seconds": time.perf_counter() - t0, "cached": bool(meta.get("cached")),
                             "train_seconds": meta.get("seconds"), "accuracy": meta.get("accuracy"),
                             "occupied_recall": meta.get("occupied_recall")}
            stomp_cost = None
            for planner in planners:
                variants = ("none",) if planner == "stomp" else ("uniform", "pdmp")
                for sampler in variants:
                    bar.set_postfix_str(f"{sc.name}/{planner}/{sampler}")
                    recs = []
                    warm: dict[str, Any] | None = None
                    if planner == "stomp":
                        if stomp_cost is None:
                            from ..planners.stomp import OccupancyCost

                            stomp_cost = OccupancyCost(rob, net)
                        for i in range(runs):
                            recs.append(run_record(_run_stomp(stomp_cost, checker, start, goal, budget, seed + i),
                                                   seed + i))
                            bar.update(1)
                    else:
                        # one planner wiring (and, for PDMP, one producer) for all runs of this variant
                        cfg = InProcessConfig(planner=planner, sampler=sampler, seed=seed, warmup_s=warmup_s,
                                              producer=producer, delivery=delivery, defensive=defensive,
                                              bucket_capacity=bucket_capacity,
                                              batch_size=batch_size,
                                              planner_overrides=overrides[planner])
                        factory = None
                        if sampler == "pdmp" and bucket_feed is not None:
                            def factory(bucket, _sc=sc, _net=net):
                                return bucket_feed(rob, _sc, _net, bucket, seed=seed, morph_config=mcfg,
                                                   batch_size=batch_size)
                        with InProcessPDMP(rob, sc, net if sampler == "pdmp" else None, cfg, checker=checker,
                                           morph_config=mcfg, producer_factory=factory) as pd:
                            if sampler == "pdmp":
                                t0 = time.perf_counter()
                                ok = pd.warm_up(warmup_timeout_s)
                                warm = {"ok": bool(ok), "seconds": time.perf_counter() - t0}
                            for i in range(runs):
                                recs.append(run_record(pd.plan(start, goal, budget, seed=seed + i), seed + i))
                                bar.update(1)
                    results.append(aggregate(sc.name, planner, sampler, recs, budget))
                    e = results[-1]
                    if warm is not None:
                        e["producer_warm_up"] = warm
                    log.info("%s %s: success %.2f, median tts %.3f s", sc.name, e["label"], e["success_rate"],
                             e["time_to_solution"]["median"])
    finally:
        bar.close()
    out = {
        "benchmark": "planners",
        "robot": rob.name,
        "scenes": [get_scene(s, rob.name).name for s in scenes],
        "planners": list(planners),
        "runs": runs,
        "budget_s": budget,
        "seed": seed,
        "transport": transport,
        "producer": producer if bucket_feed is None else getattr(bucket_feed, "kind", "bucket_feed"),
        "warmup_s": warmup_s,
        "delivery": delivery if producer == "process" and bucket_feed is None else None,
        "defensive": defensive.to_dict(),
        "bucket_capacity": bucket_capacity,
        "batch_size": batch_size,
        "morph_config": asdict(mcfg),
        "planner_overrides": {p: kv for p, kv in overrides.items() if kv},
        "maps": maps,
        "machine": machine_info(),
        "command": command_line(),
        "wall_seconds": time.perf_counter() - t_start,
        "cpu_steal_seconds": steal_since(steal0),
        "results": results,
    }
    if bucket_feed is not None and hasattr(bucket_feed, "describe"):
        out["feed"] = bucket_feed.describe()
    out["targets"] = evaluate_targets(out)
    return out


def _run_stomp(cost, checker, start, goal, budget: float, seed: int):
    """One STOMP run on ``cost`` (an :class:`pdmp.planners.stomp.OccupancyCost`, built once per scene)."""
    from ..planners.stomp import Stomp, StompConfig

    r = Stomp(checker, cost, StompConfig(seed=seed)).plan(start, goal, budget)
    r.sampler = "none"
    return r


def evaluate_targets(result: dict[str, Any]) -> dict[str, Any]:
    """Issue 6's targets per scene: PDMP/uniform mean time ratio <= 0.5 for rrtc and rrtstar, PDMP
    success >= uniform for every planner, median PDMP-rrtc time < 1 s. Each check names its numbers."""
    by = {(e["scene"], e["planner"], e["sampler"]): e for e in result["results"]}
    checks = []
    for scene in result["scenes"]:
        for planner in result["planners"]:
            if planner == "stomp":
                continue
            u, p = by.get((scene, planner, "uniform")), by.get((scene, planner, "pdmp"))
            if u is None or p is None:
                continue
            checks.append({"scene": scene, "planner": planner, "check": "success_pdmp >= success_uniform",
                           "pdmp": p["success_rate"], "uniform": u["success_rate"],
                           "met": bool(p["success_rate"] >= u["success_rate"])})
            if planner in ("rrtc", "rrtstar"):
                tu, tp = u["time_to_solution"]["mean"], p["time_to_solution"]["mean"]
                ratio = tp / tu if (math.isfinite(tu) and math.isfinite(tp) and tu > 0) else float("nan")
                checks.append({"scene": scene, "planner": planner, "check": "mean_tts_pdmp / mean_tts_uniform <= 0.5",
                               "ratio": ratio, "met": bool(math.isfinite(ratio) and ratio <= 0.5)})
            if planner == "rrtc":
                med = p["time_to_solution"]["median"]
                checks.append({"scene": scene, "planner": planner, "check": "median_tts_pdmp < 1 s",
                               "median": med, "met": bool(math.isfinite(med) and med < 1.0)})
    return {"checks": checks, "met": bool(checks) and all(c["met"] for c in checks)}


# ------------------------------------------------------------------------------- summary / CLI


def _fmt(x: float, spec: str = ".3f") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def format_summary(r: dict[str, Any]) -> str:
    """Table 2 in short plus the targets, as printed by ``pdmp bench planners``."""
    lines = [f"bench planners: robot {r['robot']}, {r['runs']} runs x {r['budget_s']:g} s budget, "
             f"transport {r['transport']}, device {r['machine']['torch_device']} ({r['machine']['gpu']})"]
    for e in r["results"]:
        t = e["time_to_solution"]
        lines.append(f"  {e['scene']:<9} {e['label']:<17} success {100 * e['success_rate']:5.1f}%  "
                     f"tts mean {_fmt(t['mean'])} std {_fmt(t['std'])} median {_fmt(t['median'])} s  "
                     f"samples {_fmt(e['samples']['total'], '.0f')} feasible {_fmt(e['feasible_fraction']['total'])}"
                     f"  morphed {_fmt(_frac(e['samples']['morphed'], e['samples']['total']), '.2f')}"
                     f"  it/s {_fmt(e.get('iterations_per_s', {}).get('median', float('nan')), '.0f')}")
    for e in r["results"]:
        if e.get("starved_runs"):
            lines.append(f"  WARNING {e['scene']}/{e['label']}: {e['starved_runs']} run(s) planned "
                         f">= {STARVED_AFTER_S:g} s with no batch from the producer (prior samples only)")
    for sm in (r.get("feed") or {}).get("samplers", []):
        if sm.get("stalls"):
            lines.append(f"  WARNING the sampler for {sm['scene']} stalled {sm['stalls']} time(s): asked to run, "
                         f"it sent nothing for {_fmt(sm.get('stall_after_s'), 'g')} s")
    tg = r.get("targets", {})
    for c in tg.get("checks", []):
        nums = ", ".join(f"{k} {_fmt(v)}" for k, v in c.items() if k in ("pdmp", "uniform", "ratio", "median"))
        lines.append(f"  target {c['scene']}/{c['planner']}: {c['check']} ({nums}): {'met' if c['met'] else 'MISSED'}")
    lines.append(f"  all targets met: {'yes' if tg.get('met') else 'no'}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``pdmp bench planners``."""
    from ..planners.common import METRICS

    p.add_argument("--robot", default="jaco", help="panda, ur5 or jaco (default jaco)")
    p.add_argument("--scenes", default="divider,cupboard,lab", help="comma-separated built-in scenes or files")
    p.add_argument("--planners", default=",".join(PLANNERS), help=f"comma-separated, of {', '.join(PLANNERS)}")
    p.add_argument("--runs", type=int, default=30, help="runs per variant; run i uses seed base+i (default 30)")
    p.add_argument("--budget", type=float, default=20.0, help="seconds per run (default 20)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--transport", choices=TRANSPORTS, default="inproc",
                   help="inproc: the --producer fills the bucket in this process; zenoh: the sampler service runs as "
                        "a separate process publishing morphed batches over zenoh (loopback), received into "
                        "the bucket by a subscriber (default inproc)")
    p.add_argument("--producer", choices=("thread", "process"), default="process",
                   help="in-process producer kind for --transport inproc (default process: a thread producer costs the "
                        "planner 10-35 %% of its iteration rate on 2 cores)")
    add_delivery_argument(p)
    p.add_argument("--warmup", type=float, default=0.0, help="seconds the bucket fills before each PDMP run")
    p.add_argument("--metric", choices=METRICS, default=None,
                   help="RRT-Connect's nearest-neighbour metric (default its config's, l2; l1 is OMPL's compound-space "
                        "metric, see pdmp.planners.rrtconnect)")
    add_morph_arguments(p)
    add_defensive_argument(p)
    p.add_argument("--map-epochs", type=int, default=None,
                   help="override OccupancyConfig.epochs of the scene maps (fewer: faster, coarser)")
    p.add_argument("--no-cache", action="store_true", help="learn the maps afresh (no map cache)")
    p.add_argument("--verify-resolution", type=float, default=None,
                   help="the planners' re-check of found edges: default certified (pdmp.certify); R > 0 tests "
                        "states R rad apart (0.01: the default before the sixteenth session)")
    p.add_argument("--report", metavar="DIR", default=None, help="write the Markdown report and PNG plots here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _split(s: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def add_morph_arguments(p: argparse.ArgumentParser) -> None:
    """The ``MorphConfig`` overrides every benchmark takes (read back by :func:`morph_config_from_args`)."""
    p.add_argument("--steps", type=int, default=None, help="override MorphConfig.steps (Euler steps)")
    p.add_argument("--eta", type=float, default=None, help="override MorphConfig.eta (step size)")
    p.add_argument("--softplus-shift", type=float, default=None,
                   help="override MorphConfig.softplus_shift (where the point cost fades out, in log-odds)")


def add_delivery_argument(p: argparse.ArgumentParser) -> None:
    """``--delivery {pull,thread}``: how a process producer's batches reach the bucket."""
    from ..bucket import DELIVERIES

    p.add_argument("--delivery", choices=DELIVERIES, default="pull",
                   help="process producer: how its batches reach the bucket, pull (the planner's thread reads them, "
                        "default) or thread (a drain thread)")


def defensive_from_args(args: argparse.Namespace) -> DefensiveMixture:
    """The :class:`pdmp.mixture.DefensiveMixture` of :func:`pdmp.mixture.add_defensive_argument`'s option
    (:data:`pdmp.mixture.DEFAULT` when not given)."""
    return from_option(getattr(args, "defensive", None))


def morph_config_from_args(args: argparse.Namespace):
    """MorphConfig defaults with the :func:`add_morph_arguments` overrides (None when none is given)."""
    over = {k: v for k, v in (("steps", args.steps), ("eta", args.eta), ("softplus_shift", args.softplus_shift))
            if v is not None}
    if not over:
        return None
    from ..morph import MorphConfig

    return replace(MorphConfig(), **over)


def occupancy_config_from_args(args: argparse.Namespace):
    """OccupancyConfig defaults with the ``--map-epochs`` override (None when not given)."""
    if getattr(args, "map_epochs", None) is None:
        return None
    from ..occupancy import OccupancyConfig

    return OccupancyConfig(epochs=args.map_epochs)


def run_from_args(args: argparse.Namespace, bucket_feed: Any = None) -> dict[str, Any]:
    """``pdmp bench planners``; ``bucket_feed``: see :func:`run_planners` (the zenoh CLI passes one)."""
    overrides: dict[str, dict[str, Any]] = {}
    if args.metric:
        overrides["rrtc"] = {"metric": args.metric}
    if getattr(args, "verify_resolution", None) is not None:
        for p in _split(args.planners):
            overrides.setdefault(p, {})["verify_resolution"] = float(args.verify_resolution)
    result = run_planners(
        robot=args.robot, scenes=_split(args.scenes), planners=_split(args.planners), runs=args.runs,
        budget=args.budget, seed=args.seed, transport=args.transport, morph_config=morph_config_from_args(args),
        occupancy_config=occupancy_config_from_args(args), warmup_s=args.warmup, producer=args.producer,
        delivery=args.delivery, cache=not args.no_cache, progress=not args.no_progress, bucket_feed=bucket_feed,
        planner_overrides=overrides or None, defensive=defensive_from_args(args),
    )
    if args.report:
        from .report import write_planners_report

        if getattr(args, "json", None):  # the runs first: a report that fails must not lose them
            write_json(args.json, result)
        result["report"] = str(write_planners_report(result, args.report))
    return result
