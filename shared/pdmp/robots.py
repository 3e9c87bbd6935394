"""Robots: pinocchio models (kinematics + collision geometry) with their planning joints.

Built-in robots come from example-robot-data (URDF, SRDF and meshes ship with the wheel):

- ``panda``: Franka Emika Panda, 7 arm joints; the two finger joints are locked at a fixed opening
  (``pin.buildReducedModel``). MotionBenchMaker requests give 0.065 m per finger, beyond the URDF's
  0.04 m limit: openings are clamped to the limit (with a log line).
- ``ur5``: Universal Robots UR5, 6 joints.
- ``jaco`` (alias ``kinova``): Kinova Jaco 2 j2s6s200, the paper's 6-DOF arm. Joints 1, 4 and 6 are
  continuous (pinocchio stores them as (cos, sin), nq 9 / nv 6); they are planned as angles in
  [-pi, pi].

Any URDF + SRDF pair works through :func:`load_robot_from_urdf`. Self-collision pairs are all pairs of
the robot's collision geometries minus the SRDF's disabled pairs and minus pairs rigidly attached to
the same joint (their distance never changes) and minus pairs of links adjacent through a joint.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import RobotError
from .space import JointSpace

log = logging.getLogger(__name__)

ROBOT_ALIASES = {"kinova": "jaco", "j2s6s200": "jaco"}
BUILTIN_ROBOTS = ("panda", "ur5", "jaco")

# example-robot-data loader names and the end-effector frame per built-in robot.
_ERD = {
    "panda": ("PandaLoader", "panda_hand"),
    "ur5": ("UR5Loader", "tool0"),
    "jaco": ("KinovaLoader", "j2s6s200_end_effector"),
}
PANDA_FINGER_LIMIT = 0.04


@dataclass(eq=False)
class Robot:
    """A robot model ready for planning.

    ``model``/``collision_model``/``visual_model`` are pinocchio objects whose configuration is the
    *pinocchio* vector (``nq``); planning works on ``space`` (``dof`` values, continuous joints as
    angles). ``to_pin`` / ``from_pin`` convert.
    """

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    space: JointSpace
    ee_frame: str
    urdf_path: str = ""
    srdf_path: str = ""
    locked_joints: dict[str, float] = field(default_factory=dict)
    # per planning joint: index into pinocchio q, and whether it is stored as (cos, sin)
    _idx_q: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), repr=False)
    _is_unbounded: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool), repr=False)

    @property
    def dof(self) -> int:
        return self.space.dof

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.space.names

    @property
    def idx_v(self) -> np.ndarray:
        """``(dof,)`` the velocity index (``nv`` column of a Jacobian, entry of ``model.velocityLimit``) of
        each planning joint: every planning joint has one velocity, continuous ones too."""
        iv = self.__dict__.get("_idx_v_cache")
        if iv is None:
            iv = np.array([self.model.idx_vs[self.model.getJointId(n)] for n in self.joint_names], dtype=int)
            object.__setattr__(self, "_idx_v_cache", iv)
        return iv

    @property
    def self_collision_pairs(self) -> list[tuple[str, str]]:
        gm = self.collision_model
        return [
            (gm.geometryObjects[p.first].name, gm.geometryObjects[p.second].name) for p in gm.collisionPairs
        ]

    def to_pin(self, q: np.ndarray) -> np.ndarray:
        """Planning configuration(s) ``(..., dof)`` -> pinocchio configuration(s) ``(..., nq)``."""
        q = np.asarray(q, dtype=float)
        lay = self._pin_layout()
        if lay is None:  # pinocchio's q is the planning q (no continuous joints, same order)
            return np.array(q, dtype=float)
        uq, perm = lay
        u = q[..., uq]
        # [q, cos(q_u), sin(q_u)] gathered into pinocchio's order in one indexing pass
        return np.concatenate([q, np.cos(u), np.sin(u), np.zeros(q.shape[:-1] + (1,))], axis=-1)[..., perm]

    def _pin_layout(self):
        """Cached layout of :meth:`to_pin`, or None when the map is the identity: ``(continuous
        planning idx (U,), perm (nq,))`` where pinocchio's ``q_pin = [q, cos q_u, sin q_u, 0][perm]``."""
        lay = self.__dict__.get("_pin_layout_cache", False)
        if lay is False:
            u = np.asarray(self._is_unbounded, dtype=bool)
            idx = np.asarray(self._idx_q, dtype=int)
            nq, dof = self.model.nq, len(idx)
            if not u.any() and nq == dof and np.array_equal(idx, np.arange(dof)):
                lay = None
            else:
                uq = np.flatnonzero(u)
                perm = np.full(nq, dof + 2 * len(uq))  # pinocchio entries no planning joint sets: 0
                perm[idx[~u]] = np.flatnonzero(~u)
                perm[idx[u]] = dof + np.arange(len(uq))
                perm[idx[u] + 1] = dof + len(uq) + np.arange(len(uq))
                lay = (uq, perm)
            object.__setattr__(self, "_pin_layout_cache", lay)
        return lay

    def from_pin(self, qp: np.ndarray) -> np.ndarray:
        """Pinocchio configuration(s) ``(..., nq)`` -> planning configuration(s) ``(..., dof)``."""
        qp = np.asarray(qp, dtype=float)
        q = qp[..., self._idx_q].copy()
        u = self._is_unbounded
        if u.any():
            q[..., u] = np.arctan2(qp[..., self._idx_q[u] + 1], qp[..., self._idx_q[u]])
        return q

    def frame_placement(self, q: np.ndarray, frame: str | None = None) -> pin.SE3:
        """World placement of a frame (the end effector by default) at planning configuration ``q``."""
        data = self.model.createData()
        fid = self.model.getFrameId(frame or self.ee_frame)
        pin.framesForwardKinematics(self.model, data, self.to_pin(q))
        return data.oMf[fid].copy()

    def pose_goal(self, q: np.ndarray, frame: str | None = None, orientation: bool = True, **tolerances):
        """The :class:`~pdmp.types.PoseGoal` that configuration ``q`` ``(dof,)`` puts ``frame`` (the end
        effector by default) at: its position and, with ``orientation``, its rotation (``tolerances``:
        ``position_tolerance`` / ``orientation_tolerance``)."""
        from .types import PoseGoal

        xyzq = pin.SE3ToXYZQUAT(self.frame_placement(q, frame))
        return PoseGoal(xyzq[:3], xyzq[3:] if orientation else None, frame=frame or "", **tolerances)


