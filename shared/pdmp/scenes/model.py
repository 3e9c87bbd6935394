"""Scene model: primitives (box, sphere, cylinder, capsule) and meshes posed in the robot's base frame.

Sizes follow coal's conventions: box ``size`` = full side lengths (x, y, z); sphere ``(radius,)``;
cylinder and capsule ``(radius, length)`` along the local z axis (capsule length excludes the caps);
mesh ``scale`` (sx, sy, sz). Poses are a position and a unit quaternion (x, y, z, w), as in ROS.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SceneError

SHAPES = ("box", "sphere", "cylinder", "capsule", "mesh")
_NSIZE = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2}


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> 3x3 rotation matrix."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# scene extent bound (metres): far beyond any robot cell, well inside what coal's bounding volumes
# resolve (a sphere at 1e20 m makes coal raise "negative volume" mid-plan)
MAX_EXTENT_M = 1000.0


@dataclass(frozen=True)
class Pose:
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w

    def __post_init__(self) -> None:
        p, q = np.asarray(self.position, float), np.asarray(self.quaternion, float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise SceneError(f"pose position must be 3 finite numbers, got {self.position!r}")
        if np.abs(p).max() > MAX_EXTENT_M:
            raise SceneError(f"pose position {self.position!r} is over {MAX_EXTENT_M:g} m from the origin")
        if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
            raise SceneError(f"pose orientation must be a non-zero quaternion (x, y, z, w), got {self.quaternion!r}")

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform (base <- object)."""
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(self.quaternion)
        T[:3, 3] = self.position
        return T


@dataclass(frozen=True)
class Obstacle:
    name: str
    shape: str
    size: tuple[float, ...] = ()
    pose: Pose = field(default_factory=Pose)
    mesh_path: str | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise SceneError(f"obstacle {self.name!r}: unknown shape {self.shape!r} (one of {', '.join(SHAPES)})")
        if self.shape == "mesh":
            if not self.mesh_path:
                raise SceneError(f"obstacle {self.name!r}: a mesh needs 'mesh' (a file path)")
            if not Path(self.mesh_path).is_file():
                raise SceneError(f"obstacle {self.name!r}: mesh file not found: {self.mesh_path}")
        else:
            n = _NSIZE[self.shape]
            s = np.asarray(self.size, dtype=float)
            if s.shape != (n,) or not np.isfinite(s).all() or (s <= 0).any():
                raise SceneError(
                    f"obstacle {self.name!r}: {self.shape} needs {n} positive size value(s), got {self.size!r}"
                )
            if s.max() > 2 * MAX_EXTENT_M:
                raise SceneError(f"obstacle {self.name!r}: size {self.size!r} is over {2 * MAX_EXTENT_M:g} m")

    def inflated(self, margin: float) -> Obstacle:
        """This obstacle grown by ``margin`` metres on every side (a clearance the checker keeps).

        Box sides grow by ``2 margin`` (its corners then reach ``sqrt(3) margin`` further out than a
        true offset surface: conservative); sphere, cylinder and capsule radii by ``margin``, a
        cylinder's length by ``2 margin``. A mesh has no such closed form: SceneError (the collision
        checker keeps a mesh's margin with coal security margins instead)."""
        if margin == 0:
            return self
        if self.shape == "mesh":
            raise SceneError(f"obstacle {self.name!r}: a clearance margin needs primitive obstacles, this is a mesh")
        m, s = float(margin), self.size
        if self.shape == "box":
            grown = tuple(x + 2 * m for x in s)
        elif self.shape == "sphere":
            grown = (s[0] + m,)
        elif self.shape == "cylinder":
            grown = (s[0] + m, s[1] + 2 * m)
        else:  # capsule: the radius covers the caps too
            grown = (s[0] + m, s[1])
        return dataclasses.replace(self, size=grown)

    def coal_geometry(self):
        """The coal collision geometry in the object's local frame."""
        import coal

        s = self.size
        if self.shape == "box":
            return coal.Box(*s)
        if self.shape == "sphere":
            return coal.Sphere(s[0])
        if self.shape == "cylinder":
            return coal.Cylinder(s[0], s[1])
        if self.shape == "capsule":
            return coal.Capsule(s[0], s[1])
        loader = coal.MeshLoader()
        return loader.load(self.mesh_path, np.asarray(self.scale, dtype=float))

    def trimesh(self):
        """A triangle mesh of the obstacle in the base frame (for ray casting and rendering)."""
        import trimesh

        s = self.size
        if self.shape == "box":
            m = trimesh.creation.box(extents=s)
        elif self.shape == "sphere":
            m = trimesh.creation.icosphere(subdivisions=3, radius=s[0])
        elif self.shape == "cylinder":
            m = trimesh.creation.cylinder(radius=s[0], height=s[1], sections=32)
        elif self.shape == "capsule":
            m = trimesh.creation.capsule(height=s[1], radius=s[0], count=[16, 16])
        else:
            m = trimesh.load(self.mesh_path, force="mesh")
            m.apply_scale(self.scale)
        m.apply_transform(self.pose.matrix())
        return m


@dataclass(frozen=True)
class Scene:
    """A set of obstacles in the robot base frame; optionally a default query for one robot.

    ``workspace`` is the axis-aligned box ``(lower xyz, upper xyz)`` the occupancy map covers.
    """

    name: str
    obstacles: tuple[Obstacle, ...]
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] = ((-1.2, -1.2, -0.2), (1.2, 1.2, 1.4))
    robot: str | None = None
    start: tuple[float, ...] | None = None
    goal: tuple[float, ...] | None = None
    description: str = ""

    def obstacle(self, name: str) -> Obstacle:
        for o in self.obstacles:
            if o.name == name:
                return o
        raise SceneError(f"scene {self.name!r} has no obstacle {name!r}")

    def trimesh(self):
        """All obstacles as one triangle mesh (base frame)."""
        import trimesh

        if not self.obstacles:
            return trimesh.Trimesh()
        return trimesh.util.concatenate([o.trimesh() for o in self.obstacles])
