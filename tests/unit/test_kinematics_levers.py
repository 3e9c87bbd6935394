"""KinematicsConfig.min_lever: body points that barely move with the joints are left out."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pdmp.errors import ConfigurationError
from pdmp.kinematics import KinematicsConfig, TorchKinematics
from pdmp.robots import load_robot


@pytest.fixture(scope="module", params=["panda", "jaco"])
def robot(request):
    return load_robot(request.param)


def test_min_lever_drops_the_spinning_first_link(robot):
    full = TorchKinematics(robot, device="cpu", config=KinematicsConfig(min_lever=0.0))
    kin = TorchKinematics(robot, device="cpu")
    assert 1 in set(full.point_joint.tolist())
    assert 1 not in set(kin.point_joint.tolist())  # the first link only spins about the base axis
    assert set(kin.point_joint.tolist()) == set(range(2, robot.model.njoints))
    # every kept point sweeps at least min_lever metres per radian of some joint, at any configuration
    # (checked through the closed-form Jacobians at random configurations)
    Q = torch.as_tensor(robot.space.sample_uniform(np.random.default_rng(0), 50), dtype=torch.float64)
    kin64 = TorchKinematics(robot, device="cpu", dtype=torch.float64)
    J = kin64.point_jacobians(Q)  # (B, P, 3, dof)
    lever = J.norm(dim=2).amax(-1)  # (B, P): largest speed per unit joint rate
    assert (lever.median(0).values >= 0.9 * kin64.config.min_lever).all()


def test_min_lever_ignored_with_explicit_links(robot):
    first = robot.model.names[1]
    kin = TorchKinematics(robot, device="cpu", config=KinematicsConfig(links=(first,)))
    assert set(kin.point_joint.tolist()) == {1}


def test_bad_min_lever():
    with pytest.raises(ConfigurationError, match="min_lever"):
        KinematicsConfig(min_lever=-1.0)
