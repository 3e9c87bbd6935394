"""The occupancy map f(x) = p(occupied | x): a tanh MLP with a sigmoid output (paper section 3.1).

The input is normalised to the workspace box, ``u = 2 (x - lo) / (hi - lo) - 1``, so the tanh units
see values in [-1, 1] whatever the scene's scale. ``logits(x)`` is the pre-sigmoid log-odds
``l(x)``; ``forward(x) = sigmoid(l(x))``. The morph uses the gradient of ``l`` (it keeps pointing out
of obstacles where the sigmoid saturates).

**Fourier-feature encoding** (Tancik et al., NeurIPS 2020, "Fourier features let networks learn high
frequency functions in low dimensional domains"). A plain MLP on ``u`` has a spectral bias toward
low frequencies: it learns the obstacles' outline blurred, which inflates thin obstacles and closes
thin free gaps. With ``F = fourier_features > 0`` the first layer sees

    gamma(u) = [u, sin(pi B u), cos(pi B u)]        (3 + 2F values)

with ``B`` an ``(F, 3)`` matrix of ``N(0, fourier_scale^2)`` entries drawn once from a seeded
``torch.Generator`` (stored with the map, not trained). The rest is the same tanh MLP; ``F = 0`` is
the plain MLP. Measured on this machine (jaco, built-in scenes, 64x3 hidden, 40 epochs, default
simulated depth; "free agreement" = share of collision-free uniform configurations whose body points
all have logit < 0), old defaults (F = 0, balanced loss) -> new: on ``divider`` held-out accuracy
0.981 -> 0.996 and free agreement 0.66 -> 0.97 (the query's goal, max body-point logit 3.3 -> -10.2,
is no longer predicted occupied); cupboard 0.94 -> 0.98, lab 0.96 -> 0.99; training time unchanged
(12-16 s here); morph throughput about 10 % lower (the first layer and sin/cos are small next to the
64x64 layers). Clearances of a few cm stay below the map's resolution: the cupboard query's hand
points, 1.5-4 cm from a shelf or can, are still predicted occupied (max logit about 8).

Training minimises binary cross-entropy with logits, with Adam, a held-out split and early stopping
on the held-out loss. ``pos_weight`` (the weight of occupied points) defaults to 1 (plain BCE):
balancing by ``n_free / n_occupied`` (``pos_weight=None``) pushes the boundary outward, into free
space. Measured with the plain MLP: cupboard free agreement 0.94 -> 0.96, the max body-point logit
of the query's start/goal 6.2/6.8 -> 2.9/3.2.

Weights travel as msgpack of explicit ``(dtype, shape, bytes)`` tensors plus JSON-able metadata
(:func:`map_to_bytes`); loading never unpickles, and validates the schema version, the architecture
against the tensor shapes and the finiteness of every value before building a *new* net, so a bad
file never touches the map already in use. Schema version 2 adds ``arch.fourier_features`` and the
tensor ``B``; version 1 files (plain MLP) still load.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import torch
from torch import nn

from .device import resolve_device
from .errors import MapError
from .sensing import PointData

log = logging.getLogger(__name__)

MAP_SCHEMA = "pdmp.occupancy"
MAP_SCHEMA_VERSION = 2
_READABLE_VERSIONS = (1, 2)
_DTYPES = {"float32": np.float32, "float64": np.float64}


@dataclass(frozen=True)
class OccupancyConfig:
    """Architecture and training settings of the occupancy map.

    ``hidden``: widths of the tanh hidden layers. The default (64, 64, 64) is the measured trade-off:
    held-out accuracy >= 0.97 on the default simulated depth of the built-in scenes, at about a third
    of the per-point morph cost of width 200. Training stops after ``epochs`` or when the held-out
    loss has not improved by ``min_delta`` for ``patience`` epochs; ``lr`` decays by cosine to
    ``lr * lr_final_ratio``. ``holdout`` is the held-out fraction. ``max_points`` subsamples larger
    data sets (uniformly, seeded) to bound the training time.

    ``fourier_features`` F and ``fourier_scale``: the input encoding (module docstring); F = 0 is the
    plain MLP. ``pos_weight``: BCE weight of occupied points; ``None`` = balanced ``n_free / n_occ``.
    """

    hidden: tuple[int, ...] = (64, 64, 64)
    epochs: int = 40
    batch_size: int = 1024
    lr: float = 3e-3
    lr_final_ratio: float = 0.05
    weight_decay: float = 0.0
    holdout: float = 0.1
    patience: int = 6
    min_delta: float = 1e-4
    max_points: int = 400_000
    seed: int = 0
    device: str = "auto"
    pos_weight: float | None = 1.0
    fourier_features: int = 16
    fourier_scale: float = 2.0

    def __post_init__(self) -> None:
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise MapError(f"occupancy config: hidden widths must be positive, got {self.hidden!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise MapError("occupancy config: epochs and batch_size must be >= 1")
        if not 0.0 < self.holdout < 0.5:
            raise MapError(f"occupancy config: holdout must be in (0, 0.5), got {self.holdout}")
        if not self.lr > 0:
            raise MapError(f"occupancy config: lr must be > 0, got {self.lr}")
        if self.pos_weight is not None and not (math.isfinite(self.pos_weight) and self.pos_weight > 0):
            raise MapError(f"occupancy config: pos_weight must be a finite number > 0 or None, got {self.pos_weight}")
        _check_fourier(self.fourier_features, self.fourier_scale, "occupancy config")


def _check_fourier(n: Any, scale: Any, what: str) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise MapError(f"{what}: fourier_features must be an integer >= 0, got {n!r}")
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(scale) and scale > 0):
        raise MapError(f"{what}: fourier_scale must be a finite number > 0, got {scale!r}")


class OccupancyNet(nn.Module):
    """MLP ``R^3 -> R``: normalise to the workspace box, optional Fourier features, tanh hidden
    layers, linear logit output.

    ``lower``/``upper``: the workspace box (3,) each. ``fourier_features`` F > 0 adds the encoding
    ``[u, sin(pi B u), cos(pi B u)]`` with buffer ``B`` (F, 3) ~ ``N(0, fourier_scale^2)`` drawn from
    ``torch.Generator().manual_seed(seed)``; the first Linear then has ``3 + 2F`` inputs. F = 0 (the
    default here, for backward compatibility) is the plain MLP on ``u``. ``logits(x)``:
    ``(N, 3) -> (N,)`` log-odds; ``forward(x)``: ``(N, 3) -> (N,)`` probability of occupancy.
    """

    def __init__(self, lower, upper, hidden: tuple[int, ...] = (64, 64, 64), fourier_features: int = 0,
                 fourier_scale: float = 2.0, seed: int = 0) -> None:
        super().__init__()
        _check_fourier(fourier_features, fourier_scale, "occupancy net")
        lo = torch.as_tensor(np.asarray(lower, dtype=np.float32))
        hi = torch.as_tensor(np.asarray(upper, dtype=np.float32))
        if lo.shape != (3,) or hi.shape != (3,) or not bool(torch.all(hi > lo)):
            raise MapError(f"occupancy net: workspace bounds must be two 3-vectors with upper > lower, "
                           f"got {list(lo.tolist())} / {list(hi.tolist())}")
        self.hidden = tuple(int(h) for h in hidden)
        self.register_buffer("lower", lo)
        self.register_buffer("upper", hi)
        self.fourier_features = int(fourier_features)
        self.fourier_scale = float(fourier_scale)
        if self.fourier_features > 0:
            g = torch.Generator().manual_seed(int(seed))
            self.register_buffer("B", torch.randn(self.fourier_features, 3, generator=g) * self.fourier_scale)
        layers: list[nn.Module] = []
        w_in = 3 + 2 * self.fourier_features
        for w in self.hidden:
            layers += [nn.Linear(w_in, w), nn.Tanh()]
            w_in = w
        layers.append(nn.Linear(w_in, 1))
        self.mlp = nn.Sequential(*layers)

    @property
    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return tuple(self.lower.tolist()), tuple(self.upper.tolist())

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """The first layer's input: ``(N, 3) -> (N, 3 + 2F)``, ``[u, sin(pi B u), cos(pi B u)]``."""
        u = (x - self.lower) * (2.0 / (self.upper - self.lower)) - 1.0
        if self.fourier_features == 0:
            return u
        z = (math.pi * u) @ self.B.t()
        return torch.cat([u, torch.sin(z), torch.cos(z)], dim=-1)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid log-odds of occupancy: ``(N, 3) -> (N,)``."""
        return self.mlp(self.encode(x)).squeeze(-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Probability of occupancy ``sigmoid(logits(x))``: ``(N, 3) -> (N,)``."""
        return torch.sigmoid(self.logits(x))

    def predict(self, xyz: np.ndarray, batch: int = 65536) -> np.ndarray:
        """Numpy convenience: ``(N, 3)`` points -> ``(N,)`` float32 probabilities (no grad)."""
        dev = self.lower.device
        out = []
        with torch.no_grad():
            for s in range(0, len(xyz), batch):
                x = torch.as_tensor(np.asarray(xyz[s : s + batch], dtype=np.float32), device=dev)
                out.append(self.forward(x).cpu().numpy())
        return np.concatenate(out) if out else np.zeros(0, np.float32)


