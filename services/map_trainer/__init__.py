"""Map-trainer service (``pdmp serve map-trainer``): learns the occupancy map of each map id from the
point batches on ``points/<map_id>`` and publishes versioned :class:`~pdmp.protocol.MapWeights` on
``maps/<map_id>`` (BLOCK congestion control: weights are few and large and must not be dropped).

At most ``MAX_MAPS`` map ids are learned (a peer may name any id); points outside ``--workspace``
(default a 20 m cube about the origin: a depth sensor's invalid far readings) are dropped and counted,
since the first training sets a map's input box and warm-started retraining keeps it.

Per map it keeps a bounded training set (the newest ``--max-points`` points, FIFO), retrains with a
warm start from the current net once new data has been quiet for ``--debounce`` seconds (or
``--max-wait`` has passed), and answers the queryable ``maps/*`` with the latest weights for late
joiners. The latest weights and version of every map are persisted under ``--state-dir``
(``<map_id>.map`` written atomically + ``<map_id>.json``) so a restarted trainer resumes and publishes
a strictly newer version. Without a state directory a restart counts from version 1 again, under a
new ``epoch`` (the time the count began): samplers order maps by epoch, then version (:func:`pdmp.protocol.compare_maps`), so the
restarted trainer's maps still replace the ones it published before.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from pdmp.errors import MapError
from pdmp.protocol import MapWeights, PointBatch, encode, validate_id

from ..common import BoundedInbox, Service, add_service_args, log_sparingly

log = logging.getLogger("pdmp_services.map_trainer")

MAX_MAPS = 64  # bound on the map ids a peer can make us learn (memory, training time, stats size)
DEFAULT_WORKSPACE = (-10.0, -10.0, -10.0, 10.0, 10.0, 10.0)  # metres, in the points' frame


@dataclass
class _MapData:
    xyz: list[np.ndarray] = field(default_factory=list)
    lab: list[np.ndarray] = field(default_factory=list)
    n: int = 0
    new: int = 0
    first_new_t: float = 0.0
    last_new_t: float = 0.0
    version: int = 0
    # when this map's version count began (ms since the UNIX epoch): a trainer restarted without its
    # state counts from 1 again under a later epoch, which receivers rank above any older version
    epoch: int = field(default_factory=lambda: time.time_ns() // 1_000_000)
    net: Any = None
    blob: bytes = b""  # encoded MapWeights of the latest version


class MapTrainerService(Service):
    service = "map-trainer"

    def setup(self) -> None:
        self.prepare()
        self.inbox = BoundedInbox(self.counters, "points", max_items=256, max_bytes=256 << 20)
        self.sub = self.declare(self.session.declare_subscriber(self.keys.points_all, self.inbox.on_sample))
        self.queryable = self.declare(self.session.declare_queryable(self.keys.maps_all, self._on_query))
        # announce restored maps so running samplers see the (resumed) current version
        for map_id, md in self.maps.items():
            if md.blob:
                self._publish(map_id, md.blob)

    def prepare(self) -> None:
        """Everything of :meth:`setup` but the zenoh wiring: config, restored state, publishers' table."""
        from pdmp.occupancy import OccupancyConfig

        a = self.args
        self.cfg = OccupancyConfig(epochs=a.epochs, hidden=tuple(a.hidden), device=a.device, seed=a.seed or 0)
        self.ws_lo, self.ws_hi = workspace_bounds(a.workspace)
        self.maps: dict[str, _MapData] = {}
        self.lock = threading.Lock()
        self.state_dir = Path(a.state_dir) if a.state_dir else None
        if self.state_dir:
            self.state_dir.mkdir(parents=True, exist_ok=True)
            self._load_state()
        self.pubs: dict[str, Any] = {}

    # -- persistence
    def _load_state(self) -> None:
        from pdmp.occupancy import map_from_bytes
        from pdmp.protocol import decode

        for meta_path in sorted(self.state_dir.glob("*.json")):
            map_id = meta_path.stem
            try:
                validate_id(map_id, "map_id")
                meta = json.loads(meta_path.read_text())
                blob = (self.state_dir / f"{map_id}.map").read_bytes()
                msg = decode(blob, MapWeights)
                if msg.map_id != map_id or msg.version != int(meta["version"]):
                    raise MapError(f"state of map {map_id}: version/id mismatch")
                net, _ = map_from_bytes(msg.weights, what=f"persisted map {map_id}")
            except Exception as exc:  # a corrupt state file must not stop the service
                log.warning("ignoring persisted state %s: %s", meta_path, exc)
                continue
            # state of a trainer of before epochs (0): a fresh epoch from here on; receivers holding
            # (0, v) compare the next version by version, so it still counts as newer
            md = _MapData(version=msg.version, net=net, blob=blob)
            if msg.epoch:
                md.epoch = msg.epoch
            self.maps[map_id] = md
            log.warning("map-trainer: resumed map %s at version %d", map_id, msg.version)

    def _persist(self, map_id: str, md: _MapData) -> None:
        if not self.state_dir:
            return
        tmp = self.state_dir / f".{map_id}.map.tmp"
        tmp.write_bytes(md.blob)
        os.replace(tmp, self.state_dir / f"{map_id}.map")
        tmpj = self.state_dir / f".{map_id}.json.tmp"
        tmpj.write_text(json.dumps({"map_id": map_id, "version": md.version, "stamp": time.time()}))
        os.replace(tmpj, self.state_dir / f"{map_id}.json")

    # -- queryable: latest weights for late joiners
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            qkey = zenoh.KeyExpr(str(query.key_expr))
            with self.lock:
                items = [(m, md.blob) for m, md in self.maps.items() if md.blob]
            for map_id, blob in items:
                k = self.keys.maps(map_id)
                if qkey.intersects(zenoh.KeyExpr(k)):
                    query.reply(k, blob)
            self.counters.inc("queries")
        except Exception as exc:
            log.warning("maps query failed: %s", exc)
        finally:
            query.drop()

    def _publish(self, map_id: str, blob: bytes) -> None:
        pub = self.pubs.get(map_id)
        if pub is None:
            pub = self.pubs[map_id] = self.declare(self.session.declare_publisher(
                self.keys.maps(map_id), congestion_control=zenoh.CongestionControl.BLOCK))
        pub.put(blob)

    # -- data
    def on_points(self, data: bytes) -> None:
        msg = self.decode_or_reject(data, PointBatch, "points")
        if msg is None:
            return
        if self.args.maps and msg.map_id not in self.args.maps:
            self.counters.inc("points_other_maps")
            return
        now = time.monotonic()
        xyz = np.array(msg.xyz, dtype=np.float32)
        inside = np.all((xyz >= self.ws_lo) & (xyz <= self.ws_hi), axis=1)
        if not inside.all():
            # one far reading would stretch the map's input box for good (see the module docstring)
            out = int((~inside).sum())
            self.counters.inc("points_outside_workspace", out)
            if log_sparingly(self.counters.inc("point_batches_clipped")):
                log.warning("map-trainer: dropped %d points of map %s outside the workspace %s..%s", out,
                            msg.map_id, self.ws_lo.tolist(), self.ws_hi.tolist())
            if not inside.any():
                return
        md = self.maps.get(msg.map_id)
        if md is None:
            if len(self.maps) >= MAX_MAPS:
                self.counters.reject("too_many_maps", "points", f"map {msg.map_id}: already learning {MAX_MAPS} maps")
                return
            md = self.maps[msg.map_id] = _MapData()
        md.xyz.append(xyz[inside])
        md.lab.append(np.array(msg.labels, dtype=np.uint8)[inside])
        n = int(inside.sum())
        md.n += n
        if md.new == 0:
            md.first_new_t = now
        md.new += n
        md.last_new_t = now
        # bounded training set: drop the oldest chunks beyond --max-points
        while md.n - len(md.xyz[0]) >= self.args.max_points and len(md.xyz) > 1:
            md.n -= len(md.xyz.pop(0))
            md.lab.pop(0)
        self.counters.inc("points", n)
        self.counters.inc("point_batches")

    def _due(self, md: _MapData, now: float) -> bool:
        if md.new < self.args.min_new_points:
            return False
        return now - md.last_new_t >= self.args.debounce or now - md.first_new_t >= self.args.max_wait

    def train(self, map_id: str, md: _MapData) -> None:
        import torch
        from pdmp.occupancy import map_to_bytes, train_occupancy
        from pdmp.sensing import PointData

        data = PointData(np.concatenate(md.xyz), np.concatenate(md.lab))
        md.new = 0
        t0 = time.monotonic()
        try:
            net, report = train_occupancy(data, self.cfg, net=md.net if self.args.warm_start else None, progress=False)
        except MapError as exc:
            self.counters.inc("train_failures")
            log.warning("training map %s failed: %s", map_id, exc)
            return
        if not all(torch.isfinite(p).all() for p in net.state_dict().values()):
            self.counters.inc("train_failures")
            log.warning("training map %s failed: the net has NaN/inf values (kept version %d)", map_id, md.version)
            return
        metrics = {"accuracy": report.accuracy, "occupied_recall": report.occupied_recall,
                   "free_accuracy": report.free_accuracy, "holdout_loss": report.holdout_loss,
                   "seconds": report.seconds, "epochs": float(report.epochs)}
        # a class absent from the held-out split leaves its score undefined (NaN): omitted, as the
        # schema takes finite numbers only
        metrics = {k: float(v) for k, v in metrics.items() if math.isfinite(v)}
        msg = MapWeights(map_id=map_id, version=md.version + 1, weights=map_to_bytes(net.cpu(), report),
                         metrics=metrics, trainer=self.instance, n_points=len(data), stamp=time.time(),
                         epoch=md.epoch)
        blob = encode(msg)
        with self.lock:
            md.net, md.version, md.blob = net, msg.version, blob
        try:
            self._persist(map_id, md)
        except OSError as exc:  # a full disk or a volume of another uid: serve the map, say so loudly
            if log_sparingly(self.counters.inc("persist_failures")):
                log.error("map-trainer: cannot persist map %s version %d under %s: %s (published anyway; "
                          "a restart resumes an older version)", map_id, md.version, self.state_dir, exc)
        self._publish(map_id, blob)
        self.counters.inc("maps_published")
        self.counters.set("last_train_s", time.monotonic() - t0)
        self.counters.set_info(f"map_{map_id}", str(md.version))
        log.warning("map-trainer: map %s version %d (%d points, accuracy %.3f, %.1f s)", map_id, md.version,
                    len(data), report.accuracy, report.seconds)

    def step(self) -> None:
        got = False
        while (item := self.inbox.pop(timeout=0)) is not None:
            got = True
            self.on_points(item[1])
        now = time.monotonic()
        for map_id, md in list(self.maps.items()):
            if self._due(md, now) and not self.stopping:
                self.train(map_id, md)
        if not got:
            self.stop.wait(0.05)

    def update_gauges(self) -> None:
        for map_id, md in list(self.maps.items()):
            self.counters.set(f"points_{map_id}", md.n)
            self.counters.set(f"version_{map_id}", md.version)


