"""Cost of one exact state check on free vs colliding configurations, per robot and built-in scene.

A diagnostic for reading iterations/s across samplers: it tells whether checks of free
configurations (what morphed samples mostly are) cost more than checks of colliding ones.

    .venv/bin/python scripts/check_cost.py results/experiments/check-cost-free-vs-colliding.json
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from pdmp.collision import CollisionChecker
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene


def main(path: str) -> int:
    out = {}
    for rname in ("jaco", "panda"):
        robot = load_robot(rname)
        for sname in ("divider", "cupboard", "lab"):
            ch = CollisionChecker(robot, builtin_scene(sname, robot.name))
            Q = robot.space.sample_uniform(np.random.default_rng(0), 6000)
            ok = np.asarray(ch.is_valid_batch(Q), bool)
            res = {}
            for label, sel in (("free", Q[ok][:1500]), ("colliding", Q[~ok][:1500])):
                t = time.perf_counter()
                for q in sel:
                    ch.is_valid(q)
                res[label] = (time.perf_counter() - t) / len(sel) * 1e6  # us per check
            out[f"{rname}/{sname}"] = dict(res, free_fraction=float(ok.mean()))
            print(rname, sname, {k: round(v, 1) for k, v in res.items()}, flush=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1] if len(sys.argv) > 1 else "check_cost.json"))