@dataclass
class TrainReport:
    """Held-out quality and cost of one training run. ``accuracy`` counts all held-out points;
    ``occupied_recall`` = occupied points predicted occupied; ``free_accuracy`` = free predicted free."""

    accuracy: float
    occupied_recall: float
    free_accuracy: float
    n_points: int
    n_occupied: int
    n_free: int
    n_train: int
    n_holdout: int
    seconds: float
    epochs: int
    holdout_loss: float
    device: str
    hidden: tuple[int, ...] = ()
    fourier_features: int = 0
    history: list[float] = field(default_factory=list)  # held-out loss per epoch

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def _metrics(net: OccupancyNet, x: torch.Tensor, y: torch.Tensor, pos_weight: torch.Tensor,
             batch: int = 65536) -> tuple[float, float, float, float]:
    """(balanced BCE loss, accuracy, occupied recall, free accuracy) on ``x`` (N, 3), ``y`` (N,)."""
    loss_sum, pred = 0.0, []
    with torch.no_grad():
        for s in range(0, x.shape[0], batch):
            lg = net.logits(x[s : s + batch])
            loss_sum += float(nn.functional.binary_cross_entropy_with_logits(
                lg, y[s : s + batch], pos_weight=pos_weight, reduction="sum"))
            pred.append(lg > 0)
    p = torch.cat(pred)
    yb = y > 0.5
    n_occ, n_free = int(yb.sum()), int((~yb).sum())
    acc = float((p == yb).float().mean()) if len(p) else float("nan")
    rec = float((p & yb).sum()) / n_occ if n_occ else float("nan")
    fa = float((~p & ~yb).sum()) / n_free if n_free else float("nan")
    return loss_sum / max(x.shape[0], 1), acc, rec, fa


