"""The hostile generators of the fault suite produce only messages that MUST be refused (in process,
no services): the flood test's exact rejection accounting relies on none being valid by accident."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from faultlib import ROBOT, SCENE, count
from hostile import Hostile
from pdmp.errors import MapError
from pdmp.occupancy import map_from_bytes
from pdmp.protocol import MapWeights, PlanRequest, PointBatch, ProtocolError, SampleBatch, decode

pytestmark = pytest.mark.faults

N = count(300, 3000)


@pytest.fixture(scope="module")
def hostile(easy_query, tmp_path_factory):
    return Hostile(*easy_query, marker=tmp_path_factory.mktemp("h") / "unpickled")


def test_every_hostile_sample_batch_is_refused(hostile):
    from pdmp.robots import load_robot

    sp = load_robot(ROBOT).space
    rng = np.random.default_rng(1)
    reasons = Counter()
    for _ in range(N):
        try:
            m = decode(hostile.samples(rng), SampleBatch)
        except ProtocolError as exc:
            reasons[exc.reason] += 1
            continue
        # decodes: then the planner's own checks must refuse it (dof, limits, key/field agreement)
        Q = m.configs
        ok = (m.robot, m.map_id) == (ROBOT, SCENE) and Q.shape[1] == sp.dof and \
            bool(np.all(Q >= sp.lower - 1e-4) and np.all(Q <= sp.upper + 1e-4))
        assert not ok, m
        reasons["semantic"] += 1
    assert len(reasons) >= 8, reasons  # the families are all exercised


def test_every_hostile_plan_request_gets_its_expected_refusal(hostile):
    rng = np.random.default_rng(2)
    kinds = Counter()
    for _ in range(N):
        payload, kind = hostile.plan(rng)
        try:
            decode(payload, PlanRequest)
            assert kind != "malformed", payload[:200]
        except ProtocolError:
            assert kind == "malformed"
        kinds[kind] += 1
    assert set(kinds) == {"malformed", "bad_configuration", "unknown_robot", "unknown_scene", "unknown_planner"}


def test_every_hostile_map_and_point_batch_is_refused(hostile):
    rng = np.random.default_rng(3)
    for i in range(N):
        try:
            m = decode(hostile.maps(rng, version=10**9 + i), MapWeights)
        except ProtocolError:
            continue
        with pytest.raises(MapError):
            map_from_bytes(m.weights)
    for _ in range(N):
        with pytest.raises(ProtocolError):
            decode(hostile.points_msg(rng), PointBatch)
    assert not hostile.marker.exists()
