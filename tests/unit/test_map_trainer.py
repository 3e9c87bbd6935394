"""The map-trainer service's handling of what peers send it, without zenoh: far readings outside the
workspace are dropped (one would stretch a map's input box for good), a map whose held-out split lacks
a class is still published in a form every receiver accepts, and the number of map ids is bounded."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from pdmp.occupancy import map_from_bytes
from pdmp.protocol import MapWeights, PointBatch, compare_maps, decode, encode
from pdmp_services.map_trainer import MAX_MAPS, MapTrainerService, register_args, workspace_bounds


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def _trainer(*extra: str) -> tuple[MapTrainerService, list]:
    p = argparse.ArgumentParser()
    register_args(p)
    args = p.parse_args(["--instance", "t1", "--epochs", "3", "--hidden", "8", "8", "--device", "cpu",
                         "--min-new-points", "10", *extra])
    t = MapTrainerService(args)
    t.prepare()
    published: list = []
    t._publish = lambda map_id, blob: published.append((map_id, blob))  # no zenoh here
    return t, published


def _points(map_id: str, xyz: np.ndarray, labels: np.ndarray) -> bytes:
    return encode(PointBatch(map_id=map_id, xyz=xyz.astype(np.float32), labels=labels.astype(np.uint8)))


def _scene_points(rng: np.random.Generator, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    xyz = rng.uniform(-1.0, 1.0, (n, 3))
    return xyz, (np.linalg.norm(xyz - 0.3, axis=1) < 0.4).astype(np.uint8)


def test_far_readings_are_dropped_and_do_not_stretch_the_map(rng):
    t, published = _trainer()
    xyz, lab = _scene_points(rng)
    # an invalid-depth reading 65.5 m away (a common driver quirk) and one at float32's edge
    xyz = np.vstack([xyz, [[65.5, 0.0, 0.0], [3e38, -3e38, 0.0]]])
    lab = np.concatenate([lab, [1, 1]])
    t.on_points(_points("cell", xyz, lab))
    assert t.counters.counts["points_outside_workspace"] == 2 and t.counters.counts["points"] == 600
    t.train("cell", t.maps["cell"])
    (map_id, blob), = published
    net, _ = map_from_bytes(decode(blob, MapWeights).weights)
    lo, hi = net.bounds
    assert max(map(abs, lo + hi)) < 1.2  # the points' box, padded 5 %: not stretched to 65 m


def test_a_batch_wholly_outside_the_workspace_creates_no_map(rng):
    t, _ = _trainer("--workspace", "-1", "-1", "0", "1", "1", "2")
    t.on_points(_points("far", np.full((5, 3), 4.0), np.ones(5)))
    assert "far" not in t.maps and t.counters.counts["points_outside_workspace"] == 5


def test_a_map_whose_holdout_lacks_a_class_is_published_without_that_score(rng):
    t, published = _trainer()
    xyz = rng.uniform(-1.0, 1.0, (1003, 3))
    lab = np.zeros(1003, np.uint8)
    lab[0] = 1  # one occupied point: the 10 % held-out split has none (or no free accuracy for it)
    t.on_points(_points("sparse", xyz, lab))
    t.train("sparse", t.maps["sparse"])
    (_, blob), = published
    msg = decode(blob, MapWeights)  # every receiver decodes it (a NaN score was refused as not finite)
    assert msg.version == 1 and "accuracy" in msg.metrics
    assert all(np.isfinite(v) for v in msg.metrics.values())


def test_map_ids_are_bounded(rng):
    t, _ = _trainer()
    xyz, lab = _scene_points(rng, 4)
    for i in range(MAX_MAPS + 3):
        t.on_points(_points(f"m{i}", xyz, lab))
    assert len(t.maps) == MAX_MAPS and t.counters.rejected["too_many_maps"] == 3
    t.on_points(_points("m0", xyz, lab))  # a known map still learns
    assert t.maps["m0"].n == 8


@pytest.mark.parametrize("bad", [[0, 0, 0, 1, 1], [0, 0, 0, 0, 1, 1], [0, 0, 0, 1, float("inf"), 1]])
def test_a_bad_workspace_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="--workspace"):
        workspace_bounds(bad)


def test_a_state_dir_it_cannot_write_does_not_stop_publishing(rng, tmp_path, monkeypatch):
    t, published = _trainer("--state-dir", str(tmp_path / "state"))
    xyz, lab = _scene_points(rng)
    t.on_points(_points("cell", xyz, lab))

    def denied(*a, **kw):
        raise PermissionError(13, "Permission denied")  # e.g. a volume owned by another uid

    monkeypatch.setattr(type(tmp_path), "write_bytes", denied)
    t.train("cell", t.maps["cell"])  # raised before, and the service exited (compose: a crash loop)
    assert [m for m, _ in published] == ["cell"] and t.counters.counts["persist_failures"] == 1


def test_a_restart_resumes_its_epoch_with_the_state_and_starts_a_later_one_without(rng, tmp_path):
    """Samplers order maps by epoch, then version: with --state-dir a restart keeps counting in the same
    epoch; without it, version 1 comes again under a later epoch and so still replaces what was there."""
    state = str(tmp_path / "state")
    xyz, lab = _scene_points(rng)
    t, published = _trainer("--state-dir", state)
    for _ in range(2):
        t.on_points(_points("cell", xyz, lab))
        t.train("cell", t.maps["cell"])
    first = [decode(b, MapWeights) for _, b in published]
    assert [m.version for m in first] == [1, 2] and first[0].epoch == first[1].epoch > 0
    resumed, published = _trainer("--state-dir", state)
    resumed.on_points(_points("cell", xyz, lab))
    resumed.train("cell", resumed.maps["cell"])
    (_, blob), = published
    resumed_map = decode(blob, MapWeights)
    assert (resumed_map.epoch, resumed_map.version) == (first[0].epoch, 3)
    fresh, published = _trainer()  # no state: counts from 1 again
    fresh.on_points(_points("cell", xyz, lab))
    fresh.train("cell", fresh.maps["cell"])
    (_, blob), = published
    again = decode(blob, MapWeights)
    assert again.version == 1 and compare_maps(again.epoch, again.version, first[1].epoch, first[1].version) == 1


def test_state_of_a_trainer_of_before_epochs_resumes_under_a_fresh_epoch(rng, tmp_path):
    """Persisted state without an epoch (0) resumes with one, so the deployment gets the restart rule."""
    from pdmp.protocol import encode as enc

    state = tmp_path / "state"
    xyz, lab = _scene_points(rng)
    t, published = _trainer("--state-dir", str(state))
    t.on_points(_points("cell", xyz, lab))
    t.train("cell", t.maps["cell"])
    old = decode(published[0][1], MapWeights)
    old.epoch = 0  # as a trainer of before epochs wrote it
    (state / "cell.map").write_bytes(enc(old))
    resumed, published = _trainer("--state-dir", str(state))
    assert resumed.maps["cell"].version == 1 and resumed.maps["cell"].epoch > 0
    resumed.on_points(_points("cell", xyz, lab))
    resumed.train("cell", resumed.maps["cell"])
    (_, blob), = published
    nxt = decode(blob, MapWeights)
    assert nxt.version == 2 and nxt.epoch == resumed.maps["cell"].epoch
    assert compare_maps(nxt.epoch, nxt.version, 0, 1) == 1  # newer for receivers holding the old (0, 1)