def train_occupancy(
    data: PointData,
    config: OccupancyConfig | None = None,
    net: OccupancyNet | None = None,
    progress: bool = True,
    workspace: tuple | None = None,
) -> tuple[OccupancyNet, TrainReport]:
    """Fit the occupancy net to labelled points; returns the best (lowest held-out loss) net.

    ``net`` warm-starts from an existing map (its architecture and bounds are kept); otherwise a new
    net over ``workspace`` (default: the points' bounding box, padded 5 %) with ``config.hidden`` and
    ``config``'s Fourier encoding (``B`` seeded by ``config.seed``).
    The tqdm progress bar goes to stderr and is off when stderr is not a TTY or ``progress=False``.
    """
    cfg = config or OccupancyConfig()
    if not isinstance(data, PointData):
        raise MapError(f"train_occupancy: expected PointData, got {type(data).__name__}")
    n_occ, n_free = data.n_occupied, data.n_free
    if n_occ == 0 or n_free == 0:
        raise MapError(f"train_occupancy: need both occupied and free points (got {n_occ} occupied, {n_free} free)")
    t0 = time.perf_counter()
    dev = resolve_device(cfg.device)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    xyz, lab = data.xyz, data.label
    if len(data) > cfg.max_points:
        keep = rng.choice(len(data), cfg.max_points, replace=False)
        xyz, lab = xyz[keep], lab[keep]
    if net is None:
        if workspace is None:
            lo, hi = xyz.min(0), xyz.max(0)
            pad = 0.05 * np.maximum(hi - lo, 1e-3)
            workspace = (lo - pad, hi + pad)
        with torch.random.fork_rng(devices=[]):  # nn.Linear draws its init from the global generator
            torch.manual_seed(cfg.seed)
            net = OccupancyNet(workspace[0], workspace[1], cfg.hidden, fourier_features=cfg.fourier_features,
                               fourier_scale=cfg.fourier_scale, seed=cfg.seed)
    else:
        net = _clone(net)  # never modify the caller's (possibly in-use) map
    net = net.to(dev)

    perm = rng.permutation(len(xyz))
    n_hold = max(1, int(round(cfg.holdout * len(xyz))))
    x_all = torch.as_tensor(xyz, device=dev)
    y_all = torch.as_tensor(lab.astype(np.float32), device=dev)
    hold = torch.as_tensor(perm[:n_hold], device=dev)
    train = torch.as_tensor(perm[n_hold:], device=dev)
    x_tr, y_tr, x_ho, y_ho = x_all[train], y_all[train], x_all[hold], y_all[hold]
    pos_weight = torch.tensor(n_free / n_occ if cfg.pos_weight is None else float(cfg.pos_weight), device=dev)

    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, math.ceil(x_tr.shape[0] / cfg.batch_size))
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=cfg.epochs * steps_per_epoch, eta_min=cfg.lr * cfg.lr_final_ratio)
    from tqdm import tqdm

    bar = tqdm(total=cfg.epochs, desc="occupancy map", unit="epoch", file=sys.stderr,
               disable=not (progress and sys.stderr.isatty()), leave=False)
    best_loss, best_state, bad_epochs, history = float("inf"), None, 0, []
    epochs_run = 0
    try:
        for epoch in range(1, cfg.epochs + 1):
            epochs_run = epoch
            net.train()
            order = torch.randperm(x_tr.shape[0], generator=gen).to(dev)
            for s in range(0, x_tr.shape[0], cfg.batch_size):
                idx = order[s : s + cfg.batch_size]
                loss = nn.functional.binary_cross_entropy_with_logits(
                    net.logits(x_tr[idx]), y_tr[idx], pos_weight=pos_weight)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
            net.eval()
            ho_loss, acc, rec, _ = _metrics(net, x_ho, y_ho, pos_weight)
            history.append(ho_loss)
            bar.set_postfix(loss=f"{ho_loss:.4f}", acc=f"{acc:.4f}", recall=f"{rec:.4f}")
            bar.update(1)
            if ho_loss < best_loss - cfg.min_delta:
                best_loss, bad_epochs = ho_loss, 0
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            else:
                bad_epochs += 1
                if bad_epochs >= cfg.patience:
                    break
    finally:
        bar.close()
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    ho_loss, acc, rec, fa = _metrics(net, x_ho, y_ho, pos_weight)
    report = TrainReport(
        accuracy=acc, occupied_recall=rec, free_accuracy=fa, n_points=len(xyz), n_occupied=int(lab.sum()),
        n_free=int(len(lab) - lab.sum()), n_train=int(x_tr.shape[0]), n_holdout=n_hold,
        seconds=time.perf_counter() - t0, epochs=epochs_run, holdout_loss=ho_loss, device=str(dev),
        hidden=net.hidden, fourier_features=net.fourier_features, history=history,
    )
    log.info("occupancy map: acc %.4f, occupied recall %.4f, free acc %.4f, %d epochs, %.1f s on %s",
             acc, rec, fa, epochs_run, report.seconds, dev)
    return net, report


