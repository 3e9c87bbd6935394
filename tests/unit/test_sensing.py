"""Depth sensing: ray casting, labelling, point files, PointData validation."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.errors import MapError
from pdmp.scenes.model import Obstacle, Pose, Scene
from pdmp.sensing import (
    DepthCamera,
    PointData,
    _slab,
    cast_rays,
    default_cameras,
    load_points,
    simulate_depth,
)

BOX_C = np.array([0.6, 0.0, 0.3])
BOX_S = np.array([0.3, 0.4, 0.5])
WS = ((-1.0, -1.0, -0.3), (1.2, 1.0, 1.3))


def box_scene() -> Scene:
    return Scene("box", (Obstacle("b", "box", tuple(BOX_S), Pose(tuple(BOX_C))),), WS)


def in_box(x: np.ndarray, pad: float) -> np.ndarray:
    return (np.abs(x - BOX_C) <= BOX_S / 2 + pad).all(axis=1)


def test_point_data_validation_names_the_problem():
    with pytest.raises(MapError, match="NaN"):
        PointData(np.array([[0.0, 0.0, np.nan]]), np.array([1]))
    with pytest.raises(MapError, match="inf"):
        PointData(np.array([[0.0, np.inf, 0.0]]), np.array([0]))
    with pytest.raises(MapError, match=r"label\[1\] = 2"):
        PointData(np.zeros((3, 3)), np.array([0, 2, 1]))
    with pytest.raises(MapError, match=r"\(N, 3\)"):
        PointData(np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(MapError, match="match xyz"):
        PointData(np.zeros((4, 3)), np.zeros(3))
    d = PointData(np.zeros((2, 3)), np.array([True, False]))
    assert d.xyz.dtype == np.float32 and d.label.dtype == np.uint8 and d.n_occupied == 1


def test_camera_rays_are_unit_and_centred_on_target():
    cam = DepthCamera((2.0, 0.5, 1.0), (0.0, 0.0, 0.0), width=5, height=3, hfov_deg=60.0)
    o, d = cam.rays()
    assert o.shape == d.shape == (15, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    fwd = -np.array(cam.eye) / np.linalg.norm(cam.eye)
    np.testing.assert_allclose(d[7], fwd, atol=1e-12)  # the centre pixel of an odd image
    # the horizontal field of view spans hfov between the outer pixel *edges*
    half = np.degrees(np.arccos(np.clip(d[5] @ fwd, -1, 1)))
    assert half == pytest.approx(np.degrees(np.arctan(np.tan(np.radians(30)) * 0.8)), abs=1e-6)
    down = DepthCamera((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=4, height=4)  # view along up: no NaN
    assert np.isfinite(down.rays()[1]).all()
    with pytest.raises(MapError, match="coincide"):
        DepthCamera((1.0, 1.0, 1.0), (1.0, 1.0, 1.0))


def test_cast_rays_matches_analytic_box_ranges():
    scene = box_scene()
    cam = DepthCamera((2.5, 0.7, 1.2), tuple(BOX_C), width=40, height=30, hfov_deg=20.0)
    o, d = cam.rays()
    t = cast_rays(scene.trimesh(), o, d)
    t_in, t_out = _slab(o, d, BOX_C - BOX_S / 2, BOX_C + BOX_S / 2)
    hit = t_in <= t_out
    assert 0.2 < hit.mean() < 1.0  # some rays hit, some miss
    np.testing.assert_array_equal(np.isfinite(t), hit)
    np.testing.assert_allclose(t[hit], t_in[hit], atol=1e-9)


def test_simulate_depth_labels_occupied_at_surface_and_free_outside():
    scene = box_scene()
    cam = DepthCamera((2.5, 0.7, 1.2), tuple(BOX_C), width=40, height=30, hfov_deg=60.0)
    data = simulate_depth(scene, [cam], np.random.default_rng(1), free_per_ray=6, shell_depth=0.02)
    occ, free = data.xyz[data.label == 1], data.xyz[data.label == 0]
    assert len(occ) > 100 and len(free) > 1000
    assert in_box(occ, 1e-5).all()  # at/inside the surface, never in front of it
    assert not in_box(occ, -0.025).any()  # but within the thin shell
    assert not in_box(free, -1e-3).any()  # free points never inside the obstacle
    lo, hi = np.array(WS[0]), np.array(WS[1])
    assert ((data.xyz >= lo - 1e-5) & (data.xyz <= hi + 1e-5)).all()
    again = simulate_depth(scene, [cam], np.random.default_rng(1), free_per_ray=6, shell_depth=0.02)
    np.testing.assert_array_equal(again.xyz, data.xyz)


def test_rays_that_miss_give_free_points_up_to_range():
    scene = box_scene()
    cam = DepthCamera((0.0, 0.0, 0.5), (-1.0, 0.0, 0.5), width=8, height=6, max_range=0.8)
    data = simulate_depth(scene, [cam], np.random.default_rng(0), free_per_ray=5, clip_to_workspace=False)
    assert data.n_occupied == 0 and data.n_free == 8 * 6 * 5
    assert np.linalg.norm(data.xyz - np.array(cam.eye), axis=1).max() <= 0.8 + 1e-6


def test_default_cameras_see_the_workspace_from_all_sides():
    scene = box_scene()
    cams = default_cameras(scene, width=24, height=18)
    assert len(cams) >= 3
    data = simulate_depth(scene, cams, np.random.default_rng(0))
    assert data.n_occupied > 0
    # the free points fill every octant of the workspace box
    lo, hi = np.array(WS[0]), np.array(WS[1])
    free = data.xyz[data.label == 0]
    octant = ((free - lo) / (hi - lo) > 0.5).astype(int) @ np.array([1, 2, 4])
    assert set(np.unique(octant)) == set(range(8))



def _open_box_scene() -> Scene:
    """A compartment 0.5-0.9 m in front of the base, open only towards it (-x): back, top, bottom, sides."""
    t = 0.02
    parts = [("back", (t, 0.5, 0.4), (0.9, 0.0, 0.2)), ("top", (0.4, 0.5, t), (0.7, 0.0, 0.4)),
             ("bottom", (0.4, 0.5, t), (0.7, 0.0, 0.0)), ("left", (0.4, t, 0.4), (0.7, 0.25, 0.2)),
             ("right", (0.4, t, 0.4), (0.7, -0.25, 0.2))]
    return Scene("open_box", tuple(Obstacle(n, "box", sz, Pose(c)) for n, sz, c in parts), WS)


def test_robot_view_cameras_see_into_openings_facing_the_robot():
    scene = _open_box_scene()
    inside = lambda x: ((x[:, 0] > 0.55) & (x[:, 0] < 0.85) & (np.abs(x[:, 1]) < 0.2)  # noqa: E731
                        & (x[:, 2] > 0.05) & (x[:, 2] < 0.35))
    counts = {}
    for rv in (False, True):
        cams = default_cameras(scene, width=32, height=24, robot_view=rv)
        data = simulate_depth(scene, cams, np.random.default_rng(0))
        counts[rv] = int(inside(data.xyz[data.label == 0]).sum())
    assert len(default_cameras(scene, robot_view=True)) == len(default_cameras(scene, robot_view=False)) + 4
    # from outside the box its inside is barely seen; the robot's own view looks straight in
    assert counts[True] > 3 * max(counts[False], 1) and counts[True] > 200

def test_noise_perturbs_ranges():
    scene = box_scene()
    kw = dict(width=20, height=15, hfov_deg=50.0)
    a = simulate_depth(scene, [DepthCamera((2.5, 0.0, 0.3), tuple(BOX_C), **kw)], np.random.default_rng(0),
                       shell_per_hit=0)
    b = simulate_depth(scene, [DepthCamera((2.5, 0.0, 0.3), tuple(BOX_C), noise_std=0.01, **kw)],
                       np.random.default_rng(0), shell_per_hit=0)
    xa = np.sort(a.xyz[a.label == 1][:, 0])
    xb = np.sort(b.xyz[b.label == 1][:, 0])
    assert xa.std() < 1e-4 < xb.std()  # the front face is a plane x = const without noise


# ----------------------------------------------------------------------------------------- files

ORIGIN = np.array([0.1, -0.2, 0.5])


def _hits(n=50, seed=0):
    return np.random.default_rng(seed).uniform(-0.5, 0.5, (n, 3)) + np.array([1.0, 0.0, 0.5])


def _check_carved(data: PointData, hits: np.ndarray, free_per_ray: int):
    occ, free = data.xyz[data.label == 1], data.xyz[data.label == 0]
    assert len(occ) == 3 * len(hits)  # surface point + the default shell of 2
    assert len(free) == free_per_ray * len(hits)
    # every free point lies on a ray from the origin, before a hit
    d_hits = (hits - ORIGIN) / np.linalg.norm(hits - ORIGIN, axis=1, keepdims=True)
    v = free - ORIGIN
    cos = (v / np.linalg.norm(v, axis=1, keepdims=True)) @ d_hits.T
    best = cos.argmax(axis=1)
    assert cos.max(axis=1).min() > 1 - 1e-5
    assert (np.linalg.norm(v, axis=1) < np.linalg.norm(hits[best] - ORIGIN, axis=1)).all()
    # surface points sit on the hits (float32 + the 3 mm offset)
    dist = np.linalg.norm(occ[:, None] - hits[None], axis=2).min(axis=1)
    assert dist.max() < 0.0205


def test_load_npz_roundtrip_and_bad_labels(tmp_path):
    d = PointData(np.random.default_rng(0).normal(size=(20, 3)), np.arange(20) % 2)
    d.save_npz(tmp_path / "p.npz")
    e = load_points(tmp_path / "p.npz")
    np.testing.assert_array_equal(e.xyz, d.xyz)
    np.testing.assert_array_equal(e.label, d.label)
    np.savez(tmp_path / "bad.npz", xyz=np.zeros((3, 3)), label=np.array([0, 1, 3]))
    with pytest.raises(MapError, match="label"):
        load_points(tmp_path / "bad.npz")
    np.savez(tmp_path / "nan.npz", xyz=np.array([[0, 0, np.nan]]), label=np.array([1]))
    with pytest.raises(MapError, match="NaN"):
        load_points(tmp_path / "nan.npz")
    np.savez(tmp_path / "nolabel.npz", xyz=np.zeros((3, 3)))
    with pytest.raises(MapError, match="'label'"):
        load_points(tmp_path / "nolabel.npz")


def _ply_header(n, fmt, origin=True):
    lines = ["ply", f"format {fmt} 1.0"]
    if origin:
        lines.append("comment sensor_origin " + " ".join(str(v) for v in ORIGIN))
    lines += [f"element vertex {n}", "property float x", "property float y", "property float z", "end_header"]
    return ("\n".join(lines) + "\n").encode()


def test_load_ply_ascii_and_binary_carve_free_space(tmp_path):
    hits = _hits().astype(np.float32).astype(np.float64)
    (tmp_path / "a.ply").write_bytes(
        _ply_header(len(hits), "ascii") + "".join(f"{x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in hits).encode())
    (tmp_path / "b.ply").write_bytes(_ply_header(len(hits), "binary_little_endian") + hits.astype("<f4").tobytes())
    for name in ("a.ply", "b.ply"):
        data = load_points(tmp_path / name, free_per_ray=4, rng=np.random.default_rng(0))
        _check_carved(data, hits, 4)
    (tmp_path / "c.ply").write_bytes(_ply_header(len(hits), "ascii", origin=False)
                                     + "".join(f"{x} {y} {z}\n" for x, y, z in hits).encode())
    with pytest.raises(MapError, match="sensor origin"):
        load_points(tmp_path / "c.ply")
    _check_carved(load_points(tmp_path / "c.ply", origin=ORIGIN, free_per_ray=2), hits, 2)


def _pcd(hits, data_mode):
    head = ["# .PCD v0.7", "VERSION 0.7", "FIELDS x y z intensity", "SIZE 4 4 4 4", "TYPE F F F F",
            "COUNT 1 1 1 1", f"WIDTH {len(hits)}", "HEIGHT 1",
            "VIEWPOINT " + " ".join(str(v) for v in ORIGIN) + " 1 0 0 0", f"POINTS {len(hits)}", f"DATA {data_mode}"]
    body = np.column_stack([hits, np.ones(len(hits))]).astype("<f4")
    if data_mode == "ascii":
        payload = "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in body).encode()
    else:
        payload = body.tobytes()
    return ("\n".join(head) + "\n").encode() + payload


def test_load_pcd_ascii_and_binary_use_viewpoint(tmp_path):
    hits = _hits(40, seed=3).astype(np.float32).astype(np.float64)
    for mode in ("ascii", "binary"):
        p = tmp_path / f"{mode}.pcd"
        p.write_bytes(_pcd(hits, mode))
        _check_carved(load_points(p, free_per_ray=3), hits, 3)
    # NaN points (no return in an organised cloud) are dropped, not labelled
    with_nan = np.vstack([hits, [[np.nan, np.nan, np.nan]]])
    (tmp_path / "nan.pcd").write_bytes(_pcd(with_nan, "binary"))
    _check_carved(load_points(tmp_path / "nan.pcd", free_per_ray=3), hits, 3)
    (tmp_path / "cmp.pcd").write_bytes(_pcd(hits, "binary_compressed"))
    with pytest.raises(MapError, match="binary_compressed"):
        load_points(tmp_path / "cmp.pcd")
    (tmp_path / "trunc.pcd").write_bytes(_pcd(hits, "binary")[:-20])
    with pytest.raises(MapError, match="truncated"):
        load_points(tmp_path / "trunc.pcd")


def test_load_points_unknown_or_missing_file(tmp_path):
    with pytest.raises(MapError, match="not found"):
        load_points(tmp_path / "none.npz")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(MapError, match="unknown point file type"):
        load_points(tmp_path / "x.xyz")