def workspace_bounds(v: list[float] | None) -> tuple[np.ndarray, np.ndarray]:
    """``(lo (3,), hi (3,))`` of a ``--workspace`` value ``[x0, y0, z0, x1, y1, z1]``."""
    a = np.asarray(DEFAULT_WORKSPACE if v is None else v, dtype=np.float64)
    if a.shape != (6,) or not np.isfinite(a).all() or not (a[3:] > a[:3]).all():
        raise ValueError(f"--workspace needs six finite numbers x0 y0 z0 x1 y1 z1 with x1 > x0 etc., got {v!r}")
    return a[:3].astype(np.float32), a[3:].astype(np.float32)


def _workspace_env() -> list[float] | None:
    v = os.environ.get("PDMP_WORKSPACE")
    return [float(x) for x in v.replace(",", " ").split()] if v else None


def register_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--maps", nargs="*", default=None, help="map ids to learn (default: any that arrives)")
    p.add_argument("--state-dir", default=os.environ.get("PDMP_STATE_DIR") or None,
                   help="directory for the latest weights + version per map (env PDMP_STATE_DIR)")
    p.add_argument("--workspace", type=float, nargs=6, default=_workspace_env(), metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="box (metres, the points' frame) outside which points are dropped and counted "
                        "(default -10 -10 -10 10 10 10; env PDMP_WORKSPACE)")
    p.add_argument("--max-points", type=int, default=200_000, help="training-set bound per map (newest kept)")
    p.add_argument("--min-new-points", type=int, default=1000, help="new points needed before retraining")
    p.add_argument("--debounce", type=float, default=1.0, help="seconds of quiet before retraining")
    p.add_argument("--max-wait", type=float, default=10.0, help="retrain at least this often under a steady stream")
    p.add_argument("--epochs", type=int, default=40, help="training epochs per run (early stopping applies)")
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64, 64], help="hidden layer widths")
    p.add_argument("--no-warm-start", dest="warm_start", action="store_false", help="retrain from scratch")
    p.add_argument("--device", default="auto", help="torch device for training (auto = CUDA else CPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=int(os.environ.get("PDMP_THREADS", "0")),
                   help="torch CPU threads (0 = torch default)")
    add_service_args(p, "map-trainer")


def main(args: argparse.Namespace) -> int:
    import torch

    try:
        workspace_bounds(args.workspace)
    except ValueError as exc:
        log.error("map-trainer: %s", exc)
        return 2

    if args.threads:
        torch.set_num_threads(args.threads)
    return MapTrainerService(args).run()
