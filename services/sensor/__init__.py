"""Sensor feeder (``pdmp serve sensor --scene S``): publishes simulated depth points of a scene on
``points/<scene>`` every ``--period`` seconds, as a depth camera driver would.

Each round simulates the scene's default cameras (``pdmp.sensing.simulate_depth`` with a fresh seed,
so successive rounds carry new noise and new free-space samples) and sends the labelled points as
:class:`~pdmp.protocol.PointBatch` chunks of at most ``--chunk`` points.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np
import zenoh
from pdmp.protocol import PointBatch, encode, validate_id

from ..common import Service, add_service_args, env_list

log = logging.getLogger("pdmp_services.sensor")


class SensorService(Service):
    service = "sensor"

    def setup(self) -> None:
        from pdmp.scenes.builtin import get_scene
        from pdmp.sensing import default_cameras

        a = self.args
        self.scenes = {}
        for name in a.scene:
            scene = get_scene(name, a.robot)
            map_id = validate_id(a.map_id or scene.name, "map_id")
            cams = default_cameras(scene, width=a.width, height=a.height)
            pub = self.declare(self.session.declare_publisher(
                self.keys.points(map_id), congestion_control=zenoh.CongestionControl.BLOCK))
            self.scenes[map_id] = (scene, cams, pub)
        self.rng = np.random.default_rng(a.seed)
        self.rounds = 0
        self.seq = 0
        self.next_t = time.monotonic()

    def publish_round(self) -> int:
        from pdmp.sensing import simulate_depth

        n = 0
        for map_id, (scene, cams, pub) in self.scenes.items():
            data = simulate_depth(scene, cams, self.rng)
            origin = np.mean([c.eye for c in cams], axis=0) if cams and hasattr(cams[0], "eye") else np.zeros(3)
            for s in range(0, len(data), self.args.chunk):
                self.seq += 1
                msg = PointBatch(map_id=map_id, xyz=data.xyz[s:s + self.args.chunk],
                                 labels=data.label[s:s + self.args.chunk], origin=np.asarray(origin, dtype=float),
                                 seq=self.seq, sensor=self.instance, stamp=time.time())
                pub.put(encode(msg))
                self.counters.inc("point_batches")
            self.counters.inc("points", len(data))
            n += len(data)
        self.rounds += 1
        self.counters.inc("rounds")
        log.info("sensor %s: round %d, %d points", self.instance, self.rounds, n)
        return n

    def step(self) -> None:
        if self.args.count and self.rounds >= self.args.count:
            self.stop.wait(0.5)  # done publishing; stay alive (and visible) until stopped
            return
        now = time.monotonic()
        if now >= self.next_t:
            self.publish_round()
            self.next_t = now + self.args.period
        self.stop.wait(max(0.0, min(0.2, self.next_t - time.monotonic())))


def _default_robot() -> str:
    robots = env_list("PDMP_ROBOTS", [])
    if len(robots) > 1 and not os.environ.get("PDMP_ROBOT"):
        log.warning("sensor: PDMP_ROBOTS names %s; observing the scenes as set up for %s (set PDMP_ROBOT or "
                    "--robot to choose; a map id holds one layout)", ",".join(robots), robots[0])
    return os.environ.get("PDMP_ROBOT") or (robots[0] if robots else "panda")


def register_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", "--scenes", nargs="+", default=env_list("PDMP_SCENES", ["divider", "cupboard", "lab"]),
                   help="scene name(s) or file(s) to observe (default: the built-in scenes; env PDMP_SCENES)")
    p.add_argument("--robot", default=_default_robot(),
                   help="robot the scene is set up for (built-in scenes differ per robot; default: env PDMP_ROBOT, "
                        "else the first of PDMP_ROBOTS, as the planners and samplers serve, else panda)")
    p.add_argument("--map-id", default=None, help="map id to publish under (default: the scene id)")
    p.add_argument("--period", type=float, default=5.0, help="seconds between rounds (default 5)")
    p.add_argument("--count", type=int, default=0, help="stop publishing after this many rounds (0 = never)")
    p.add_argument("--chunk", type=int, default=20000, help="points per message")
    p.add_argument("--width", type=int, default=96, help="camera width in pixels")
    p.add_argument("--height", type=int, default=72, help="camera height in pixels")
    p.add_argument("--seed", type=int, default=None)
    add_service_args(p, "sensor")


def main(args: argparse.Namespace) -> int:
    return SensorService(args).run()
