"""Morpher: pulled-back gradient, inverse, mixture rate, cost decrease, limits, wrapping, user costs."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from pdmp.errors import ConfigurationError
from pdmp.kinematics import TorchKinematics
from pdmp.morph import JointRegionBias, KeepAwaySphere, MorphConfig, Morpher
from pdmp.robots import load_robot
from pdmp.types import SampleSource
from torch import nn

CENTER = (0.45, 0.0, 0.45)


class SphereNet(nn.Module):
    """Analytic stand-in map: log-odds ``k * (r - |x - c|)`` (positive inside a ball)."""

    def __init__(self, center=CENTER, radius=0.25, k=20.0):
        super().__init__()
        self.register_buffer("c", torch.tensor(center, dtype=torch.float32))
        self.r, self.k = radius, k

    def logits(self, x):
        return self.k * (self.r - (x - self.c).norm(dim=-1))


class TanhMLP(nn.Module):
    """A small random tanh MLP with a ``logits`` method (not an OccupancyNet: autograd path)."""

    def __init__(self, seed=0):
        super().__init__()
        torch.manual_seed(seed)
        self.mlp = nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 16), nn.Tanh(), nn.Linear(16, 1))

    def logits(self, x):
        return 4.0 * self.mlp(x).squeeze(-1)


class ZeroNet(nn.Module):
    def logits(self, x):
        return torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


@pytest.fixture(scope="module")
def jaco():
    return load_robot("jaco")


def _morpher(robot, net, dtype="float64", **kw):
    extra = kw.pop("extra_costs", ())
    cfg = MorphConfig(device="cpu", dtype=dtype, **kw)
    kin = TorchKinematics(robot, device="cpu", dtype=cfg.torch_dtype)
    return Morpher(robot, net, kin, cfg, extra_costs=extra)


def _interior(robot, n, margin, seed=0):
    sp = robot.space
    u = np.random.default_rng(seed).random((n, sp.dof))
    lo = np.where(sp.continuous, sp.lower, sp.lower + margin)
    hi = np.where(sp.continuous, sp.upper, sp.upper - margin)
    return lo + u * (hi - lo)


def _fd_grad(m, Q, h=1e-6):
    G = np.zeros_like(Q)
    for k in range(Q.shape[1]):
        e = np.zeros(Q.shape[1])
        e[k] = h
        G[:, k] = (m.cost(Q + e) - m.cost(Q - e)) / (2 * h)
    return G


@pytest.mark.parametrize("cost", ["logit", "softplus", "prob"])
def test_grad_matches_finite_differences(panda, cost):
    extra = [KeepAwaySphere((0.3, 0.2, 0.6), 0.4, weight=3.0),
             JointRegionBias(tuple([-0.5] * 7), tuple([0.5] * 7), weight=0.7)]
    m = _morpher(panda, TanhMLP(), cost=cost, extra_costs=extra)
    Q = panda.space.sample_uniform(np.random.default_rng(1), 12)
    g = m.grad(Q)
    fd = _fd_grad(m, Q)
    assert g.shape == (12, 7)
    assert np.abs(g).max() > 1e-3  # a non-trivial gradient
    assert np.abs(g - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())


def test_grad_continuous_joints_matches_fd(jaco):
    m = _morpher(jaco, SphereNet(center=(0.3, 0.0, 0.4), radius=0.3))
    Q = jaco.space.sample_uniform(np.random.default_rng(2), 8)
    assert np.abs(m.grad(Q) - _fd_grad(m, Q)).max() < 1e-5


def test_analytic_occupancy_net_gradient_matches_autograd(panda):
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(3)
    net = OccupancyNet([-1.0, -1.0, -0.3], [1.0, 1.0, 1.4], hidden=(32, 32))
    Q = panda.space.sample_uniform(np.random.default_rng(3), 32)
    a = _morpher(panda, net, analytic=True)
    b = _morpher(panda, net, analytic=False)
    assert np.allclose(a.cost(Q), b.cost(Q), atol=1e-10)
    assert np.abs(a.grad(Q) - b.grad(Q)).max() < 1e-9
    # float32 hot path agrees with float64 to float32 precision
    c = _morpher(panda, net, dtype="float32")
    assert np.abs(c.grad(Q) - a.grad(Q)).max() < 1e-3 * max(1.0, np.abs(a.grad(Q)).max())


@pytest.mark.parametrize("boundary", ["clamp", "reflect"])
def test_inverse_undoes_morph(panda, boundary):
    # The map term only: the default self-collision hinge is stiff (not a contraction in self-contact);
    # its own inverse test is in test_selfcollision.py.
    m = _morpher(panda, SphereNet(k=5.0), steps=3, eta=0.1, boundary=boundary, inverse_tol=1e-12,
                 self_collision=None)
    Q = _interior(panda, 64, margin=0.5)
    Qm = m.morph(Q)
    moved = np.abs(Qm - Q).max(-1)
    assert (moved > 1e-3).mean() > 0.5  # the morph actually moves most samples
    Qi, ok = m.inverse(Qm, return_converged=True)
    assert ok.all()
    assert np.abs(Qi - Q).max() < 1e-8  # stated tolerance: 1e-8 rad in float64


def test_inverse_continuous_joints(jaco):
    m = _morpher(jaco, SphereNet(center=(0.3, 0.0, 0.4), radius=0.3, k=5.0), eta=0.1, inverse_tol=1e-12,
                 self_collision=None)
    Q = _interior(jaco, 32, margin=0.4, seed=4)
    Qi = m.inverse(m.morph(Q))
    assert np.abs(jaco.space.difference(Q, Qi)).max() < 1e-8


def test_mixture_keeps_prior_at_rate(panda):
    eps = 0.3
    m = _morpher(panda, SphereNet(), dtype="float32", epsilon=eps)
    n = 20000
    Q, src = m.sample(n, np.random.default_rng(7))
    assert Q.shape == (n, 7) and src.shape == (n,)
    prior = src == SampleSource.PRIOR
    assert set(np.unique(src).tolist()) == {SampleSource.PRIOR, SampleSource.MORPHED}
    # binomial: 4.5 sigma = 0.0146
    assert abs(prior.mean() - eps) < 4.5 * np.sqrt(eps * (1 - eps) / n)
    # prior samples are the uniform draws untouched; morphed ones were moved
    Q0 = panda.space.sample_uniform(np.random.default_rng(7), n)
    assert np.array_equal(Q[prior], Q0[prior])
    assert (np.abs(Q[~prior] - Q0[~prior]).max(-1) > 0).mean() > 0.9
    assert panda.space.within_limits(Q).all()


def test_sample_without_net_is_all_prior(panda):
    m = _morpher(panda, None)
    assert not m.has_net
    Q, src = m.sample(100, np.random.default_rng(0))
    assert (src == SampleSource.PRIOR).all() and panda.space.within_limits(Q).all()
    with pytest.raises(ConfigurationError, match="no occupancy net"):
        m.morph(Q)


def test_morph_reduces_cost_and_occupancy(panda):
    net = SphereNet()
    m = _morpher(panda, net, dtype="float32", steps=3, eta=0.2)
    Q = panda.space.sample_uniform(np.random.default_rng(8), 2000)
    Qm = m.morph(Q)
    c0, c1 = m.cost(Q), m.cost(Qm)
    assert c1.mean() < c0.mean() - 1.0

    def inside(Q):
        with torch.no_grad():
            P = m.kin.body_points(torch.as_tensor(Q, dtype=torch.float32))
            return (net.logits(P.reshape(-1, 3)) > 0).reshape(len(Q), -1).any(-1).numpy()

    assert inside(Qm).mean() < 0.8 * inside(Q).mean()


@pytest.mark.parametrize("boundary", ["clamp", "reflect"])
def test_limits_respected_with_big_steps(panda, boundary):
    m = _morpher(panda, SphereNet(), dtype="float32", eta=5.0, max_grad_norm=None, steps=3, boundary=boundary)
    Q = panda.space.sample_uniform(np.random.default_rng(9), 500)
    Qm = m.morph(Q)
    assert panda.space.within_limits(Qm).all()
    at_limit = np.isclose(Qm, panda.space.lower, atol=1e-6) | np.isclose(Qm, panda.space.upper, atol=1e-6)
    if boundary == "clamp":
        assert at_limit.any()  # huge steps pile onto the limits when clamped


def test_reflect_and_wrap_values(jaco):
    m = _morpher(jaco, ZeroNet(), boundary="reflect")
    lo, hi = jaco.space.lower, jaco.space.upper
    q = torch.zeros(1, 6, dtype=torch.float64)
    q[0, 1] = hi[1] + 0.2  # bounded joint: reflected inside by 0.2
    q[0, 2] = lo[2] - 0.3
    q[0, 0] = np.pi + 0.5  # continuous: wrapped
    q[0, 3] = -np.pi - 0.25
    out = m._bound(q)[0].numpy()
    assert np.isclose(out[1], hi[1] - 0.2) and np.isclose(out[2], lo[2] + 0.3)
    assert np.isclose(out[0], -np.pi + 0.5) and np.isclose(out[3], np.pi - 0.25)


def test_continuous_joints_wrapped_after_morph(jaco):
    m = _morpher(jaco, SphereNet(center=(0.3, 0.0, 0.4), radius=0.3), eta=3.0, max_grad_norm=None, steps=3)
    Q = jaco.space.sample_uniform(np.random.default_rng(10), 500)
    Qm = m.morph(Q)
    c = jaco.space.continuous
    assert (Qm[:, c] >= -np.pi).all() and (Qm[:, c] < np.pi).all()
    assert (np.abs(Qm[:, c] - Q[:, c]) > 0.5).any()  # big steps did cross the seam somewhere
    assert jaco.space.within_limits(Qm).all()


def test_user_costs_steer_the_morph(panda):
    sphere = KeepAwaySphere(CENTER, 0.3, weight=50.0)
    m = _morpher(panda, ZeroNet(), steps=6, eta=0.2, extra_costs=[sphere])
    Q = panda.space.sample_uniform(np.random.default_rng(11), 300)
    Qm = m.morph(Q)
    pts = lambda Q: m.kin.body_points(torch.as_tensor(Q))  # noqa: E731
    inside = lambda Q: ((pts(Q) - torch.tensor(CENTER, dtype=torch.float64)).norm(dim=-1) < 0.3).sum()  # noqa: E731
    assert inside(Qm) < 0.7 * inside(Q)
    target = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.7])
    bias = JointRegionBias(tuple(target - 0.1), tuple(target + 0.1), weight=1.0)
    mb = _morpher(panda, ZeroNet(), steps=3, eta=0.2, extra_costs=[bias])
    d0 = np.linalg.norm(Q - target, axis=1)
    d1 = np.linalg.norm(mb.morph(Q) - target, axis=1)
    assert (d1 < d0 - 1e-6).mean() > 0.95


def test_set_net_hot_swap_while_morphing(panda):
    m = _morpher(panda, SphereNet(), dtype="float32")
    Q = panda.space.sample_uniform(np.random.default_rng(12), 256)
    errors = []

    def worker():
        try:
            for _ in range(10):
                out = m.morph(Q)
                assert np.isfinite(out).all()
        except Exception as exc:  # surfaced below
            errors.append(exc)

    th = [threading.Thread(target=worker) for _ in range(2)]
    for t in th:
        t.start()
    for i in range(20):
        m.set_net(SphereNet(radius=0.2 + 0.01 * i))
    for t in th:
        t.join()
    assert not errors
    new = SphereNet(center=(0.0, 0.5, 0.5), radius=0.2)
    m.set_net(new)
    ref = _morpher(panda, new, dtype="float32")
    assert np.allclose(m.cost(Q), ref.cost(Q), atol=1e-5)


def test_bad_inputs(panda):
    with pytest.raises(ConfigurationError, match="eta"):
        MorphConfig(eta=-1)
    with pytest.raises(ConfigurationError, match="epsilon"):
        MorphConfig(epsilon=1.5)
    with pytest.raises(ConfigurationError, match="boundary"):
        MorphConfig(boundary="bounce")
    with pytest.raises(ConfigurationError, match="cost"):
        MorphConfig(cost="sdf")
    m = _morpher(panda, SphereNet())
    with pytest.raises(ConfigurationError, match=r"\(B, 7\)"):
        m.morph(np.zeros((3, 6)))
    with pytest.raises(ConfigurationError, match="logits"):
        m.set_net(nn.Linear(3, 1))
    with pytest.raises(ConfigurationError, match="dtype"):
        Morpher(panda, SphereNet(), TorchKinematics(panda, device="cpu"), MorphConfig(device="cpu", dtype="float64"))
    with pytest.raises(ConfigurationError, match="kinematics must be a TorchKinematics"):
        Morpher(panda, SphereNet(), MorphConfig())  # the config in the kinematics slot
    with pytest.raises(ConfigurationError, match="config must be a MorphConfig"):
        Morpher(panda, SphereNet(), config={"eta": 0.1})


def test_analytic_mlp_relu_layers_match_autograd():
    from pdmp.morph import _AnalyticMLP

    g = torch.Generator().manual_seed(5)
    ws = [(torch.randn(8, 3, generator=g, dtype=torch.float64), torch.randn(8, generator=g, dtype=torch.float64)),
          (torch.randn(8, 8, generator=g, dtype=torch.float64), torch.randn(8, generator=g, dtype=torch.float64)),
          (torch.randn(1, 8, generator=g, dtype=torch.float64), torch.randn(1, generator=g, dtype=torch.float64))]
    mlp = _AnalyticMLP(ws, ["relu", "tanh"])
    x = torch.randn(500, 3, generator=g, dtype=torch.float64, requires_grad=True)
    h = torch.tanh(torch.relu(x @ ws[0][0].t() + ws[0][1]) @ ws[1][0].t() + ws[1][1])
    ref = (h @ ws[2][0].t() + ws[2][1]).squeeze(-1)
    (gref,) = torch.autograd.grad(ref.sum(), x)
    lg, gx = mlp(x.detach())
    assert torch.allclose(lg, ref.detach(), atol=1e-12) and torch.allclose(gx, gref, atol=1e-12)


@pytest.mark.gpu
def test_morph_on_cuda_matches_cpu(panda):
    if not torch.cuda.is_available():
        pytest.skip("CUDA not available")
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(6)
    net = OccupancyNet([-1.0, -1.0, -0.3], [1.0, 1.0, 1.4])
    Q = panda.space.sample_uniform(np.random.default_rng(6), 512)
    cpu = Morpher(panda, net, config=MorphConfig(device="cpu"))
    gpu = Morpher(panda, net, config=MorphConfig(device="cuda"))
    assert gpu.device.type == "cuda"
    assert np.abs(gpu.morph(Q) - cpu.morph(Q)).max() < 1e-3
    Qs, src = gpu.sample(1000, np.random.default_rng(0))
    assert panda.space.within_limits(Qs).all() and src.shape == (1000,)


def test_analytic_fourier_occupancy_net_matches_autograd_and_fd(panda):
    """The closed form covers the Fourier-feature map (no silent autograd fallback) and agrees with
    autograd and central differences in float64, directly and through the pulled-back morph gradient."""
    from pdmp.morph import _analytic_from_net
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(7)
    net = OccupancyNet([-1.0, -1.0, -0.3], [1.0, 1.0, 1.4], hidden=(24, 24), fourier_features=8,
                       fourier_scale=2.0, seed=3)
    mlp = _analytic_from_net(net, torch.device("cpu"), torch.float64)
    assert mlp is not None and mlp.encoding is not None
    ref = net.double()  # OccupancyNet.double() keeps its class: the autograd reference
    x = (torch.rand(400, 3, dtype=torch.float64) * torch.tensor([2.0, 2.0, 1.7], dtype=torch.float64)
         + torch.tensor([-1.0, -1.0, -0.3], dtype=torch.float64)).requires_grad_(True)
    lg_ref = ref.logits(x)
    (g_ref,) = torch.autograd.grad(lg_ref.sum(), x)
    lg, g = mlp(x.detach())
    assert torch.abs(g).max() > 1e-2  # a non-trivial gradient
    torch.testing.assert_close(lg, lg_ref.detach(), rtol=0, atol=1e-10)
    torch.testing.assert_close(g, g_ref, rtol=0, atol=1e-10)
    h = 1e-6
    with torch.no_grad():
        fd = torch.stack([(ref.logits(x.detach() + h * e) - ref.logits(x.detach() - h * e)) / (2 * h)
                          for e in torch.eye(3, dtype=torch.float64)], dim=1)
    assert float(torch.abs(g - fd).max()) < 1e-6 * max(1.0, float(torch.abs(fd).max()))
    net = net.float()
    Q = panda.space.sample_uniform(np.random.default_rng(4), 24)
    a = _morpher(panda, net, analytic=True)
    b = _morpher(panda, net, analytic=False)
    assert np.allclose(a.cost(Q), b.cost(Q), atol=1e-10)
    assert np.abs(a.grad(Q) - b.grad(Q)).max() < 1e-9 * max(1.0, np.abs(b.grad(Q)).max())
    c = _morpher(panda, net, dtype="float32")
    assert np.abs(c.grad(Q) - a.grad(Q)).max() < 1e-3 * max(1.0, np.abs(a.grad(Q)).max())


def test_analytic_mlp_fourier_encoding_without_hidden_layers_matches_autograd():
    from pdmp.morph import _AnalyticMLP

    g = torch.Generator().manual_seed(9)
    n_f = 5
    s = torch.rand(3, generator=g, dtype=torch.float64) + 0.5
    c = torch.randn(3, generator=g, dtype=torch.float64)
    piB = np.pi * torch.randn(n_f, 3, generator=g, dtype=torch.float64)
    ws = [(torch.randn(1, 3 + 2 * n_f, generator=g, dtype=torch.float64), torch.randn(1, generator=g, dtype=torch.float64))]
    mlp = _AnalyticMLP(ws, [], encoding=(s, c, piB))
    x = torch.randn(200, 3, generator=g, dtype=torch.float64, requires_grad=True)
    u = s * x + c
    feat = torch.cat([u, torch.sin(u @ piB.t()), torch.cos(u @ piB.t())], -1)
    ref = (feat @ ws[0][0].t() + ws[0][1]).squeeze(-1)
    (gref,) = torch.autograd.grad(ref.sum(), x)
    lg, gx = mlp(x.detach())
    assert torch.allclose(lg, ref.detach(), atol=1e-12) and torch.allclose(gx, gref, atol=1e-12)


def _with_locked_joint(robot, j: int, value: float):
    """``robot`` with bounded joint ``j`` given ``lower == upper == value`` (a custom URDF's locked joint)."""
    import dataclasses

    from pdmp.space import JointSpace

    sp = robot.space
    lo, hi = sp.lower.copy(), sp.upper.copy()
    lo[j] = hi[j] = value
    return dataclasses.replace(robot, space=JointSpace(sp.names, lo, hi, sp.continuous.copy()))


@pytest.mark.parametrize("boundary", ["reflect", "clamp"])
def test_zero_range_joint_morphs_to_finite_samples_inside_the_limits(panda, boundary):
    robot = _with_locked_joint(panda, 3, -1.5)
    m = _morpher(robot, SphereNet(), dtype="float32", boundary=boundary, epsilon=0.0, inverse_max_iter=5)
    Q, src = m.sample(64, np.random.default_rng(0))
    assert np.isfinite(Q).all() and (src == SampleSource.MORPHED).all()
    assert robot.space.within_limits(Q).all()
    assert np.all(Q[:, 3] == -1.5)  # the locked joint stays where it is locked
    # the other joints still move (the morph is not a no-op)
    Q0 = robot.space.sample_uniform(np.random.default_rng(1), 64)
    assert np.abs(m.morph(Q0) - Q0)[:, [0, 1, 2, 4, 5, 6]].max() > 1e-3
    back = m.inverse(m.morph(Q0[:8]))  # a few fixed-point iterations: finiteness is the point here
    assert np.isfinite(back).all() and np.all(back[:, 3] == -1.5)


def test_joint_region_bias_measures_continuous_joints_on_the_circle():
    bias = JointRegionBias((2.5,), (3.0,), weight=2.0, continuous=(True,))

    def cost(q):
        Q = torch.tensor(np.asarray(q, dtype=float).reshape(-1, 1), requires_grad=True)
        c = bias.cost(torch.zeros(len(Q), 1, 3, dtype=Q.dtype), Q)
        (g,) = torch.autograd.grad(c.sum(), Q)
        return c.detach().numpy(), g.numpy()[:, 0]

    # q = -3.0 is 0.283 rad from 3.0 across the seam (not 0.783 from 2.5 on the real line)
    c, g = cost([-3.0])
    d = 2 * np.pi - 6.0
    assert c[0] == pytest.approx(0.5 * 2.0 * d**2) and g[0] == pytest.approx(2.0 * d)
    c, _ = cost([2.7, 2.5, 3.0, 2.7 - 2 * np.pi])  # inside the arc (any turn of it): zero
    assert np.allclose(c, 0.0)
    c, g = cost([2.0])  # short of lower by 0.5: pulled up
    assert c[0] == pytest.approx(0.25) and g[0] == pytest.approx(-1.0)
    # continuous at +-pi: no jump in cost or gradient across the seam
    eps = 1e-9
    (ca, cb), (ga, gb) = cost([np.pi - eps, -np.pi + eps])
    assert ca == pytest.approx(cb, abs=1e-7) and ga == pytest.approx(gb, abs=1e-7)
    # gradient matches finite differences away from the antipode of the arc (where it flips sign)
    q = np.linspace(-np.pi, np.pi, 41)
    q = q[np.abs(np.cos(q - 2.75) + 1) > 1e-2]
    _, g = cost(q)
    h = 1e-6
    fd = (cost(q + h)[0] - cost(q - h)[0]) / (2 * h)
    assert np.allclose(g, fd, atol=1e-5)
    # an arc through the seam (upper < lower): [3.0, pi) u [-pi, -3.0]
    seam = JointRegionBias((3.0,), (-3.0,), continuous=(True,))
    Q = torch.tensor([[3.1], [-3.1], [np.pi], [0.0]], dtype=torch.float64)
    c = seam.cost(torch.zeros(4, 1, 3, dtype=Q.dtype), Q).numpy()
    assert np.allclose(c[:3], 0.0) and c[3] == pytest.approx(0.5 * 3.0**2)
    # bounded joints keep the box distance
    flat = JointRegionBias((-0.5, 2.5), (0.5, 3.0), continuous=(False, True))
    c = flat.cost(None, torch.tensor([[1.0, -3.0]], dtype=torch.float64)).numpy()
    assert c[0] == pytest.approx(0.5 * (0.5**2 + d**2))
