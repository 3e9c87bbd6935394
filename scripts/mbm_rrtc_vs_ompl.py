"""Our uniform RRT-Connect against OMPL's RRTConnect on named MotionBenchMaker problems (a diagnostic).

Prints ``problem planner seed status time_to_solution checks`` per run (3 seeds each), e.g. for the
bookshelf_small problems that either sampler failed in ``pdmp bench mbm``:

    .venv/bin/python scripts/mbm_rrtc_vs_ompl.py ../shared/benchmarks/mbm-panda/bookshelf_small 0019,0054 10
"""

from __future__ import annotations

import sys

import numpy as np
import torch
from pdmp.bucket import UniformSampler
from pdmp.collision import CollisionChecker
from pdmp.planners import default_config, make_planner
from pdmp.planners.common import step_range
from pdmp.planners.ompl_backend import seed_ompl
from pdmp.robots import load_robot
from pdmp.scenes.moveit import iter_problem_sets


def main(folder: str, names: str, budget: float = 10.0, seeds: int = 3) -> int:
    torch.set_num_threads(1)
    seed_ompl(0)
    robot = load_robot("panda")
    wanted = set(names.split(","))
    rng_ours = step_range(default_config("rrtc"), robot.space)
    ((_, probs),) = list(iter_problem_sets(folder, robot))
    for prob in probs:
        if prob.name.split("/")[-1] not in wanted:
            continue
        checker = CollisionChecker(robot, prob.scene)
        for pname in ("rrtc", "ompl-rrtc"):
            for seed in range(seeds):
                ompl = pname.startswith("ompl")
                # OMPL steps as far as ours (its own default range is 4x longer)
                cfg = default_config(pname, seed=seed, range=rng_ours) if ompl else default_config(
                    pname, seed=seed, record_sample_validity=False)
                sampler = None if ompl else UniformSampler(robot.space, np.random.default_rng(seed))
                r = make_planner(pname, checker, sampler, cfg).plan(prob.start, prob.goal, budget)
                tts = round(r.time_to_solution, 3) if r.solved else None
                print(prob.name, pname, seed, r.status.value, tts, r.checks, flush=True)
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    raise SystemExit(main(a[0], a[1], float(a[2]) if len(a) > 2 else 10.0))
