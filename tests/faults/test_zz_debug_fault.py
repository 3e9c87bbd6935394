import time, zenoh
from faultlib import KEYS, SCENE
from hostile import oversize
def test_dbg(system):
    s = system.session
    for n in (1<<20, 20<<20, 33<<20, 34<<20, 40<<20):
        b = system.fresh_stats("sampler", "s1").rejected.get("on_maps", 0)
        s.put(KEYS.maps(SCENE), oversize(n), congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(2)
        a = system.fresh_stats("sampler", "s1").rejected.get("on_maps", 0)
        print(n >> 20, "MiB ->", a - b)
