"""Panda and Jaco morph throughput at the defaults on one thread: best and median of 7 runs.

Reports thread CPU time (``time.thread_time``: what one core spent, robust to other processes on a
shared machine) and wall time, with and without the self-collision term, at batches 2000 and 4096.

Usage: OMP_NUM_THREADS=1 .venv/bin/python results/feasibility/measure_throughput.py results/feasibility/throughput.json
"""

import json
import sys
import time

import numpy as np
import torch
from pdmp.maps import learn_or_load_map
from pdmp.morph import MorphConfig, Morpher
from pdmp.robots import load_robot
from pdmp.scenes.builtin import get_scene


def main(path: str) -> None:
    torch.set_num_threads(1)
    out = {}
    for robot in ("panda", "jaco"):
        rob = load_robot(robot)
        net, _ = learn_or_load_map(get_scene("divider", robot), progress=False)
        for label, cfg in (("defaults", MorphConfig(device="cpu")),
                           ("no_self_collision", MorphConfig(device="cpu", self_collision=None))):
            m = Morpher(rob, net.eval(), config=cfg)
            for batch in (2000, 4096):
                Q = rob.space.sample_uniform(np.random.default_rng(0), batch)
                m.morph(Q[:256])
                cpu, wall = [], []
                for _ in range(7):
                    t0, c0 = time.perf_counter(), time.thread_time()
                    m.morph(Q)
                    cpu.append(batch / (time.thread_time() - c0))
                    wall.append(batch / (time.perf_counter() - t0))
                r = dict(robot=robot, config=label, batch=batch, steps=m.steps, body_points=m.kin.n_points,
                         cpu_best=max(cpu), cpu_median=float(np.median(cpu)),
                         wall_best=max(wall), wall_median=float(np.median(wall)))
                print(json.dumps(r), flush=True)
                out[f"{robot}/{label}/{batch}"] = r
    with open(path, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
