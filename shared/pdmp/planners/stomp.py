"""STOMP (Kalakrishnan, Chitta, Theodorou, Pastor, Schaal, ICRA 2011): the trajectory-optimisation
baseline of the paper's Table 2, on the same occupancy cost as the morph.

The trajectory ``theta`` is ``N`` free waypoints ``(N, dof)`` between the fixed start and goal,
initialised on the straight joint-space line. ``A`` is the ``(N + 2, N)`` finite-difference
acceleration matrix (the fixed ends only add constants), ``R = A^T A`` the
smoothness metric. Each iteration draws ``K`` noisy rollouts ``theta + eps_k`` with
``eps_k ~ N(0, sigma^2 R^-1 / max(R^-1))`` per joint -- smooth noise that keeps the ends still -- and scores every
waypoint by the state cost ``S(q) = sum_p softplus(logit(x_p(q))) = -sum_p log(1 - p_occ)`` over the robot's body points
``x_p`` (:meth:`pdmp.kinematics.TorchKinematics.body_points`, the occupancy net's log-odds) plus a
joint-limit penalty. Per waypoint ``i`` the rollouts get probabilities
``P_ki = softmax_k(-h (S_ki - min_k S_ki) / (max_k S_ki - min_k S_ki))`` and the update is
``dtheta = M sum_k P_k * eps_k`` with ``M = R^-1`` scaled column-wise to max ``1 / N`` (STOMP eq. 4-6),
which projects the update back onto smooth trajectories. Everything is batched in torch:
``K x N`` configurations per iteration go through the kinematics and the net at once.

Success means the exact checker accepts the final trajectory (every waypoint, every segment at its
resolution), checked every ``check_every`` iterations; the returned path is then re-validated
densely like every other planner's.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import PlanningError
from ..space import JointSpace
from ..types import PlanResult, PlanStatus, StateValidator, StopSignal
from .common import (
    CommonConfig,
    Deadline,
    check_budget,
    check_query,
    checks_of,
    collision_message,
    fine_resolution,
    finish,
    space_of,
)

log = logging.getLogger(__name__)


class OccupancyCost:
    """State cost ``(B, dof) -> (B,)``: ``sum_p -log(1 - p_occ(x_p))`` over the robot's body points.

    ``net``: an occupancy net with ``logits(x (N, 3)) -> (N,)``; ``kinematics``: a
    :class:`pdmp.kinematics.TorchKinematics` (built on ``device`` when None).
    """

    def __init__(self, robot, net, kinematics=None, device: str = "auto") -> None:
        if net is None or not callable(getattr(net, "logits", None)):
            raise PlanningError("STOMP needs an occupancy net with logits(x): learn or load the scene's map")
        from ..kinematics import TorchKinematics

        self.kin = kinematics or TorchKinematics(robot, device=device)
        self.device, self.dtype = self.kin.device, self.kin.dtype
        self.net = net.to(device=self.device, dtype=self.dtype).eval()
        self.dof = robot.dof

    @torch.no_grad()
    def __call__(self, Q: torch.Tensor) -> torch.Tensor:
        X = self.kin.body_points(Q.to(self.device, self.dtype))  # (B, P, 3)
        B, P, _ = X.shape
        # softplus(logit) = -log(1 - p): ~0 in free space, growing (not saturating) inside obstacles
        return torch.nn.functional.softplus(self.net.logits(X.reshape(-1, 3))).reshape(B, P).sum(-1)


@dataclass(frozen=True)
class StompConfig(CommonConfig):
    """``waypoints`` N free waypoints; ``rollouts`` K per iteration; ``noise`` sigma (rad) decaying by
    ``noise_decay`` per iteration down to ``noise_min``; ``h`` the softmax sensitivity (STOMP: 10);
    ``limit_weight`` penalty per rad outside the joint box; ``check_every`` exact-checker period."""

    # Defaults from a small sweep on jaco/lab: constant noise beat a decaying one (cost 2 vs 20 in 15 s).
    waypoints: int = 24
    rollouts: int = 32
    noise: float = 0.3
    noise_decay: float = 1.0
    noise_min: float = 0.05
    h: float = 10.0
    limit_weight: float = 10.0
    check_every: int = 2

    def __post_init__(self) -> None:
        if self.waypoints < 2 or self.rollouts < 2:
            raise ValueError(f"StompConfig: waypoints ({self.waypoints}) and rollouts ({self.rollouts}) must be >= 2")


def smoothness_matrices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A (n+2, n), R^-1 (n, n), M (n, n))`` of STOMP for ``n`` free waypoints.

    ``A`` holds rows ``[1, -2, 1]`` of the second difference (the fixed ends fall outside);
    ``M`` is ``R^-1`` with every column scaled so that its largest entry is ``1 / n``.
    """
    A = np.zeros((n + 2, n))
    for i in range(n + 2):
        for j, c in ((i - 2, 1.0), (i - 1, -2.0), (i, 1.0)):
            if 0 <= j < n:
                A[i, j] = c
    R = A.T @ A
    Rinv = np.linalg.inv(R)
    M = Rinv / (Rinv.max(axis=0, keepdims=True) * n)
    return A, Rinv, M


