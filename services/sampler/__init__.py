"""Sampler service (``pdmp serve sampler``): morphs prior samples through the current map of each
(robot, map) stream and publishes :class:`~pdmp.protocol.SampleBatch` es on ``samples/<robot>/<map_id>``.

Each stream's map comes from ``maps/<map_id>``: the latest is queried at start (late joiner) and
new versions arrive by subscription. Weights are validated (message schema, then
``pdmp.occupancy.map_from_bytes``: schema version, shapes, finite values) *before* the hot swap; a bad
or stale blob is counted and dropped and the last good map is kept. A stream without a map publishes
nothing, or prior samples tagged ``prior`` with ``--publish-prior``; never unmorphed samples tagged
morphed. Morphing runs on CUDA when present (``--device auto``), else CPU (paper eq. 5 via
``pdmp.morph.Morpher``).

SIGUSR1 pauses the morphing and publishing (the process, its session and maps stay up), SIGUSR2
resumes it: ``pdmp bench planners --transport zenoh`` idles its sampler between PDMP runs this way,
and passes ``--parent-pid`` so the sampler stops by itself should the benchmark die without ending it.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from pdmp.errors import MapError, PdmpError
from pdmp.protocol import (
    DEFAULT_LIMITS,
    MapWeights,
    SampleBatch,
    SampleTag,
    compare_maps,
    encode,
    validate_id,
)

from ..common import (
    BoundedInbox,
    Service,
    SignalSwitch,
    add_service_args,
    env_list,
    log_sparingly,
    payload_bytes,
)

log = logging.getLogger("pdmp_services.sampler")

DEFAULT_ROBOTS = ("panda", "ur5", "jaco")
DEFAULT_SCENES = ("divider", "cupboard", "lab")


@dataclass
class _MapState:
    version: int
    net: Any
    metrics: dict[str, float]
    epoch: int = 0


@dataclass
class _Stream:
    robot: str
    map_id: str
    publisher: Any
    morpher: Any = None
    version: int = 0
    epoch: int = 0
    seq: int = 0
    published: int = 0


def build_morpher(robot: Any, net: Any, kinematics: Any, args: argparse.Namespace) -> Any:
    """Integration point with ``pdmp.morph``: a ``Morpher`` of ``robot`` for occupancy ``net``."""
    from pdmp.morph import MorphConfig, Morpher

    kw = {}
    if getattr(args, "steps", None):
        kw["steps"] = int(args.steps)
    if getattr(args, "eta", None):
        kw["eta"] = float(args.eta)
    if getattr(args, "epsilon", None) is not None:
        kw["epsilon"] = float(args.epsilon)
    return Morpher(robot, net, kinematics, MorphConfig(**kw))


def morph_batch(morpher: Any, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` samples of the morpher's epsilon-mixture: ``(Q (n, dof) float32, morphed (n,) bool)``."""
    from pdmp.types import SampleSource

    Q, src = morpher.sample(n, rng)
    return np.ascontiguousarray(Q, dtype=np.float32), np.asarray(src) == SampleSource.MORPHED