# ------------------------------------------------------------------------------------ serialisation


def _clone(net: OccupancyNet) -> OccupancyNet:
    lo, hi = net.bounds
    out = OccupancyNet(lo, hi, net.hidden, fourier_features=net.fourier_features, fourier_scale=net.fourier_scale)
    out.load_state_dict({k: v.detach().cpu().clone() for k, v in net.state_dict().items()})
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int, bool, np.bool_)):
        return x.item() if hasattr(x, "item") else x
    if x is None or isinstance(x, str):
        return x
    if hasattr(x, "to_dict"):
        return _jsonable(x.to_dict())
    return str(x)


def map_to_bytes(net: OccupancyNet, meta: dict[str, Any] | TrainReport | None = None) -> bytes:
    """Serialise a map: msgpack ``{schema, version, arch, bounds, tensors, meta}``; each tensor is
    ``{dtype, shape, data}`` (little-endian raw bytes): the Linear layers ``mlp.<i>.weight|bias`` and,
    with Fourier features, ``B`` (F, 3). ``meta`` (e.g. a TrainReport) must be JSON-able."""
    tensors = {}
    for k, v in net.state_dict().items():
        if k in ("lower", "upper"):
            continue
        a = v.detach().cpu().numpy().astype("<f4")
        tensors[k] = {"dtype": "float32", "shape": list(a.shape), "data": a.tobytes()}
    lo, hi = net.bounds
    doc = {
        "schema": MAP_SCHEMA,
        "version": MAP_SCHEMA_VERSION,
        "arch": {"input": 3, "hidden": list(net.hidden), "activation": "tanh", "output": "sigmoid",
                 "fourier_features": net.fourier_features, "fourier_scale": net.fourier_scale},
        "bounds": [list(lo), list(hi)],
        "tensors": tensors,
        "meta": _jsonable(meta) if meta is not None else {},
    }
    return msgpack.packb(doc, use_bin_type=True)


