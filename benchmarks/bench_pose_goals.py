"""Benchmark: planning to a pose goal, to the IK solution nearest the start against all of them (a goal set).

For every (robot, scene) the goal is the end-effector pose at the scene's goal configuration; IK
(pdmp.ik, default IKConfig, seed 0) gives the valid solutions once; then a uniform planner
(``--planner``, one of ``pdmp.planners.GOAL_SET_PLANNERS``; RRT* stops at its first solution) plans
from the scene's start to the nearest solution and to the goal set, each over the same seeds and
budget. Prints the per-(robot, scene) medians and success counts; writes JSON.

    .venv/bin/python benchmarks/bench_pose_goals.py --seeds 0 1 2 3 4 --json results/ik/pose-goals.json
    .venv/bin/python benchmarks/bench_pose_goals.py --planner rrtstar --json results/ik/pose-goals-rrtstar.json
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from pdmp.bench.planners import add_grid_arguments, save_benchmark


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_grid_arguments(ap, "bench_pose_goals.json", seeds=(0, 1, 2, 3, 4), budget=20.0)
    ap.add_argument("--planner", default="rrtc", choices=["rrtc", "rrtstar", "lazyprmstar"])
    args = ap.parse_args()
    overrides = {"stop_on_first": True} if args.planner == "rrtstar" else {}
    torch.set_num_threads(1)
    from pdmp.bucket import UniformSampler
    from pdmp.collision import CollisionChecker
    from pdmp.ik import solve_ik
    from pdmp.planners import default_config, make_planner
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    rows = []
    for rname in args.robots:
        robot = load_robot(rname)
        for sname in args.scenes:
            scene = get_scene(sname, robot.name)
            checker = CollisionChecker(robot, scene)
            start = np.asarray(scene.start, dtype=float)
            pose = robot.pose_goal(np.asarray(scene.goal, dtype=float))
            ik = solve_ik(robot, pose, checker, np.random.default_rng(0), reference=start)
            row = {"robot": rname, "scene": sname, "ik_status": ik.status.value, "solutions": int(len(ik.solutions)),
                   "ik_seconds": ik.seconds}
            if ik.solved:
                for variant, goal in (("nearest", ik.q), ("goal_set", ik.solutions)):
                    tts, solved = [], 0
                    for seed in args.seeds:
                        planner = make_planner(args.planner, checker,
                                               UniformSampler(robot.space, np.random.default_rng(seed)),
                                               default_config(args.planner, seed=seed, **overrides))
                        r = planner.plan(start, goal, args.budget)
                        solved += r.solved
                        tts.append(r.time_to_solution if r.solved else args.budget)
                    row[variant] = {"solved": solved, "runs": len(args.seeds), "tts": tts,
                                    "median_tts_s": float(np.median(tts))}
                print(f"{rname:6s} {sname:9s} IK {len(ik.solutions)} solution(s) in {ik.seconds:.2f} s  nearest "
                      f"{row['nearest']['solved']}/{len(args.seeds)} median {row['nearest']['median_tts_s']:.2f} s  "
                      f"goal set {row['goal_set']['solved']}/{len(args.seeds)} median "
                      f"{row['goal_set']['median_tts_s']:.2f} s")
            else:
                print(f"{rname:6s} {sname:9s} IK {ik.status.value}: {ik.message}")
            rows.append(row)
    save_benchmark(args.json, "bench_pose_goals", {"budget_s": args.budget, "planner": args.planner,
                                                   "seeds": args.seeds, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
