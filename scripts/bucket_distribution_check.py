"""Check that the bucket path serves a sound morphed distribution (no duplicates, near-uniform marginals).

    .venv/bin/python scripts/bucket_distribution_check.py [--robot jaco] [--scene divider]

Prints the morph's mean joint displacement, per-joint std of prior vs morphed samples, and the morphed
share and unique count of 3000 samples popped from a bucket filled by a producer thread.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from pdmp.bucket import Bucket, BucketProducer, BucketSampler
from pdmp.maps import learn_or_load_map
from pdmp.morph import MorphConfig, Morpher
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="jaco")
    ap.add_argument("--scene", default="divider")
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--eta", type=float, default=0.02)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rob = load_robot(args.robot)
    net, _ = learn_or_load_map(builtin_scene(args.scene, args.robot), progress=False)
    Q = rob.space.sample_uniform(np.random.default_rng(0), 4000)
    m = Morpher(rob, net, config=MorphConfig(steps=args.steps, eta=args.eta))
    Qm = m.morph(Q)
    d = np.abs(rob.space.difference(Q, Qm))
    print("steps", m.steps, "mean |dq| per joint", d.mean(0).round(3), "max", d.max().round(3))
    print("prior std  ", Q.std(0).round(2))
    print("morphed std", Qm.std(0).round(2))
    b = Bucket(20000, rob.space, np.random.default_rng(1))
    p = BucketProducer(b, m, batch_size=400, seed=3, low_water=True)
    p.start()
    time.sleep(1.0)
    s = BucketSampler(b)
    S, src = zip(*(s.sample() for _ in range(3000)), strict=True)
    p.stop()
    S, src = np.array(S), np.array([int(x) for x in src])
    print("bucket morphed share", src.mean(), "unique rows", len(np.unique(S.round(9), axis=0)), "of", len(S))
    print("bucket std", S.std(0).round(2), "mean", S.mean(0).round(2), "prior mean", Q.mean(0).round(2))


if __name__ == "__main__":
    main()