def _expected_shapes(hidden: list[int], fourier_features: int = 0) -> dict[str, tuple[int, ...]]:
    shapes, w_in = {}, 3 + 2 * fourier_features
    if fourier_features > 0:
        shapes["B"] = (fourier_features, 3)
    for i, w in enumerate(list(hidden) + [1]):
        shapes[f"mlp.{2 * i}.weight"] = (w, w_in)
        shapes[f"mlp.{2 * i}.bias"] = (w,)
        w_in = w
    return shapes


def map_from_bytes(blob: bytes, what: str = "map") -> tuple[OccupancyNet, dict[str, Any]]:
    """Inverse of :func:`map_to_bytes`: a new ``OccupancyNet`` (CPU, eval mode) and its metadata.

    Raises MapError naming what is wrong: not msgpack, wrong schema or version, architecture that
    does not match the tensor shapes, unknown or missing tensors, non-finite values or bounds.
    """
    try:
        doc = msgpack.unpackb(blob, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise MapError(f"{what}: not a pdmp map (msgpack decode failed: {exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != MAP_SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise MapError(f"{what}: not a pdmp occupancy map (schema {got!r}, expected {MAP_SCHEMA!r})")
    version = doc.get("version")
    if isinstance(version, bool) or version not in _READABLE_VERSIONS:
        raise MapError(f"{what}: map schema version {version!r} not supported "
                       f"(this pdmp reads versions {', '.join(map(str, _READABLE_VERSIONS))})")
    arch = doc.get("arch")
    if not isinstance(arch, dict) or arch.get("activation") != "tanh" or arch.get("input") != 3:
        raise MapError(f"{what}: unsupported architecture {arch!r} (expected 3 inputs, tanh hidden layers)")
    hidden = arch.get("hidden")
    if not isinstance(hidden, list) or not hidden or not all(isinstance(h, int) and h > 0 for h in hidden):
        raise MapError(f"{what}: architecture hidden widths {hidden!r} are not positive integers")
    if version == 1:  # version 1 predates the encoding: always the plain MLP
        if "fourier_features" in arch:
            raise MapError(f"{what}: map schema version 1 has no Fourier features, but arch names "
                           f"fourier_features={arch['fourier_features']!r}")
        n_ff, ff_scale = 0, 2.0
    else:
        if "fourier_features" not in arch:
            raise MapError(f"{what}: map schema version {version} needs arch.fourier_features")
        n_ff, ff_scale = arch["fourier_features"], arch.get("fourier_scale", 2.0)
        _check_fourier(n_ff, ff_scale, f"{what}: architecture")
    try:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in doc["bounds"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MapError(f"{what}: bad workspace bounds ({exc})") from None
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()) \
            or not (hi > lo).all():
        raise MapError(f"{what}: workspace bounds must be finite 3-vectors with upper > lower, got {doc['bounds']!r}")
    tensors = doc.get("tensors")
    if not isinstance(tensors, dict):
        raise MapError(f"{what}: no tensors")
    expected = _expected_shapes(hidden, n_ff)
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise MapError(f"{what}: tensors do not match architecture hidden={hidden}, fourier_features={n_ff}: "
                       f"missing {missing}, unexpected {extra}")
    state = {}
    for name, shape in expected.items():
        t = tensors[name]
        if not isinstance(t, dict) or not isinstance(t.get("dtype"), str) or t["dtype"] not in _DTYPES \
                or not isinstance(t.get("data"), bytes) or not isinstance(t.get("shape"), list | tuple):
            raise MapError(f"{what}: tensor {name!r} is not a (dtype, shape, bytes) record of float32/float64")
        if tuple(t["shape"]) != shape:
            raise MapError(f"{what}: tensor {name!r} has shape {t['shape']!r}, architecture "
                           f"hidden={hidden}, fourier_features={n_ff} needs {shape}")
        dt = np.dtype(_DTYPES[t["dtype"]]).newbyteorder("<")
        if len(t["data"]) != dt.itemsize * int(np.prod(shape)):
            raise MapError(f"{what}: tensor {name!r} holds {len(t['data'])} bytes, shape {shape} needs "
                           f"{dt.itemsize * int(np.prod(shape))}")
        a = np.frombuffer(t["data"], dtype=dt).reshape(shape).astype(np.float32)
        if not np.isfinite(a).all():
            raise MapError(f"{what}: tensor {name!r} has NaN/inf values")
        state[name] = torch.from_numpy(a.copy())
    net = OccupancyNet(lo, hi, tuple(hidden), fourier_features=n_ff, fourier_scale=ff_scale)
    state["lower"], state["upper"] = net.lower.clone(), net.upper.clone()
    net.load_state_dict(state)
    net.eval()
    meta = doc.get("meta") or {}
    if not isinstance(meta, dict):
        raise MapError(f"{what}: metadata must be a map, got {type(meta).__name__}")
    return net, meta


def save_map(path: str | Path, net: OccupancyNet, meta: dict[str, Any] | TrainReport | None = None) -> None:
    """Write a map file (see :func:`map_to_bytes`); atomic (temporary file, then rename)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(map_to_bytes(net, meta))
    tmp.replace(p)


def load_map(path: str | Path) -> tuple[OccupancyNet, dict[str, Any]]:
    """Read a map file: ``(net, meta)``. Side-effect free: on any problem it raises MapError and
    nothing already loaded changes."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"map file not found: {p}")
    return map_from_bytes(p.read_bytes(), what=str(p))
