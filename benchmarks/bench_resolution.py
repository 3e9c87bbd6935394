"""Motion-check resolution trade-off for RRT-Connect (uniform) on the built-in scenes.

For each checker resolution (rad, per-joint step of a motion check): time to solution, validity
checks, checks per second, and how often a found path failed the dense re-check (resolution / 5)
and had to be repaired (``extra['repairs']``: edges cut from the trees). Prints a table, writes JSON.

    .venv/bin/python benchmarks/bench_resolution.py --resolutions 0.05 0.025 0.01 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from pdmp.bench.planners import command_line, machine_info, write_json


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["jaco", "panda"])
    ap.add_argument("--scenes", nargs="+", default=None)
    ap.add_argument("--resolutions", nargs="+", type=float, default=[0.05, 0.025, 0.01])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--budget", type=float, default=10.0)
    ap.add_argument("--planner", default="rrtc")
    ap.add_argument("--json", default="bench_resolution.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.bucket import UniformSampler
    from pdmp.collision import CheckerConfig, CollisionChecker
    from pdmp.inprocess import resolve_query
    from pdmp.planners import default_config, make_planner
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import BUILTIN_SCENES, builtin_scene

    rows = []
    for res in args.resolutions:
        tot = {"runs": 0, "solved": 0, "repairs": 0, "runs_with_repair": 0, "checks": 0, "time": 0.0}
        for rname in args.robots:
            robot = load_robot(rname)
            for sname in args.scenes or BUILTIN_SCENES:
                scene = builtin_scene(sname, robot.name)
                checker = CollisionChecker(robot, scene, CheckerConfig(resolution=res))
                start, goal = resolve_query(scene, robot, checker, seed=0)
                for seed in args.seeds:
                    p = make_planner(args.planner, checker, UniformSampler(robot.space, np.random.default_rng(seed)),
                                     default_config(args.planner, seed=seed))
                    r = p.plan(start, goal, args.budget)
                    rep = int(r.extra.get("repairs", 0))
                    row = {"resolution": res, "robot": rname, "scene": sname, "seed": seed, "status": r.status.name,
                           "time_s": r.planning_time, "time_to_solution": r.time_to_solution, "checks": r.checks,
                           "checks_per_s": r.checks / max(r.planning_time, 1e-9), "repairs": rep}
                    rows.append(row)
                    tot["runs"] += 1
                    tot["solved"] += r.solved
                    tot["repairs"] += rep
                    tot["runs_with_repair"] += rep > 0
                    tot["checks"] += r.checks
                    tot["time"] += r.planning_time
        med = float(np.median([x["time_s"] for x in rows if x["resolution"] == res]))
        print(f"resolution {res:g}: solved {tot['solved']}/{tot['runs']}, median time {med:.2f} s, "
              f"checks/s {tot['checks'] / tot['time']:.0f}, repairs {tot['repairs']} "
              f"(runs with a repair {tot['runs_with_repair']}/{tot['runs']})", flush=True)
    out = {"benchmark": "resolution", "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": machine_info(), "command": command_line(), "budget_s": args.budget, "rows": rows}
    print(f"wrote {write_json(args.json, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
