"""Generators of hostile payloads for every key the services listen on.

Each generator draws, from a seeded ``numpy.random.Generator``, one malformed message of a family
(random bytes, truncated msgpack, wrong types, wrong schema version, wrong dof, NaN / infinity,
huge declared shapes, pickles, msgpack extensions, deep nesting, messages of another type, ...) built
by mutating a valid message, so that every one of them MUST be refused: none is a valid message by
accident. ``oversize`` payloads (past each receiver's size cap) are made separately (they are big).
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import torch
from pdmp.occupancy import OccupancyNet, map_to_bytes
from pdmp.protocol import SCHEMA_VERSION, PlanRequest, PointBatch, SampleBatch, SampleTag, encode

DOF = 7
# fields without which a message of each type must not decode
REQUIRED = {
    "SampleBatch": ("v", "type", "robot", "map_id", "map_version", "source", "configs"),
    "PlanRequest": ("v", "type", "request_id", "robot", "start", "goal", "scene", "budget_s"),
    "PointBatch": ("v", "type", "map_id", "xyz", "labels", "origin"),
    "MapWeights": ("v", "type", "map_id", "version", "weights"),
}


class Evil:
    """Unpickling this creates the file ``path``: proof that something unpickled received data."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (self.path, "w"))


def pickle_payload(marker: Path) -> bytes:
    return pickle.dumps({"v": SCHEMA_VERSION, "type": "PlanRequest", "evil": Evil(str(marker))}, protocol=4)


def _wire(msg: Any) -> dict[str, Any]:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(d: Any) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def _arr(dtype: str, shape: list[int], data: bytes) -> dict[str, Any]:
    return {"dtype": dtype, "shape": shape, "data": data}


def _wrong_value(v: Any, rng: np.random.Generator) -> Any:
    """A value of another type than ``v`` (every field's decoder refuses it)."""
    if isinstance(v, bool):
        return ["yes", 3, None][rng.integers(3)]
    if isinstance(v, str):
        return [12345, 1.5, [v], {"s": v}][rng.integers(4)]
    if isinstance(v, int):
        return [str(v), [v], {"i": v}][rng.integers(3)]
    if isinstance(v, float):
        return [str(v), [v], True][rng.integers(3)]
    if isinstance(v, dict):
        return ["array", 7, [1, 2, 3]][rng.integers(3)]
    if v is None:
        return [[1, 2], b"\x00", 1.5][rng.integers(3)]
    return "x"