class SamplerService(Service):
    service = "sampler"

    def __init__(self, args: argparse.Namespace, session: Any = None) -> None:
        super().__init__(args, session)
        # SIGUSR1 pauses, SIGUSR2 resumes; lock-free handlers (see SignalSwitch), installed in setup
        self.pause_signal = SignalSwitch(on=(getattr(signal, "SIGUSR1", 0),), off=(getattr(signal, "SIGUSR2", 0),))

    def setup(self) -> None:
        from pdmp.device import resolve_device
        from pdmp.kinematics import TorchKinematics
        from pdmp.robots import load_robot

        a = self.args
        self.device = resolve_device(a.device)
        self.rng = np.random.default_rng(a.seed)
        self.batch = int(a.batch)
        self.robots = {}
        self.kin = {}
        for name in a.robots:
            robot = load_robot(name)
            self.robots[validate_id(robot.name, "robot")] = robot
            self.kin[robot.name] = TorchKinematics(robot, device=self.device)
        self.maps: dict[str, _MapState] = {}
        self.streams: list[_Stream] = []
        for rname in self.robots:
            for map_id in a.scenes:
                pub = self.declare(self.session.declare_publisher(
                    self.keys.samples(rname, validate_id(map_id, "map_id")),
                    congestion_control=zenoh.CongestionControl.DROP))
                self.streams.append(_Stream(rname, map_id, pub))
        # weights are few and large: a short inbox bounded in bytes
        self.map_inbox = BoundedInbox(self.counters, "maps", max_items=4, max_bytes=96 << 20,
                                      max_item_bytes=DEFAULT_LIMITS.max_weights_bytes + (1 << 20))
        self.map_sub = self.declare(self.session.declare_subscriber(self.keys.maps_all, self.map_inbox.on_sample))
        self._fetch_latest_maps()
        self.counters.set_info("device", str(self.device))
        self.counters.set_info("streams", ",".join(f"{s.robot}/{s.map_id}" for s in self.streams))
        self._rate_t0 = time.monotonic()
        self._rate_n = 0
        self._next_t = time.monotonic()
        self._parent_check_t = 0.0
        if hasattr(signal, "SIGUSR1"):
            self.pause_signal.install()

    def _fetch_latest_maps(self) -> None:
        """Late joiner: ask the map-trainer(s) for the latest weights of every map we serve."""
        try:
            replies = self.session.get(self.keys.maps_all, timeout=float(self.args.map_query_timeout))
            for r in replies:
                if r.ok is not None:
                    self.on_weights(payload_bytes(r.ok), "maps_query")
        except Exception as exc:
            log.warning("latest-map query failed: %s", exc)

    def on_weights(self, data: bytes, where: str = "maps") -> bool:
        """Validate and hot-swap one weights message; returns True when a new map was installed."""
        from pdmp.occupancy import map_from_bytes

        msg = self.decode_or_reject(data, MapWeights, where)
        if msg is None:
            return False
        self.counters.inc("weights_received")
        served = {s.map_id for s in self.streams}
        if msg.map_id not in served:
            return False
        cur = self.maps.get(msg.map_id)
        order = compare_maps(msg.epoch, msg.version, cur.epoch, cur.version) if cur is not None else 1
        if order == 0 and cur.epoch == 0 < msg.epoch:
            # the installed map again, now with its epoch (a trainer upgraded): later maps compare by it
            cur.epoch = msg.epoch
            for s in self.streams:
                if s.map_id == msg.map_id:
                    s.epoch = msg.epoch
        if order <= 0:
            self.counters.inc("weights_stale")  # mostly the same version again (a late joiner's query)
            if order < 0:
                n = self.counters.inc("weights_older")
                if log_sparingly(n):
                    log.warning("sampler %s: ignored map %s version %d (epoch %d) from trainer %r: older than the "
                                "installed version %d (epoch %d)", self.instance, msg.map_id, msg.version,
                                msg.epoch, msg.trainer, cur.version, cur.epoch)
            return False
        try:
            net, _meta = map_from_bytes(msg.weights, what=f"map {msg.map_id} v{msg.version}")
            net = net.to(self.device).eval()
            morphers = {}
            for s in self.streams:
                if s.map_id == msg.map_id:
                    if s.morpher is not None:
                        morphers[s.robot] = s.morpher
                    else:
                        morphers[s.robot] = build_morpher(self.robots[s.robot], None, self.kin[s.robot], self.args)
            for m in morphers.values():
                m.set_net(net)  # thread-safe swap; the previous net stays until this succeeds
        except (MapError, PdmpError, ValueError, TypeError, RuntimeError) as exc:
            self.counters.reject("bad_weights", where, str(exc))
            return False
        if cur is not None and msg.epoch != cur.epoch and msg.epoch > 0 and cur.epoch > 0:
            # a trainer that started its count again (restarted without --state-dir)
            self.counters.inc("map_epochs_changed")
            log.warning("sampler %s: map %s from a new trainer epoch %d (was %d): version %d replaces %d",
                        self.instance, msg.map_id, msg.epoch, cur.epoch, msg.version, cur.version)
        self.maps[msg.map_id] = _MapState(msg.version, net, msg.metrics, msg.epoch)
        for s in self.streams:
            if s.map_id == msg.map_id:
                s.morpher, s.version, s.epoch = morphers[s.robot], msg.version, msg.epoch
        self.counters.inc("maps_swapped")
        self.counters.set_info(f"map_{msg.map_id}", str(msg.version))
        log.warning("sampler %s: map %s now version %d", self.instance, msg.map_id, msg.version)
        return True

    def _drain_maps(self) -> None:
        while (item := self.map_inbox.pop(timeout=0)) is not None:
            self.on_weights(item[1], "maps")

    def _publish(self, s: _Stream, Q: np.ndarray, tag: SampleTag) -> None:
        s.seq += 1
        msg = SampleBatch(robot=s.robot, map_id=s.map_id, map_version=s.version, source=tag, configs=Q,
                          seq=s.seq, sampler=self.instance, stamp=time.time(), map_epoch=s.epoch)
        s.publisher.put(encode(msg))
        s.published += len(Q)
        self.counters.inc(f"configs_{tag.value}", len(Q))
        self.counters.inc("batches")

    def _parent_gone(self) -> bool:
        pid = getattr(self.args, "parent_pid", None)
        now = time.monotonic()
        if not pid or now - self._parent_check_t < 0.5:
            return False
        self._parent_check_t = now
        return os.getppid() != pid  # re-parented: the process that started us is gone

    def step(self) -> None:
        if self._parent_gone():
            log.warning("sampler %s: parent process %s is gone; stopping", self.instance, self.args.parent_pid)
            self.stop.set()
            return
        self._drain_maps()
        if self.pause_signal.value:  # SIGUSR1: idle (maps still swap) until SIGUSR2
            self.stop.wait(0.02)
            return
        published_any = False
        for s in self.streams:
            if self.stopping:
                return
            if s.morpher is not None:
                try:
                    Q, morphed = morph_batch(s.morpher, self.batch, self.rng)
                except Exception:
                    log.exception("morph failed for %s/%s", s.robot, s.map_id)
                    self.counters.inc("morph_errors")
                    continue
                ok = np.isfinite(Q).all(axis=1)  # never publish garbage
                if not ok.all():
                    self.counters.inc("morph_nonfinite", int((~ok).sum()))
                # the epsilon share the morpher kept unmorphed travels in its own batch, tagged prior
                for tag, rows in ((SampleTag.MORPHED, ok & morphed), (SampleTag.PRIOR, ok & ~morphed)):
                    if rows.any():
                        self._publish(s, Q[rows], tag)
            elif self.args.publish_prior:
                Q = self.robots[s.robot].space.sample_uniform(self.rng, self.batch).astype(np.float32)
                self._publish(s, Q, SampleTag.PRIOR)
            else:
                continue
            published_any = True
            self._throttle(self.batch)
        if not published_any:
            self.stop.wait(0.1)

    def _throttle(self, n: int) -> None:
        rate = float(self.args.max_rate or 0)
        if rate <= 0:
            return
        self._next_t = max(self._next_t + n / rate, time.monotonic() - 1.0)
        delay = self._next_t - time.monotonic()
        if delay > 0:
            self.stop.wait(delay)

    def update_gauges(self) -> None:
        now = time.monotonic()
        # from the (locked) counters, read only here: the publishing loop never races this thread
        c = self.counters.counts
        n = c.get("configs_morphed", 0) + c.get("configs_prior", 0)
        dt = now - self._rate_t0
        if dt > 0:
            self.counters.set("configs_per_s", (n - self._rate_n) / dt)
        self._rate_t0, self._rate_n = now, n
        self.counters.set("paused", float(self.pause_signal.value))
        for s in self.streams:
            self.counters.set(f"version_{s.robot}_{s.map_id}", s.version)


