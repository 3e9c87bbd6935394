"""TorchKinematics vs pinocchio: poses, body points, Jacobians (float64), stencil option, CUDA."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import torch
from pdmp.errors import ConfigurationError, RobotError
from pdmp.kinematics import KinematicsConfig, TorchKinematics, farthest_point_sampling
from pdmp.robots import load_robot

ROBOTS = ("panda", "ur5", "jaco")


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return load_robot(request.param)


def _pin_reference(robot, Q, kin):
    """Per config: oMi homogeneous (J, 4, 4), body points from oMg (P, 3), ee frame (4, 4)."""
    model, gmodel = robot.model, robot.collision_model
    data, gdata = model.createData(), gmodel.createData()
    fid = model.getFrameId(robot.ee_frame)
    T, P, F = [], [], []
    for q in Q:
        pin.framesForwardKinematics(model, data, robot.to_pin(q))
        pin.updateGeometryPlacements(model, data, gmodel, gdata)
        T.append(np.stack([data.oMi[j].homogeneous for j in range(model.njoints)]))
        P.append(
            np.stack(
                [gdata.oMg[int(g)].act(x) for g, x in zip(kin.point_geometry, kin.point_geometry_local, strict=True)]
            )
        )
        F.append(data.oMf[fid].homogeneous)
    return np.stack(T), np.stack(P), np.stack(F)


def test_positions_match_pinocchio_1000_configs(robot):
    kin = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    Q = robot.space.sample_uniform(np.random.default_rng(1), 1000)
    Qt = torch.as_tensor(Q)
    T_ref, P_ref, F_ref = _pin_reference(robot, Q, kin)
    assert np.abs(kin.joint_poses(Qt).numpy() - T_ref).max() < 1e-6
    assert np.abs(kin.body_points(Qt).numpy() - P_ref).max() < 1e-6
    F = kin.frame_poses(Qt, [robot.ee_frame]).numpy()[:, 0]
    assert np.abs(F - F_ref).max() < 1e-6
    assert kin.link_poses(Qt).shape == (1000, robot.model.njoints, 4, 4)


def test_body_points_layout(robot):
    kin = TorchKinematics(robot, device="cpu", config=KinematicsConfig(points_per_link=5, min_lever=0.0))
    P = kin.n_points
    assert kin.point_joint.shape == (P,) and len(kin.point_link) == P
    assert (kin.point_joint > 0).all(), "base points never move and must be skipped"
    # every moving joint with geometry carries exactly points_per_link points (all have >= 5 vertices)
    counts = np.bincount(kin.point_joint, minlength=robot.model.njoints)[1:]
    assert set(counts.tolist()) == {5}
    assert (kin.point_geometry >= 0).all()
    out = kin.body_points(torch.zeros(3, robot.dof))
    assert out.shape == (3, P, 3) and out.dtype == torch.float32
    # points of one link are distinct and spread out (farthest-point sampling, not one vertex repeated)
    for j in np.unique(kin.point_joint):
        L = kin.local_points_np[kin.point_joint == j]
        d = np.linalg.norm(L[:, None] - L[None], axis=-1)[np.triu_indices(len(L), 1)]
        assert d.min() > 1e-3


def test_stencil_points():
    robot = load_robot("panda")
    kin = TorchKinematics(robot, device="cpu", dtype=torch.float64, config=KinematicsConfig(points="stencil"))
    assert kin.n_points == 6 * (robot.model.njoints - 1)
    Q = torch.as_tensor(robot.space.sample_uniform(np.random.default_rng(2), 5))
    P = kin.body_points(Q).reshape(5, -1, 6, 3)
    origins = kin.joint_poses(Q)[:, 1:, :3, 3]
    # the stencil is centred on each joint origin with 0.05 m arms
    assert torch.allclose(P.mean(2), origins, atol=1e-12)
    assert torch.allclose((P - origins[:, :, None]).norm(dim=-1), torch.full((5, 7, 6), 0.05, dtype=torch.float64))


def test_links_filter_and_bad_input():
    robot = load_robot("ur5")
    kin = TorchKinematics(robot, device="cpu", config=KinematicsConfig(links=("forearm_link", "wrist_3_joint")))
    assert set(kin.point_link) == {"forearm_link", "wrist_3_link"}
    with pytest.raises(RobotError, match="no_such_link"):
        TorchKinematics(robot, device="cpu", config=KinematicsConfig(links=("no_such_link",)))
    with pytest.raises(ConfigurationError, match="points"):
        KinematicsConfig(points="spheres")
    with pytest.raises(ConfigurationError, match=r"\(B, 6\)"):
        kin.body_points(torch.zeros(2, 7))
    with pytest.raises(RobotError, match="nope"):
        kin.frame_poses(torch.zeros(1, 6), ["nope"])


def test_autograd_jacobian_matches_finite_differences_and_pinocchio(robot):
    kin = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    Q = robot.space.sample_uniform(np.random.default_rng(3), 4)
    Qt = torch.as_tensor(Q)
    J_auto = torch.func.vmap(torch.func.jacrev(lambda q: kin.body_points(q[None])[0]))(Qt)  # (B, P, 3, dof)
    J_closed = kin.point_jacobians(Qt)
    h = 1e-6
    J_fd = torch.zeros_like(J_auto)
    for k in range(robot.dof):
        e = torch.zeros(robot.dof, dtype=torch.float64)
        e[k] = h
        J_fd[..., k] = (kin.body_points(Qt + e) - kin.body_points(Qt - e)) / (2 * h)
    assert (J_auto - J_fd).abs().max() < 1e-5
    assert (J_closed - J_auto).abs().max() < 1e-10
    # pinocchio: the end-effector frame's translational Jacobian (LOCAL_WORLD_ALIGNED), planning columns
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(robot.ee_frame)
    cols = [model.idx_vs[model.getJointId(n)] for n in robot.space.names]
    ee = lambda q: kin.frame_poses(q[None], [fid])[0, 0, :3, 3]  # noqa: E731
    for b in range(len(Q)):
        Jp = pin.computeFrameJacobian(model, data, robot.to_pin(Q[b]), fid, pin.LOCAL_WORLD_ALIGNED)[:3, cols]
        Jt = torch.func.jacrev(ee)(Qt[b]).numpy()
        assert np.abs(Jt - Jp).max() < 1e-5


def test_pullback_is_jacobian_transpose_product(robot):
    kin = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    Q = torch.as_tensor(robot.space.sample_uniform(np.random.default_rng(4), 16)).requires_grad_(True)
    G = torch.randn(16, kin.n_points, 3, generator=g, dtype=torch.float64)
    (ref,) = torch.autograd.grad((kin.body_points(Q) * G).sum(), Q)
    with torch.no_grad():
        out = kin.pullback(kin.forward(Q), G)
    assert out.shape == (16, robot.dof)
    assert (out - ref).abs().max() < 1e-10


def test_farthest_point_sampling_spreads():
    X = np.array([[0.0, 0, 0], [0.01, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0]])
    idx = farthest_point_sampling(X, 3)
    assert len(set(idx.tolist())) == 3
    assert not {0, 1} <= set(idx.tolist())  # never both of the two nearly coincident points
    assert len(farthest_point_sampling(X, 10)) == 5


@pytest.mark.gpu
def test_cuda_matches_cpu():
    if not torch.cuda.is_available():
        pytest.skip("CUDA not available")
    robot = load_robot("jaco")
    Q = torch.as_tensor(robot.space.sample_uniform(np.random.default_rng(5), 256))
    cpu = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    gpu = TorchKinematics(robot, device="cuda", dtype=torch.float64)
    assert gpu.device.type == "cuda"
    P = gpu.body_points(Q.cuda())
    assert P.device.type == "cuda"
    assert (P.cpu() - cpu.body_points(Q)).abs().max() < 1e-9
    st = gpu.forward(Q.cuda())
    G = torch.ones_like(st.points)
    assert (gpu.pullback(st, G).cpu() - cpu.pullback(cpu.forward(Q), G.cpu())).abs().max() < 1e-9
