"""Occupancy net: training quality, warm start, (de)serialisation and its validation."""

from __future__ import annotations

import pickle
from dataclasses import replace

import msgpack
import numpy as np
import pytest
import torch
from pdmp.errors import MapError
from pdmp.occupancy import (
    MAP_SCHEMA_VERSION,
    OccupancyConfig,
    OccupancyNet,
    load_map,
    map_from_bytes,
    map_to_bytes,
    save_map,
    train_occupancy,
)
from pdmp.sensing import PointData

LO, HI = (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)
SMALL = OccupancyConfig(hidden=(32, 32), epochs=25, batch_size=512, lr=1e-2, patience=25, device="cpu")


def sphere_data(n=12000, seed=0, r=0.45) -> PointData:
    """Uniform points in the cube, occupied inside a sphere at (0.2, 0, 0): about 5 % occupied."""
    x = np.random.default_rng(seed).uniform(-1, 1, (n, 3))
    lab = np.linalg.norm(x - [0.2, 0.0, 0.0], axis=1) < r
    return PointData(x, lab)


@pytest.fixture(scope="module")
def trained():
    torch.set_num_threads(1)
    return train_occupancy(sphere_data(), SMALL, progress=False, workspace=(LO, HI))


def test_training_learns_an_imbalanced_shape(trained):
    net, rep = trained
    assert rep.accuracy >= 0.95 and rep.occupied_recall >= 0.9 and rep.free_accuracy >= 0.9
    assert rep.n_occupied + rep.n_free == rep.n_points == 12000
    assert rep.n_train + rep.n_holdout == rep.n_points
    assert 1 <= rep.epochs <= SMALL.epochs and rep.seconds > 0 and len(rep.history) == rep.epochs
    # fresh points, not the training set
    test = sphere_data(4000, seed=5)
    p = net.predict(test.xyz) > 0.5
    assert (p == test.label.astype(bool)).mean() >= 0.95
    assert net.predict(np.array([[0.2, 0.0, 0.0]]))[0] > 0.9
    assert net.predict(np.array([[-0.8, 0.8, 0.8]]))[0] < 0.1


def test_forward_is_sigmoid_of_logits_and_shapes(trained):
    net, _ = trained
    x = torch.rand(7, 3) * 2 - 1
    lg = net.logits(x)
    assert lg.shape == (7,)
    torch.testing.assert_close(net(x), torch.sigmoid(lg))
    assert net.bounds == (LO, HI) and net.hidden == (32, 32)


def test_training_is_seeded():
    cfg = OccupancyConfig(hidden=(16,), epochs=2, batch_size=256, device="cpu", seed=3)
    d = sphere_data(2000)
    a, _ = train_occupancy(d, cfg, progress=False, workspace=(LO, HI))
    b, _ = train_occupancy(d, cfg, progress=False, workspace=(LO, HI))
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(pa, pb)


def test_warm_start_leaves_the_given_net_untouched(trained):
    net, _ = trained
    before = [p.detach().clone() for p in net.parameters()]
    cfg = OccupancyConfig(hidden=(8,), epochs=2, device="cpu")  # hidden ignored: the warm net's is kept
    shifted = sphere_data(3000, seed=1, r=0.3)
    net2, rep = train_occupancy(shifted, cfg, net=net, progress=False)
    assert net2 is not net and net2.hidden == net.hidden and net2.bounds == net.bounds
    assert net2.fourier_features == net.fourier_features == 16 and torch.equal(net2.B, net.B)
    for p, q in zip(net.parameters(), before, strict=True):
        torch.testing.assert_close(p, q)
    assert any(not torch.equal(p, q) for p, q in zip(net2.parameters(), before, strict=True))


def test_training_rejects_single_class_data():
    with pytest.raises(MapError, match="both occupied and free"):
        train_occupancy(PointData(np.zeros((10, 3)), np.zeros(10)), SMALL, progress=False)


def test_config_validation():
    with pytest.raises(MapError, match="hidden"):
        OccupancyConfig(hidden=(0, 4))
    with pytest.raises(MapError, match="holdout"):
        OccupancyConfig(holdout=0.7)
    with pytest.raises(MapError, match="upper > lower"):
        OccupancyNet((0, 0, 0), (1, -1, 1))


# ------------------------------------------------------------------------------ serialisation


