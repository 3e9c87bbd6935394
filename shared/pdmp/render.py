"""Static PNG renderings of a scene with the robot at some configurations (matplotlib, Agg backend).

Two panels: a perspective view from the front-left and a top view. Obstacles are drawn grey and
translucent; the robot's collision geometry is drawn once per configuration, in its own colour.
Meshes with many triangles (the Jaco's links have 2k-45k) are drawn as their convex hull so the
figure stays light to draw and to read; the exact checker still uses the full meshes.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from .robots import Robot
from .scenes.model import Scene

log = logging.getLogger(__name__)

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink")
MAX_FACES = 1500  # meshes above this many triangles are drawn as their convex hull


@lru_cache(maxsize=256)
def _bvh_mesh(key: int, geometry):
    """A trimesh of a coal BVH model (its vertices and triangles; the hull when it is large)."""
    import trimesh

    V = np.asarray(geometry.vertices(), dtype=float).reshape(-1, 3)
    if geometry.num_tris > MAX_FACES:
        return trimesh.Trimesh(V).convex_hull
    F = np.array([[t[0], t[1], t[2]] for t in (geometry.tri_indices(i) for i in range(geometry.num_tris))])
    return trimesh.Trimesh(V, F, process=False)


def _geometry_mesh(go: pin.GeometryObject):
    """A trimesh of one pinocchio geometry object in its local frame, or None."""
    import coal
    import trimesh

    g = go.geometry
    if isinstance(g, coal.Box):
        return trimesh.creation.box(extents=2.0 * np.asarray(g.halfSide))
    if isinstance(g, coal.Sphere):
        return trimesh.creation.icosphere(subdivisions=2, radius=g.radius)
    if isinstance(g, coal.Cylinder):
        return trimesh.creation.cylinder(radius=g.radius, height=2.0 * g.halfLength, sections=16)
    if isinstance(g, coal.Capsule):
        return trimesh.creation.capsule(height=2.0 * g.halfLength, radius=g.radius, count=[8, 8])
    if hasattr(g, "vertices") and hasattr(g, "num_tris") and g.num_tris > 0:
        # coal already holds the (scaled) mesh: no second mesh loader (DAE needs pycollada in trimesh)
        return _bvh_mesh(id(g), g)
    log.debug("render: skipping geometry %s (no drawable shape)", go.name)
    return None


def robot_meshes(robot: Robot, q: np.ndarray) -> list:
    """World-frame trimeshes of the robot's collision geometry at planning configuration ``q``."""
    data = robot.model.createData()
    gm = robot.collision_model
    gd = pin.GeometryData(gm)
    pin.forwardKinematics(robot.model, data, robot.to_pin(np.asarray(q, dtype=float)))
    pin.updateGeometryPlacements(robot.model, data, gm, gd)
    out = []
    for k, go in enumerate(gm.geometryObjects):
        m = _geometry_mesh(go)
        if m is None:
            continue
        m = m.copy()
        m.apply_transform(gd.oMg[k].homogeneous)
        out.append(m)
    return out


def render_scene_png(
    robot: Robot,
    scene: Scene,
    configs: Sequence[tuple[str, np.ndarray]],
    path: str | Path,
    title: str | None = None,
    dpi: int = 110,
) -> Path:
    """Write a PNG of ``scene`` with ``robot`` drawn at each ``(label, q)`` of ``configs``.

    ``q`` are planning configurations ``(dof,)``. Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    path = Path(path)
    obstacles = [o.trimesh() for o in scene.obstacles]
    robots = [(label, robot_meshes(robot, q)) for label, q in configs]

    allv = [m.vertices for m in obstacles] + [m.vertices for _, ms in robots for m in ms]
    if allv:
        V = np.concatenate(allv)
        lo, hi = V.min(0), V.max(0)
    else:
        lo, hi = np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])
    lo, hi = lo - 0.05, hi + 0.05

    fig = plt.figure(figsize=(13, 6.2))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    # One collection for everything: mplot3d depth-sorts faces within a collection, not across.
    tris, face_rgba, top, top_rgba = [], [], [], []
    grey = to_rgba("0.55")
    for m in obstacles:
        tris.append(m.vertices[m.faces])
        face_rgba.append(np.tile((*grey[:3], 0.2), (len(m.faces), 1)))
        top.append(m.vertices[m.faces][:, :, :2])
        top_rgba.append(np.tile((*grey[:3], 0.15), (len(m.faces), 1)))
    handles = [Patch(facecolor="0.55", alpha=0.4, label="obstacles")]
    for i, (label, ms) in enumerate(robots):
        c = to_rgba(_COLORS[i % len(_COLORS)])
        for m in ms:
            tris.append(m.vertices[m.faces])
            face_rgba.append(np.tile((*c[:3], 0.6), (len(m.faces), 1)))
            top.append(m.vertices[m.faces][:, :, :2])
            top_rgba.append(np.tile((*c[:3], 0.3), (len(m.faces), 1)))
        handles.append(Patch(facecolor=c, alpha=0.7, label=label))
    if tris:
        ax3.add_collection3d(Poly3DCollection(np.concatenate(tris), facecolors=np.concatenate(face_rgba),
                                              edgecolors="none"))
        ax2.add_collection(PolyCollection(np.concatenate(top), facecolors=np.concatenate(top_rgba),
                                          edgecolors="none"))

    ax3.set_xlim(lo[0], hi[0])
    ax3.set_ylim(lo[1], hi[1])
    ax3.set_zlim(lo[2], hi[2])
    ax3.set_box_aspect(tuple(hi - lo))
    ax3.view_init(elev=30, azim=-125)  # from behind the base, to the right: the robot in front
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("perspective")
    ax2.set_xlim(lo[0], hi[0])
    ax2.set_ylim(lo[1], hi[1])
    ax2.set_aspect("equal")
    ax2.grid(True, alpha=0.3)
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view")
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    fig.suptitle(title or f"{scene.name} - {robot.name}")
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
