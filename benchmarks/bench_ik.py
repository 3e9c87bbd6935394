"""Benchmark: pose goals by IK (pdmp.ik) on the built-in scenes.

For every (robot, scene) the goal is the pose of the end effector at the scene's goal configuration,
with its orientation and without (position only); IK starts from the scene's start, as a query would,
under the default IKConfig (at most 2 s). It records the status, restarts run, how many reached the
pose, distinct valid solutions, seconds, the chosen solution's errors and its joint distance from the
start. Prints one line per goal; writes JSON.

    .venv/bin/python benchmarks/bench_ik.py --json results/ik/ik.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pdmp.bench.planners import save_benchmark


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["jaco", "panda", "ur5"])
    ap.add_argument("--scenes", nargs="+", default=["divider", "cupboard", "lab"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default="bench_ik.json")
    args = ap.parse_args()
    from pdmp.collision import CollisionChecker
    from pdmp.ik import solve_ik
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    rows = []
    for rname in args.robots:
        robot = load_robot(rname)
        for sname in args.scenes:
            scene = get_scene(sname, robot.name)
            checker = CollisionChecker(robot, scene)
            start, goal = np.asarray(scene.start, dtype=float), np.asarray(scene.goal, dtype=float)
            for kind, pose in (("pose", robot.pose_goal(goal)), ("position", robot.pose_goal(goal, orientation=False))):
                t0 = time.perf_counter()
                r = solve_ik(robot, pose, checker, np.random.default_rng(args.seed), reference=start)
                el = time.perf_counter() - t0
                row = {"robot": rname, "scene": sname, "goal": kind, "status": r.status.value, "restarts": r.restarts,
                       "reached": r.reached, "solutions": int(len(r.solutions)), "seconds": el,
                       "position_error_m": r.position_error, "orientation_error_rad": r.orientation_error,
                       "distance_from_start": float(robot.space.distance(start, r.q)) if r.solved else None,
                       "distance_to_scene_goal": float(robot.space.distance(goal, r.q)) if r.solved else None}
                rows.append(row)
                d = "-" if row["distance_from_start"] is None else f"{row['distance_from_start']:.2f}"
                print(f"{rname:6s} {sname:9s} {kind:8s} {r.status.value:12s} restarts {r.restarts:3d} reached "
                      f"{r.reached:3d} solutions {len(r.solutions)}  {el:5.2f} s  error {r.position_error * 1e3:.3f} mm "
                      f"{r.orientation_error:.4f} rad  from start {d} rad")
    solved = [x for x in rows if x["status"] == "solved"]
    summary = {"goals": len(rows), "solved": len(solved),
               "seconds_median": float(np.median([x["seconds"] for x in rows])) if rows else None,
               "seconds_max": max((x["seconds"] for x in rows), default=None),
               "unsolved": [f"{x['robot']}/{x['scene']}/{x['goal']}: {x['status']}" for x in rows if x not in solved]}
    print("summary:", summary)
    save_benchmark(args.json, "bench_ik", {"seed": args.seed, "rows": rows, "summary": summary})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
