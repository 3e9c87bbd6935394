"""Batched differentiable forward kinematics in torch, built from the robot's pinocchio model.

The chain comes from ``robot.model`` (``jointPlacements``, joint types and axes, ``parents``): no second
URDF parser. For joint ``j`` with parent ``p``, fixed placement ``M_j = (R0_j, t0_j)`` and joint motion
``X_j(q)``, the world pose is (pinocchio's ``oMi``)::

    oMi_j = oMi_p * M_j * X_j(q_j),   X_j = (Rot(a_j, q_j), 0) revolute,  (I, a_j q_j) prismatic.

Inputs are ``(B, dof)`` *planning* vectors (``robot.space``): continuous joints are angles, which is
the same rotation as pinocchio's (cos, sin) form. Everything is vectorised over ``B``; the only Python
loop runs over the joints of the chain.

**Body points** (what the morph's cost is evaluated on, paper sec. 3.2): a small fixed set of points
rigidly attached to each moving joint, chosen once at construction (``KinematicsConfig.points``):

- ``"mesh"`` (default): the candidate points of every collision geometry attached to the joint
  (``robot.collision_model``; mesh vertices, for primitives their centre, face centres / corners /
  axis ends) are expressed in the joint frame and ``points_per_link`` of them are picked by
  farthest-point sampling (deterministic: it starts from the candidate farthest from their centroid),
  which spreads a few points over the link's extent.
- ``"stencil"``: the authors' runtime stencil, ``+-stencil_offset`` (0.05 m) along x, y and z around
  each moving joint's origin (6 points per link).

The base (joint 0, the universe) is skipped: its points never move, their Jacobian is zero.

Jacobians: everything is differentiable by autograd; :meth:`TorchKinematics.pullback` also computes
``sum_i J_i(q)^T g_i`` in closed form (for a revolute joint ``k`` that is an ancestor of point ``i``,
``dp_i/dq_k = a_k x (p_i - o_k)``, so ``sum_i J_ik^T g_i = a_k . sum_i (p_i - o_k) x g_i``; prismatic:
``a_k . sum_i g_i``), which the morph uses on its hot path (paper eq. 4).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import torch

from .device import resolve_device
from .errors import ConfigurationError, RobotError
from .robots import Robot

log = logging.getLogger(__name__)

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
POINT_MODES = ("mesh", "stencil")


@dataclass(frozen=True)
class KinematicsConfig:
    """How body points are placed on the robot.

    ``points``: ``"mesh"`` (farthest-point samples of the collision geometry) or ``"stencil"`` (the
    authors' 6-point stencil). ``points_per_link``: points per moving joint for ``"mesh"`` (a link with
    fewer candidate points gets all of them; 3 by default: on ``pdmp bench feasibility`` 4 per link
    gave the same panda/divider infeasible ratio at ~1.25x the morph cost). ``stencil_offset``: half-size of the stencil in metres.
    ``links``: restrict points to these joints (joint or link names); ``None`` = every moving joint.
    ``min_lever`` (``"mesh"``, when ``links`` is ``None``): candidate points that lie within this many
    metres of the axis of every joint that moves them (at the middle of the joint limits) are not
    used, and a link left with none gets no points. Such points (the first link of Panda, UR5 and
    Jaco spinning about the vertical base axis, the shoulder end of the upper arm) move less than
    ``min_lever`` metres per radian: their map gradient is mostly the map's error near the robot's
    base and only dilutes the mean cost (the authors' runtime likewise skipped the base link).
    ``0`` keeps every candidate.
    """

    points: str = "mesh"
    points_per_link: int = 3
    stencil_offset: float = 0.05
    links: tuple[str, ...] | None = None
    min_lever: float = 0.15

    def __post_init__(self) -> None:
        if self.points not in POINT_MODES:
            raise ConfigurationError(f"KinematicsConfig.points = {self.points!r}: expected one of {POINT_MODES}")
        if self.points_per_link < 1:
            raise ConfigurationError(f"KinematicsConfig.points_per_link = {self.points_per_link}: must be >= 1")
        if not self.stencil_offset > 0:
            raise ConfigurationError(f"KinematicsConfig.stencil_offset = {self.stencil_offset}: must be > 0")
        if not (np.isfinite(self.min_lever) and self.min_lever >= 0):
            raise ConfigurationError(f"KinematicsConfig.min_lever = {self.min_lever}: must be a finite number >= 0")


@dataclass
class KinState:
    """One forward pass: ``R (B, J, 3, 3)``, ``t (B, J, 3)`` world joint poses (index 0 = universe),
    ``axes (B, J, 3)`` world joint axes (zero for the universe) and ``points (B, P, 3)`` body points."""

    R: torch.Tensor
    t: torch.Tensor
    axes: torch.Tensor
    points: torch.Tensor


def farthest_point_sampling(X: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` points of ``X (N, 3)`` picked greedily to maximise the minimum distance.

    Starts from the point farthest from the centroid (deterministic). Returns all ``N`` if ``k >= N``.
    """
    n = len(X)
    if k >= n:
        return np.arange(n)
    first = int(np.argmax(np.linalg.norm(X - X.mean(0), axis=1)))
    idx = [first]
    d = np.linalg.norm(X - X[first], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(X - X[i], axis=1))
    return np.asarray(idx)


def _geometry_candidates(geom) -> np.ndarray:
    """Candidate surface/centre points of one coal geometry, in the geometry's own frame: ``(N, 3)``."""
    name = type(geom).__name__
    if hasattr(geom, "vertices") and getattr(geom, "num_vertices", 0):
        return np.asarray(geom.vertices(), dtype=float).reshape(-1, 3)
    e = np.eye(3)
    if name == "Box":
        h = np.asarray(geom.halfSide, dtype=float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        return np.vstack([np.zeros((1, 3)), corners, e * h, -e * h])
    if name == "Sphere":
        return np.vstack([np.zeros((1, 3)), e * geom.radius, -e * geom.radius])
    if name in ("Cylinder", "Capsule", "Cone"):
        r, h = float(geom.radius), float(geom.halfLength)
        cap = r if name == "Capsule" else 0.0
        ring = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0]])
        return np.vstack([[0, 0, 0], [0, 0, h + cap], [0, 0, -h - cap], ring + [0, 0, h], ring - [0, 0, h]])
    # Anything else (ellipsoid, convex, height field): the corners of its local bounding box.
    geom.computeLocalAABB()
    lo, hi = np.asarray(geom.aabb_local.min_), np.asarray(geom.aabb_local.max_)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _joint_kind(jm) -> tuple[str, np.ndarray]:
    """``("R"|"P", axis (3,))`` of a 1-DoF pinocchio joint model; RobotError otherwise."""
    short = jm.shortname()
    for prefix, kind in (("JointModelRUB", "R"), ("JointModelR", "R"), ("JointModelP", "P")):
        rest = short[len(prefix):]
        if short.startswith(prefix) and rest in _AXES:
            return kind, np.asarray(_AXES[rest])
    if short in ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned"):
        return "R", np.asarray(jm.extract().axis, dtype=float).reshape(3)
    if short == "JointModelPrismaticUnaligned":
        return "P", np.asarray(jm.extract().axis, dtype=float).reshape(3)
    raise RobotError(f"joint type {short} is not supported by TorchKinematics (1-DoF revolute/prismatic only)")