def test_bytes_and_file_roundtrip(trained, tmp_path):
    net, rep = trained
    blob = map_to_bytes(net, rep)
    net2, meta = map_from_bytes(blob)
    x = torch.rand(100, 3) * 2 - 1
    torch.testing.assert_close(net2.logits(x), net.logits(x))
    assert meta["accuracy"] == pytest.approx(rep.accuracy) and meta["hidden"] == [32, 32]
    save_map(tmp_path / "m.pdmpmap", net, {"scene": "s", "stats": {"n": 3}})
    net3, meta3 = load_map(tmp_path / "m.pdmpmap")
    torch.testing.assert_close(net3.logits(x), net.logits(x))
    assert meta3 == {"scene": "s", "stats": {"n": 3}}
    doc = msgpack.unpackb(blob)
    assert doc["version"] == MAP_SCHEMA_VERSION and doc["arch"]["hidden"] == [32, 32]
    assert doc["arch"]["fourier_features"] == SMALL.fourier_features == 16
    assert doc["tensors"]["mlp.0.weight"]["shape"] == [32, 3 + 2 * SMALL.fourier_features]
    assert doc["tensors"]["B"]["shape"] == [16, 3]
    torch.testing.assert_close(net2.B, net.B, rtol=0, atol=0)


def _tamper(blob: bytes, fn) -> bytes:
    doc = msgpack.unpackb(blob)
    fn(doc)
    return msgpack.packb(doc, use_bin_type=True)


def _set_nan(doc):
    a = np.frombuffer(doc["tensors"]["mlp.2.bias"]["data"], "<f4").copy()
    a[0] = np.nan
    doc["tensors"]["mlp.2.bias"]["data"] = a.tobytes()


BAD = [
    ("version", lambda d: d.update(version=MAP_SCHEMA_VERSION + 1)),
    ("schema", lambda d: d.update(schema="something.else")),
    ("needs", lambda d: d["tensors"]["mlp.0.weight"].update(shape=[3, 32])),
    ("missing", lambda d: d["tensors"].pop("mlp.4.bias")),
    ("missing", lambda d: d["arch"].update(hidden=[32, 32, 32])),
    ("bytes", lambda d: d["tensors"]["mlp.2.weight"].update(data=b"\0" * 12)),
    ("NaN", _set_nan),
    ("bounds", lambda d: d.update(bounds=[[0, 0, 0], [1, float("nan"), 1]])),
    ("architecture", lambda d: d["arch"].update(activation="relu")),
    ("'B' has shape", lambda d: d["tensors"]["B"].update(shape=[3, 16])),
    ("NaN", lambda d: d["tensors"]["B"].update(data=np.full((16, 3), np.nan, "<f4").tobytes())),
    ("missing", lambda d: d["tensors"].pop("B")),
    ("fourier_features=8", lambda d: d["arch"].update(fourier_features=8)),
    ("fourier_features must be", lambda d: d["arch"].update(fourier_features=-2)),
    ("fourier_scale", lambda d: d["arch"].update(fourier_scale=float("nan"))),
    ("needs arch.fourier_features", lambda d: d["arch"].pop("fourier_features")),
    ("version 1 has no Fourier", lambda d: d.update(version=1)),
    # wrong types inside a tensor record (these raised TypeError, which killed the sampler)
    ("not a \\(dtype, shape, bytes\\) record", lambda d: d["tensors"]["B"].update(shape=5)),
    ("not a \\(dtype, shape, bytes\\) record", lambda d: d["tensors"]["B"].update(dtype=["float32"])),
    ("not a \\(dtype, shape, bytes\\) record", lambda d: d["tensors"]["B"].pop("shape")),
    ("'B' has shape", lambda d: d["tensors"]["B"].update(shape=["16", 3])),
]


@pytest.mark.parametrize("match,fn", BAD, ids=[f"{i}-{m}" for i, (m, _) in enumerate(BAD)])
def test_bad_map_is_rejected_and_previous_map_stays_in_use(trained, tmp_path, match, fn):
    net, rep = trained
    good = tmp_path / "good.pdmpmap"
    save_map(good, net, rep)
    current, _ = load_map(good)  # the map in use
    x = torch.rand(50, 3) * 2 - 1
    ref = current.logits(x).detach().clone()
    bad = tmp_path / "bad.pdmpmap"
    bad.write_bytes(_tamper(good.read_bytes(), fn))
    with pytest.raises(MapError, match=match):
        load_map(bad)
    torch.testing.assert_close(current.logits(x), ref)  # nothing changed


def test_pickles_and_garbage_are_never_loaded(tmp_path, trained):
    net, _ = trained
    p = tmp_path / "torch.pt"
    torch.save(net.state_dict(), p)
    with pytest.raises(MapError):
        load_map(p)
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (tmp_path / "evil.pdmpmap").write_bytes(pickle.dumps(Evil()))
    with pytest.raises(MapError):
        load_map(tmp_path / "evil.pdmpmap")
    assert not marker.exists()
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "nope.pdmpmap")


# ------------------------------------------------------------------------------ Fourier features


