"""The sampler service's map hot-swap without zenoh: maps are ordered by (trainer epoch, version), so a
map-trainer restarted without its state (version 1 again, under a later epoch) still replaces the
installed map, while an older one is ignored and counted."""

from __future__ import annotations

import argparse

import numpy as np
import torch
from pdmp.occupancy import OccupancyNet, map_to_bytes
from pdmp.protocol import MapWeights, SampleBatch, SampleTag, decode, encode
from pdmp_services.sampler import SamplerService, register_args


class _Pub:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(data)


class _Session:
    """The few zenoh calls ``SamplerService.setup`` makes, recorded."""

    def __init__(self) -> None:
        self.pubs: list[_Pub] = []

    def declare_publisher(self, key, **kw):
        self.pubs.append(_Pub())
        return self.pubs[-1]

    def declare_subscriber(self, key, handler):
        return object()

    def get(self, key, timeout=None):
        return []


def _weights(version: int, epoch: int) -> bytes:
    torch.manual_seed(version)
    net = OccupancyNet((-1.0, -1.0, -0.2), (1.0, 1.0, 1.5), hidden=(8, 8))
    return encode(MapWeights(map_id="divider", version=version, weights=map_to_bytes(net), epoch=epoch))


def test_maps_are_ordered_by_epoch_then_version():
    p = argparse.ArgumentParser()
    register_args(p)
    session = _Session()
    svc = SamplerService(p.parse_args(["--instance", "s1", "--robots", "panda", "--scenes", "divider",
                                       "--device", "cpu"]), session=session)
    svc.setup()
    assert svc.on_weights(_weights(7, epoch=100))
    assert not svc.on_weights(_weights(8, epoch=50))  # an older epoch, whatever its version
    assert svc.counters.counts["weights_older"] == 1
    assert svc.on_weights(_weights(1, epoch=200))  # the trainer restarted without its state
    assert svc.counters.counts["map_epochs_changed"] == 1
    assert not svc.on_weights(_weights(7, epoch=100))
    assert (svc.maps["divider"].version, svc.maps["divider"].epoch) == (1, 200)
    s, = svc.streams
    svc._publish(s, np.zeros((4, 7), np.float32), SampleTag.MORPHED)
    batch = decode(session.pubs[-1].sent[-1], SampleBatch)
    assert (batch.map_version, batch.map_epoch) == (1, 200)  # planners order the samples the same way


def test_the_installed_map_said_again_with_its_epoch_takes_it_up():
    """An upgraded trainer re-announces its resumed map (same version) with an epoch: later maps then
    compare by epoch, so its next restart without state still replaces the map."""
    p = argparse.ArgumentParser()
    register_args(p)
    svc = SamplerService(p.parse_args(["--instance", "s1", "--robots", "panda", "--scenes", "divider",
                                       "--device", "cpu"]), session=_Session())
    svc.setup()
    assert svc.on_weights(_weights(5, epoch=0))  # a trainer of before epochs
    assert not svc.on_weights(_weights(5, epoch=100))  # the same map, now with its epoch
    assert svc.maps["divider"].epoch == 100 and svc.streams[0].epoch == 100
    assert svc.on_weights(_weights(1, epoch=200))
