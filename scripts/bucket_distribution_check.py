import numpy as np, torch, time
torch.set_num_threads(1)
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene
from pdmp.maps import learn_or_load_map
from pdmp.morph import Morpher, MorphConfig
from pdmp.bucket import Bucket, BucketProducer, BucketSampler
rob = load_robot("jaco"); sc = builtin_scene("divider", "jaco")
net, meta = learn_or_load_map(sc, progress=False)
rng = np.random.default_rng(0)
Q = rob.space.sample_uniform(rng, 4000)
m = Morpher(rob, net, config=MorphConfig(steps=2, eta=0.02))
Qm = m.morph(Q)
d = rob.space.difference(Q, Qm)
print("steps", m.steps, "mean |dq| per joint", np.abs(d).mean(0).round(3), "max", np.abs(d).max().round(3))
print("uniform std", Q.std(0).round(2)); print("morphed std", Qm.std(0).round(2))
b = Bucket(20000, rob.space, np.random.default_rng(1))
p = BucketProducer(b, m, batch_size=400, seed=3, low_water=True); p.start(); time.sleep(1.0)
s = BucketSampler(b)
S = []; src = []
for i in range(3000):
    q, so = s.sample(); S.append(q); src.append(int(so))
p.stop()
S = np.array(S); src = np.array(src)
print("bucket morphed share", src.mean(), "unique rows", len(np.unique(S.round(9), axis=0)), "of", len(S))
print("bucket std", S.std(0).round(2), "mean", S.mean(0).round(2))
print("uniform mean", Q.mean(0).round(2))
