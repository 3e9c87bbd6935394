"""Self-collision sphere cost: model vs exact checker, closed-form gradients, and that the morph uses it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pdmp.collision import CollisionChecker
from pdmp.errors import ConfigurationError
from pdmp.kinematics import TorchKinematics
from pdmp.morph import MorphConfig, Morpher
from pdmp.robots import load_robot
from pdmp.scenes.model import Scene
from pdmp.selfcollision import SelfCollisionConfig, SelfCollisionCost, kmeans_spheres
from torch import nn

WORKSPACE = ((-2.0, -2.0, -1.0), (2.0, 2.0, 3.0))


class SphereNet(nn.Module):
    """Analytic stand-in map: log-odds ``k * (r - |x - c|)`` (positive inside a ball)."""

    def __init__(self, center=(0.45, 0.0, 0.45), radius=0.25, k=20.0):
        super().__init__()
        self.register_buffer("c", torch.tensor(center, dtype=torch.float32))
        self.r, self.k = radius, k

    def logits(self, x):
        return self.k * (self.r - (x - self.c).norm(dim=-1))


class ZeroNet(nn.Module):
    """A map with no obstacles: only the self-collision term moves samples."""

    def logits(self, x):
        return torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)


@pytest.fixture(scope="module", params=["panda", "jaco"])
def robot(request):
    return load_robot(request.param)


@pytest.fixture(scope="module")
def exact(robot):
    return CollisionChecker(robot, Scene("empty", (), WORKSPACE))


def test_kmeans_spheres_cover_clusters():
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(c, 0.01, (50, 3)) for c in ((0, 0, 0), (1, 0, 0))])
    C, r = kmeans_spheres(X, 2, 20, 1.0)
    assert len(C) == 2
    assert np.allclose(np.sort(C[:, 0]), [0.0, 1.0], atol=0.01)
    d = np.linalg.norm(X[:, None] - C[None], axis=-1).min(1)
    assert (d <= r.max() + 1e-12).all() and r.max() < 0.1


def test_model_flags_most_exact_self_collisions(robot, exact):
    sc = SelfCollisionCost(TorchKinematics(robot, device="cpu"))
    Q = robot.space.sample_uniform(np.random.default_rng(3), 1500)
    hit = ~exact.is_valid_batch(Q)
    flag = sc.in_collision(Q)
    assert hit.sum() > 20
    assert (flag & hit).sum() >= 0.9 * hit.sum()  # recall of the sphere model
    assert (flag & ~hit).mean() < 0.2  # and it does not flag most free configurations


def test_point_gradient_matches_autograd(robot):
    kin = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    sc = SelfCollisionCost(kin, SelfCollisionConfig(weight=10.0))
    Q = torch.as_tensor(robot.space.sample_uniform(np.random.default_rng(1), 400))
    C = sc.centres(kin.forward(Q)).requires_grad_(True)
    c, G = sc.cost_and_point_grad(C)
    ref = 0.5 * 10.0 * sc.penetration(C).square().sum(-1)
    (g,) = torch.autograd.grad(ref.sum(), C)
    assert (c > 0).float().mean() > 0.05  # some configurations actually contribute
    torch.testing.assert_close(c, ref.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(G, g, rtol=1e-8, atol=1e-10)


def test_joint_gradient_matches_finite_differences(robot):
    kin = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    sc = SelfCollisionCost(kin, SelfCollisionConfig(weight=10.0))
    Q = robot.space.sample_uniform(np.random.default_rng(2), 600)
    c, _ = sc.cost_and_grad(torch.as_tensor(Q))
    Q = Q[c.numpy() > 1e-4][:20]  # in contact: a non-trivial gradient
    assert len(Q) >= 5
    _, g = sc.cost_and_grad(torch.as_tensor(Q))
    h = 1e-6
    fd = np.zeros_like(Q)
    for k in range(Q.shape[1]):
        e = np.zeros(Q.shape[1])
        e[k] = h
        fd[:, k] = (sc.cost(torch.as_tensor(Q + e)) - sc.cost(torch.as_tensor(Q - e))).numpy() / (2 * h)
    np.testing.assert_allclose(g.numpy(), fd, rtol=1e-4, atol=1e-6)


def test_morpher_gradient_includes_self_term(robot):
    cfg = MorphConfig(device="cpu", dtype="float64", cost="logit", self_collision=SelfCollisionConfig(weight=10.0))
    m = Morpher(robot, ZeroNet(), TorchKinematics(robot, device="cpu", dtype=torch.float64), cfg)
    Q = robot.space.sample_uniform(np.random.default_rng(4), 300)
    c_ref, g_ref = m.self_collision.cost_and_grad(torch.as_tensor(Q))
    np.testing.assert_allclose(m.cost(Q), c_ref.numpy(), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(m.grad(Q), g_ref.numpy(), rtol=1e-10, atol=1e-12)


def test_morph_reduces_self_collisions(robot, exact):
    m = Morpher(robot, ZeroNet(), TorchKinematics(robot, device="cpu"), MorphConfig(device="cpu"))
    Q = robot.space.sample_uniform(np.random.default_rng(5), 2000)
    Qm = m.morph(Q)
    before, after = (~exact.is_valid_batch(Q)).mean(), (~exact.is_valid_batch(Qm)).mean()
    assert before > 0.03
    assert after < 0.5 * before
    # free samples far from contact do not move (the hinge is flat there)
    free = ~m.self_collision.in_collision(Q)
    assert np.abs(Qm[free] - Q[free]).max() < 1e-5


def test_disabled_self_term_leaves_zero_map_samples_unmoved(robot):
    cfg = MorphConfig(device="cpu", self_collision=None)
    m = Morpher(robot, ZeroNet(), TorchKinematics(robot, device="cpu"), cfg)
    assert m.self_collision is None
    Q = robot.space.sample_uniform(np.random.default_rng(6), 200)
    np.testing.assert_allclose(m.morph(Q), Q, atol=1e-6)


def test_bad_config():
    with pytest.raises(ConfigurationError, match="weight"):
        SelfCollisionConfig(weight=-1.0)
    with pytest.raises(ConfigurationError, match="radius_quantile"):
        SelfCollisionConfig(radius_quantile=0.0)
    with pytest.raises(ConfigurationError, match="self_collision"):
        MorphConfig(self_collision="yes")


def test_inverse_with_self_term():
    """Exact where the step is a contraction: everywhere at a soft weight, and at the stiff default
    for samples whose morph never enters self-contact (the hinge is flat there)."""
    panda = load_robot("panda")
    sp = panda.space
    Q = sp.lower + 0.5 + np.random.default_rng(0).random((64, sp.dof)) * (sp.upper - sp.lower - 1.0)
    for w in (10.0, SelfCollisionConfig().weight):
        cfg = MorphConfig(device="cpu", dtype="float64", steps=3, eta=0.1, inverse_tol=1e-12, cost="logit",
                          self_collision=SelfCollisionConfig(weight=w))
        m = Morpher(panda, SphereNet(k=5.0), TorchKinematics(panda, device="cpu", dtype=torch.float64), cfg)
        Qm = m.morph(Q)
        contact = np.zeros(len(Q), bool)
        for k in range(4):  # every point of the path, not just its ends
            contact |= m.self_collision.in_collision(m.morph(Q, steps=k))
        assert contact.sum() >= 2  # the term is active on some samples
        err = np.abs(m.inverse(Qm) - Q).max(-1)
        sel = np.ones(len(Q), bool) if w == 10.0 else ~contact
        assert err[sel].max() < 1e-8
