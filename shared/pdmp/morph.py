"""The diffeomorphic morph of prior samples (paper sections 3.1-3.2, 3.4).

Cost. The occupancy net gives log-odds ``l(x)`` of a workspace point being occupied. A configuration's
cost is the mean over the robot's body points ``x_i(q)`` (:class:`~pdmp.kinematics.TorchKinematics`)
of a point cost, plus a self-collision term (our addition, :mod:`pdmp.selfcollision`) and optional
user terms (the paper's "user specified biases")::

    c(q) = 1/P sum_i phi(l(x_i(q))) + c_self(q) + sum_u c_u(x(q), q),
    phi = identity ("logit"), softplus(l + b) ("softplus", default) or sigmoid = p ("prob").

The sigmoid saturates deep inside obstacles, so the gradient of ``p`` vanishes exactly where samples
most need to move; the log-odds (``"logit"``, the authors' runtime choice) keep a gradient pointing out
of the obstacle, but never vanish in free space either, so free samples drift toward the deepest
free regions and coverage suffers. ``"softplus"`` with shift ``b`` (``softplus_shift``) interpolates:
``softplus(l + b) ~ l + b`` (the log-odds gradient) wherever ``l > -b``, and its gradient
``sigmoid(l + b) grad l`` fades out only for points already deep in free space (``l < -b``). ``b = 0``
is the negative log-probability of being free. Measured with ``pdmp bench feasibility`` (2000
samples, learned maps; jaco: infeasible ratio / coverage ratio, panda/divider: morphed infeasible
fraction against a prior's 0.63): ``logit`` jaco/lab 0.11 / 0.87 (coverage below 0.9), panda/divider
0.16; ``b = 0`` panda/divider 0.36; ``b = 4`` jaco/divider 0.28 / 1.39, panda/divider 0.28; ``b = 10``
jaco/divider 0.20 / 1.46, jaco/lab 0.12 / 1.16, panda/divider 0.22; ``b = 14`` (default; final run)
panda/divider 0.31 / 1.52 (infeasible 0.195), jaco/divider 0.20 / 1.40, jaco/lab 0.13 / 1.08.
With the sharper Fourier-feature map (:mod:`pdmp.occupancy`) ``b = 14`` gives jaco 0.11 / 0.08 / 0.02
(divider / cupboard / lab) and panda/divider 0.35. The shift also decides narrow passages: ``b = 14``
pushes free samples near obstacles too (median 0.67 rad on jaco/divider) and empties the divider gap
(PDMP-RRT-Connect 1/6 solved against uniform's 5/6), ``b = -3`` moves only samples the map calls clearly
occupied (6/6, mean time 0.63x uniform's) but misses the one-third target on the Panda (0.57 / 0.41 /
0.30); see docs/results.md. The default keeps the feasibility target; pass ``softplus_shift=-3`` for
narrow passages.

Self-collision. The map models the scene only, so ~7 % of uniform Panda and Jaco samples
self-collide whatever the map says. ``c_self`` is a squared hinge on the overlap of sphere pairs
fitted to the links of the SRDF's collision pairs, pulled back by the same ``J^T`` (see
:mod:`pdmp.selfcollision`); enabled by default (``MorphConfig.self_collision``), it brought the
morphed self-collision fraction from ~6 % to ~1 % and was what let cupboard and lab meet the
one-third target.

Gradient (paper eq. 4). ``grad c(q) = 1/P sum_i J_i(q)^T phi'(l) grad_x l(x_i)``. The point gradients
``grad_x l`` come from one batched pass over all ``B x P`` points (for :class:`~pdmp.occupancy.
OccupancyNet` in closed form through the tanh MLP, otherwise by autograd through the net) and are
pulled back with the closed-form ``J^T g`` of the kinematics; user terms go through autograd.

Morph (paper eq. 5). ``T`` explicit Euler steps of the negative gradient flow::

    q_{k+1} = B(q_k - eta * clip(grad c(q_k))),   clip(g) = g * min(1, max_grad_norm / |g|),

so one step moves a sample at most ``eta * max_grad_norm`` radians (1.25 rad by default). The clip is
a safety cap, not a normalisation: the gradient's size says how deep a sample sits in an obstacle, and
clipping it hard (to unit norm, say) moved colliding and free samples alike and cut the gain
(panda/divider, earlier scene: infeasible ratio 0.65 with eta 0.3, clip 1, T 2 against 0.43 with eta
0.05, clip 20, T 3). With the self term and more steps, a cap of 25 beat 20 (jaco/divider 0.37 against
0.42 at T 3) and 30-50 lost again (overshoot across thin walls). ``T`` defaults to a fixed budget of
body-point evaluations per sample (``point_budget`` 72: Panda's 18 points give T 4, Jaco's 15 T 5;
with 4 points per link, T 4 against T 3 took panda/divider from 0.30 to 0.23 and T 5 against T 4
jaco/divider from 0.35 to 0.30, logit cost; 3 points per link at the same T lost nothing on
panda/divider and is ~1.25x faster). ``B`` keeps the joint limits:
``"clamp"`` or ``"reflect"`` on bounded joints; continuous joints wrap to [-pi, pi). Each step is a
diffeomorphism when ``eta * Lip(clip(grad c)) < 1`` (the step is then a perturbation of the identity
with an invertible Jacobian), which a small ``eta`` and a smooth net give.

Inverse. Backward integration of each implicit step: solve ``q_k = q_{k+1} + eta * clip(grad c(q_k))``
by fixed-point iteration from ``q_{k+1}`` (a contraction under the same condition). Exact up to
``inverse_tol`` for samples whose forward steps did not touch a bounded limit (clamping loses
information there; reflection is undone only when the fold is not crossed). The default self-collision
hinge is stiff (``eta * w`` large): in self-contact the step is no contraction and the inverse may
land on another pre-image; away from self-contact the hinge is flat and the inverse is exact.

Mixture (sec. 3.4). :meth:`Morpher.sample` keeps each prior sample unmorphed with probability
``epsilon``, so the sampler's support stays the whole box (probabilistic completeness). The default
0.05 leaves the planner at least ~95 % morphed samples once the bucket keeps up (issue 4 asks for 90 %);
the prior's share is topped up anyway whenever the bucket runs dry.
"""