def register_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", nargs="+", default=env_list("PDMP_ROBOTS", list(DEFAULT_ROBOTS)),
                   help="robots to sample for (default: the built-in ones; env PDMP_ROBOTS)")
    p.add_argument("--scenes", "--maps", nargs="+", default=env_list("PDMP_SCENES", list(DEFAULT_SCENES)),
                   help="map ids (scene ids) to sample for (default: the built-in scenes; env PDMP_SCENES)")
    p.add_argument("--batch", type=int, default=400, help="configurations per batch (default 400, the authors')")
    p.add_argument("--device", default="auto", help="torch device: auto (CUDA else CPU), cpu, cuda")
    p.add_argument("--steps", type=int, default=None, help="morph Euler steps (default: MorphConfig's)")
    p.add_argument("--eta", type=float, default=None, help="morph step size (default: MorphConfig's)")
    p.add_argument("--epsilon", type=float, default=None,
                   help="share of each batch left unmorphed and published tagged prior (default: MorphConfig's)")
    p.add_argument("--max-rate", type=float, default=0.0,
                   help="cap on configurations published per second over all streams (0 = unlimited)")
    p.add_argument("--publish-prior", action="store_true",
                   help="publish prior samples (tagged prior) for streams without a map yet")
    p.add_argument("--map-query-timeout", type=float, default=2.0, help="seconds to wait for the latest maps at start")
    p.add_argument("--seed", type=int, default=None, help="seed of the prior sampler")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="stop when this process (our parent) is gone, e.g. a benchmark that started us")
    p.add_argument("--threads", type=int, default=int(os.environ.get("PDMP_THREADS", "0")),
                   help="torch CPU threads (0 = torch default; env PDMP_THREADS)")
    add_service_args(p, "sampler")


def main(args: argparse.Namespace) -> int:
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    return SamplerService(args).run()
