"""Sweep: every planner (uniform sampling) on the built-in scenes of jaco and panda, a few seeds.

Prints one line per (robot, scene, planner) with solved/runs, median time to first solution (unsolved
runs count as the budget), median cost and the statuses seen; writes JSON. ``--ompl-range-fraction F``
gives OMPL's RRT-family planners the range ``F`` x our max extent (default: OMPL's own, 0.2 x its L1
extent). Our RRT-Connect's 0.05 does not suit OMPL's single-tree RRTstar: at 0.05 it solved none of 3 Jaco
runs (divider 2 seeds, cupboard 1) in 60 s, against Jaco cupboard in 2.1 s at its own range.

    .venv/bin/python benchmarks/sweep_planners.py --budget 20 --seeds 0 1 2 --json sweep.json
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
import torch
from pdmp.bench.planners import command_line, machine_info, write_json


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["jaco", "panda"])
    ap.add_argument("--scenes", nargs="+", default=None)
    ap.add_argument("--planners", nargs="+", default=["rrtc", "rrtstar", "lazyprmstar"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--budget", type=float, default=20.0)
    ap.add_argument("--resolution", type=float, default=None, help="checker resolution (rad)")
    ap.add_argument("--ompl-range-fraction", type=float, default=None,
                    help="OMPL RRT-family range as a fraction of our max extent (default: OMPL's own)")
    ap.add_argument("--json", default="sweep_planners.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.bucket import UniformSampler
    from pdmp.collision import CheckerConfig, CollisionChecker
    from pdmp.inprocess import resolve_query
    from pdmp.planners import default_config, make_planner
    from pdmp.planners.common import max_extent
    from pdmp.planners.ompl_backend import seed_ompl
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import BUILTIN_SCENES, builtin_scene

    rows = []
    for rname in args.robots:
        robot = load_robot(rname)
        for sname in args.scenes or BUILTIN_SCENES:
            scene = builtin_scene(sname, robot.name)
            ccfg = CheckerConfig() if args.resolution is None else CheckerConfig(resolution=args.resolution)
            checker = CollisionChecker(robot, scene, ccfg)
            start, goal = resolve_query(scene, robot, checker, seed=0)
            frac = args.ompl_range_fraction
            ompl_range = frac * max_extent(robot.space) if frac else None
            for pname in args.planners:
                times, costs, statuses, extra = [], [], Counter(), []
                for seed in args.seeds:
                    seed_ompl(seed)
                    over = {"seed": seed}
                    if pname == "rrtstar":
                        over["stop_on_first"] = True
                    if pname.startswith("ompl-") and ompl_range is not None:
                        over["range"] = ompl_range  # PRM-family planners have no range (ignored)
                    cfg = default_config(pname, **over)
                    sampler = None if pname.startswith("ompl-") else UniformSampler(
                        robot.space, np.random.default_rng(seed))
                    r = make_planner(pname, checker, sampler, cfg).plan(start, goal, args.budget)
                    statuses[r.status.name] += 1
                    times.append(r.time_to_solution if r.solved else args.budget)
                    if r.solved:
                        costs.append(r.cost)
                    extra.append({k: v for k, v in r.extra.items() if isinstance(v, (int, float))})
                    if not r.solved:
                        print(f"   {pname} seed {seed}: {r.status.name} {r.message[:100]}", flush=True)
                row = {"robot": rname, "scene": sname, "planner": pname, "runs": len(args.seeds),
                       "solved": statuses.get("SOLVED", 0), "median_time_s": float(np.median(times)),
                       "times_s": times, "median_cost": float(np.median(costs)) if costs else None,
                       "statuses": dict(statuses), "extra": extra}
                rows.append(row)
                print(f"{rname:6s} {sname:9s} {pname:12s} {row['solved']}/{row['runs']}  median "
                      f"{row['median_time_s']:7.2f} s  cost {row['median_cost'] or float('nan'):6.2f}  "
                      f"{dict(statuses)}", flush=True)
    out = {"benchmark": "sweep_planners", "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": machine_info(), "command": command_line(), "budget_s": args.budget, "seeds": args.seeds,
           "resolution": args.resolution, "ompl_range_fraction": args.ompl_range_fraction, "rows": rows}
    print(f"wrote {write_json(args.json, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
