"""``pdmp bench mbm``: MotionBenchMaker problem sets (MoveIt YAML, Panda) with a uniform or PDMP planner.

For every problem (``sceneNNNN.yaml`` + ``requestNNNN.yaml``, read by
:func:`pdmp.scenes.moveit.iter_problem_sets`) of every set under ``--problems``:

1. the exact :class:`~pdmp.collision.CollisionChecker` of the problem's scene checks the start and
   the goal; a problem is *valid* when both are collision free (invalid ones are counted, not planned);
2. for ``sampler='pdmp'`` the occupancy map of the problem's scene is learned from simulated depth
   of that scene (:func:`pdmp.maps.learn_or_load_map`; MBM scenes differ from problem to problem,
   so each problem learns its own map). Its wall time (depth simulation + training, or loading
   from the cache) is ``map_seconds``, kept apart from the planning time (the paper's setting: the
   map exists before the query); ``map_train_seconds`` is the training time stored with the map;
3. the planner answers the query within ``budget`` seconds through
   :class:`pdmp.inprocess.InProcessPDMP` (uniform prior, or the bucket with its producer). One
   spawned PDMP producer serves every problem: before each query it is pointed at the query's bucket
   and hot-swaps the problem's map (``ProcessBucketProducer.set_net``; batches of the previous map
   are dropped), as a deployed sampler service swaps weights. It is warmed
   (:meth:`~pdmp.inprocess.InProcessPDMP.warm_up`: a first batch of the new map arrived) before the
   query; that time is ``producer_start_seconds`` (the spawn, ~2 s here, falls on the first problem
   only), kept apart from planning like the map's, and ``--warmup`` seconds of bucket filling precede
   the query (the paper's 0.2 s). Without the warm-up the spawned workers took 1-4 s to start here,
   so the easy problems were solved from prior samples alone.

Per set: ``problems``, ``valid``, ``solved`` (within the budget, path re-validated densely),
``success_rate = solved / valid``, the median and 95th percentile of the time to solution over
the solved problems, the median ``map_seconds`` and the median joint-space path length (unsimplified).

Targets (issue 6): PDMP-RRT-Connect solves >= 99% of the valid problems within 10 s and its median
time is below uniform RRT-Connect's.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..errors import PlanningError
from ..mixture import DEFAULT, DefensiveMixture, add_defensive_argument
from .planners import (
    PLANNER_OVERRIDES,
    _fmt,
    add_delivery_argument,
    add_morph_arguments,
    command_line,
    cpu_steal_seconds,
    defensive_from_args,
    machine_info,
    morph_config_from_args,
    occupancy_config_from_args,
    stats,
    steal_since,
    write_json,
)

log = logging.getLogger(__name__)

HELP = "MotionBenchMaker problem sets: success, time to solution, map time, path length"
SAMPLERS = ("pdmp", "uniform")
MBM_PLANNERS = ("rrtc", "rrtstar", "lazyprmstar", "prmstar")
SUCCESS_MIN = 0.99


def run_mbm(
    problems: str | Path,
    planner: str = "rrtc",
    sampler: str = "pdmp",
    budget: float = 10.0,
    limit: int | None = None,
    seed: int = 0,
    morph_config: Any = None,
    occupancy_config: Any = None,
    warmup_s: float = 0.0,
    cache: Any = True,
    progress: bool = False,
    delivery: str = "pull",
    defensive: DefensiveMixture = DEFAULT,
    verify_resolution: float | None = None,
) -> dict[str, Any]:
    """Run the benchmark of the module docstring on the set folder(s) in ``problems``.

    ``limit``: the first ``limit`` problems of each set (None: all); problem ``k`` of a set plans
    with seed ``seed + k``. ``occupancy_config``: the map's :class:`pdmp.occupancy.OccupancyConfig`
    (None: its defaults); ``cache``: the map cache of :func:`pdmp.maps.learn_or_load_map`;
    ``delivery``: the shared process producer's (``pull`` | ``thread``); ``defensive``: the PDMP
    queries' :class:`pdmp.mixture.DefensiveMixture`; ``verify_resolution``: the planner's re-check of
    found edges (None: certified, :func:`pdmp.planners.common.fine_resolution`).
    """
    import numpy as np
    import torch
    from tqdm import tqdm

    from ..collision import CollisionChecker
    from ..inprocess import InProcessConfig, InProcessPDMP, process_producer
    from ..maps import learn_or_load_map
    from ..morph import MorphConfig
    from ..occupancy import OccupancyConfig
    from ..robots import load_robot
    from ..scenes.moveit import iter_problem_sets

    if planner not in MBM_PLANNERS:
        raise PlanningError(f"bench mbm: planner {planner!r}: one of {', '.join(MBM_PLANNERS)}")
    if sampler not in SAMPLERS:
        raise PlanningError(f"bench mbm: sampler {sampler!r}: one of {', '.join(SAMPLERS)}")
    if not (math.isfinite(budget) and budget > 0):
        raise PlanningError(f"bench mbm: budget must be positive seconds, got {budget}")
    if limit is not None and limit < 1:
        raise PlanningError(f"bench mbm: limit must be >= 1, got {limit}")
    overrides = dict(PLANNER_OVERRIDES.get(planner, {}))
    if verify_resolution is not None:
        overrides["verify_resolution"] = float(verify_resolution)
    torch.set_num_threads(1)
    robot = load_robot("panda")
    mcfg = morph_config or MorphConfig()
    ocfg = occupancy_config or OccupancyConfig()
    sets = [(name, probs[:limit] if limit else probs) for name, probs in iter_problem_sets(problems, robot)]
    bar = tqdm(total=sum(len(p) for _, p in sets), unit="problem", disable=not progress, file=sys.stderr,
               dynamic_ncols=True, desc=f"bench mbm {sampler}-{planner}")
    t_start = time.perf_counter()
    steal0 = cpu_steal_seconds()
    out_sets = []
    shared = None
    if sampler == "pdmp":  # each query's _HotSwap points it at that query's bucket and map
        from ..bucket import Bucket

        base = InProcessConfig(planner=planner, sampler=sampler, seed=seed, delivery=delivery, defensive=defensive)
        shared = process_producer(Bucket(base.bucket_capacity, robot.space, np.random.default_rng(seed)),
                                  robot.name, None, base, mcfg)
    try:
        for set_name, probs in sets:
            recs = []
            for k, prob in enumerate(probs):
                bar.set_postfix_str(prob.name)
                checker = CollisionChecker(robot, prob.scene)
                rec: dict[str, Any] = {"problem": prob.name, "valid": bool(checker.is_valid(prob.start)
                                                                            and checker.is_valid(prob.goal))}
                if not rec["valid"]:
                    rec["message"] = checker.explain(prob.start) if not checker.is_valid(prob.start) \
                        else checker.explain(prob.goal)
                    recs.append(rec)
                    bar.update(1)
                    continue
                net = None
                if sampler == "pdmp":
                    t0 = time.perf_counter()
                    net, meta = learn_or_load_map(prob.scene, config=ocfg, cache=cache, progress=False)
                    rec.update(map_seconds=time.perf_counter() - t0, map_cached=bool(meta.get("cached")),
                               map_train_seconds=meta.get("seconds"), map_accuracy=meta.get("accuracy"))
                cfg = InProcessConfig(planner=planner, sampler=sampler, seed=seed + k, warmup_s=warmup_s,
                                      planner_overrides=overrides, defensive=defensive)
                factory = None if shared is None else (lambda b, net=net: _HotSwap(shared, b, net))
                with InProcessPDMP(robot, prob.scene, net, cfg, checker=checker, morph_config=mcfg,
                                   producer_factory=factory) as pd:
                    if sampler == "pdmp":
                        # spawned producer workers take seconds to start (imports, map): charged to no query,
                        # as a deployed sampler service runs before the request comes
                        t0 = time.perf_counter()
                        rec["producer_warm"] = bool(pd.warm_up())
                        rec["producer_start_seconds"] = time.perf_counter() - t0
                        rec["producer_spawns"] = shared.starts  # stays 1: one set of workers for all
                    r = pd.plan(prob.start, prob.goal, budget)
                rec.update(status=r.status.value, solved=bool(r.solved),
                           time_to_solution=float(r.time_to_solution) if r.solved else float("nan"),
                           path_length=float(r.cost) if r.solved else float("nan"),
                           samples_morphed=int(r.samples_morphed), samples_prior=int(r.samples_prior),
                           samples_morphed_valid=int(r.samples_morphed_valid),
                           samples_prior_valid=int(r.samples_prior_valid),
                           checks=int(r.checks), message=r.message)
                recs.append(rec)
                bar.update(1)
            out_sets.append(summarize_set(set_name, recs))
            s = out_sets[-1]
            log.info("set %s: %d/%d solved, median tts %.3f s", set_name, s["solved"], s["valid"],
                     s["time_to_solution"]["median"])
    finally:
        bar.close()
        if shared is not None:
            shared.stop()
    result = {
        "benchmark": "mbm",
        "problems_dir": str(problems),
        "robot": robot.name,
        "planner": planner,
        "sampler": sampler,
        "budget_s": budget,
        "limit": limit,
        "seed": seed,
        "warmup_s": warmup_s,
        "verify_resolution": verify_resolution,
        "delivery": delivery if sampler == "pdmp" else None,
        "defensive": defensive.to_dict() if sampler == "pdmp" else None,
        "morph_config": asdict(mcfg) if sampler == "pdmp" else None,
        "occupancy_config": asdict(ocfg) if sampler == "pdmp" else None,
        "machine": machine_info(),
        "cpu_steal_seconds": steal_since(steal0),
        "command": command_line(),
        "wall_seconds": time.perf_counter() - t_start,
        "sets": out_sets,
    }
    result["targets"] = evaluate_targets(result)
    return result


class _HotSwap:
    """One query's view of the benchmark's shared :class:`~pdmp.bucket.ProcessBucketProducer`: it
    points the workers at the query's bucket and map, and its ``stop`` only pauses them (they serve
    the next problem). The producer interface :class:`~pdmp.inprocess.InProcessPDMP` expects."""

    def __init__(self, producer, bucket, net) -> None:
        producer.pause()
        producer.set_bucket(bucket)
        producer.set_net(net)
        self._p = producer

    @property
    def produced(self) -> int:
        return self._p.produced

    @property
    def running(self) -> bool:
        return self._p.running

    def start(self):
        self._p.resume()
        return self

    def resume(self) -> None:
        self._p.resume()

    def pause(self) -> None:
        self._p.pause()

    def stop(self, timeout: float | None = None) -> None:
        self._p.pause()


def summarize_set(name: str, recs: list[dict[str, Any]]) -> dict[str, Any]:
    """One ``sets`` entry from the per-problem records of a set."""
    valid = [r for r in recs if r["valid"]]
    solved = [r for r in valid if r.get("solved")]
    maps = [r["map_seconds"] for r in valid if "map_seconds" in r]
    trains = [r["map_train_seconds"] for r in valid if r.get("map_train_seconds") is not None]
    return {
        "set": name,
        "problems": len(recs),
        "valid": len(valid),
        "solved": len(solved),
        "success_rate": len(solved) / len(valid) if valid else float("nan"),
        "time_to_solution": stats([r["time_to_solution"] for r in solved], ("median", "p95", "mean")),
        "map_seconds": stats(maps, ("median", "mean")),
        "producer_start_seconds": stats([r["producer_start_seconds"] for r in valid if "producer_start_seconds" in r],
                                        ("median", "mean")),
        "samples": {"morphed": sum(r.get("samples_morphed", 0) for r in valid),
                    "prior": sum(r.get("samples_prior", 0) for r in valid)},
        "map_cached": sum(bool(r.get("map_cached")) for r in valid),
        # the training time recorded with each map (also for maps loaded from the cache)
        "map_train_seconds": stats(trains, ("median", "mean")),
        "path_length": stats([r["path_length"] for r in solved], ("median", "mean")),
        "per_problem": recs,
    }


def evaluate_targets(result: dict[str, Any]) -> dict[str, Any]:
    """The success target of issue 6 (>= 99% of valid problems per set) for this run. The median
    comparison with uniform needs both runs: :func:`compare_medians`."""
    checks = [{"set": s["set"], "check": f"success_rate >= {SUCCESS_MIN}", "success_rate": s["success_rate"],
               "met": bool(s["valid"] and s["success_rate"] >= SUCCESS_MIN)} for s in result["sets"]]
    return {"checks": checks, "met": bool(checks) and all(c["met"] for c in checks)}


def compare_medians(pdmp: dict[str, Any], uniform: dict[str, Any]) -> list[dict[str, Any]]:
    """Per set present in both: is PDMP's median time to solution below uniform's?"""
    u = {s["set"]: s for s in uniform["sets"]}
    out = []
    for s in pdmp["sets"]:
        if s["set"] in u:
            mp, mu = s["time_to_solution"]["median"], u[s["set"]]["time_to_solution"]["median"]
            out.append({"set": s["set"], "pdmp_median": mp, "uniform_median": mu,
                        "met": bool(math.isfinite(mp) and math.isfinite(mu) and mp < mu)})
    return out


def format_summary(r: dict[str, Any]) -> str:
    lines = [f"bench mbm: {r['sampler']}-{r['planner']}, budget {r['budget_s']:g} s, limit {r['limit']}, "
             f"device {r['machine']['torch_device']} ({r['machine']['gpu']})"]
    for s in r["sets"]:
        t = s["time_to_solution"]
        lines.append(f"  {s['set']:<16} {s['solved']:>4d}/{s['valid']:<4d} valid solved "
                     f"({100 * s['success_rate']:.1f}%; {s['problems']} problems)  tts median {_fmt(t['median'])} "
                     f"p95 {_fmt(t['p95'])} s  map median {_fmt(s['map_seconds']['median'], '.1f')} s "
                     f"({s['map_cached']} cached; train {_fmt(s['map_train_seconds']['median'], '.1f')} s)  "
                     f"path median {_fmt(s['path_length']['median'], '.2f')}")
    lines.append(f"  success >= {SUCCESS_MIN:.0%} on every set: {'yes' if r['targets']['met'] else 'no'}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``pdmp bench mbm``."""
    p.add_argument("--problems", required=True, help="a set folder (sceneNNNN/requestNNNN.yaml) or a folder of sets")
    p.add_argument("--planner", default="rrtc", choices=MBM_PLANNERS)
    p.add_argument("--sampler", default="pdmp", choices=SAMPLERS)
    p.add_argument("--budget", type=float, default=10.0, help="seconds per problem (default 10)")
    p.add_argument("--limit", type=int, default=None, help="first N problems of each set")
    p.add_argument("--seed", type=int, default=0, help="problem k of a set uses seed + k")
    p.add_argument("--warmup", type=float, default=0.0, help="seconds the bucket fills before each PDMP query")
    add_delivery_argument(p)
    add_morph_arguments(p)
    add_defensive_argument(p)
    p.add_argument("--map-epochs", type=int, default=None,
                   help="override OccupancyConfig.epochs of each problem's map (fewer: faster, coarser)")
    p.add_argument("--no-cache", action="store_true", help="learn the maps afresh (no map cache)")
    p.add_argument("--verify-resolution", type=float, default=None,
                   help="the planner's re-check of found edges: default certified (pdmp.certify); R > 0 tests "
                        "states R rad apart (0.01: the default before the sixteenth session)")
    p.add_argument("--report", metavar="FILE", default=None, help="also write a Markdown table here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_from_args(args: argparse.Namespace) -> dict[str, Any]:
    result = run_mbm(args.problems, planner=args.planner, sampler=args.sampler, budget=args.budget,
                     limit=args.limit, seed=args.seed, morph_config=morph_config_from_args(args),
                     occupancy_config=occupancy_config_from_args(args), warmup_s=args.warmup, cache=not args.no_cache,
                     progress=not args.no_progress, delivery=args.delivery, defensive=defensive_from_args(args),
                     verify_resolution=args.verify_resolution)
    if args.report:
        from .report import write_mbm_report

        if getattr(args, "json", None):  # the runs first: a report that fails must not lose them
            write_json(args.json, result)
        result["report"] = str(write_mbm_report([result], args.report))
    return result
