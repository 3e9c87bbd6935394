"""Depth sensing: labelled occupancy points from simulated pinhole depth cameras or from point-cloud files.

Every source turns *rays* into labelled points the way real depth data does (paper section 3.1):

- a ray that returns at range ``t_hit`` gives an **occupied** point (label 1) at the surface, pushed
  ``surface_offset`` metres along the ray into the obstacle, plus ``shell_per_hit`` points spread
  uniformly in a thin shell ``[0, shell_depth]`` behind the surface (so the map sees the obstacle as a
  volume, not a zero-width skin). Simulated depth knows where each ray leaves the obstacle and
  keeps the shell inside it; for file data (no such knowledge) walls thinner than ``shell_depth``
  are overstated by at most that;
- ``free_per_ray`` points drawn uniformly along the ray *before* the hit (stopping ``free_margin``
  short of it) are **free** (label 0);
- a ray that returns nothing gives free points up to the sensor range.

Free-space coverage where the robot moves: when a ``workspace`` box is given, the free points of a
ray are drawn only on the part of the ray inside that box (the slab intersection), so the free
samples cover the seen workspace rather than the air between the sensor and it. Points outside the
box are dropped: the map's domain is the workspace.

Ray casting uses trimesh's pure-numpy ray/triangle intersector. Its broad phase normally needs the
``rtree`` package; when that is absent, a vectorised numpy AABB index (:class:`_NumpyAabbIndex`)
stands in for it. Keep camera resolutions modest (tens of thousands of rays).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MapError

log = logging.getLogger(__name__)

OCCUPIED = 1
FREE = 0


@dataclass(frozen=True)
class PointData:
    """Labelled occupancy points: ``xyz`` ``(N, 3)`` float32 (base frame, metres), ``label`` ``(N,)``
    uint8 (1 occupied, 0 free). Construction validates shapes, finiteness and labels (MapError)."""

    xyz: np.ndarray
    label: np.ndarray

    def __post_init__(self) -> None:
        try:
            xyz = np.asarray(self.xyz, dtype=np.float64)
            lab = np.asarray(self.label)
        except (TypeError, ValueError) as exc:
            raise MapError(f"point data: xyz/label are not numeric arrays ({exc})") from None
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise MapError(f"point data: xyz must have shape (N, 3), got {xyz.shape}")
        if lab.ndim != 1 or lab.shape[0] != xyz.shape[0]:
            raise MapError(f"point data: label must have shape ({xyz.shape[0]},) to match xyz, got {lab.shape}")
        bad = ~np.isfinite(xyz).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MapError(f"point data: {int(bad.sum())} point(s) with NaN/inf coordinates (first at index {i})")
        if lab.size and not np.issubdtype(lab.dtype, np.number) and lab.dtype != bool:
            raise MapError(f"point data: labels must be numbers 0/1, got dtype {lab.dtype}")
        if lab.size:
            labf = lab.astype(np.float64)
            wrong = (labf != 0) & (labf != 1)
            if wrong.any():
                i = int(np.flatnonzero(wrong)[0])
                raise MapError(f"point data: labels must be 0 (free) or 1 (occupied); label[{i}] = {lab[i].item()!r}")
        object.__setattr__(self, "xyz", np.ascontiguousarray(xyz, dtype=np.float32))
        object.__setattr__(self, "label", np.ascontiguousarray(lab, dtype=np.uint8))

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def n_occupied(self) -> int:
        return int(self.label.sum())

    @property
    def n_free(self) -> int:
        return len(self) - self.n_occupied

    @staticmethod
    def concatenate(parts: list[PointData]) -> PointData:
        if not parts:
            return PointData(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8))
        return PointData(np.concatenate([p.xyz for p in parts]), np.concatenate([p.label for p in parts]))

    def save_npz(self, path: str | Path) -> None:
        """Write ``xyz`` and ``label`` to an ``.npz`` (readable by :func:`load_points`)."""
        np.savez_compressed(path, xyz=self.xyz, label=self.label)


@dataclass(frozen=True)
class DepthCamera:
    """A pinhole depth camera looking from ``eye`` at ``target`` (``up`` fixes the roll).

    ``hfov_deg`` is the horizontal field of view; the vertical one follows from the aspect ratio
    (square pixels). Returns beyond ``max_range`` (metres) count as no return. ``noise_std`` is the
    standard deviation (metres) of Gaussian noise on each returned range.
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    width: int = 80
    height: int = 60
    hfov_deg: float = 70.0
    max_range: float = 5.0
    noise_std: float = 0.0

    def __post_init__(self) -> None:
        e, t, u = (np.asarray(v, dtype=float) for v in (self.eye, self.target, self.up))
        for name, v in (("eye", e), ("target", t), ("up", u)):
            if v.shape != (3,) or not np.isfinite(v).all():
                raise MapError(f"depth camera: {name} must be 3 finite numbers, got {getattr(self, name)!r}")
        if np.linalg.norm(t - e) < 1e-9:
            raise MapError("depth camera: eye and target coincide")
        if int(self.width) < 1 or int(self.height) < 1:
            raise MapError(f"depth camera: resolution must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.hfov_deg < 179.0:
            raise MapError(f"depth camera: hfov_deg must be in (0, 179), got {self.hfov_deg}")
        if not self.max_range > 0 or not math.isfinite(self.max_range):
            raise MapError(f"depth camera: max_range must be positive and finite, got {self.max_range}")
        if not self.noise_std >= 0:
            raise MapError(f"depth camera: noise_std must be >= 0, got {self.noise_std}")

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins ``(R, 3)`` (all the eye) and unit directions ``(R, 3)``, R = width * height,
        through the pixel centres of the image plane at unit focal distance."""
        eye = np.asarray(self.eye, dtype=float)
        fwd = np.asarray(self.target, dtype=float) - eye
        fwd /= np.linalg.norm(fwd)
        up = np.asarray(self.up, dtype=float)
        if np.linalg.norm(np.cross(fwd, up)) < 1e-6:  # looking along up: any perpendicular roll will do
            up = np.array([1.0, 0.0, 0.0]) if abs(fwd[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        right = np.cross(fwd, up)
        right /= np.linalg.norm(right)
        cam_up = np.cross(right, fwd)
        half_w = math.tan(math.radians(self.hfov_deg) / 2.0)
        half_h = half_w * self.height / self.width
        u = (np.arange(self.width) + 0.5) / self.width * 2.0 - 1.0
        v = (np.arange(self.height) + 0.5) / self.height * 2.0 - 1.0
        uu, vv = np.meshgrid(u * half_w, -v * half_h)
        d = fwd[None] + uu.reshape(-1, 1) * right[None] + vv.reshape(-1, 1) * cam_up[None]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(eye, d.shape).copy(), d


class _NumpyAabbIndex:
    """Stand-in for the ``rtree.Index`` that trimesh's ray intersector queries (``bounds`` and
    ``intersection(box)``): a vectorised AABB overlap test over all triangles. Used only when
    ``rtree`` is not installed."""

    def __init__(self, triangles: np.ndarray) -> None:
        self._lo = triangles.min(axis=1)
        self._hi = triangles.max(axis=1)
        self.bounds = np.concatenate([self._lo.min(axis=0), self._hi.max(axis=0)])

    def intersection(self, box: np.ndarray) -> np.ndarray:
        box = np.asarray(box)
        ok = (self._lo <= box[3:]).all(axis=1) & (self._hi >= box[:3]).all(axis=1)
        return np.flatnonzero(ok)


def cast_rays(mesh, origins: np.ndarray, directions: np.ndarray, chunk: int = 4096,
              return_exit: bool = False):
    """First-hit range along each ray: ``(R, 3)`` origins, unit directions -> ``(R,)`` distances
    (``inf`` where the ray misses the mesh). Chunked to bound memory.

    With ``return_exit`` also the range of the next surface crossing after the first hit, ``(R,)``
    (``inf`` if none): where the ray leaves the obstacle it entered (simulation only; it bounds the
    occupied shell so that it never pokes out of thin walls or past edges).
    """
    from trimesh.ray.ray_triangle import ray_triangle_id

    R = origins.shape[0]
    t_hit = np.full(R, np.inf)
    t_exit = np.full(R, np.inf)
    if mesh is None or len(mesh.faces) == 0 or R == 0:
        return (t_hit, t_exit) if return_exit else t_hit
    tris = np.asarray(mesh.triangles, dtype=np.float64)
    try:
        import rtree  # noqa: F401

        tree = mesh.triangles_tree
    except ImportError:
        tree = _NumpyAabbIndex(tris)
    normals = np.asarray(mesh.face_normals)
    for s in range(0, R, chunk):
        o, d = origins[s : s + chunk], directions[s : s + chunk]
        _, iray, loc = ray_triangle_id(tris, o, d, triangles_normal=normals, tree=tree, multiple_hits=True)
        if len(iray) == 0:
            continue
        dist = np.maximum(np.einsum("ij,ij->i", loc - o[iray], d[iray]), 0.0)
        first = t_hit[s : s + chunk]
        np.minimum.at(first, iray, dist)
        later = dist > first[iray] + 1e-7  # the same crossing on an edge shared by two triangles is one
        np.minimum.at(t_exit[s : s + chunk], iray[later], dist[later])
    return (t_hit, t_exit) if return_exit else t_hit


def _slab(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray/box slab test: entry and exit ranges ``(R,)`` of each ray through the box (enter > exit: miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1 = (lo[None] - origins) * inv
        t2 = (hi[None] - origins) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.maximum(tmin, 0.0), tmax


def label_rays(
    origins: np.ndarray,
    dirs: np.ndarray,
    t_hit: np.ndarray,
    t_max: np.ndarray | float,
    rng: np.random.Generator,
    free_per_ray: int = 8,
    shell_per_hit: int = 2,
    shell_depth: float = 0.02,
    surface_offset: float = 0.003,
    free_margin: float = 0.01,
    workspace: tuple | None = None,
    t_exit: np.ndarray | None = None,
) -> PointData:
    """Labelled points from rays: ``(R, 3)`` origins, ``(R, 3)`` unit directions, ``(R,)`` hit ranges
    (``inf`` = no return) and the range ``t_max`` up to which a missing return means free space.

    Occupied: ``t_hit + surface_offset`` and ``shell_per_hit`` points at ``t_hit + U(0, shell_depth)``.
    Free: ``free_per_ray`` points at ``U(t0, t1)`` with ``t1 = min(t_hit - free_margin, t_max)`` and
    ``t0 = 0`` (or the workspace entry, when a workspace box is given). See the module docstring.
    ``t_exit`` (simulation only, ``(R,)``): where each ray leaves the obstacle; the offset and the
    shell stay within half / all of ``t_exit - t_hit``, so occupied points are never outside.
    """
    R = origins.shape[0]
    t_max = np.broadcast_to(np.asarray(t_max, dtype=float), (R,))
    hit = np.isfinite(t_hit) & (t_hit <= t_max)
    t0 = np.zeros(R)
    t1 = np.where(hit, t_hit - free_margin, t_max)
    if workspace is not None:
        lo, hi = (np.asarray(v, dtype=float) for v in workspace)
        t_in, t_out = _slab(origins, dirs, lo, hi)
        t0 = np.maximum(t0, t_in)
        t1 = np.minimum(t1, t_out)
    parts_xyz, parts_lab = [], []
    hi_idx = np.flatnonzero(hit)
    if hi_idx.size:
        depth = np.full(hi_idx.size, float(shell_depth))
        offset = np.full(hi_idx.size, float(surface_offset))
        if t_exit is not None:
            inside = np.maximum(t_exit[hi_idx] - t_hit[hi_idx], 0.0)
            depth = np.minimum(depth, inside)
            offset = np.minimum(offset, 0.5 * inside)
        ts = [t_hit[hi_idx] + offset]
        for _ in range(shell_per_hit):
            ts.append(t_hit[hi_idx] + rng.uniform(0.0, 1.0, hi_idx.size) * depth)
        t = np.concatenate(ts)
        idx = np.tile(hi_idx, len(ts))
        parts_xyz.append(origins[idx] + t[:, None] * dirs[idx])
        parts_lab.append(np.ones(idx.size, np.uint8))
    ok = np.flatnonzero(t1 > t0)
    if ok.size and free_per_ray > 0:
        idx = np.repeat(ok, free_per_ray)
        t = rng.uniform(t0[idx], t1[idx])
        parts_xyz.append(origins[idx] + t[:, None] * dirs[idx])
        parts_lab.append(np.zeros(idx.size, np.uint8))
    if not parts_xyz:
        return PointData(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8))
    xyz = np.concatenate(parts_xyz)
    lab = np.concatenate(parts_lab)
    if workspace is not None:
        lo, hi = (np.asarray(v, dtype=float) for v in workspace)
        inside = ((xyz >= lo) & (xyz <= hi)).all(axis=1)
        xyz, lab = xyz[inside], lab[inside]
    return PointData(xyz, lab)


def default_cameras(scene, width: int = 96, height: int = 72, hfov_deg: float = 75.0,
                    robot_view: bool = True) -> list[DepthCamera]:
    """Five cameras around the scene's workspace box: four at the diagonals, above the box top and
    looking at its lower middle, and one overhead looking down. Their free rays cross the whole
    box from several sides, so the free space the robot moves through is seen.

    ``robot_view`` adds the robot's own view: four cameras 0.45 m above the base (the base frame's
    origin) looking out and down at points 0.7 m away along +-x and +-y, as a pan-tilt head camera
    scanning around would. Only they see into openings that face the robot (cupboard compartments,
    shelves): from outside, the insides stayed unseen and the map called them occupied, so the
    cupboard and lab queries' start and goal configurations had body points at log-odds +3 to +9
    (measured on the jaco scenes; with the robot's view both are predicted free)."""
    lo, hi = (np.asarray(v, dtype=float) for v in scene.workspace)
    c = 0.5 * (lo + hi)
    ext = hi - lo
    radius = 0.75 * float(np.linalg.norm(ext[:2])) + 0.3
    z_eye = hi[2] + 0.3 * ext[2]
    target = (c[0], c[1], lo[2] + 0.35 * ext[2])
    rng_max = 2.0 * float(np.linalg.norm(ext)) + radius
    cams = []
    for az in (45.0, 135.0, 225.0, 315.0):
        a = math.radians(az)
        eye = (c[0] + radius * math.cos(a), c[1] + radius * math.sin(a), z_eye)
        cams.append(DepthCamera(eye, target, width=width, height=height, hfov_deg=hfov_deg, max_range=rng_max))
    top = (c[0], c[1], hi[2] + 0.9 * float(np.max(ext[:2])))
    cams.append(
        DepthCamera(top, (c[0], c[1], lo[2]), up=(1.0, 0.0, 0.0), width=width, height=height,
                    hfov_deg=hfov_deg, max_range=rng_max)
    )
    if robot_view:
        for az in (0.0, 90.0, 180.0, 270.0):
            a = math.radians(az)
            cams.append(DepthCamera((0.0, 0.0, 0.45), (0.7 * math.cos(a), 0.7 * math.sin(a), 0.12), width=width,
                                    height=height, hfov_deg=hfov_deg, max_range=rng_max))
    return cams


def simulate_depth(
    scene,
    cameras: list[DepthCamera] | None = None,
    rng: np.random.Generator | None = None,
    free_per_ray: int = 8,
    shell_per_hit: int = 2,
    shell_depth: float = 0.02,
    clip_to_workspace: bool = True,
) -> PointData:
    """Simulated depth of ``scene`` from ``cameras`` (default :func:`default_cameras`), labelled as in
    the module docstring. ``rng`` seeds the sampling along rays and the range noise."""
    rng = rng if rng is not None else np.random.default_rng(0)
    cameras = list(cameras) if cameras is not None else default_cameras(scene)
    if not cameras:
        raise MapError("simulate_depth: no cameras given")
    mesh = scene.trimesh() if scene.obstacles else None
    workspace = scene.workspace if clip_to_workspace else None
    parts = []
    for cam in cameras:
        o, d = cam.rays()
        t, t_out = cast_rays(mesh, o, d, return_exit=True)
        if cam.noise_std > 0:
            fin = np.isfinite(t)
            t[fin] = np.maximum(t[fin] + rng.normal(0.0, cam.noise_std, int(fin.sum())), 0.0)
        t[t > cam.max_range] = np.inf
        parts.append(
            label_rays(o, d, t, cam.max_range, rng, free_per_ray=free_per_ray, shell_per_hit=shell_per_hit,
                       shell_depth=shell_depth, workspace=workspace, t_exit=t_out if cam.noise_std == 0 else None)
        )
    data = PointData.concatenate(parts)
    log.info("simulated depth of scene %r: %d cameras, %d points (%d occupied)", scene.name, len(cameras),
             len(data), data.n_occupied)
    return data


# ---------------------------------------------------------------------------------------------- files


def _carve(hits: np.ndarray, origin: np.ndarray | None, path: Path, rng, free_per_ray, workspace) -> PointData:
    finite = np.isfinite(hits).all(axis=1)
    if not finite.all():
        log.warning("%s: dropped %d point(s) with NaN/inf coordinates (no return)", path, int((~finite).sum()))
        hits = hits[finite]
    if origin is None:
        raise MapError(f"{path}: no sensor origin (pass origin=..., or store it in the file: PLY "
                       "'comment sensor_origin x y z', PCD VIEWPOINT) to carve free space along the rays")
    origin = np.asarray(origin, dtype=float)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise MapError(f"{path}: sensor origin must be 3 finite numbers, got {origin!r}")
    v = hits - origin[None]
    t = np.linalg.norm(v, axis=1)
    keep = t > 1e-9
    o = np.broadcast_to(origin, (int(keep.sum()), 3)).copy()
    d = v[keep] / t[keep, None]
    rng = rng if rng is not None else np.random.default_rng(0)
    return label_rays(o, d, t[keep], np.inf, rng, free_per_ray=free_per_ray, workspace=workspace)


def _ply_origin(path: Path) -> np.ndarray | None:
    with open(path, "rb") as f:
        for raw in f:
            line = raw.decode("ascii", errors="replace").strip()
            if line == "end_header":
                break
            parts = line.split()
            if len(parts) == 5 and parts[0] in ("comment", "obj_info") and parts[1] == "sensor_origin":
                try:
                    return np.array([float(x) for x in parts[2:]])
                except ValueError:
                    raise MapError(f"{path}: bad sensor_origin header line {line!r}") from None
    return None


def _load_ply(path: Path) -> np.ndarray:
    import trimesh

    try:
        obj = trimesh.load(str(path), file_type="ply", process=False)
    except Exception as exc:  # trimesh raises assorted types on malformed files
        raise MapError(f"{path}: cannot read PLY ({exc})") from None
    verts = getattr(obj, "vertices", None)
    if verts is None:
        raise MapError(f"{path}: PLY holds no vertices")
    return np.asarray(verts, dtype=np.float64)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _load_pcd(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """PCD v0.7 (``DATA ascii`` or ``binary``): xyz ``(N, 3)`` and the VIEWPOINT translation."""
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise MapError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
    except (KeyError, ValueError, IndexError) as exc:
        raise MapError(f"{path}: malformed PCD header ({exc})") from None
    if not {"x", "y", "z"} <= set(fields):
        raise MapError(f"{path}: PCD has no x/y/z fields (fields: {' '.join(fields)})")
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise MapError(f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT lengths differ")
    mode = header["DATA"][0].lower()
    origin = None
    if "VIEWPOINT" in header:
        try:
            origin = np.array([float(v) for v in header["VIEWPOINT"][:3]])
        except ValueError:
            raise MapError(f"{path}: bad VIEWPOINT {' '.join(header['VIEWPOINT'])!r}") from None
    cols = []
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        if (t.upper(), s) not in _PCD_TYPES:
            raise MapError(f"{path}: unsupported PCD field type {t}{s} for field {f!r}")
        cols.append((f, "<" + _PCD_TYPES[(t.upper(), s)], (c,) if c > 1 else ()))
    if mode == "ascii":
        text = raw[pos:].decode("ascii", errors="replace")
        try:
            table = np.loadtxt(text.splitlines(), dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise MapError(f"{path}: bad PCD ascii data ({exc})") from None
        if table.shape[0] != n:
            raise MapError(f"{path}: PCD says POINTS {n} but holds {table.shape[0]} rows")
        offs = np.cumsum([0] + counts)
        xyz = np.stack([table[:, offs[fields.index(k)]] for k in "xyz"], axis=1)
    elif mode == "binary":
        dt = np.dtype(cols)
        if len(raw) - pos < dt.itemsize * n:
            raise MapError(f"{path}: PCD binary data truncated ({len(raw) - pos} bytes for {n} points)")
        arr = np.frombuffer(raw, dtype=dt, count=n, offset=pos)
        xyz = np.stack([arr[k].astype(np.float64) for k in "xyz"], axis=1)
    else:
        raise MapError(f"{path}: PCD DATA {mode!r} not supported (ascii or binary)")
    return xyz, origin


def load_points(
    path: str | Path,
    origin: tuple[float, float, float] | np.ndarray | None = None,
    free_per_ray: int = 8,
    rng: np.random.Generator | None = None,
    workspace: tuple | None = None,
) -> PointData:
    """Load labelled points from a file.

    - ``.npz``: arrays ``xyz`` ``(N, 3)`` and ``label`` ``(N,)`` (0 free, 1 occupied), used as they are.
    - ``.ply`` (ascii or binary) / ``.pcd`` (ascii or binary): hit points of one sensor at ``origin``
      (the argument; else a PLY header line ``comment sensor_origin x y z``, or the PCD VIEWPOINT).
      Each hit is occupied and free points are carved along the ray from the origin to it
      (:func:`label_rays`); points with NaN/inf coordinates (no return) are dropped. ``workspace``
      restricts the result to that box.
    """
    p = Path(path)
    if not p.is_file():
        raise MapError(f"point file not found: {p}")
    ext = p.suffix.lower()
    if ext == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                keys = set(z.files)
                if "xyz" not in keys or "label" not in keys:
                    raise MapError(f"{p}: .npz needs arrays 'xyz' and 'label' (has: {', '.join(sorted(keys))})")
                return PointData(z["xyz"], z["label"])
        except (OSError, ValueError) as exc:
            if isinstance(exc, MapError):
                raise
            raise MapError(f"{p}: cannot read .npz ({exc})") from None
    if ext == ".ply":
        hits = _load_ply(p)
        if origin is None:
            origin = _ply_origin(p)
        return _carve(hits, origin, p, rng, free_per_ray, workspace)
    if ext == ".pcd":
        hits, vp = _load_pcd(p)
        return _carve(hits, origin if origin is not None else vp, p, rng, free_per_ray, workspace)
    raise MapError(f"{p}: unknown point file type {ext!r} (.npz, .ply or .pcd)")
