"""Learn or load the occupancy map of a scene, with an on-disk cache.

The cache key is a hash of what the map depends on and nothing else: the scene's *geometry* (the
obstacles' shapes, sizes, poses, mesh file contents and scales, and the workspace box; not the
scene's name, robot or query, so every robot shares one map of a scene), the cameras, the sensing
settings and the training config. Files live under ``$PDMP_CACHE/maps`` (default
``~/.cache/pdmp/maps``) as ``<key>.pdmpmap`` in the :mod:`pdmp.occupancy` format. A cached file that
fails to load is ignored (logged) and the map relearned.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MapError
from .occupancy import OccupancyConfig, OccupancyNet, load_map, save_map, train_occupancy
from .sensing import DepthCamera, default_cameras, simulate_depth

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SensingConfig:
    """Settings of the simulated depth used to learn a scene's map (see :func:`pdmp.sensing.simulate_depth`)."""

    free_per_ray: int = 8
    shell_per_hit: int = 2
    shell_depth: float = 0.02
    width: int = 96
    height: int = 72
    hfov_deg: float = 75.0
    seed: int = 0


def cache_dir() -> Path:
    """``$PDMP_CACHE/maps`` or ``~/.cache/pdmp/maps``."""
    root = os.environ.get("PDMP_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "pdmp") / "maps"


def scene_content_hash(scene) -> str:
    """SHA-256 (hex, 16 chars) of the scene geometry: obstacles (shape, size, pose, mesh bytes, scale),
    in order, and the workspace. Robot-independent: the name, robot, start and goal are left out."""
    h = hashlib.sha256()
    for o in scene.obstacles:
        rec = {"shape": o.shape, "size": [round(float(s), 9) for s in o.size],
               "pos": [round(float(v), 9) for v in o.pose.position],
               "quat": [round(float(v), 9) for v in o.pose.quaternion],
               "scale": [round(float(v), 9) for v in o.scale]}
        h.update(json.dumps(rec, sort_keys=True).encode())
        if o.mesh_path:
            h.update(hashlib.sha256(Path(o.mesh_path).read_bytes()).digest())
    h.update(json.dumps([[round(float(v), 9) for v in b] for b in scene.workspace]).encode())
    return h.hexdigest()[:16]


def map_cache_key(scene, cameras: list[DepthCamera] | None, sensing: SensingConfig, config: OccupancyConfig) -> str:
    if cameras is None:  # hash the default cameras themselves, so a change of the defaults is a new map
        cameras = default_cameras(scene, sensing.width, sensing.height, sensing.hfov_deg)
    cams = [asdict(c) for c in cameras]
    cfg = asdict(config)
    cfg.pop("device", None)  # the device does not change what is learned
    cfg = {k: v for k, v in cfg.items() if v is not None}  # an unset option keeps older keys valid
    extra = json.dumps({"cams": cams, "sensing": asdict(sensing), "train": cfg}, sort_keys=True, default=list)
    return scene_content_hash(scene) + "-" + hashlib.sha256(extra.encode()).hexdigest()[:8]


def learn_scene_map(
    scene,
    config: OccupancyConfig | None = None,
    sensing: SensingConfig | None = None,
    cameras: list[DepthCamera] | None = None,
    progress: bool = True,
) -> tuple[OccupancyNet, dict[str, Any]]:
    """Simulate depth of ``scene`` and train its map. Returns ``(net, meta)``; ``meta`` has the
    TrainReport fields plus ``scene_hash`` and ``n_cameras``."""
    cfg = config or OccupancyConfig()
    sens = sensing or SensingConfig()
    if not scene.obstacles:
        raise MapError(f"scene {scene.name!r} has no obstacles: nothing to map")
    cams = cameras if cameras is not None else default_cameras(scene, sens.width, sens.height, sens.hfov_deg)
    data = simulate_depth(scene, cams, np.random.default_rng(sens.seed), free_per_ray=sens.free_per_ray,
                          shell_per_hit=sens.shell_per_hit, shell_depth=sens.shell_depth)
    net, report = train_occupancy(data, cfg, progress=progress, workspace=scene.workspace)
    meta = report.to_dict()
    meta.pop("history", None)
    meta.update(scene_hash=scene_content_hash(scene), n_cameras=len(cams), scene=scene.name)
    return net, meta


def learn_or_load_map(
    scene,
    config: OccupancyConfig | None = None,
    sensing: SensingConfig | None = None,
    cameras: list[DepthCamera] | None = None,
    cache: bool | str | Path = True,
    progress: bool = True,
) -> tuple[OccupancyNet, dict[str, Any]]:
    """The map of ``scene`` from the cache, else learned (and cached). ``cache``: True for
    :func:`cache_dir`, a directory, or False for no cache. ``meta['cached']`` tells which happened."""
    cfg = config or OccupancyConfig()
    sens = sensing or SensingConfig()
    if cameras is None:  # built once, for the cache key and for learning
        cameras = default_cameras(scene, sens.width, sens.height, sens.hfov_deg)
    path = None
    if cache:
        d = cache_dir() if cache is True else Path(cache)
        path = d / f"{map_cache_key(scene, cameras, sens, cfg)}.pdmpmap"
        if path.is_file():
            try:
                net, meta = load_map(path)
                meta["cached"] = True
                log.info("map of scene %r loaded from cache %s", scene.name, path)
                return net, meta
            except MapError as exc:
                log.warning("ignoring unreadable cached map %s (%s); relearning", path, exc)
    net, meta = learn_scene_map(scene, cfg, sens, cameras, progress)
    if path is not None:
        try:
            save_map(path, net, meta)
        except OSError as exc:
            log.warning("cannot write map cache %s (%s)", path, exc)
    meta["cached"] = False
    return net, meta
