import sys, numpy as np, torch
torch.set_num_threads(1)
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene
from pdmp.maps import learn_or_load_map
from pdmp.morph import MorphConfig
from pdmp.collision import CollisionChecker
from pdmp.inprocess import InProcessConfig, InProcessPDMP, resolve_query
eps = float(sys.argv[1]); scene = sys.argv[2]
rob = load_robot("jaco"); sc = builtin_scene(scene, "jaco"); ch = CollisionChecker(rob, sc)
net, _ = learn_or_load_map(sc, progress=False)
s, g = resolve_query(sc, rob, ch, seed=0)
for seed in range(4):
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", seed=seed, warmup_s=0.3)
    with InProcessPDMP(rob, sc, net, cfg, checker=ch, morph_config=MorphConfig(epsilon=eps)) as pd:
        r = pd.plan(s, g, 10.0)
    print(eps, seed, r.status.value, round(r.time_to_solution, 2), r.samples_morphed, r.samples_prior, flush=True)