class Stomp:
    """STOMP over an occupancy cost; ``plan`` returns a PlanResult (SOLVED when the checker accepts)."""

    name = "stomp"

    def __init__(self, validator: StateValidator, cost, config: StompConfig | None = None,
                 space: JointSpace | None = None) -> None:
        if cost is None:
            raise PlanningError("STOMP needs cost=... (an OccupancyCost over the scene's map)")
        self.validator = validator
        self.cost = cost
        self.config = config or StompConfig()
        self.space = space_of(validator, space)
        _, Rinv, M = smoothness_matrices(self.config.waypoints)
        # eps = sigma L z has covariance sigma^2 R^-1 / max(R^-1): the largest per-waypoint std is sigma
        self.L = np.linalg.cholesky(Rinv / Rinv.max())
        self.M = M

    def _valid(self, path: np.ndarray) -> bool:
        v = self.validator
        if not np.asarray(v.is_valid_batch(path), dtype=bool).all():
            return False
        segs = list(zip(path[:-1], path[1:], strict=True))
        if not all(v.motion_valid(a, b) for a, b in segs):
            return False
        # accept only what the final re-check accepts (else a "solution" ends as ERROR)
        fine = fine_resolution(v, self.config)
        return all(v.motion_valid(a, b, resolution=fine) for a, b in segs)

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float, stop: StopSignal | None = None) -> PlanResult:
        """Optimise a trajectory from ``start`` to ``goal`` within ``budget_s`` seconds (or until ``stop``
        is set: CANCELLED)."""
        budget = check_budget(budget_s)
        cfg, sp = self.config, self.space
        t0 = time.perf_counter()
        dl = Deadline(t0, budget, stop)
        checks0 = checks_of(self.validator)
        q = check_query(sp, self.validator, start, goal)
        if isinstance(q, PlanResult):
            q.planner = self.name
            return q
        qs, qg = q
        rng = np.random.default_rng(cfg.seed)
        N, K, dof = cfg.waypoints, cfg.rollouts, sp.dof
        # Unwrapped coordinates: the short way from start to goal, so the line is straight.
        qg_u = qs + sp.difference(qs, qg)
        t = np.arange(1, N + 1) / (N + 1)
        theta = qs + np.outer(t, qg_u - qs)  # (N, dof)
        lo = np.where(sp.continuous, -np.inf, sp.lower)
        hi = np.where(sp.continuous, np.inf, sp.upper)
        sigma = cfg.noise
        it = 0
        solved = False
        history: list[tuple[float, float]] = []
        while True:
            if dl.over():
                break
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                break
            it += 1
            z = rng.standard_normal((K, N, dof))
            eps = sigma * np.einsum("ij,kjd->kid", self.L, z)  # (K, N, dof), smooth along the path
            roll = theta[None] + eps
            S = self._state_cost(roll.reshape(-1, dof), lo, hi).reshape(K, N)
            smin, smax = S.min(0, keepdims=True), S.max(0, keepdims=True)
            P = np.exp(-cfg.h * (S - smin) / np.maximum(smax - smin, 1e-12))
            P /= P.sum(0, keepdims=True)
            dtheta = self.M @ np.einsum("kn,knd->nd", P, eps)
            theta = theta + dtheta
            theta = np.clip(theta, lo, hi)
            sigma = max(cfg.noise_min, sigma * cfg.noise_decay)
            if it % cfg.check_every == 0:
                path = sp.normalize(np.vstack([qs, theta, qg_u]))
                path[-1] = qg
                c = float(self._state_cost(theta, lo, hi).sum())
                history.append((time.perf_counter() - t0, c))
                if self._valid(path):
                    solved = True
                    break
        tt = time.perf_counter() - t0
        result = PlanResult.failure(PlanStatus.TIMEOUT, dof, "", planner=self.name, sampler="none")
        result.iterations = it
        result.planning_time = tt
        result.cost_history = history
        if solved:
            result.status = PlanStatus.SOLVED
            result.path = path
            result.time_to_solution = tt
            result.message = "solved"
        else:
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                result.message = f"trajectory still in collision after the iteration cap of {cfg.max_iterations}"
            else:
                result.message = f"trajectory still in collision after the budget of {budget:g} s"
            last = sp.normalize(np.vstack([qs, theta, qg_u]))
            bad = ~np.asarray(self.validator.is_valid_batch(last), dtype=bool)
            result.extra["invalid_waypoints"] = int(bad.sum())
            result.extra["invalid_segments"] = int(sum(
                not self.validator.motion_valid(a, b) for a, b in zip(last[:-1], last[1:], strict=True)))
            if bad.any():
                result.message += "; " + collision_message(self.validator, last[int(np.flatnonzero(bad)[0])],
                                                           f"waypoint {int(np.flatnonzero(bad)[0])}")
        return finish(result, self.validator, sp, cfg, checks0, None, start=np.asarray(start, dtype=float), t0=t0,
                      deadline=dl)

    def _state_cost(self, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """``(B, dof) -> (B,)``: occupancy cost plus ``limit_weight`` x rad outside the joint box."""
        out = np.maximum(Q - hi, 0).sum(-1) + np.maximum(lo - Q, 0).sum(-1)
        qt = torch.as_tensor(self.space.normalize(np.clip(Q, lo, hi)))
        occ = self.cost(qt).detach().cpu().numpy().astype(float)
        return occ + self.config.limit_weight * out


__all__ = ["OccupancyCost", "Stomp", "StompConfig", "smoothness_matrices"]
