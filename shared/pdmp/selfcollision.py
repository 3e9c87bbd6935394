"""A smooth self-collision cost on a sphere model of the robot (our addition to the paper's morph).

The occupancy map only knows the scene, so the paper's cost (sec. 3.2, eq. 3-4) cannot move a
sample out of a *self*-collision; on the uniform prior about 7 % of Panda and 8 % of Jaco samples
self-collide, a floor the map term leaves in place. This term adds a smooth repulsion between
links that the robot's SRDF lets collide, in the same "user specified bias" form the paper allows
(sec. 3.2): a cost on body points pulled back to joint space by ``J^T``.

Sphere model. Each moving link's collision geometry (pinocchio ``collision_model``: mesh
vertices, primitive corners) is expressed in its joint frame and split into ``spheres_per_link``
clusters by k-means (Lloyd iterations from a farthest-point start, deterministic); each cluster
becomes a sphere at its centroid ``c_s`` with radius ``r_s`` = the ``radius_quantile`` quantile of its
points' distances to the centroid, times ``radius_scale``.

Cost. For the sphere pairs ``(a, b)`` of the geometry pairs in ``robot.collision_model.collisionPairs``
(the SRDF has already dropped adjacent and never-colliding links)::

    c_self(q) = w * sum_(a,b) 0.5 * relu(r_a + r_b + margin - |c_a(q) - c_b(q)|)^2,

a squared hinge: zero and flat once the spheres are ``margin`` apart, C^1 everywhere (its Hessian jumps
at contact only). Point gradient: with ``h = relu(...)`` and ``u = (c_a - c_b) / |c_a - c_b|``,
``dc/dc_a = -w h u`` and ``dc/dc_b = +w h u``; the joint gradient is ``sum_s J_s(q)^T dc/dc_s``
(:meth:`pdmp.kinematics.TorchKinematics.pullback`, as for the map term, paper eq. 4).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from .errors import ConfigurationError, RobotError
from .kinematics import KinState, TorchKinematics, _geometry_candidates, farthest_point_sampling

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SelfCollisionConfig:
    """Settings of the self-collision term.

    ``weight`` w of the cost (joint-space gradient ``w * depth * J^T u``; at the morph's ``eta`` a
    step of ``eta * w * depth`` metres-per-metre of lever arm); ``spheres_per_link`` k-means
    spheres per moving link; ``radius_quantile`` quantile of cluster-point distances taken as the
    radius (1 = the farthest point: conservative); ``radius_scale`` multiplies it; ``margin`` metres
    of clearance below which the hinge starts; ``lloyd_iters`` k-means iterations. Sphere pairs that
    overlap in more than ``max_overlap`` of ``calibration_samples`` uniform configurations (drawn with
    ``calibration_seed``) are dropped: spheres are coarse, and links that sit close along the chain
    (Panda links 5 and 7) would otherwise repel almost everywhere.
    """

    weight: float = 3000.0
    spheres_per_link: int = 3
    radius_quantile: float = 0.8
    radius_scale: float = 1.0
    margin: float = 0.0
    lloyd_iters: int = 20
    max_overlap: float = 0.2
    calibration_samples: int = 2000
    calibration_seed: int = 0

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> ConfigurationError:
            return ConfigurationError(f"SelfCollisionConfig.{field} = {getattr(self, field)!r}: {why}")

        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise bad("weight", "must be a finite number >= 0")
        if self.spheres_per_link < 1:
            raise bad("spheres_per_link", "must be >= 1")
        if not 0.0 < self.radius_quantile <= 1.0:
            raise bad("radius_quantile", "must be in (0, 1]")
        if not self.radius_scale > 0:
            raise bad("radius_scale", "must be > 0")
        if not np.isfinite(self.margin):
            raise bad("margin", "must be finite")
        if self.lloyd_iters < 0:
            raise bad("lloyd_iters", "must be >= 0")
        if not 0.0 < self.max_overlap <= 1.0:
            raise bad("max_overlap", "must be in (0, 1]")
        if self.calibration_samples < 1:
            raise bad("calibration_samples", "must be >= 1")


def kmeans_spheres(X: np.ndarray, k: int, iters: int, quantile: float) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic k-means of ``X (N, 3)`` from a farthest-point start -> ``(centres (k', 3), radii (k',))``.

    ``k' = min(k, N)``; empty clusters are dropped. Radius = ``quantile`` of the members' distances.
    """
    C = X[farthest_point_sampling(X, k)].copy()
    for _ in range(iters):
        lab = np.argmin(((X[:, None] - C[None]) ** 2).sum(-1), axis=1)
        C_new = np.array([X[lab == j].mean(0) if np.any(lab == j) else C[j] for j in range(len(C))])
        if np.allclose(C_new, C):
            break
        C = C_new
    lab = np.argmin(((X[:, None] - C[None]) ** 2).sum(-1), axis=1)
    keep = [j for j in range(len(C)) if np.any(lab == j)]
    radii = np.array([np.quantile(np.linalg.norm(X[lab == j] - C[j], axis=1), quantile) for j in keep])
    return C[keep], radii