def _planning_joints(model: pin.Model) -> tuple[list[int], list[str]]:
    ids, names = [], []
    for jid in range(1, model.njoints):
        j = model.joints[jid]
        if j.nv == 1:
            ids.append(jid)
            names.append(model.names[jid])
        elif j.nv > 1:
            raise RobotError(f"joint {model.names[jid]!r} has {j.nv} DoF: only 1-DoF joints are supported")
    return ids, names


def _build(
    name: str,
    urdf: str,
    srdf: str | None,
    package_dirs: list[str],
    lock: dict[str, float],
    ee_frame: str | None,
) -> Robot:
    try:
        model, cmodel, vmodel = pin.buildModelsFromUrdf(urdf, package_dirs)
    except (ValueError, RuntimeError, OSError) as exc:
        raise RobotError(f"cannot load URDF {urdf!r}: {exc}") from exc
    if lock:
        ids, q_ref = [], pin.neutral(model)
        for jname, val in lock.items():
            if not model.existJointName(jname):
                raise RobotError(f"robot {name!r}: no joint {jname!r} to lock")
            jid = model.getJointId(jname)
            iq = model.idx_qs[jid]
            lo, hi = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
            if not lo <= val <= hi:
                clamped = float(np.clip(val, lo, hi))
                log.info("robot %s: locked joint %s = %.4g outside [%.4g, %.4g]; clamped to %.4g",
                         name, jname, val, lo, hi, clamped)
                val = clamped
            q_ref[iq] = val
            lock[jname] = float(val)
            ids.append(jid)
        model, (cmodel, vmodel) = pin.buildReducedModel(model, [cmodel, vmodel], ids, q_ref)

    jids, names = _planning_joints(model)
    idx_q = np.array([model.idx_qs[j] for j in jids], dtype=int)
    unb = np.array([model.joints[j].nq == 2 for j in jids], dtype=bool)
    lower = np.array([-np.pi if u else model.lowerPositionLimit[i] for i, u in zip(idx_q, unb, strict=True)])
    upper = np.array([np.pi if u else model.upperPositionLimit[i] for i, u in zip(idx_q, unb, strict=True)])
    if not (np.isfinite(lower).all() and np.isfinite(upper).all()):
        raise RobotError(f"robot {name!r}: every bounded planning joint needs finite limits")

    cmodel.removeAllCollisionPairs()
    cmodel.addAllCollisionPairs()
    if srdf:
        try:
            pin.removeCollisionPairs(model, cmodel, srdf)
        except (ValueError, RuntimeError, OSError) as exc:
            raise RobotError(f"cannot read SRDF {srdf!r}: {exc}") from exc
    # Pairs on one joint never change distance, and links adjacent through a joint touch at it by
    # construction (MoveIt's "Adjacent" rule; the Jaco SRDF lists none): drop both.
    # Copy the indices first: the Python pair objects alias the C++ vector, which shifts on removal.
    for a, b in [(p.first, p.second) for p in cmodel.collisionPairs]:
        j1 = cmodel.geometryObjects[a].parentJoint
        j2 = cmodel.geometryObjects[b].parentJoint
        if j1 == j2 or model.parents[j1] == j2 or model.parents[j2] == j1:
            cmodel.removeCollisionPair(pin.CollisionPair(a, b))

    if ee_frame is None:
        ee_frame = model.frames[model.nframes - 1].name
    elif not model.existFrame(ee_frame):
        raise RobotError(f"robot {name!r}: no frame {ee_frame!r}")
    space = JointSpace(tuple(names), lower, upper, unb.copy())
    return Robot(name, model, cmodel, vmodel, space, ee_frame, urdf, srdf or "", dict(lock), idx_q, unb)