from __future__ import annotations

import copy
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from .device import resolve_device
from .errors import ConfigurationError
from .kinematics import KinematicsConfig, TorchKinematics
from .robots import Robot
from .selfcollision import SelfCollisionConfig, SelfCollisionCost
from .types import SampleSource

log = logging.getLogger(__name__)

COSTS = ("logit", "softplus", "prob")
BOUNDARIES = ("clamp", "reflect")
_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class MorphConfig:
    """Settings of the morph.

    ``steps`` T Euler steps of size ``eta`` (a gain on the joint-space gradient); ``None`` (default)
    picks ``T = round(point_budget / P)`` for the robot's ``P`` body points, clamped to
    ``[1, max_auto_steps]``: a fixed morph cost of about ``point_budget`` network evaluations per sample
    whatever the robot (Panda: 18 points, T = 4; Jaco and UR5: 15 points, T = 5); ``max_grad_norm``
    clips each sample's gradient norm, capping a step at ``eta * max_grad_norm`` radians (``None``:
    no cap, the authors' raw step); ``epsilon`` share of
    prior samples kept unmorphed; ``cost`` ``"logit"`` | ``"softplus"`` | ``"prob"``; ``reduction`` ``"mean"`` | ``"sum"``
    over body points; ``boundary`` ``"clamp"`` | ``"reflect"``; ``device`` ``"auto"`` | ``"cpu"`` |
    ``"cuda"``; ``dtype`` ``"float32"`` (hot path) | ``"float64"``; ``chunk`` body points per network
    pass (2048 keeps each layer's activations in cache: measured fastest on one CPU core); ``inverse_tol`` / ``inverse_max_iter`` for :meth:`Morpher.inverse`;
    ``analytic`` uses the closed-form MLP gradient when the net allows it; ``self_collision`` the
    sphere-model self-collision term (:mod:`pdmp.selfcollision`, our addition; ``None`` disables it);
    ``softplus_shift`` the shift ``b`` of the ``"softplus"`` point cost (module docstring).
    """

    steps: int | None = None
    eta: float = 0.05
    max_grad_norm: float | None = 25.0
    epsilon: float = 0.05
    cost: str = "softplus"
    reduction: str = "mean"
    boundary: str = "reflect"
    device: str = "auto"
    dtype: str = "float32"
    chunk: int = 2048
    inverse_tol: float = 1e-6
    inverse_max_iter: int = 200
    analytic: bool = True
    self_collision: SelfCollisionConfig | None = SelfCollisionConfig()
    point_budget: int = 72
    softplus_shift: float = 14.0
    max_auto_steps: int = 10

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> ConfigurationError:
            return ConfigurationError(f"MorphConfig.{field} = {getattr(self, field)!r}: {why}")

        if self.steps is not None and int(self.steps) < 0:
            raise bad("steps", "must be >= 0 or None")
        if self.point_budget < 1 or self.max_auto_steps < 1:
            raise ConfigurationError(f"MorphConfig: point_budget ({self.point_budget}) and max_auto_steps "
                                     f"({self.max_auto_steps}) must be >= 1")
        if not (np.isfinite(self.eta) and self.eta >= 0):
            raise bad("eta", "must be a finite number >= 0")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise bad("max_grad_norm", "must be > 0 or None")
        if not 0.0 <= self.epsilon <= 1.0:
            raise bad("epsilon", "must be in [0, 1]")
        if self.cost not in COSTS:
            raise bad("cost", f"expected one of {COSTS}")
        if self.reduction not in ("mean", "sum"):
            raise bad("reduction", "expected 'mean' or 'sum'")
        if self.boundary not in BOUNDARIES:
            raise bad("boundary", f"expected one of {BOUNDARIES}")
        if self.dtype not in _DTYPES:
            raise bad("dtype", f"expected one of {tuple(_DTYPES)}")
        if self.self_collision is not None and not isinstance(self.self_collision, SelfCollisionConfig):
            raise bad("self_collision", "expected a SelfCollisionConfig or None")
        if self.chunk < 1 or self.inverse_max_iter < 1 or not self.inverse_tol > 0:
            raise ConfigurationError("MorphConfig: chunk and inverse_max_iter must be >= 1, inverse_tol > 0")

    @property
    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]


