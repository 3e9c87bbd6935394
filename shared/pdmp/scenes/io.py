"""The pdmp YAML scene format: ``load_scene(path, robot=None)`` and ``save_scene(scene, path)``.

A scene file is one YAML mapping, every pose in the robot's base frame (metres, z up)::

    name: divider                      # required, a string
    description: a wall on a table     # optional
    workspace:                         # optional: the box the occupancy map covers
      lower: [-1.2, -1.2, -0.2]
      upper: [1.2, 1.2, 1.4]
    obstacles:                         # required, a list (may be empty)
      - name: table                    # required, unique
        shape: box                     # box | sphere | cylinder | capsule | mesh
        size: [1.0, 1.2, 0.05]         # box: full sides x y z; sphere: [r];
                                       # cylinder/capsule: [radius, length] along local z
        position: [0.6, 0.0, -0.03]    # optional, default [0, 0, 0]
        orientation: [0, 0, 0, 1]      # optional quaternion x, y, z, w (ROS order)
      - name: bunny
        shape: mesh
        mesh: meshes/bunny.stl         # STL / OBJ / DAE; relative to the YAML file's folder
        scale: [1, 1, 1]               # optional
        position: [0.5, 0.3, 0.1]
    queries:                           # optional: a default start/goal per robot
      panda:
        start: [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
        goal:  [1.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]

Unknown keys are errors (a typo such as ``postion`` would otherwise be silently ignored). Every
malformed file raises :class:`~pdmp.errors.SceneError` naming the file, the obstacle and the field.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import yaml

from ..errors import SceneError
from .model import _NSIZE, SHAPES, Obstacle, Pose, Scene

_TOP_KEYS = {"name", "description", "workspace", "obstacles", "queries"}
_OBS_KEYS = {"name", "shape", "size", "position", "orientation", "mesh", "scale"}


def _numbers(value: Any, n: int | None, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise SceneError(f"{where}: expected a list of {n if n else 'some'} numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise SceneError(f"{where}: expected {n} numbers, got {len(value)} ({value!r})")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneError(f"{where}: {v!r} is not a number")
        if not math.isfinite(v):
            raise SceneError(f"{where}: {v!r} is not finite")
        out.append(float(v))
    return tuple(out)


def _obstacle(d: Any, i: int, base: Path, where: str) -> Obstacle:
    if not isinstance(d, dict):
        raise SceneError(f"{where}: obstacles[{i}] must be a mapping, got {d!r}")
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}: obstacles[{i}]: 'name' (a non-empty string) is required")
    ow = f"{where}: obstacle {name!r}"
    unknown = set(d) - _OBS_KEYS
    if unknown:
        raise SceneError(f"{ow}: unknown field(s) {', '.join(sorted(map(str, unknown)))} "
                         f"(allowed: {', '.join(sorted(_OBS_KEYS))})")
    shape = d.get("shape")
    if shape not in SHAPES:
        raise SceneError(f"{ow}: field 'shape' must be one of {', '.join(SHAPES)}, got {shape!r}")
    pos = _numbers(d.get("position", [0.0, 0.0, 0.0]), 3, f"{ow}: field 'position'")
    quat = _numbers(d.get("orientation", [0.0, 0.0, 0.0, 1.0]), 4, f"{ow}: field 'orientation'")
    if math.sqrt(sum(q * q for q in quat)) < 1e-9:
        raise SceneError(f"{ow}: field 'orientation' is a zero quaternion")
    mesh_path, scale, size = None, (1.0, 1.0, 1.0), ()
    if shape == "mesh":
        mesh = d.get("mesh")
        if not isinstance(mesh, str) or not mesh:
            raise SceneError(f"{ow}: field 'mesh' (a file path) is required for shape mesh")
        p = Path(mesh).expanduser()
        mesh_path = str(p if p.is_absolute() else (base / p))
        if not Path(mesh_path).is_file():
            raise SceneError(f"{ow}: field 'mesh': file not found: {mesh_path}")
        scale = _numbers(d.get("scale", [1.0, 1.0, 1.0]), 3, f"{ow}: field 'scale'")
        if any(s <= 0 for s in scale):
            raise SceneError(f"{ow}: field 'scale' must be positive, got {list(scale)}")
    else:
        if "size" not in d:
            raise SceneError(f"{ow}: field 'size' is required for shape {shape}")
        size = _numbers(d["size"], _NSIZE[shape], f"{ow}: field 'size'")
        if any(s <= 0 for s in size):
            raise SceneError(f"{ow}: field 'size' must be positive, got {list(size)}")
    try:
        return Obstacle(name, shape, size, Pose(pos, quat), mesh_path, scale)
    except SceneError as exc:
        raise SceneError(f"{ow}: {exc}") from None


def _robot_name(robot: Any) -> str | None:
    if robot is None or isinstance(robot, str):
        return robot
    return getattr(robot, "name", None)


def scene_from_dict(doc: Any, where: str = "<scene>", base: Path | None = None, robot: Any = None) -> Scene:
    """Build a Scene from a parsed YAML document (see the module docstring). ``robot``: name or Robot."""
    base = base or Path.cwd()
    if not isinstance(doc, dict):
        raise SceneError(f"{where}: expected a mapping at the top level, got {type(doc).__name__}")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise SceneError(f"{where}: unknown top-level field(s) {', '.join(sorted(map(str, unknown)))} "
                         f"(allowed: {', '.join(sorted(_TOP_KEYS))})")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}: field 'name' (a non-empty string) is required")
    desc = doc.get("description", "")
    if not isinstance(desc, str):
        raise SceneError(f"{where}: field 'description' must be a string")
    kw: dict[str, Any] = {}
    if "workspace" in doc:
        ws = doc["workspace"]
        if not isinstance(ws, dict) or set(ws) != {"lower", "upper"}:
            raise SceneError(f"{where}: field 'workspace' must be a mapping with 'lower' and 'upper'")
        lo = _numbers(ws["lower"], 3, f"{where}: field 'workspace.lower'")
        hi = _numbers(ws["upper"], 3, f"{where}: field 'workspace.upper'")
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise SceneError(f"{where}: field 'workspace': lower {list(lo)} must be below upper {list(hi)}")
        kw["workspace"] = (lo, hi)
    if "obstacles" not in doc:
        raise SceneError(f"{where}: field 'obstacles' (a list, possibly empty) is required")
    obs_list = doc["obstacles"] if doc["obstacles"] is not None else []
    if not isinstance(obs_list, list):
        raise SceneError(f"{where}: field 'obstacles' must be a list")
    obstacles = [_obstacle(d, i, base, where) for i, d in enumerate(obs_list)]
    seen: set[str] = set()
    for o in obstacles:
        if o.name in seen:
            raise SceneError(f"{where}: obstacle name {o.name!r} appears twice")
        seen.add(o.name)

    queries = doc.get("queries") or {}
    if not isinstance(queries, dict):
        raise SceneError(f"{where}: field 'queries' must be a mapping robot -> {{start, goal}}")
    rname = _robot_name(robot)
    parsed = {}
    for r, qd in queries.items():
        qw = f"{where}: queries.{r}"
        if not isinstance(qd, dict) or set(qd) != {"start", "goal"}:
            raise SceneError(f"{qw}: needs exactly 'start' and 'goal'")
        parsed[str(r)] = (_numbers(qd["start"], None, f"{qw}.start"), _numbers(qd["goal"], None, f"{qw}.goal"))
    if rname is None and len(parsed) == 1:
        rname = next(iter(parsed))
    if rname is not None and rname in parsed:
        start, goal = parsed[rname]
        space = getattr(robot, "space", None)
        if space is not None:
            for what, q in (("start", start), ("goal", goal)):
                if len(q) != space.dof:
                    raise SceneError(
                        f"{where}: queries.{rname}.{what}: expected {space.dof} joint values "
                        f"({', '.join(space.names)}), got {len(q)}"
                    )
        kw.update(robot=rname, start=start, goal=goal)
    elif rname is not None:
        kw.update(robot=rname)
    return Scene(name, tuple(obstacles), description=desc, **kw)


def load_scene(path: str | Path, robot: Any = None) -> Scene:
    """Read a pdmp YAML scene. ``robot`` (a name or a Robot) selects its query as start/goal."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read scene file ({exc.strerror or exc})") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SceneError(f"{path}: not valid YAML ({exc})") from None
    return scene_from_dict(doc, str(path), path.parent, robot)