def load_robot(name: str, finger_opening: float = PANDA_FINGER_LIMIT) -> Robot:
    """Load a built-in robot by name (``panda``, ``ur5``, ``jaco``/``kinova``)."""
    key = ROBOT_ALIASES.get(name, name)
    if key not in _ERD:
        raise RobotError(f"unknown robot {name!r}; built-in robots: {', '.join(BUILTIN_ROBOTS)} "
                         "(or load_robot_from_urdf for your own URDF + SRDF)")
    from example_robot_data import robots_loader

    loader_cls = getattr(robots_loader, _ERD[key][0])
    path = loader_cls.path
    urdf_rel = str(Path(path) / loader_cls.urdf_subpath / loader_cls.urdf_filename)
    model_path = robots_loader.getModelPath(urdf_rel)
    urdf = str(Path(model_path) / urdf_rel)
    srdf = str(Path(model_path) / path / loader_cls.srdf_subpath / loader_cls.srdf_filename)
    lock = {}
    if key == "panda":
        lock = {"panda_finger_joint1": finger_opening, "panda_finger_joint2": finger_opening}
    return _build(key, urdf, srdf, [str(Path(model_path) / "../..")], lock, _ERD[key][1])


def load_robot_from_urdf(
    urdf: str | Path,
    srdf: str | Path | None = None,
    package_dirs: list[str] | None = None,
    lock: dict[str, float] | None = None,
    ee_frame: str | None = None,
    name: str | None = None,
) -> Robot:
    """Load any URDF (+ optional SRDF for disabled self-collision pairs). ``lock`` fixes joints at values."""
    urdf = Path(urdf)
    if not urdf.is_file():
        raise RobotError(f"URDF file not found: {urdf}")
    if srdf is not None and not Path(srdf).is_file():
        raise RobotError(f"SRDF file not found: {srdf}")
    dirs = list(package_dirs or []) + [str(urdf.parent), str(urdf.parent.parent)]
    return _build(name or urdf.stem, str(urdf), str(srdf) if srdf else None, dirs, dict(lock or {}), ee_frame)
