"""Benchmark: the search's own speed, uniform sampling, identical searches across code versions.

For every (robot, scene, seed) and planner (RRT-Connect by default; RRT* and Lazy-PRM* with
``--planners``) it runs the built-in query with uniform sampling and no simplification, on a fresh
checker, and records the time to solution, iterations, validity checks, iterations per second and
a digest of the returned path. A uniform search with a fixed seed is deterministic, so two code
versions that compute the same thing give the same status, iterations and path digest (the checks
may differ: a version that checks drawn samples after the search counts fewer): ``--compare
FILE`` (an earlier run's JSON) then reports, query by query, whether the searches are identical and
the ratio of their times -- an exact paired comparison of the code's speed, on the same searches.
RRT* is an anytime planner that searches until its budget ends, so it runs with an iteration cap
(``--iterations``) to fix its work; Lazy-PRM* stops at its first solution and gets the same cap. A
capped search that meets the budget first is cut by time and shows as not identical.

The planners run as the planner service runs them: without sample statistics
(``record_sample_validity=False``; ``--sample-statistics`` turns them on, as ``pdmp bench planners``
does), so both versions do the same work. ``planning_time`` is the whole ``plan()`` call;
``iterations_per_s`` divides by the search's own time (``extra['search_time']``).

    .venv/bin/python benchmarks/bench_search.py --seeds 0 1 2 3 4 --json results/search/base.json
    .venv/bin/python benchmarks/bench_search.py --seeds 0 1 2 3 4 --json results/search/new.json \
        --compare results/search/base.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time

import numpy as np
import torch
from pdmp.bench.planners import add_grid_arguments, iter_grid, save_benchmark


def _digest(path) -> str:
    return hashlib.sha1(np.ascontiguousarray(np.asarray(path, dtype=float)).tobytes()).hexdigest()[:16]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_grid_arguments(ap, "bench_search.json", seeds=(0, 1, 2, 3, 4), budget=30.0)
    ap.add_argument("--planners", nargs="+", default=["rrtc"], choices=["rrtc", "rrtstar", "lazyprmstar"])
    ap.add_argument("--iterations", type=int, default=3000,
                    help="iteration cap of the anytime planners (RRT*, Lazy-PRM*)")
    ap.add_argument("--compare", default=None, help="an earlier run's JSON: identical searches and time ratios")
    ap.add_argument("--sample-statistics", action="store_true",
                    help="check every drawn sample for the feasible shares (as pdmp bench planners does)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.collision import CollisionChecker
    from pdmp.inprocess import InProcessConfig, InProcessPDMP

    rows = []
    for rname, robot, sname, checker, seed in iter_grid(args):
        for planner in args.planners:
            over = {"simplify": False, "record_sample_validity": bool(args.sample_statistics)}
            if planner != "rrtc":
                over["max_iterations"] = args.iterations
            cfg = InProcessConfig(planner=planner, sampler="uniform", seed=seed, planner_overrides=over)
            fresh = CollisionChecker(robot, checker.scene, checker.config)
            with InProcessPDMP(robot, checker.scene, None, cfg, checker=fresh) as pd:
                t0 = time.perf_counter()
                r = pd.plan(budget_s=args.budget)
                wall = time.perf_counter() - t0
            row = {"robot": rname, "scene": sname, "seed": seed, "planner": planner, "status": r.status.value,
                   "time_to_solution": r.time_to_solution if r.solved else None,
                   "planning_time": r.planning_time, "wall": wall, "iterations": r.iterations, "checks": r.checks,
                   "sample_checks": r.extra.get("sample_checks", 0),
                   "feasible": [r.samples_morphed_valid, r.samples_prior_valid],
                   "iterations_per_s": r.iterations / max(float(r.extra.get("search_time") or r.planning_time), 1e-9),
                   "digest": _digest(r.path) if r.solved else None}
            rows.append(row)
            print(f"{rname:6s} {sname:9s} {planner:11s} seed {seed}: {row['status']} {r.planning_time:.3f} s, "
                  f"{r.iterations} it, {r.checks} checks, {row['iterations_per_s']:.0f} it/s", flush=True)

    summary: dict = {"queries": len(rows), "solved": sum(x["status"] == "solved" for x in rows)}
    if args.compare:
        with open(args.compare) as f:
            base = {(x["robot"], x["scene"], x["seed"], x["planner"]): x for x in json.load(f)["rows"]}
        pairs = []
        for x in rows:
            b = base.get((x["robot"], x["scene"], x["seed"], x["planner"]))
            if b is None:
                continue
            same = all(b[k] == x[k] for k in ("status", "iterations", "digest"))
            ratio = x["planning_time"] / max(b["planning_time"], 1e-9)
            x["compare"] = {"identical": same, "time_ratio": ratio, "checks_ratio": x["checks"] / max(b["checks"], 1)}
            pairs.append((same, ratio, b["planning_time"], x["planning_time"]))
        ident = [p for p in pairs if p[0]]
        summary["compare"] = {
            "against": args.compare, "pairs": len(pairs), "identical": len(ident),
            "time_ratio_median": float(np.median([p[1] for p in ident])) if ident else None,
            "checks_ratio_median": float(np.median([x["compare"]["checks_ratio"] for x in rows
                                                    if x.get("compare", {}).get("identical")])) if ident else None,
            "time_ratio_range": [float(min(p[1] for p in ident)), float(max(p[1] for p in ident))] if ident else None,
            "total_time_ratio": (sum(p[3] for p in ident) / sum(p[2] for p in ident)) if ident else None}
        c = summary["compare"]
        print(f"against {args.compare}: {c['identical']} of {c['pairs']} searches identical; time ratio "
              f"median {c['time_ratio_median']}, range {c['time_ratio_range']}, total {c['total_time_ratio']}")
    times = [x["planning_time"] for x in rows]
    summary["planning_time_median"] = float(np.median(times)) if times else None
    summary["planning_time_total"] = float(sum(times))
    print(f"{summary['solved']} of {summary['queries']} solved; planning time median "
          f"{summary['planning_time_median']:.3f} s, total {summary['planning_time_total']:.2f} s")
    save_benchmark(args.json, "bench_search", {"summary": summary, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