def scene_to_dict(scene: Scene, base: Path | None = None) -> dict[str, Any]:
    """The YAML document of a scene; mesh paths relative to ``base`` when below it."""
    obstacles = []
    for o in scene.obstacles:
        d: dict[str, Any] = {"name": o.name, "shape": o.shape}
        if o.shape == "mesh":
            mp = Path(o.mesh_path).resolve()
            if base is not None:
                try:
                    mp = Path(os.path.relpath(mp, Path(base).resolve()))
                except ValueError:  # other drive (Windows)
                    pass
            d["mesh"] = str(mp)
            d["scale"] = [float(s) for s in o.scale]
        else:
            d["size"] = [float(s) for s in o.size]
        d["position"] = [float(v) for v in o.pose.position]
        d["orientation"] = [float(v) for v in o.pose.quaternion]
        obstacles.append(d)
    doc: dict[str, Any] = {"name": scene.name}
    if scene.description:
        doc["description"] = scene.description
    doc["workspace"] = {"lower": [float(v) for v in scene.workspace[0]],
                        "upper": [float(v) for v in scene.workspace[1]]}
    doc["obstacles"] = obstacles
    if scene.robot and scene.start is not None and scene.goal is not None:
        doc["queries"] = {scene.robot: {"start": [float(v) for v in scene.start],
                                        "goal": [float(v) for v in scene.goal]}}
    return doc


def save_scene(scene: Scene, path: str | Path) -> Path:
    """Write ``scene`` as pdmp YAML (floats at full precision: ``load_scene`` gives it back exactly)."""
    path = Path(path)
    doc = scene_to_dict(scene, path.parent)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return path