class TorchKinematics:
    """Batched FK of a :class:`~pdmp.robots.Robot` in torch (CPU or CUDA, float32 or float64).

    ``config`` (alias ``points``, the name in docs/ARCHITECTURE.md) is a :class:`KinematicsConfig`.
    Attributes: ``njoints`` J (pinocchio joints incl. the universe), ``dof``, ``point_joint (P,)``
    pinocchio joint id of each body point, ``point_link`` (P,) link names, ``local_points (P, 3)``
    body points in their joint's frame, ``point_geometry (P,)`` the collision geometry each mesh
    point came from (-1 for the stencil) with ``point_geometry_local (P, 3)`` its coordinates there, ``ancestors (P, dof)`` 1 where planning joint k moves point i.
    """

    def __init__(
        self,
        robot: Robot,
        device: str | torch.device = "auto",
        dtype: torch.dtype = torch.float32,
        config: KinematicsConfig | None = None,
        points: KinematicsConfig | None = None,
    ) -> None:
        self.robot = robot
        self.config = config or points or KinematicsConfig()
        self.device = resolve_device(device)
        self.dtype = dtype
        model = robot.model
        self.njoints = model.njoints
        self.dof = robot.dof
        names = list(robot.space.names)
        kinds, axes, cols, R0, t0 = [], [], [], [], []
        for jid in range(1, model.njoints):
            jm = model.joints[jid]
            if jm.nv != 1:
                raise RobotError(f"joint {model.names[jid]!r} has {jm.nv} DoF: TorchKinematics needs 1-DoF joints")
            kind, axis = _joint_kind(jm)
            if model.names[jid] not in names:
                raise RobotError(f"joint {model.names[jid]!r} is not a planning joint of robot {robot.name!r}")
            kinds.append(kind)
            axes.append(axis / np.linalg.norm(axis))
            cols.append(names.index(model.names[jid]))
            M = model.jointPlacements[jid]
            R0.append(M.rotation.copy())
            t0.append(M.translation.copy())
        self._kinds = kinds
        self._cols = cols
        self._parents = [int(model.parents[j]) for j in range(model.njoints)]
        self._axis_id = [self._aligned_axis(a) for a in axes]
        self._axes_np = np.asarray(axes)
        opts = {"device": self.device, "dtype": dtype}
        self._R0 = torch.as_tensor(np.asarray(R0), **opts)  # (J-1, 3, 3)
        self._t0 = torch.as_tensor(np.asarray(t0), **opts)  # (J-1, 3)
        self._axes = torch.as_tensor(self._axes_np, **opts)  # (J-1, 3) in the joint frame
        # Skew matrices K and K^2 for unaligned revolute axes (Rodrigues: Rot = I + s K + (1 - c) K^2).
        K = np.zeros((len(axes), 3, 3))
        for i, a in enumerate(axes):
            K[i] = [[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]
        self._K = torch.as_tensor(K, **opts)
        self._K2 = self._K @ self._K
        self._build_points()

    @staticmethod
    def _aligned_axis(a: np.ndarray) -> int | None:
        for i in range(3):
            if np.allclose(a, np.eye(3)[i]):
                return i
        return None

    # ---------------------------------------------------------------- body points
    def _link_name(self, jid: int) -> str:
        for f in self.robot.model.frames:
            if f.parentJoint == jid and f.type == pin.FrameType.BODY:
                return f.name
        return self.robot.model.names[jid]

    def _build_points(self) -> None:
        cfg, model = self.config, self.robot.model
        wanted = None
        if cfg.links is not None:
            wanted = set()
            for name in cfg.links:
                jid = self._joint_id_of(name)
                wanted.add(jid)
        pj, pl, lp, pg, pgl = [], [], [], [], []
        for jid in range(1, model.njoints):
            if wanted is not None and jid not in wanted:
                continue
            if cfg.points == "stencil":
                pts = np.vstack([np.eye(3), -np.eye(3)]) * cfg.stencil_offset
                pg += [-1] * len(pts)
                pgl.append(pts)
            else:
                cands, gids, glocal = [], [], []
                for gid, g in enumerate(self.robot.collision_model.geometryObjects):
                    if g.parentJoint != jid:
                        continue
                    c = _geometry_candidates(g.geometry)
                    cands.append(c @ g.placement.rotation.T + g.placement.translation)
                    gids.append(np.full(len(c), gid))
                    glocal.append(c)
                if not cands:
                    log.debug("joint %s has no collision geometry: no body points", model.names[jid])
                    continue
                C, G, L = np.vstack(cands), np.concatenate(gids), np.vstack(glocal)
                _, first = np.unique(C.round(9), axis=0, return_index=True)  # drop duplicate vertices
                first = np.sort(first)
                if wanted is None and cfg.min_lever > 0:
                    first = first[self._levers(jid, C[first]) >= cfg.min_lever]
                    if len(first) == 0:
                        log.debug("joint %s: every candidate within min_lever of its axes, no body points",
                                  model.names[jid])
                        continue
                sel = first[farthest_point_sampling(C[first], cfg.points_per_link)]
                pts = C[sel]
                pg += G[sel].tolist()
                pgl.append(L[sel])
            pj += [jid] * len(pts)
            pl += [self._link_name(jid)] * len(pts)
            lp.append(pts)
        if not lp:
            raise RobotError(f"robot {self.robot.name!r}: no body points (no collision geometry on moving links)")
        self.point_joint = np.asarray(pj, dtype=int)
        self.point_link = tuple(pl)
        # provenance: collision geometry id (-1 for the stencil) and the point in that geometry's frame
        self.point_geometry = np.asarray(pg, dtype=int)
        self.point_geometry_local = np.vstack(pgl)
        self.local_points_np = np.vstack(lp)
        self.local_points = torch.as_tensor(self.local_points_np, device=self.device, dtype=self.dtype)
        self._point_joint_t = torch.as_tensor(self.point_joint, device=self.device)
        anc = np.zeros((len(pj), self.dof))
        for i, jid in enumerate(pj):
            j = jid
            while j > 0:
                anc[i, self._cols[j - 1]] = 1.0
                j = self._parents[j]
        self.ancestors_np = anc
        # (P, J): point i moved by pinocchio joint j (j >= 1), used by the closed-form pullback.
        self._anc_j = self.ancestor_matrix(pj)
        # planning column -> pinocchio joint id (for gathering per-joint sums into (B, dof))
        col_to_jid = np.zeros(self.dof, dtype=int)
        for jid in range(1, self.njoints):
            col_to_jid[self._cols[jid - 1]] = jid
        self._col_to_jid = torch.as_tensor(col_to_jid, device=self.device)
        self._prism_j = torch.as_tensor([False] + [k == "P" for k in self._kinds], device=self.device)
        self._prismatic_cols = torch.as_tensor(
            [self._kinds[j - 1] == "P" for j in col_to_jid], device=self.device, dtype=torch.bool
        )

    def _levers(self, jid: int, X: np.ndarray) -> np.ndarray:
        """Lever arm ``(N,)`` of points ``X (N, 3)`` of joint ``jid``'s frame: the largest distance from
        the axis of any joint that moves them, at the middle of the limits (metres per radian)."""
        if not hasattr(self, "_mid_data"):
            model, sp = self.robot.model, self.robot.space
            self._mid_data = model.createData()
            mid = np.where(sp.continuous, 0.0, 0.5 * (np.asarray(sp.lower) + np.asarray(sp.upper)))
            pin.forwardKinematics(model, self._mid_data, self.robot.to_pin(mid))
        oMi = self._mid_data.oMi
        W = X @ oMi[jid].rotation.T + oMi[jid].translation
        lever, j = np.zeros(len(X)), jid
        while j > 0:
            if self._kinds[j - 1] == "P":
                return np.full(len(X), np.inf)  # a prismatic joint moves points one-for-one
            a = oMi[j].rotation @ self._axes_np[j - 1]
            lever = np.maximum(lever, np.linalg.norm(np.cross(a, W - oMi[j].translation), axis=1))
            j = self._parents[j]
        return lever

    def ancestor_matrix(self, point_joint: Sequence[int] | np.ndarray) -> torch.Tensor:
        """``(S, J)`` 0/1 tensor: point ``i``, rigidly attached to pinocchio joint ``point_joint[i]``,
        is moved by joint ``j >= 1`` (for :meth:`pullback` of points other than the body points)."""
        anc = np.zeros((len(point_joint), self.njoints))
        for i, jid in enumerate(point_joint):
            j = int(jid)
            if not 0 <= j < self.njoints:
                raise RobotError(f"robot {self.robot.name!r}: joint id {j} out of range [0, {self.njoints})")
            while j > 0:
                anc[i, j] = 1.0
                j = self._parents[j]
        return torch.as_tensor(anc, device=self.device, dtype=self.dtype)

    def _joint_id_of(self, name: str) -> int:
        model = self.robot.model
        if model.existJointName(name):
            return int(model.getJointId(name))
        if model.existFrame(name):
            return int(model.frames[model.getFrameId(name)].parentJoint)
        raise RobotError(f"robot {self.robot.name!r}: no joint or link named {name!r}")

    @property
    def n_points(self) -> int:
        return len(self.point_joint)

    @property
    def ancestors(self) -> np.ndarray:
        """``(P, dof)``: 1 where planning joint ``k`` moves body point ``i``."""
        return self.ancestors_np

    # ---------------------------------------------------------------- forward kinematics
    def _as_tensor(self, Q) -> torch.Tensor:
        Q = torch.as_tensor(Q, device=self.device)
        if Q.dtype != self.dtype:
            Q = Q.to(self.dtype)
        if Q.ndim != 2 or Q.shape[1] != self.dof:
            raise ConfigurationError(
                f"TorchKinematics({self.robot.name}): expected (B, {self.dof}) configurations, got {tuple(Q.shape)}"
            )
        return Q

    def forward(self, Q) -> KinState:
        """Joint poses, world axes and body points for ``Q (B, dof)``: a :class:`KinState`."""
        Q = self._as_tensor(Q)
        B = Q.shape[0]
        eye = torch.eye(3, device=self.device, dtype=self.dtype).expand(B, 3, 3)
        zero = torch.zeros(B, 3, device=self.device, dtype=self.dtype)
        Rs, ts, axs = [eye], [zero], [zero]
        for jid in range(1, self.njoints):
            k = jid - 1
            p = self._parents[jid]
            Rp, tp = Rs[p], ts[p]
            A = Rp @ self._R0[k]  # (B, 3, 3): the joint frame before its own motion
            t = tp + Rp @ self._t0[k]
            q = Q[:, self._cols[k]]
            if self._kinds[k] == "R":
                c, s = torch.cos(q)[:, None], torch.sin(q)[:, None]
                ai = self._axis_id[k]
                if ai is not None:
                    # A @ Rot(e_ai, q): rotate the other two columns of A; the axis column is kept.
                    i1, i2 = (ai + 1) % 3, (ai + 2) % 3
                    a1, a2 = A[:, :, i1], A[:, :, i2]
                    cols = [None, None, None]
                    cols[ai] = A[:, :, ai]
                    cols[i1] = c * a1 + s * a2
                    cols[i2] = c * a2 - s * a1
                    R = torch.stack(cols, dim=2)
                    axis_w = A[:, :, ai]
                else:
                    R = A + s[:, :, None] * (A @ self._K[k]) + (1 - c)[:, :, None] * (A @ self._K2[k])
                    axis_w = A @ self._axes[k]
            else:
                axis_w = A @ self._axes[k]
                R = A
                t = t + axis_w * q[:, None]
            Rs.append(R)
            ts.append(t)
            axs.append(axis_w)
        R = torch.stack(Rs, dim=1)  # (B, J, 3, 3)
        t = torch.stack(ts, dim=1)  # (B, J, 3)
        axes = torch.stack(axs, dim=1)  # (B, J, 3)
        points = self._points_from(R, t)
        return KinState(R, t, axes, points)

    def _points_from(self, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        Rp = R[:, self._point_joint_t]  # (B, P, 3, 3)
        return torch.einsum("bpij,pj->bpi", Rp, self.local_points) + t[:, self._point_joint_t]

    def joint_transforms(self, Q) -> tuple[torch.Tensor, torch.Tensor]:
        """World joint poses as ``(R (B, J, 3, 3), t (B, J, 3))``; index = pinocchio joint id (0 = universe)."""
        st = self.forward(Q)
        return st.R, st.t

    def joint_poses(self, Q) -> torch.Tensor:
        """World joint poses ``(B, J, 4, 4)`` (pinocchio ``data.oMi``), index = pinocchio joint id."""
        R, t = self.joint_transforms(Q)
        return _homogeneous(R, t)

    link_poses = joint_poses  # the name in docs/ARCHITECTURE.md

    def frame_poses(self, Q, frames: Sequence[str | int]) -> torch.Tensor:
        """World poses ``(B, F, 4, 4)`` of pinocchio frames (names or ids), like ``data.oMf``."""
        model = self.robot.model
        jids, Rf, tf = [], [], []
        for f in frames:
            if isinstance(f, str):
                if not model.existFrame(f):
                    raise RobotError(f"robot {self.robot.name!r}: no frame {f!r}")
                f = model.getFrameId(f)
            if not 0 <= int(f) < model.nframes:
                raise RobotError(f"robot {self.robot.name!r}: frame id {f} out of range [0, {model.nframes})")
            fr = model.frames[int(f)]
            jids.append(int(fr.parentJoint))
            Rf.append(fr.placement.rotation)
            tf.append(fr.placement.translation)
        R, t = self.joint_transforms(Q)
        idx = torch.as_tensor(jids, device=self.device)
        Rf_t = torch.as_tensor(np.asarray(Rf), device=self.device, dtype=self.dtype)
        tf_t = torch.as_tensor(np.asarray(tf), device=self.device, dtype=self.dtype)
        Rj, tj = R[:, idx], t[:, idx]
        return _homogeneous(Rj @ Rf_t, tj + torch.einsum("bfij,fj->bfi", Rj, tf_t))

    def body_points(self, Q) -> torch.Tensor:
        """Body points in the world ``(B, P, 3)``; ``point_joint``/``point_link`` say where each sits."""
        return self.forward(Q).points

    # ---------------------------------------------------------------- Jacobians
    def pullback(
        self,
        state: KinState,
        G: torch.Tensor,
        points: torch.Tensor | None = None,
        ancestors: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``sum_i J_i(q)^T G_i`` in closed form: ``G (B, P, 3)`` point gradients -> ``(B, dof)``.

        Revolute joint k: ``a_k . (sum_i m_ik p_i x G_i - o_k x sum_i m_ik G_i)``; prismatic:
        ``a_k . sum_i m_ik G_i``, with ``m_ik`` = 1 when joint k moves point i (paper eq. 4).
        By default the points are the body points ``state.points``; other points rigidly attached
        to joints (e.g. self-collision spheres) pass their world positions ``points (B, S, 3)`` and
        ``ancestors`` = :meth:`ancestor_matrix` ``(S, J)`` of their joints.
        """
        if (points is None) != (ancestors is None):
            raise ConfigurationError("TorchKinematics.pullback: pass both points and ancestors, or neither")
        P = state.points if points is None else points
        anc = self._anc_j if ancestors is None else ancestors
        C = torch.einsum("bpk,pj->bjk", torch.cross(P, G, dim=-1), anc)  # (B, J, 3)
        S = torch.einsum("bpk,pj->bjk", G, anc)  # (B, J, 3)
        rot = torch.cross(state.t, S, dim=-1)
        per_joint = torch.where(self._prism_j[None, :, None], S, C - rot)
        gj = (state.axes * per_joint).sum(-1)  # (B, J)
        return gj[:, self._col_to_jid]

    def point_jacobians(self, Q) -> torch.Tensor:
        """Body-point Jacobians ``(B, P, 3, dof)`` in closed form (``a_k x (p_i - o_k)`` / ``a_k``)."""
        st = self.forward(Q)
        a = st.axes[:, self._col_to_jid]  # (B, dof, 3)
        o = st.t[:, self._col_to_jid]  # (B, dof, 3)
        d = st.points[:, :, None, :] - o[:, None]  # (B, P, dof, 3)
        Jr = torch.cross(a[:, None].expand_as(d), d, dim=-1)
        prism = self._prismatic_cols[None, None, :, None]
        J = torch.where(prism, a[:, None].expand_as(d), Jr)
        m = torch.as_tensor(self.ancestors_np, device=self.device, dtype=self.dtype)
        return (J * m[None, :, :, None]).permute(0, 1, 3, 2)


def _homogeneous(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    T = torch.zeros(R.shape[:-2] + (4, 4), device=R.device, dtype=R.dtype)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T
