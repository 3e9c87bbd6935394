"""PDMP-RRT-Connect through the in-process bucket at a chosen epsilon (epsilon 1: every sample prior).

    .venv/bin/python scripts/pdmp_epsilon_check.py EPSILON SCENE [--runs 4] [--budget 10]

With epsilon = 1 the planner draws only prior samples through the same bucket/producer path, so it must
solve like uniform RRT-Connect: a check of the plumbing apart from where the morph moves samples.
"""

from __future__ import annotations

import argparse

import torch
from pdmp.collision import CollisionChecker
from pdmp.inprocess import InProcessConfig, InProcessPDMP, resolve_query
from pdmp.maps import learn_or_load_map
from pdmp.morph import MorphConfig
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("epsilon", type=float)
    ap.add_argument("scene")
    ap.add_argument("--robot", default="jaco")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--budget", type=float, default=10.0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rob = load_robot(args.robot)
    sc = builtin_scene(args.scene, args.robot)
    ch = CollisionChecker(rob, sc)
    net, _ = learn_or_load_map(sc, progress=False)
    s, g = resolve_query(sc, rob, ch, seed=0)
    for seed in range(args.runs):
        cfg = InProcessConfig(planner="rrtc", sampler="pdmp", seed=seed, warmup_s=0.3)
        with InProcessPDMP(rob, sc, net, cfg, checker=ch, morph_config=MorphConfig(epsilon=args.epsilon)) as pd:
            r = pd.plan(s, g, args.budget)
        print(args.epsilon, seed, r.status.value, round(r.time_to_solution, 2), r.samples_morphed,
              r.samples_prior, flush=True)


if __name__ == "__main__":
    main()