class SelfCollisionCost:
    """The sphere-model self-collision cost of the module docstring, batched in torch.

    Built from ``kinematics`` (its robot, device and dtype). Attributes: ``sphere_joint (S,)``
    pinocchio joint of each sphere, ``local_centres (S, 3)`` in that joint's frame, ``radii (S,)``,
    ``pairs (K, 2)`` sphere index pairs, ``ancestors (S, J)`` for the pullback.
    """

    def __init__(self, kinematics: TorchKinematics, config: SelfCollisionConfig | None = None) -> None:
        self.kin = kinematics
        self.config = cfg = config or SelfCollisionConfig()
        robot = kinematics.robot
        gm = robot.collision_model
        joint_pairs = set()
        for p in gm.collisionPairs:
            a = int(gm.geometryObjects[p.first].parentJoint)
            b = int(gm.geometryObjects[p.second].parentJoint)
            if a != b:
                joint_pairs.add((min(a, b), max(a, b)))
        if not joint_pairs:
            raise RobotError(f"robot {robot.name!r}: no collision pairs between links, no self-collision term")
        joints = sorted({j for pr in joint_pairs for j in pr})
        sj, cen, rad = [], [], []
        for jid in joints:
            pts = []
            for g in gm.geometryObjects:
                if int(g.parentJoint) == jid:
                    c = _geometry_candidates(g.geometry)
                    pts.append(c @ g.placement.rotation.T + g.placement.translation)
            X = np.unique(np.vstack(pts).round(9), axis=0)
            C, r = kmeans_spheres(X, cfg.spheres_per_link, cfg.lloyd_iters, cfg.radius_quantile)
            sj += [jid] * len(C)
            cen.append(C)
            rad.append(r * cfg.radius_scale)
        self.sphere_joint = np.asarray(sj, dtype=int)
        self.local_centres_np = np.vstack(cen)
        self.radii_np = np.concatenate(rad)
        ia, ib = [], []
        for a, b in sorted(joint_pairs):
            sa, sb = np.flatnonzero(self.sphere_joint == a), np.flatnonzero(self.sphere_joint == b)
            ia += np.repeat(sa, len(sb)).tolist()
            ib += np.tile(sb, len(sa)).tolist()
        opts = {"device": kinematics.device, "dtype": kinematics.dtype}
        self.local_centres = torch.as_tensor(self.local_centres_np, **opts)
        self._joint_t = torch.as_tensor(self.sphere_joint, device=kinematics.device)
        self._set_pairs(np.stack([ia, ib], axis=1))
        Qc = robot.space.sample_uniform(np.random.default_rng(cfg.calibration_seed), cfg.calibration_samples)
        with torch.no_grad():
            rate = (self.penetration(self.centres(kinematics.forward(Qc))) > 0).double().mean(0).cpu().numpy()
        self.dropped_pairs = self.pairs[rate > cfg.max_overlap]
        self._set_pairs(self.pairs[rate <= cfg.max_overlap])
        self.ancestors = kinematics.ancestor_matrix(self.sphere_joint)
        log.debug("self-collision model of %s: %d spheres, %d sphere pairs (%d dropped)", robot.name,
                  len(self.sphere_joint), len(self.pairs), len(self.dropped_pairs))

    def _set_pairs(self, pairs: np.ndarray) -> None:
        opts = {"device": self.kin.device, "dtype": self.kin.dtype}
        self.pairs = pairs.reshape(-1, 2)
        self._ia = torch.as_tensor(self.pairs[:, 0], device=self.kin.device)
        self._ib = torch.as_tensor(self.pairs[:, 1], device=self.kin.device)
        self._rsum = torch.as_tensor(self.radii_np[self.pairs[:, 0]] + self.radii_np[self.pairs[:, 1]], **opts)
        # Dense bipartite form for the hot path (batched cdist and bmm beat gathers over K pairs): rows
        # U = spheres that are the lower-joint end of a pair, columns V = the higher-joint end.
        lo_j = self.sphere_joint[self.pairs[:, 0]] > self.sphere_joint[self.pairs[:, 1]]
        a = np.where(lo_j, self.pairs[:, 1], self.pairs[:, 0])
        b = np.where(lo_j, self.pairs[:, 0], self.pairs[:, 1])
        U, V = np.unique(a), np.unique(b)
        mask = np.zeros((len(U), len(V)))
        mask[np.searchsorted(U, a), np.searchsorted(V, b)] = 1.0
        thresh = self.radii_np[U][:, None] + self.radii_np[V][None, :] + self.config.margin
        self._U = torch.as_tensor(U, device=self.kin.device)
        self._V = torch.as_tensor(V, device=self.kin.device)
        self._thresh = torch.as_tensor(np.where(mask > 0, thresh, -1.0), **opts)  # -1: never active

    @property
    def n_spheres(self) -> int:
        return len(self.sphere_joint)

    def centres(self, state: KinState) -> torch.Tensor:
        """World sphere centres ``(B, S, 3)`` from a :meth:`TorchKinematics.forward` state."""
        R = state.R[:, self._joint_t]  # (B, S, 3, 3)
        return torch.einsum("bsij,sj->bsi", R, self.local_centres) + state.t[:, self._joint_t]

    def penetration(self, centres: torch.Tensor) -> torch.Tensor:
        """Hinge depths ``relu(r_a + r_b + margin - |c_a - c_b|)`` of every sphere pair: ``(B, K)``."""
        d = (centres[:, self._ia] - centres[:, self._ib]).norm(dim=-1)
        return torch.relu(self._rsum + self.config.margin - d)

    def cost_and_point_grad(self, centres: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``centres (B, S, 3)`` -> ``(cost (B,), dcost/dcentres (B, S, 3))`` in closed form.

        Dense over the bipartite pair mask (rows U, columns V): with ``coef_uv = -w h_uv / d_uv``
        (0 off the mask), ``dcost/dc_u = sum_v coef_uv (c_u - c_v)`` and
        ``dcost/dc_v = sum_u coef_uv (c_v - c_u)``, i.e. a row/column sum times ``c`` minus one bmm.
        """
        if len(self.pairs) == 0:
            return centres.new_zeros(centres.shape[0]), torch.zeros_like(centres)
        w = self.config.weight
        CU, CV = centres[:, self._U], centres[:, self._V]
        d = torch.cdist(CU, CV)  # (B, U, V)
        h = torch.relu(self._thresh - d)
        cost = 0.5 * w * h.square().sum((-1, -2))
        coef = (-w) * h / d.clamp_min(1e-9)
        gU = coef.sum(-1, keepdim=True) * CU - torch.bmm(coef, CV)
        gV = coef.sum(-2).unsqueeze(-1) * CV - torch.bmm(coef.transpose(1, 2), CU)
        G = torch.zeros_like(centres)
        G.index_add_(1, self._U, gU)
        G.index_add_(1, self._V, gV)
        return cost, G

    def contact_cost_and_grad(self, state: KinState) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(cost (B,), rows (H,), grad_q (H, dof))``: the joint gradient only for the ``H`` rows in
        contact (cost > 0); it is exactly zero elsewhere (the hinge is flat), so the hot path skips
        those rows' point gradients and pullback."""
        C = self.centres(state)
        with torch.no_grad():
            d = torch.cdist(C[:, self._U], C[:, self._V])
            h = torch.relu(self._thresh - d)
        cost = 0.5 * self.config.weight * h.square().sum((-1, -2))
        rows = torch.nonzero(cost > 0).squeeze(1)
        if rows.numel() == 0:
            return cost, rows, C.new_zeros((0, self.kin.dof))
        Cr = C[rows]
        _, G = self.cost_and_point_grad(Cr)
        sub = KinState(state.R[rows], state.t[rows], state.axes[rows], Cr)
        return cost, rows, self.kin.pullback(sub, G, points=Cr, ancestors=self.ancestors)

    def cost(self, Q) -> torch.Tensor:
        """``c_self(Q)`` for ``Q (B, dof)``: ``(B,)`` (differentiable by autograd)."""
        return 0.5 * self.config.weight * self.penetration(self.centres(self.kin.forward(Q))).square().sum(-1)

    def cost_and_grad(self, Q) -> tuple[torch.Tensor, torch.Tensor]:
        """``(c_self (B,), grad_q c_self (B, dof))`` with the closed-form pullback."""
        st = self.kin.forward(Q)
        C = self.centres(st)
        c, G = self.cost_and_point_grad(C)
        return c, self.kin.pullback(st, G, points=C, ancestors=self.ancestors)

    def in_collision(self, Q) -> np.ndarray:
        """``(B,)`` bool: some sphere pair of the model overlaps (margin included) at ``Q (B, dof)``."""
        with torch.no_grad():
            pen = self.penetration(self.centres(self.kin.forward(Q)))
        return (pen > 0).any(-1).cpu().numpy()
