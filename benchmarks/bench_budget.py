"""Benchmark: does a simplified answer come within its budget? (``simplify_within_budget``)

For every (robot, scene, seed) it plans the built-in query with uniform RRT-Connect and
simplification, on a tight budget (``--budget``, default 1 s), as the planner service plans it (no
sample statistics), twice: with simplification bounded by
what the budget has left after the search (``simplify_within_budget=True``, the default) and
without (simplification may take its 2 s backstop after the budget). It records the search time,
the whole planning time (search, simplification and the final certified re-check), how far that
went past the budget, whether the backstop fired or simplification was skipped, and the path's
waypoints and length. Prints one line per query and a summary; writes JSON.

    .venv/bin/python benchmarks/bench_budget.py --seeds 0 1 2 3 4 5 --json results/planners/budget-session18.json
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from pdmp.bench.planners import add_grid_arguments, iter_grid, save_benchmark


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_grid_arguments(ap, "bench_budget.json", seeds=(0, 1, 2, 3, 4, 5), budget=1.0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.collision import CollisionChecker
    from pdmp.inprocess import InProcessConfig, InProcessPDMP
    from pdmp.planners.common import path_cost

    rows = []
    for rname, robot, sname, checker, seed in iter_grid(args):
        row = {"robot": rname, "scene": sname, "seed": seed}
        for mode, within in (("within", True), ("after", False)):
            cfg = InProcessConfig(planner="rrtc", sampler="uniform", seed=seed,
                                  planner_overrides={"simplify": True, "simplify_within_budget": within,
                                                     "record_sample_validity": False})  # as the service plans
            with InProcessPDMP(robot, checker.scene, None, cfg,
                               checker=CollisionChecker(robot, checker.scene, checker.config)) as pd:
                r = pd.plan(budget_s=args.budget)
            row[mode] = {"status": r.status.value, "search_time": r.extra.get("search_time"),
                         "planning_time": r.planning_time, "over_budget": r.planning_time - args.budget,
                         "simplify_truncated": r.extra.get("simplify_truncated"),
                         "simplify_skipped": r.extra.get("simplify_skipped"),
                         "waypoints": len(r.path), "length": path_cost(robot.space, r.path) if r.solved else None}
        rows.append(row)
        w, a = row["within"], row["after"]
        print(f"{rname:6s} {sname:9s} seed {seed}: search {w['search_time']:.3f} s | within: {w['status']} "
              f"{w['planning_time']:.3f} s, {w['waypoints']} wp | after: {a['status']} {a['planning_time']:.3f} s, "
              f"{a['waypoints']} wp", flush=True)

    summary = {"queries": len(rows), "budget": args.budget}
    for mode in ("within", "after"):
        solved = [x[mode] for x in rows if x[mode]["status"] == "solved"]
        over = [x["over_budget"] for x in solved]
        summary[mode] = {"solved": len(solved),
                         "planning_time_max": max((x["planning_time"] for x in solved), default=None),
                         "over_budget_max": max(over, default=None),
                         "over_budget_median": float(np.median(over)) if over else None,
                         "past_budget": sum(o > 0 for o in over),
                         "truncated": sum(bool(x["simplify_truncated"]) for x in solved),
                         "skipped": sum(bool(x["simplify_skipped"]) for x in solved)}
        s = summary[mode]
        print(f"{mode}: {s['solved']} solved, planning time at most {s['planning_time_max']:.3f} s on a "
              f"{args.budget:g} s budget ({s['past_budget']} past it, at most by {s['over_budget_max']:.3f} s); "
              f"backstop fired {s['truncated']}, skipped {s['skipped']}")
    save_benchmark(args.json, "bench_budget", {"summary": summary, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
