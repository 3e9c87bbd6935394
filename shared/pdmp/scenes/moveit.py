"""MoveIt ``PlanningScene`` + ``MotionPlanRequest`` YAML (the MotionBenchMaker format) -> pdmp problems.

Scene file: ``world.collision_objects[*]`` with ``id``, ``primitives`` (``type`` and ``dimensions``)
and ``primitive_poses`` (``position``, ``orientation`` as x, y, z, w), optionally an object ``pose``
that the primitive poses are relative to (newer MoveIt). MoveIt's shape dimensions:

- ``box``: ``[x, y, z]`` full side lengths (same as coal);
- ``sphere``: ``[radius]``;
- ``cylinder``: ``[length, radius]`` -> coal's ``(radius, length)``;
- ``cone``: not supported (SceneError).

An object with several primitives becomes several obstacles ``<id>_<k>``. Everything else in the
scene message (robot state, allowed-collision matrix, ...) is ignored: self-collision follows the
robot's SRDF, and base-vs-obstacle contact is handled by the checker.

Request file: ``start_state.joint_state`` (``name``, ``position``) and
``goal_constraints[0].joint_constraints`` (``joint_name``, ``position``). Only the robot's planning
joints are read; other joints (the Panda fingers at 0.065 m, beyond the 0.04 m URDF limit, held at the
robot's locked opening) are ignored.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..errors import SceneError
from ..robots import Robot
from .model import Obstacle, Pose, Scene, quat_to_matrix

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MoveItProblem:
    """One planning problem: the scene (start/goal set on it too) and the planning-joint start/goal."""

    name: str
    scene: Scene
    start: np.ndarray
    goal: np.ndarray


def _read_yaml(path: Path) -> dict:
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except OSError as exc:
        raise SceneError(f"{path}: cannot read ({exc})") from None
    except yaml.YAMLError as exc:
        raise SceneError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise SceneError(f"{path}: expected a YAML mapping at the top level")
    return doc


def _vec(value, n: int, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SceneError(f"{where}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise SceneError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


def _pose(d, where: str) -> np.ndarray:
    """MoveIt ``geometry_msgs/Pose`` dict -> 4x4."""
    if not isinstance(d, dict):
        raise SceneError(f"{where}: expected a pose mapping with position and orientation, got {d!r}")
    T = np.eye(4)
    T[:3, 3] = _vec(d.get("position", [0, 0, 0]), 3, f"{where}.position")
    q = _vec(d.get("orientation", [0, 0, 0, 1]), 4, f"{where}.orientation")
    if np.linalg.norm(q) < 1e-9:
        raise SceneError(f"{where}.orientation: zero quaternion")
    T[:3, :3] = quat_to_matrix(q)
    return T


def _matrix_to_pose(T: np.ndarray) -> Pose:
    import pinocchio as pin

    quat = pin.Quaternion(T[:3, :3].copy()).coeffs()  # x, y, z, w
    return Pose(tuple(float(v) for v in T[:3, 3]), tuple(float(v) for v in quat))


def load_planning_scene(path: str | Path, name: str | None = None) -> Scene:
    """Read the obstacles of a MoveIt ``PlanningScene`` YAML file."""
    path = Path(path)
    doc = _read_yaml(path)
    objs = (doc.get("world") or {}).get("collision_objects") or []
    if not isinstance(objs, list):
        raise SceneError(f"{path}: world.collision_objects must be a list")
    obstacles: list[Obstacle] = []
    for i, obj in enumerate(objs):
        if not isinstance(obj, dict):
            raise SceneError(f"{path}: collision_objects[{i}] is not a mapping")
        oid = str(obj.get("id") or f"object{i}")
        where = f"{path}: object {oid!r}"
        T_obj = _pose(obj["pose"], f"{where} pose") if "pose" in obj else np.eye(4)
        prims = obj.get("primitives") or []
        poses = obj.get("primitive_poses") or []
        if len(prims) != len(poses):
            raise SceneError(f"{where}: {len(prims)} primitives but {len(poses)} primitive_poses")
        if obj.get("meshes"):
            raise SceneError(f"{where}: mesh collision objects are not supported by this loader")
        for k, (prim, pose) in enumerate(zip(prims, poses, strict=True)):
            pname = oid if len(prims) == 1 else f"{oid}_{k}"
            pw = f"{where} primitive {k}"
            if not isinstance(prim, dict) or "type" not in prim or "dimensions" not in prim:
                raise SceneError(f"{pw}: needs 'type' and 'dimensions'")
            typ = str(prim["type"]).lower()
            dims = prim["dimensions"]
            if typ == "box":
                size = tuple(_vec(dims, 3, f"{pw} dimensions"))
            elif typ == "sphere":
                size = tuple(_vec(dims, 1, f"{pw} dimensions"))
            elif typ == "cylinder":
                length, radius = _vec(dims, 2, f"{pw} dimensions")
                size = (radius, length)  # MoveIt [length, radius] -> coal (radius, length)
            else:
                raise SceneError(f"{pw}: unsupported primitive type {typ!r} (box, sphere, cylinder)")
            T = T_obj @ _pose(pose, f"{pw} pose")
            try:
                obstacles.append(Obstacle(pname, typ, tuple(float(s) for s in size), _matrix_to_pose(T)))
            except SceneError as exc:
                raise SceneError(f"{pw}: {exc}") from None
    names = [o.name for o in obstacles]
    if len(set(names)) != len(names):
        raise SceneError(f"{path}: duplicate obstacle names")
    ws = doc.get("workspace_parameters")
    workspace = Scene.__dataclass_fields__["workspace"].default
    if isinstance(ws, dict) and "min_corner" in ws and "max_corner" in ws:
        workspace = (
            tuple(float(v) for v in _vec(ws["min_corner"], 3, f"{path}: workspace min_corner")),
            tuple(float(v) for v in _vec(ws["max_corner"], 3, f"{path}: workspace max_corner")),
        )
    return Scene(name or path.stem, tuple(obstacles), workspace=workspace)


def read_request(path: str | Path, robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Planning-joint start and goal ``(dof,)`` of a MoveIt ``MotionPlanRequest`` YAML file."""
    path = Path(path)
    doc = _read_yaml(path)
    names = robot.space.names
    try:
        js = doc["start_state"]["joint_state"]
        start_map = dict(zip(js["name"], js["position"], strict=True))
    except (KeyError, TypeError, ValueError) as exc:
        raise SceneError(f"{path}: start_state.joint_state needs matching 'name' and 'position' ({exc})") from None
    try:
        jcs = doc["goal_constraints"][0]["joint_constraints"]
        goal_map = {jc["joint_name"]: jc["position"] for jc in jcs}
    except (KeyError, TypeError, IndexError) as exc:
        raise SceneError(f"{path}: goal_constraints[0].joint_constraints missing or malformed ({exc})") from None
    out = []
    for what, m in (("start_state", start_map), ("goal_constraints", goal_map)):
        missing = [n for n in names if n not in m]
        if missing:
            raise SceneError(f"{path}: {what} lacks planning joint(s) {', '.join(missing)}")
        q = _vec([m[n] for n in names], len(names), f"{path}: {what}")
        out.append(robot.space.normalize(q))
    return out[0], out[1]


