"""What checking every drawn sample costs our uniform RRT-Connect: ``record_sample_validity`` on vs off.

Both settings run the same search (a reached sample's known validity replaces its check), so the path
and iterations are equal and only the checks differ: one state check per drawn sample, which buys the
feasible-share counts of the paper's Table 1. Same seeds for both; Jaco and Panda, the built-in scenes,
median time to solution and checks; writes JSON. The planner service runs with it off
(``--sample-statistics`` turns it on).

    .venv/bin/python scripts/sample_validity_cost.py --runs 20 --json results/planners/record-sample-validity-on-off.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from pdmp.bucket import UniformSampler
from pdmp.collision import CollisionChecker
from pdmp.inprocess import resolve_query
from pdmp.planners import default_config, make_planner
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--budget", type=float, default=10.0)
    ap.add_argument("--json", default="sample_validity_cost.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for rn in ("jaco", "panda"):
        robot = load_robot(rn)
        for sn in ("divider", "cupboard", "lab"):
            sc = builtin_scene(sn, robot.name)
            ck = CollisionChecker(robot, sc)
            s, g = resolve_query(sc, robot, ck, seed=0)
            row = {"robot": rn, "scene": sn}
            for rec in (True, False):
                T, C, It = [], [], []
                for i in range(args.runs):
                    cfg = default_config("rrtc", seed=i, record_sample_validity=rec)
                    r = make_planner("rrtc", ck, UniformSampler(robot.space, np.random.default_rng(i)), cfg).plan(
                        s, g, args.budget)
                    T.append(r.time_to_solution if r.solved else args.budget)
                    C.append(r.checks)
                    It.append(r.iterations)
                row["on" if rec else "off"] = {"median_time_s": float(np.median(T)), "median_checks": float(np.median(C)),
                                               "median_iterations": float(np.median(It)), "times_s": T}
            row["ratio_off_over_on"] = row["off"]["median_time_s"] / row["on"]["median_time_s"]
            rows.append(row)
            print(f"{rn} {sn}: on {row['on']['median_time_s']:.3f} s ({row['on']['median_checks']:.0f} checks)  "
                  f"off {row['off']['median_time_s']:.3f} s ({row['off']['median_checks']:.0f})  "
                  f"ratio {row['ratio_off_over_on']:.2f}", flush=True)
    with open(args.json, "w") as f:
        json.dump({"experiment": "record_sample_validity on vs off, uniform RRT-Connect, same seeds",
                   "runs": args.runs, "budget_s": args.budget, "rows": rows}, f, indent=1)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