@runtime_checkable
class UserCost(Protocol):
    """A user cost term composed with the occupancy cost: ``cost(points (B, P, 3), Q (B, dof)) -> (B,)``.

    Must be differentiable in torch (the morph takes its gradient by autograd).
    """

    def cost(self, points: torch.Tensor, Q: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class KeepAwaySphere:
    """Task-space keep-away: ``weight / P * sum_i 0.5 * relu(radius - |x_i - center|)^2`` (0 outside)."""

    center: tuple[float, float, float]
    radius: float
    weight: float = 1.0

    def cost(self, points: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
        c = torch.as_tensor(self.center, device=points.device, dtype=points.dtype)
        d = (points - c).norm(dim=-1)
        return self.weight * 0.5 * torch.relu(self.radius - d).square().mean(-1)


@dataclass(frozen=True)
class JointRegionBias:
    """Joint-space bias toward the box ``[lower, upper]``: ``weight * 0.5 * |d(q)|^2``, ``d`` the
    per-joint signed distance to the box (``q - proj(q)``), differentiable by autograd.

    Zero inside the box; a point target is ``lower == upper``. ``continuous`` joints measure the
    distance on the circle: the box is the arc from ``lower`` counter-clockwise to ``upper`` (one
    with ``upper < lower`` runs through +-pi; a width of 2 pi or more is the whole circle). With
    ``m = (q - lower) mod 2 pi`` and arc width ``w``, ``d = 0`` for ``m <= w``, else the nearer end:
    ``m - w`` (past ``upper``) or ``m - 2 pi`` (short of ``lower``), whichever is smaller in size.
    So ``q = -3.0`` is 0.283 rad from ``[2.5, 3.0]`` (across the seam), and the cost is periodic in
    ``q``: continuous at +-pi (its gradient only flips sign at the arc's antipode, where both ends
    are equally far).
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    weight: float = 1.0
    continuous: tuple[bool, ...] | None = None

    def cost(self, points: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
        lo = torch.as_tensor(self.lower, device=Q.device, dtype=Q.dtype)
        hi = torch.as_tensor(self.upper, device=Q.device, dtype=Q.dtype)
        if lo.shape != (Q.shape[1],) or hi.shape != lo.shape:
            raise ConfigurationError(f"JointRegionBias: bounds need {Q.shape[1]} values, got {tuple(lo.shape)}")
        d = Q - torch.clamp(Q, lo, hi)
        if self.continuous is not None:
            cont = torch.as_tensor(self.continuous, device=Q.device, dtype=torch.bool)
            if cont.shape != lo.shape:
                raise ConfigurationError(f"JointRegionBias: continuous needs {Q.shape[1]} flags, got {tuple(cont.shape)}")
            two_pi = 2.0 * np.pi
            w = torch.where(hi >= lo, hi - lo, torch.remainder(hi - lo, two_pi))  # arc width
            m = torch.remainder(Q - lo, two_pi)  # angle past lower, in [0, 2 pi)
            past, short = m - w, m - two_pi  # to upper (>= 0 outside), to lower (< 0)
            d_arc = torch.where(m <= w, torch.zeros_like(m), torch.where(past <= -short, past, short))
            d = torch.where(cont, d_arc, d)
        return self.weight * 0.5 * d.square().sum(-1)


class _AnalyticMLP:
    """Closed-form log-odds and input gradient of an affine-input tanh/ReLU MLP.

    Layers ``h_{k+1} = act(W_k h_k + b_k)``, output ``l = w h_L + b``; backward
    ``d_L = w``, ``d_k = W_k^T (d_{k+1} * act'(z))``, with ``tanh' = 1 - tanh^2``. Without an
    encoding the input normalisation of :class:`~pdmp.occupancy.OccupancyNet` (``u = s * x + c``) is
    folded into ``W_0``. With Fourier features, ``encoding = (s, c, piB)`` (``piB = pi * B``, (F, 3)):
    ``u = s * x + c``, ``z = u piB^T``, ``h_0 = [u, sin z, cos z]``; the chain rule back through it is
    ``g = dl/dh_0`` (N, 3+2F), ``dl/du = g_u + (g_sin * cos z - g_cos * sin z) piB``, ``dl/dx = s * dl/du``.
    """

    def __init__(self, weights: list[tuple[torch.Tensor, torch.Tensor]], acts: list[str],
                 encoding: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None) -> None:
        self.weights, self.acts, self.encoding = weights, acts, encoding

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hs = []
        if self.encoding is not None:
            s, c, piB = self.encoding
            u = torch.addcmul(c, x, s)  # (N, 3)
            z = u @ piB.t()  # (N, F)
            sin_z, cos_z = torch.sin(z), torch.cos(z)
            h = torch.cat([u, sin_z, cos_z], dim=-1)
        else:
            h = x
        for (W, b), act in zip(self.weights[:-1], self.acts, strict=True):
            h = torch.addmm(b, h, W.t())
            h = torch.tanh_(h) if act == "tanh" else torch.relu_(h)
            hs.append(h)
        W_out, b_out = self.weights[-1]
        logit = torch.addmm(b_out, h, W_out.t()).squeeze(-1)
        d = None
        for k in range(len(hs) - 1, -1, -1):
            h, act = hs[k], self.acts[k]
            up = W_out.expand_as(h) if d is None else d @ self.weights[k + 1][0]
            # tanh_backward(u, h) = u * (1 - h^2) in one fused pass
            d = torch.ops.aten.tanh_backward(up, h) if act == "tanh" else up * (h > 0).to(h.dtype)
        W0 = self.weights[0][0]
        grad = d @ W0 if d is not None else W_out.expand(x.shape[0], W0.shape[1]).clone()
        if self.encoding is not None:
            n_f = piB.shape[0]
            g_trig = grad[:, 3 : 3 + n_f] * cos_z - grad[:, 3 + n_f :] * sin_z
            grad = torch.addmm(grad[:, :3], g_trig, piB) * s
        return logit, grad


def _analytic_from_net(net: nn.Module, device: torch.device, dtype: torch.dtype) -> _AnalyticMLP | None:
    """An :class:`_AnalyticMLP` for an :class:`~pdmp.occupancy.OccupancyNet` (exact class), else None.

    Handles the plain net (3 inputs, normalisation folded into ``W_0``) and the Fourier-feature net
    (``3 + 2F`` inputs, buffer ``B`` (F, 3)); any other layout returns None (the autograd path)."""
    try:
        from .occupancy import OccupancyNet
    except ImportError:  # pragma: no cover - the map module is optional for the morph
        return None
    if type(net) is not OccupancyNet or not isinstance(getattr(net, "mlp", None), nn.Sequential):
        return None
    linears, acts = [], []
    for m in net.mlp:
        if isinstance(m, nn.Linear):
            linears.append(m)
        elif isinstance(m, nn.Tanh):
            acts.append("tanh")
        elif isinstance(m, nn.ReLU):
            acts.append("relu")
        else:
            return None
    n_f = int(getattr(net, "fourier_features", 0))
    B = getattr(net, "B", None) if n_f > 0 else None
    if n_f > 0 and (not isinstance(B, torch.Tensor) or tuple(B.shape) != (n_f, 3)):
        return None
    if len(linears) != len(acts) + 1 or linears[-1].out_features != 1 or linears[0].in_features != 3 + 2 * n_f:
        return None
    with torch.no_grad():
        lo = net.lower.to(device, dtype)
        hi = net.upper.to(device, dtype)
        s = 2.0 / (hi - lo)
        c = -lo * s - 1.0
        ws = [(m.weight.detach().to(device, dtype), m.bias.detach().to(device, dtype)) for m in linears]
        if n_f > 0:
            piB = (np.pi * B.detach().to(device, dtype)).contiguous()
            return _AnalyticMLP(ws, acts, encoding=(s, c, piB))
        W0, b0 = ws[0]
        ws[0] = ((W0 * s).contiguous(), b0 + W0 @ c)
    return _AnalyticMLP(ws, acts)


def _net_params_on(net: nn.Module, device: torch.device, dtype: torch.dtype) -> bool:
    ps = list(net.parameters()) + list(net.buffers())
    return all(p.device == device and (not p.is_floating_point() or p.dtype == dtype) for p in ps)


class Morpher:
    """Morphs prior samples toward free space through the occupancy net (see the module docstring).

    ``robot``: the :class:`~pdmp.robots.Robot`; ``net``: a module with ``logits(x (N, 3)) -> (N,)``
    (log-odds) or ``None`` (no map yet: :meth:`sample` returns prior samples only); ``kinematics``:
    a :class:`~pdmp.kinematics.TorchKinematics` on the same device and dtype (built when ``None``);
    ``extra_costs``: :class:`UserCost` terms. Thread-safe: :meth:`set_net` swaps the net while other
    threads morph (each call uses one net throughout).
    """

    def __init__(
        self,
        robot: Robot,
        net: nn.Module | None,
        kinematics: TorchKinematics | None = None,
        config: MorphConfig | None = None,
        extra_costs: Sequence[UserCost] = (),
    ) -> None:
        self.robot = robot
        self.config = cfg = config or MorphConfig()
        self.space = robot.space
        self.dof = robot.dof
        if not isinstance(self.config, MorphConfig):
            raise ConfigurationError(f"Morpher: config must be a MorphConfig, got {type(config).__name__}")
        if kinematics is None:
            kinematics = TorchKinematics(robot, device=cfg.device, dtype=cfg.torch_dtype, config=KinematicsConfig())
        elif not isinstance(kinematics, TorchKinematics):
            raise ConfigurationError(f"Morpher: kinematics must be a TorchKinematics, got {type(kinematics).__name__}"
                                     " (pass the MorphConfig as config=...)")
        self.device = kinematics.device
        self.dtype = kinematics.dtype
        if cfg.device != "auto" and resolve_device(cfg.device) != self.device:
            raise ConfigurationError(f"Morpher: MorphConfig.device {cfg.device!r} but kinematics on {self.device}")
        if self.dtype != cfg.torch_dtype:
            raise ConfigurationError(f"Morpher: MorphConfig.dtype {cfg.dtype!r} but kinematics uses {self.dtype}")
        if kinematics.dof != robot.dof:
            raise ConfigurationError(f"Morpher: kinematics has {kinematics.dof} joints, robot "
                                     f"{robot.name!r} has {robot.dof}")
        self.kin = kinematics
        for c in extra_costs:
            if not isinstance(c, UserCost):
                raise ConfigurationError(f"Morpher: extra cost {c!r} has no cost(points, Q) method")
        self.extra_costs = tuple(extra_costs)
        sc = cfg.self_collision
        self.self_collision = SelfCollisionCost(kinematics, sc) if sc is not None and sc.weight > 0 else None
        opts = {"device": self.device, "dtype": self.dtype}
        self._lower = torch.as_tensor(self.space.lower, **opts)
        self._upper = torch.as_tensor(self.space.upper, **opts)
        self._cont = torch.as_tensor(self.space.continuous, device=self.device)
        # no range (lower == upper), judged in the morph's dtype: a float32 width can round to zero
        locked = (self._upper <= self._lower) & ~self._cont
        self._locked = locked if bool(locked.any()) else None
        self._any_cont = bool(self.space.continuous.any())
        self._lock = threading.Lock()
        self._net: nn.Module | None = None
        self._net_version = 0
        self.set_net(net)

    @property
    def steps(self) -> int:
        """The number of Euler steps T in use (``config.steps``, or the point-budget choice when None)."""
        cfg = self.config
        if cfg.steps is not None:
            return int(cfg.steps)
        return int(min(max(round(cfg.point_budget / max(self.kin.n_points, 1)), 1), cfg.max_auto_steps))

    # ---------------------------------------------------------------- net management
    def set_net(self, net: nn.Module | None) -> None:
        """Swap the occupancy net (thread-safe; in-flight morphs finish on the previous one).

        A net on another device or dtype is copied to the morpher's; the net is put in eval mode.
        """
        if net is not None:
            if not callable(getattr(net, "logits", None)):
                raise ConfigurationError(f"Morpher.set_net: {type(net).__name__} has no logits(x) method")
            if not _net_params_on(net, self.device, self.dtype):
                net = copy.deepcopy(net).to(device=self.device, dtype=self.dtype)
            net.eval()
        with self._lock:
            self._net = net
            self._net_version += 1

    @property
    def net(self) -> nn.Module | None:
        with self._lock:
            return self._net

    @property
    def has_net(self) -> bool:
        return self.net is not None

    def _value_and_grad_fn(self, net: nn.Module):
        """``x (N, 3) -> (l (N,), grad_x l (N, 3))`` for this net: closed form when possible."""
        if self.config.analytic:
            fn = getattr(net, "logits_and_grad", None)
            if callable(fn):
                return fn
            mlp = _analytic_from_net(net, self.device, self.dtype)
            if mlp is not None:
                return mlp

        def autograd_fn(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            with torch.enable_grad():
                x = x.detach().requires_grad_(True)
                lg = net.logits(x)
                if not lg.requires_grad:  # a map that does not depend on x: zero gradient
                    return lg.detach(), torch.zeros_like(x)
                (g,) = torch.autograd.grad(lg.sum(), x, allow_unused=True)
            return lg.detach(), torch.zeros_like(x) if g is None else g

        return autograd_fn

    # ---------------------------------------------------------------- tensors in/out
    def _in(self, Q) -> tuple[torch.Tensor, bool]:
        is_np = not isinstance(Q, torch.Tensor)
        Qt = torch.as_tensor(np.asarray(Q) if is_np else Q, device=self.device).to(self.dtype)
        if Qt.ndim != 2 or Qt.shape[1] != self.dof:
            raise ConfigurationError(f"Morpher({self.robot.name}): expected (B, {self.dof}) configurations, "
                                     f"got {tuple(Qt.shape)}")
        return Qt, is_np

    def _out(self, Qt: torch.Tensor, is_np: bool):
        """Back to the caller's kind. Numpy configurations are float64 and re-clipped in float64:
        float32 limits round by ~1e-7, beyond ``JointSpace.check``'s tolerance."""
        if not is_np:
            return Qt
        return self.space.clip(Qt.detach().cpu().numpy().astype(np.float64))

    def _require_net(self) -> nn.Module:
        net = self.net
        if net is None:
            raise ConfigurationError("Morpher: no occupancy net set (set_net first)")
        return net

    # ---------------------------------------------------------------- cost and gradient
    def _point_cost_and_grad(self, fn, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``X (N, 3)`` -> point costs ``phi(l) (N,)`` and ``phi'(l) grad l (N, 3)``, chunked."""
        n, ch = X.shape[0], self.config.chunk
        if n <= ch:
            lg, g = fn(X)
        else:
            parts = [fn(X[s : s + ch]) for s in range(0, n, ch)]
            lg, g = torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
        if self.config.cost == "prob":
            p = torch.sigmoid(lg)
            g = g * (p * (1 - p))[:, None]
            lg = p
        elif self.config.cost == "softplus":
            lg = lg + self.config.softplus_shift
            g = g * torch.sigmoid(lg)[:, None]
            lg = nn.functional.softplus(lg)
        return lg, g

    def _cost_and_grad(self, Qt: torch.Tensor, net: nn.Module, fn) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cost (B,), grad (B, dof))`` at ``Qt``, under no_grad except the user terms."""
        B = Qt.shape[0]
        with torch.no_grad():
            st = self.kin.forward(Qt)
            P = st.points.shape[1]
            pc, g = self._point_cost_and_grad(fn, st.points.reshape(-1, 3))
            scale = 1.0 / P if self.config.reduction == "mean" else 1.0
            cost = pc.view(B, P).sum(-1) * scale
            G = g.view(B, P, 3) * scale
            gq_extra = None
            if self.self_collision is not None:
                c_self, rows, g_self = self.self_collision.contact_cost_and_grad(st)
                cost = cost + c_self
        if self.extra_costs:
            with torch.enable_grad():
                pts = st.points.detach().requires_grad_(True)
                q = Qt.detach().requires_grad_(True)
                extra = sum(c.cost(pts, q) for c in self.extra_costs)
                gp, gq_extra = torch.autograd.grad(extra.sum(), [pts, q], allow_unused=True)
            cost = cost + extra.detach()
            if gp is not None:
                G = G + gp
        with torch.no_grad():
            grad = self.kin.pullback(st, G)
            if self.self_collision is not None and rows.numel():
                grad[rows] += g_self  # rows are unique; zero elsewhere
            if gq_extra is not None:
                grad = grad + gq_extra
        return cost, grad

    def cost(self, Q):
        """Cost ``c(q)`` of ``Q (B, dof)``: ``(B,)`` (numpy in -> numpy out)."""
        Qt, is_np = self._in(Q)
        net = self._require_net()
        c, _ = self._cost_and_grad(Qt, net, self._value_and_grad_fn(net))
        return c.detach().cpu().numpy().astype(np.float64) if is_np else c

    def grad(self, Q):
        """Joint-space gradient ``sum_i J_i^T grad_x phi(l)`` (+ user terms) of ``Q (B, dof)``: ``(B, dof)``."""
        Qt, is_np = self._in(Q)
        net = self._require_net()
        _, g = self._cost_and_grad(Qt, net, self._value_and_grad_fn(net))
        return g.detach().cpu().numpy().astype(np.float64) if is_np else g

    # ---------------------------------------------------------------- flow
    def _step(self, Qt: torch.Tensor, net, fn) -> torch.Tensor:
        """``eta * clip(grad c(Q))``: ``(B, dof)``."""
        _, g = self._cost_and_grad(Qt, net, fn)
        if self._locked is not None:  # a locked joint cannot move: spend none of the clip's norm on it
            g = g.masked_fill(self._locked, 0.0)
        cfg = self.config
        if cfg.max_grad_norm is not None:
            n = g.norm(dim=-1, keepdim=True)
            g = g * torch.clamp(cfg.max_grad_norm / n.clamp_min(1e-30), max=1.0)
        return g * cfg.eta

    def _wrap(self, Qt: torch.Tensor) -> torch.Tensor:
        if not self._any_cont:
            return Qt
        w = torch.remainder(Qt + np.pi, 2 * np.pi) - np.pi
        return torch.where(self._cont, w, Qt)

    def _bound(self, Qt: torch.Tensor) -> torch.Tensor:
        """Keep bounded joints in their limits (clamp or reflect); wrap continuous ones.

        Reflection folds ``q`` into ``[lo, lo + w]`` (``w = hi - lo``) as a triangle wave of period
        ``2 w``: ``m = (q - lo) mod 2w``, ``q' = lo + w - |m - w|``. A locked joint (``w = 0``, a
        custom URDF's ``lower == upper``) has nothing to fold into and maps to ``lo`` (the mod by
        zero would make every sample NaN)."""
        lo, hi = self._lower, self._upper
        if self.config.boundary == "clamp":
            out = torch.minimum(torch.maximum(Qt, lo), hi)
        else:
            w = hi - lo
            if self._locked is not None:
                safe = torch.where(self._locked, torch.ones_like(w), w)
                m = torch.remainder(Qt - lo, 2 * safe)
                out = torch.where(self._locked, lo.expand_as(Qt), lo + safe - (m - safe).abs())
            else:
                m = torch.remainder(Qt - lo, 2 * w)
                out = lo + w - (m - w).abs()
        if self._any_cont:
            out = torch.where(self._cont, torch.remainder(Qt + np.pi, 2 * np.pi) - np.pi, out)
        return out

    def morph(self, Q, steps: int | None = None):
        """``T`` Euler steps ``q <- B(q - eta * clip(grad c(q)))`` on ``Q (B, dof)`` -> ``(B, dof)``."""
        Qt, is_np = self._in(Q)
        return self._out(self._morph(Qt, self._require_net(), steps), is_np)

    def _morph(self, Qt: torch.Tensor, net: nn.Module, steps: int | None = None) -> torch.Tensor:
        fn = self._value_and_grad_fn(net)
        T = self.steps if steps is None else int(steps)
        with torch.no_grad():
            for _ in range(T):
                Qt = self._bound(Qt - self._step(Qt, net, fn))
        return Qt

    def inverse(self, Q, steps: int | None = None, return_converged: bool = False):
        """Undo :meth:`morph`: for each step backwards, solve ``q_k = q_{k+1} + eta * clip(grad c(q_k))``
        by fixed-point iteration until the update is below ``inverse_tol`` (max norm) for every sample.

        Returns ``(B, dof)`` (and a ``(B,)`` bool of converged samples with ``return_converged``).
        """
        Qt, is_np = self._in(Q)
        net = self._require_net()
        fn = self._value_and_grad_fn(net)
        cfg = self.config
        T = self.steps if steps is None else int(steps)
        converged = torch.ones(Qt.shape[0], dtype=torch.bool, device=self.device)
        with torch.no_grad():
            for _ in range(T):
                target = Qt
                q = self._wrap(target + self._step(target, net, fn))
                active = torch.arange(q.shape[0], device=self.device)
                for _ in range(cfg.inverse_max_iter):
                    qa = self._wrap(target[active] + self._step(q[active], net, fn))
                    delta = self._wrap(qa - q[active]).abs().amax(-1)
                    q[active] = qa
                    active = active[delta > cfg.inverse_tol]
                    if active.numel() == 0:
                        break
                if active.numel():
                    converged[active] = False
                Qt = q
        n_bad = int((~converged).sum())
        if n_bad:
            log.warning("Morpher.inverse: %d of %d samples did not converge to %.1e in %d iterations",
                        n_bad, Qt.shape[0], cfg.inverse_tol, cfg.inverse_max_iter)
        out = self._out(Qt, is_np)
        if return_converged:
            return out, converged.cpu().numpy() if is_np else converged
        return out

    # ---------------------------------------------------------------- sampling
    def sample(self, n: int, generator: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` samples of the epsilon-mixture: ``(Q (n, dof) float64, sources (n,) uint8 SampleSource)``.

        Each uniform prior sample is kept as is with probability ``epsilon`` (or always, without a
        net), else morphed.
        """
        if n < 0:
            raise ConfigurationError(f"Morpher.sample: n = {n} must be >= 0")
        Q = self.space.sample_uniform(generator, n)
        src = np.full(n, SampleSource.PRIOR, dtype=np.uint8)
        net = self.net
        if net is None or n == 0:
            return Q, src
        morph = generator.random(n) >= self.config.epsilon
        if morph.any():
            Qt, _ = self._in(Q[morph])
            Q[morph] = self._out(self._morph(Qt, net), True)
            src[morph] = SampleSource.MORPHED
        return Q, src
