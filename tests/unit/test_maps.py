"""Scene map cache: content hash and learn-or-load."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from pdmp.errors import MapError
from pdmp.maps import SensingConfig, learn_or_load_map, map_cache_key, scene_content_hash
from pdmp.occupancy import OccupancyConfig
from pdmp.scenes.model import Obstacle, Pose, Scene

WS = ((-1.0, -1.0, -0.3), (1.2, 1.0, 1.3))
SCENE = Scene("s", (Obstacle("b", "box", (0.3, 0.4, 0.5), Pose((0.6, 0.0, 0.3))),
                    Obstacle("c", "cylinder", (0.1, 0.4), Pose((0.0, 0.6, 0.2)))), WS)
TINY = OccupancyConfig(hidden=(16, 16), epochs=3, device="cpu")
LOWRES = SensingConfig(width=24, height=18, free_per_ray=4)


def test_hash_is_geometry_only():
    h = scene_content_hash(SCENE)
    assert scene_content_hash(replace(SCENE, name="other", robot="jaco", start=(0.0,) * 6)) == h
    moved = replace(SCENE, obstacles=(SCENE.obstacles[0], replace(SCENE.obstacles[1], pose=Pose((0.0, 0.61, 0.2)))))
    assert scene_content_hash(moved) != h
    assert scene_content_hash(replace(SCENE, workspace=((-1, -1, -0.3), (1, 1, 1.3)))) != h
    k = map_cache_key(SCENE, None, LOWRES, TINY)
    assert k == map_cache_key(SCENE, None, LOWRES, replace(TINY, device="cuda"))  # device is not content
    assert k != map_cache_key(SCENE, None, LOWRES, replace(TINY, epochs=4))


def test_learn_then_load_from_cache(tmp_path):
    torch.set_num_threads(1)
    net, meta = learn_or_load_map(SCENE, TINY, LOWRES, cache=tmp_path, progress=False)
    assert meta["cached"] is False and 0.0 <= meta["accuracy"] <= 1.0
    files = list(tmp_path.glob("*.pdmpmap"))
    assert len(files) == 1 and files[0].stem == map_cache_key(SCENE, None, LOWRES, TINY)
    net2, meta2 = learn_or_load_map(replace(SCENE, name="renamed"), TINY, LOWRES, cache=tmp_path, progress=False)
    assert meta2["cached"] is True and meta2["accuracy"] == pytest.approx(meta["accuracy"])
    x = torch.as_tensor(np.random.default_rng(0).uniform(-1, 1, (64, 3)), dtype=torch.float32)
    torch.testing.assert_close(net2.logits(x), net.logits(x))
    # a corrupt cache entry is relearned, not trusted
    files[0].write_bytes(b"not a map")
    _, meta3 = learn_or_load_map(SCENE, TINY, LOWRES, cache=tmp_path, progress=False)
    assert meta3["cached"] is False


def test_empty_scene_has_no_map(tmp_path):
    with pytest.raises(MapError, match="no obstacles"):
        learn_or_load_map(Scene("empty", ()), TINY, LOWRES, cache=tmp_path, progress=False)