class Hostile:
    """Hostile payloads for one deployment: ``samples(rng)``, ``plan(rng) -> (payload, kind)``,
    ``maps(rng)``, ``points(rng)``; ``kind`` is ``"malformed"`` (decode refuses it) or the typed error
    the planner must answer with."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, marker: Path, map_id: str = "divider",
                 robot: str = "panda") -> None:
        self.start, self.goal, self.marker = np.asarray(start, float), np.asarray(goal, float), marker
        self.robot, self.map_id = robot, map_id
        self.sample = _wire(SampleBatch(robot=robot, map_id=map_id, map_version=1, source=SampleTag.MORPHED,
                                        configs=np.zeros((16, DOF), np.float32), seq=1, sampler="h", stamp=1.0))
        self.request = _wire(PlanRequest(request_id="hostile-0", robot=robot, start=self.start, goal=self.goal,
                                         scene=map_id, budget_s=1.0, seed=1))
        self.points = _wire(PointBatch(map_id=map_id, xyz=np.zeros((32, 3), np.float32),
                                       labels=np.zeros(32, np.uint8), seq=1, sensor="h", stamp=1.0))
        torch.manual_seed(0)
        self.net = OccupancyNet((-1.0, -1.0, -0.2), (1.0, 1.0, 1.5), hidden=(8, 8))
        self.blob = msgpack.unpackb(map_to_bytes(self.net), raw=False)
        self._n = 0

    # -- families shared by all keys (envelope and msgpack level)
    def _generic(self, base: dict[str, Any], rng: np.random.Generator) -> bytes | None:
        good = _pack(base)
        f = int(rng.integers(12))
        if f == 0:
            return rng.bytes(int(rng.integers(0, 2048)))
        if f == 1:
            return good[: int(rng.integers(0, len(good) - 1))]
        if f == 2:
            return _pack(dict(base, v=int(rng.choice([0, 2, 3, 99, -1, 2**40]))))
        if f == 3:
            d = dict(base)
            d.pop("v")
            return _pack(d)
        if f == 4:
            return _pack(dict(base, type=str(rng.choice(["Evil", "Stats", "", "PlanReply"]))))
        if f == 5:  # wrong type of one field (envelope included)
            d = dict(base)
            k = list(d)[int(rng.integers(len(d)))]
            d[k] = _wrong_value(d[k], rng)
            return _pack(d)
        if f == 6:
            return pickle_payload(self.marker)
        if f == 7:
            return _pack(msgpack.ExtType(int(rng.integers(0, 128)), rng.bytes(16)))
        if f == 8:
            return _pack([base, base]) if rng.random() < 0.5 else _pack(str(base)[:100])
        if f == 9:  # deeply nested
            depth = int(rng.integers(200, 3000))
            return b"\x91" * depth + b"\xc0"
        if f == 10:
            return good + rng.bytes(int(rng.integers(1, 64)))  # trailing garbage (ExtraData)
        if f == 11:  # a required field missing
            d = dict(base)
            required = REQUIRED[d["type"]]
            d.pop(required[int(rng.integers(len(required)))])
            return _pack(d)
        return None

    # -- samples/<robot>/<map_id> (planners)
    def samples(self, rng: np.random.Generator) -> bytes:
        if rng.random() < 0.5:
            return self._generic(self.sample, rng)
        d = dict(self.sample)
        B = int(rng.integers(1, 64))
        f = int(rng.integers(8))
        if f == 0:  # wrong dof (decodes; the planner checks it against the robot)
            k = int(rng.choice([c for c in range(1, 65) if c != DOF]))
            d["configs"] = _arr("float32", [B, k], np.zeros((B, k), np.float32).tobytes())
        elif f == 1:  # NaN / inf
            Q = np.zeros((B, DOF), np.float32)
            Q[rng.integers(B), rng.integers(DOF)] = rng.choice([np.nan, np.inf, -np.inf])
            d["configs"] = _arr("float32", [B, DOF], Q.tobytes())
        elif f == 2:  # huge declared shape, small data
            d["configs"] = _arr("float32", [int(rng.choice([10**6, 2**31, 2**40])), DOF], b"\x00" * 64)
        elif f == 3:  # data length disagreeing with the shape
            d["configs"] = _arr("float32", [B, DOF], rng.bytes(4 * B * DOF - int(rng.integers(1, 4 * B * DOF))))
        elif f == 4:  # far outside the joint limits
            d["configs"] = _arr("float32", [B, DOF], np.full((B, DOF), float(rng.uniform(10, 1e6)), np.float32).tobytes())
        elif f == 5:  # wrong dtype
            d["configs"] = _arr(str(rng.choice(["float64", "int64", "object", "complex128"])), [B, DOF],
                                np.zeros((B, DOF)).tobytes())
        elif f == 6:  # key / field mismatch (sent on samples/<robot>/<map_id> for another map)
            d["map_id"] = "cupboard"
        else:  # hostile ids (wildcards, separators)
            d[str(rng.choice(["robot", "map_id"]))] = str(rng.choice(["*", "a/b", "**", "$x", "..", "a" * 300]))
        return _pack(d)

    # -- plan/<instance> (planners' queryables) -> (payload, expected error kind)
    def plan(self, rng: np.random.Generator) -> tuple[bytes, str]:
        self._n += 1
        if rng.random() < 0.4:
            return self._generic(dict(self.request, request_id=f"hostile-{self._n}"), rng), "malformed"
        d = dict(self.request, request_id=f"hostile-{self._n}")
        f = int(rng.integers(9))
        if f == 0:  # wrong dof: decodes, the planner answers bad_configuration
            k = int(rng.choice([c for c in range(1, 65) if c != DOF]))
            d["start"] = d["goal"] = _arr("float64", [k], np.zeros(k).tobytes())
            return _pack(d), "bad_configuration"
        if f == 1:  # NaN / inf start or goal
            q = self.start.copy()
            q[rng.integers(DOF)] = rng.choice([np.nan, np.inf, -np.inf])
            d[str(rng.choice(["start", "goal"]))] = _arr("float64", [DOF], q.tobytes())
            return _pack(d), "malformed"
        if f == 2:  # huge declared shape
            d["start"] = _arr("float64", [int(rng.choice([10**7, 2**33]))], b"\x00" * 56)
            return _pack(d), "malformed"
        if f == 3:  # outside the joint limits
            d["goal"] = _arr("float64", [DOF], np.full(DOF, 50.0).tobytes())
            return _pack(d), "bad_configuration"
        if f == 4:  # non-finite / absurd budget
            d["budget_s"] = float(rng.choice([np.nan, np.inf, -1.0, 1e9]))
            return _pack(d), "malformed"
        if f == 5:  # unknown robot / scene / planner
            which = str(rng.choice(["robot", "scene", "planner"]))
            d[which] = {"robot": "r2d2", "scene": "nowhere", "planner": "teleport"}[which]
            return _pack(d), {"robot": "unknown_robot", "scene": "unknown_scene", "planner": "unknown_planner"}[which]
        if f == 6:  # an inline scene bomb: too deep or too many nodes
            deep: Any = 0
            for _ in range(int(rng.integers(10, 60))):
                deep = {"n": deep}
            d["scene"], d["scene_inline"] = "", deep if rng.random() < 0.5 else {"obstacles": [0] * 30000}
            return _pack(d), "malformed"
        if f == 7:  # an inline scene asking for a file on the planner host
            d["scene"], d["scene_inline"] = "", {"name": "x", "obstacles": [
                {"name": "m", "shape": "mesh", "mesh": "/etc/passwd"}]}
            return _pack(d), "unknown_scene"
        d["request_id"] = str(rng.choice(["", "a b", "*", "x" * 1000, "id/../../etc"]))
        return _pack(d), "malformed"

    # -- maps/<map_id> (sampler): every one must be refused before a hot swap
    def maps(self, rng: np.random.Generator, version: int) -> bytes:
        w = {"map_id": self.map_id, "version": version, "weights": b"", "metrics": {"accuracy": 0.9},
             "trainer": "h", "n_points": 1, "stamp": 1.0, "v": SCHEMA_VERSION, "type": "MapWeights"}
        if rng.random() < 0.3:
            w["weights"] = map_to_bytes(self.net)
            return self._generic(w, rng)
        blob = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.blob.items()}
        blob["tensors"] = {k: dict(t) for k, t in self.blob["tensors"].items()}
        names = list(blob["tensors"])
        f = int(rng.integers(12))
        if f == 0:
            blob["version"] = int(rng.choice([0, 3, 99]))  # unsupported map schema versions
        elif f == 1:
            blob["schema"] = str(rng.choice(["torch", "pickle", ""]))
        elif f == 2:  # a tensor of the wrong shape
            t = blob["tensors"][names[int(rng.integers(len(names)))]]
            t["shape"] = [int(x) + 1 for x in t["shape"]]
        elif f == 3:  # NaN / inf weights
            n = names[int(rng.integers(len(names)))]
            a = np.frombuffer(blob["tensors"][n]["data"], "<f4").copy()
            a[rng.integers(a.size)] = rng.choice([np.nan, np.inf, -np.inf])
            blob["tensors"][n]["data"] = a.tobytes()
        elif f == 4:  # non-finite or inverted workspace bounds
            blob["bounds"] = [[0.0, 0.0, float(rng.choice([np.nan, np.inf]))], [1.0, 1.0, 1.0]] if rng.random() < 0.5 \
                else [[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]
        elif f == 5:  # architecture disagreeing with the tensors
            blob["arch"] = dict(blob["arch"], hidden=[int(rng.integers(9, 4096))] * 2)
        elif f == 6:
            blob["arch"] = dict(blob["arch"], activation=str(rng.choice(["relu", "eval", ""])))
        elif f == 7:  # a tensor missing or one too many
            if rng.random() < 0.5:
                blob["tensors"].pop(names[int(rng.integers(len(names)))])
            else:
                blob["tensors"]["__reduce__"] = _arr("float32", [1], b"\x00" * 4)
        elif f == 8:  # tensor bytes disagreeing with the shape
            t = blob["tensors"][names[int(rng.integers(len(names)))]]
            t["data"] = t["data"][:-4]
        elif f == 9:  # a pickled torch state dict instead of the msgpack map format
            w["weights"] = pickle_payload(self.marker)
            return _pack(w)
        elif f == 10:  # wrong types inside a tensor record (once a TypeError that killed the sampler)
            t = blob["tensors"][names[int(rng.integers(len(names)))]]
            k = int(rng.integers(4))
            if k == 0:
                t["shape"] = int(rng.integers(1, 64))
            elif k == 1:
                t["dtype"] = [t["dtype"]]
            elif k == 2:
                t.pop(str(rng.choice(["shape", "dtype", "data"])))
            else:
                t["data"] = "not bytes"
        else:
            w["weights"] = rng.bytes(int(rng.integers(1, 4096)))
            return _pack(w)
        w["weights"] = _pack(blob)
        return _pack(w)

    # -- points/<map_id> (map-trainer)
    def points_msg(self, rng: np.random.Generator) -> bytes:
        if rng.random() < 0.5:
            return self._generic(self.points, rng)
        d = dict(self.points)
        N = int(rng.integers(1, 256))
        f = int(rng.integers(6))
        if f == 0:  # wrong width
            k = int(rng.choice([1, 2, 4, 6]))
            d["xyz"] = _arr("float32", [N, k], np.zeros((N, k), np.float32).tobytes())
        elif f == 1:
            xyz = np.zeros((32, 3), np.float32)
            xyz[rng.integers(32), rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
            d["xyz"] = _arr("float32", [32, 3], xyz.tobytes())
        elif f == 2:
            d["xyz"] = _arr("float32", [int(rng.choice([2**30, 10**12])), 3], b"\x00" * 12)
        elif f == 3:  # labels other than 0/1
            d["labels"] = _arr("uint8", [32], np.full(32, int(rng.integers(2, 256)), np.uint8).tobytes())
        elif f == 4:  # labels of another length
            d["labels"] = _arr("uint8", [N + 32], np.zeros(N + 32, np.uint8).tobytes())
        else:  # NaN origin
            d["origin"] = _arr("float64", [3], np.array([0.0, np.nan, 0.0]).tobytes())
        return _pack(d)


def oversize(n_bytes: int) -> bytes:
    """A payload of ``n_bytes`` (mostly zeros: cheap to make, refused on its size alone)."""
    return b"\x00" * n_bytes


Family = Callable[[np.random.Generator], bytes]