def test_fourier_config_validation():
    assert OccupancyConfig().fourier_features == 16 and OccupancyConfig().fourier_scale == 2.0
    assert OccupancyConfig().pos_weight == 1.0
    OccupancyConfig(fourier_features=0, pos_weight=None)  # the plain MLP, balanced loss
    for bad in (-1, 2.5, True):
        with pytest.raises(MapError, match="fourier_features"):
            OccupancyConfig(fourier_features=bad)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(MapError, match="fourier_scale"):
            OccupancyConfig(fourier_scale=bad)
    with pytest.raises(MapError, match="pos_weight"):
        OccupancyConfig(pos_weight=0.0)
    with pytest.raises(MapError, match="fourier_features"):
        OccupancyNet(LO, HI, (8,), fourier_features=-3)


def test_fourier_net_layout_encoding_and_seeding():
    plain = OccupancyNet(LO, HI, (8,))
    assert plain.fourier_features == 0 and not hasattr(plain, "B") and plain.mlp[0].in_features == 3
    net = OccupancyNet((0.0, -1.0, 0.0), (2.0, 1.0, 4.0), (8,), fourier_features=5, fourier_scale=3.0, seed=7)
    assert net.B.shape == (5, 3) and net.mlp[0].in_features == 13 and "B" in dict(net.named_buffers())
    assert "B" not in dict(net.named_parameters())  # fixed, not trained
    torch.testing.assert_close(net.B, OccupancyNet(LO, HI, (4,), 5, 3.0, seed=7).B, rtol=0, atol=0)
    assert not torch.equal(net.B, OccupancyNet(LO, HI, (4,), 5, 3.0, seed=8).B)
    wide = OccupancyNet(LO, HI, (4,), fourier_features=4000, fourier_scale=2.0, seed=1)
    assert abs(float(wide.B.std()) - 2.0) < 0.1 and abs(float(wide.B.mean())) < 0.1
    x = torch.tensor([[1.0, 0.0, 2.0], [2.0, 1.0, 4.0]])  # centre and upper corner of the box
    u = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    z = np.pi * u @ net.B.t()
    torch.testing.assert_close(net.encode(x), torch.cat([u, torch.sin(z), torch.cos(z)], -1))
    assert net.logits(x).shape == (2,)


def _v1_blob(net: OccupancyNet) -> bytes:
    """A version-1 file as the previous pdmp wrote it: no fourier keys in arch, no B."""
    doc = msgpack.unpackb(map_to_bytes(net))
    doc["version"] = 1
    doc["arch"] = {"input": 3, "hidden": list(net.hidden), "activation": "tanh", "output": "sigmoid"}
    return msgpack.packb(doc, use_bin_type=True)


def test_version_1_maps_still_load():
    torch.manual_seed(4)
    net = OccupancyNet(LO, HI, (16, 16))
    net2, meta = map_from_bytes(_v1_blob(net))
    assert net2.fourier_features == 0 and net2.hidden == (16, 16) and meta == {}
    x = torch.rand(64, 3) * 2 - 1
    torch.testing.assert_close(net2.logits(x), net.logits(x))
    doc = msgpack.unpackb(map_to_bytes(net))  # a plain net written now: version 2, fourier_features 0
    assert doc["version"] == MAP_SCHEMA_VERSION == 2 and doc["arch"]["fourier_features"] == 0
    assert "B" not in doc["tensors"]
    torch.testing.assert_close(map_from_bytes(map_to_bytes(net))[0].logits(x), net.logits(x))


def test_fourier_map_keeps_a_thin_gap_open_where_the_plain_mlp_closes_it():
    """A 0.2-thick wall with a 0.2-wide slot through it, same small net and training: the encoded map
    predicts the slot free and the wall occupied; the plain MLP (spectral bias) blurs the slot shut."""
    torch.set_num_threads(1)
    x = np.random.default_rng(2).uniform(-1, 1, (16000, 3))
    data = PointData(x, (np.abs(x[:, 0]) < 0.1) & ~(np.abs(x[:, 1]) < 0.1))
    g = np.linspace(-0.9, 0.9, 7)
    probe_slot = np.stack([np.zeros(7), np.zeros(7), g], 1)  # the middle of the slot
    probe_wall = np.stack([np.zeros(7), np.full(7, 0.5), g], 1)  # the wall beside it
    cfg = OccupancyConfig(hidden=(32, 32), epochs=25, batch_size=512, lr=1e-2, patience=25, device="cpu")
    net, rep = train_occupancy(data, cfg, progress=False, workspace=(LO, HI))
    assert rep.fourier_features == 16 and rep.accuracy >= 0.97 and rep.occupied_recall >= 0.85
    assert (net.predict(probe_slot) < 0.5).all() and (net.predict(probe_wall) > 0.5).all()
    plain, _ = train_occupancy(data, replace(cfg, fourier_features=0), progress=False, workspace=(LO, HI))
    assert plain.fourier_features == 0 and (plain.predict(probe_slot) > 0.5).any()
