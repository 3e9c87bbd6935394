"""How many MotionBenchMaker problems a free straight edge answers, and what checking it costs.

RRT-Connect and RRT* try the straight start-goal edge first (``CommonConfig.try_direct``: the
search's resolution, then the dense re-check's). Per problem this runs that same check
(:func:`pdmp.planners.common.direct_path`) and records whether the edge is free, whether it passed
only the coarse check, its seconds and state checks.

    .venv/bin/python scripts/mbm_direct_edges.py ../shared/benchmarks/mbm-panda --json results/mbm/session12/direct-edges.json
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from pdmp.collision import CollisionChecker
from pdmp.planners.common import direct_path, validator_resolution
from pdmp.robots import load_robot
from pdmp.scenes.moveit import iter_problem_sets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problems", type=Path, help="a MotionBenchMaker folder of set folders (or one set)")
    ap.add_argument("--json", type=Path, required=True)
    a = ap.parse_args()
    robot = load_robot("panda")
    out: dict = {}
    for set_name, problems in iter_problem_sets(a.problems, robot):
        rows = []
        for prob in problems:
            ch = CollisionChecker(robot, prob.scene)
            s, g = np.asarray(prob.start), np.asarray(prob.goal)
            if not (ch.is_valid(s) and ch.is_valid(g)):
                continue
            fine = validator_resolution(ch) / 5.0
            c0, t0 = ch.checks, time.perf_counter()
            free = direct_path(ch, robot.space, s, g, fine) is not None
            dt, n = time.perf_counter() - t0, ch.checks - c0
            rows.append({"problem": prob.name, "free": free, "coarse_free": bool(ch.motion_valid(s, g)),
                         "seconds": dt, "checks": n, "distance": float(robot.space.distance(s, g))})
        out[set_name] = {
            "valid": len(rows), "direct_free": sum(r["free"] for r in rows),
            "coarse_free_fine_blocked": sum(r["coarse_free"] and not r["free"] for r in rows),
            "seconds_median": float(np.median([r["seconds"] for r in rows])),
            "seconds_max": float(max(r["seconds"] for r in rows)),
            "checks_median": float(np.median([r["checks"] for r in rows])), "per_problem": rows}
        print(set_name, {k: v for k, v in out[set_name].items() if k != "per_problem"}, flush=True)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