def load_moveit_problem(
    scene_yaml: str | Path, request_yaml: str | Path, robot: Robot, name: str | None = None
) -> MoveItProblem:
    """Load one MotionBenchMaker problem: obstacles from ``scene_yaml``, start/goal from ``request_yaml``."""
    scene_yaml, request_yaml = Path(scene_yaml), Path(request_yaml)
    name = name or f"{scene_yaml.parent.name}/{scene_yaml.stem}"
    start, goal = read_request(request_yaml, robot)
    base = load_planning_scene(scene_yaml, name)
    scene = Scene(
        name, base.obstacles, base.workspace, robot.name,
        tuple(float(v) for v in start), tuple(float(v) for v in goal),
        description=f"MotionBenchMaker {scene_yaml} + {request_yaml.name}",
    )
    return MoveItProblem(name, scene, start, goal)


_NUM = re.compile(r"scene(\d+)\.ya?ml$")


def _set_problems(folder: Path, robot: Robot) -> list[MoveItProblem]:
    problems = []
    for sp in sorted(folder.iterdir()):
        m = _NUM.search(sp.name)
        if not m:
            continue
        rp = folder / f"request{m.group(1)}{sp.suffix}"
        if not rp.is_file():
            raise SceneError(f"{sp}: no matching request file {rp.name}")
        problems.append(load_moveit_problem(sp, rp, robot, f"{folder.name}/{m.group(1)}"))
    return problems


def iter_problem_sets(directory: str | Path, robot: Robot | None = None) -> Iterator[tuple[str, list[MoveItProblem]]]:
    """Yield ``(set_name, problems)`` for a folder of set folders, or for one set folder.

    A set folder holds ``sceneNNNN.yaml`` / ``requestNNNN.yaml`` pairs. ``robot`` defaults to the Panda.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise SceneError(f"problem folder not found: {directory}")
    if robot is None:
        from ..robots import load_robot

        robot = load_robot("panda")
    if any(_NUM.search(p.name) for p in directory.iterdir()):
        yield directory.name, _set_problems(directory, robot)
        return
    found = False
    for sub in sorted(p for p in directory.iterdir() if p.is_dir()):
        if any(_NUM.search(p.name) for p in sub.iterdir()):
            found = True
            yield sub.name, _set_problems(sub, robot)
    if not found:
        raise SceneError(f"{directory}: no sceneNNNN.yaml files here or in its sub-folders")
