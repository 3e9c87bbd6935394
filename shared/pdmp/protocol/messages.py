"""Wire messages of the pdmp services: dataclasses with strict ``to_wire`` / ``from_wire``.

Every message is a msgpack map ``{"v": SCHEMA_VERSION, "type": "<Name>", ...fields}`` (see
``docs/protocol.md``). Arrays travel as ``{"dtype": "float32", "shape": [B, dof], "data": <bin>}``
(little-endian, C order, ``len(data) == prod(shape) * itemsize``) with a dtype whitelist per field.
Decoding checks types, required fields, shapes, finite values and size caps and raises
:class:`ProtocolError` (with a short ``reason`` slug used by the services' rejection counters).
Nothing received is unpickled or evaluated.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigurationError, PdmpError
from ..trajectory import TimingConfig
from ..types import PlanResult, PlanStatus, PoseGoal

SCHEMA_VERSION = 1


class ProtocolError(PdmpError, ValueError):
    """A received message is malformed. ``reason`` is a short slug (``oversize``, ``bad_version``, ...)."""

    def __init__(self, message: str, reason: str = "malformed") -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Limits:
    """Size caps enforced on decode (and on encode, so a sender never emits what a peer refuses)."""

    max_message_bytes: int = 64 * 1024 * 1024
    max_array_elements: int = 8 * 1024 * 1024
    max_dim: int = 4 * 1024 * 1024  # largest single declared dimension
    max_ndim: int = 4
    max_dof: int = 64
    max_string: int = 256
    max_text: int = 4096  # error messages
    max_weights_bytes: int = 32 * 1024 * 1024
    max_scene_items: int = 20000  # nodes of an inline scene dict
    max_scene_depth: int = 8
    max_budget_s: float = 600.0
    max_trajectory_samples: int = 100_000  # rows of a reply's timed trajectory (t, q, qd, qdd)


DEFAULT_LIMITS = Limits()


def compare_maps(epoch_a: int, version_a: int, epoch_b: int, version_b: int) -> int:
    """-1, 0 or 1: map version ``version_a`` of trainer epoch ``epoch_a`` is older than, the same as or
    newer than ``version_b`` of ``epoch_b``. Two epochs that are both said (> 0) and differ decide
    (the later trainer run is the newer map, whatever its version); otherwise the versions do, as
    for maps of a trainer of before epochs (epoch 0)."""
    if epoch_a > 0 and epoch_b > 0 and epoch_a != epoch_b:
        return -1 if epoch_a < epoch_b else 1
    return (version_a > version_b) - (version_a < version_b)


MAX_MARGIN_M = 1.0  # the largest clearance a request may ask for (pdmp.collision.CheckerConfig's bound)

# dtype names on the wire -> little-endian numpy dtypes.
DTYPES: dict[str, np.dtype] = {
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
    "uint8": np.dtype("u1"),
}


class SampleTag(str, enum.Enum):
    """Where the configurations of a :class:`SampleBatch` came from (``pdmp.types.SampleSource``)."""

    MORPHED = "morphed"
    PRIOR = "prior"


class SamplerMode(str, enum.Enum):
    """Which sampler a planning request wants: the learned one (bucket + prior fallback) or uniform."""

    PDMP = "pdmp"
    UNIFORM = "uniform"


class ErrorKind(str, enum.Enum):
    """Typed error of a :class:`PlanReply` (``NONE`` when the planner ran; see ``status``)."""

    NONE = ""
    MALFORMED = "malformed"  # the request did not decode
    UNKNOWN_ROBOT = "unknown_robot"
    UNKNOWN_SCENE = "unknown_scene"
    BAD_CONFIGURATION = "bad_configuration"  # start/goal of the wrong length or outside the limits
    UNKNOWN_PLANNER = "unknown_planner"
    BUSY = "busy"  # queue full: not accepted, safe to resend elsewhere
    SHUTTING_DOWN = "shutting_down"  # not accepted, safe to resend elsewhere
    INTERNAL = "internal"


# ---------------------------------------------------------------------------------------------
# field helpers (decode side raise ProtocolError naming the field)


def _fail(msg: str, reason: str = "bad_field") -> ProtocolError:
    return ProtocolError(msg, reason)


def _get(d: dict, name: str, required: bool = True, default: Any = None) -> Any:
    if name in d:
        return d[name]
    if required:
        raise _fail(f"missing required field {name!r}", "missing_field")
    return default


def _str(d: dict, name: str, lim: Limits, required: bool = True, default: str = "", max_len: int | None = None) -> str:
    v = _get(d, name, required, default)
    if not isinstance(v, str):
        raise _fail(f"field {name!r} must be a string, got {type(v).__name__}")
    if len(v) > (max_len or lim.max_string):
        raise _fail(f"field {name!r} is longer than {max_len or lim.max_string} characters", "too_large")
    return v


def _id(d: dict, name: str, lim: Limits, required: bool = True) -> str:
    from .keys import validate_id

    return validate_id(_str(d, name, lim, required), name)


def _int(d: dict, name: str, required: bool = True, default: int = 0, lo: int | None = None, hi: int | None = None) -> int:
    v = _get(d, name, required, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(f"field {name!r} must be an integer, got {type(v).__name__}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise _fail(f"field {name!r} = {v} outside [{lo}, {hi}]")
    return v


def _float(
    d: dict, name: str, required: bool = True, default: float | None = 0.0, lo: float | None = None,
    hi: float | None = None, nullable: bool = False,
) -> float | None:
    v = _get(d, name, required, default)
    if v is None and nullable:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(f"field {name!r} must be a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise _fail(f"field {name!r} is not finite", "not_finite")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise _fail(f"field {name!r} = {v} outside [{lo}, {hi}]")
    return v


def _bool(d: dict, name: str, required: bool = True, default: bool = False) -> bool:
    v = _get(d, name, required, default)
    if not isinstance(v, bool):
        raise _fail(f"field {name!r} must be a boolean, got {type(v).__name__}")
    return v


def _floats(d: dict, name: str, n: int, nullable: bool = False) -> list[float] | None:
    v = _get(d, name, not nullable, None)
    if v is None and nullable:
        return None
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _fail(f"field {name!r} must be a list of {n} numbers")
    return [_float({name: x}, name) for x in v]


def pose_goal_to_wire(g: PoseGoal) -> dict[str, Any]:
    """A :class:`~pdmp.types.PoseGoal` as the ``goal_pose`` map of a :class:`PlanRequest`."""
    return {"frame": g.frame, "position": [float(x) for x in g.position],
            "orientation": None if g.orientation is None else [float(x) for x in g.orientation],
            "position_tolerance": float(g.position_tolerance), "orientation_tolerance": float(g.orientation_tolerance)}


def pose_goal_from_wire(d: Any, lim: Limits = DEFAULT_LIMITS) -> PoseGoal:
    if not isinstance(d, dict):
        raise _fail("field 'goal_pose' must be a map (frame, position, orientation, tolerances) or nil")
    frame = _str(d, "frame", lim, False, "")
    try:  # PoseGoal checks the bounds: tolerances, the frame name's characters, the position's distance
        return PoseGoal(
            _floats(d, "position", 3), _floats(d, "orientation", 4, nullable=True), frame=frame,
            position_tolerance=_float(d, "position_tolerance", False, PoseGoal.position_tolerance),
            orientation_tolerance=_float(d, "orientation_tolerance", False, PoseGoal.orientation_tolerance),
        )
    except ConfigurationError as exc:  # a zero tolerance, a quaternion far from unit length
        raise _fail(f"goal_pose: {exc}") from None


def _enum(d: dict, name: str, cls: type[enum.Enum], required: bool = True, default: Any = None) -> Any:
    v = _get(d, name, required, default.value if isinstance(default, enum.Enum) else default)
    try:
        return cls(v)
    except (ValueError, TypeError):
        raise _fail(f"field {name!r} = {v!r} is not one of {[e.value for e in cls]}") from None


def _num_map(d: dict, name: str, lim: Limits, integer: bool, max_items: int = 256) -> dict[str, float]:
    v = _get(d, name, False, {})
    if not isinstance(v, dict) or len(v) > max_items:
        raise _fail(f"field {name!r} must be a map of at most {max_items} entries")
    out: dict[str, Any] = {}
    for k, x in v.items():
        if not isinstance(k, str) or len(k) > lim.max_string:
            raise _fail(f"field {name!r} has a bad key")
        if isinstance(x, bool) or not isinstance(x, (int, float)) or (integer and not isinstance(x, int)):
            raise _fail(f"field {name!r}[{k!r}] must be {'an integer' if integer else 'a number'}")
        if not integer and not math.isfinite(float(x)):
            raise _fail(f"field {name!r}[{k!r}] is not finite", "not_finite")
        out[k] = int(x) if integer else float(x)
    return out


def array_to_wire(a: np.ndarray, dtype: str) -> dict[str, Any]:
    """``{"dtype", "shape", "data"}`` of ``a`` cast to the wire ``dtype`` (little-endian, C order)."""
    arr = np.ascontiguousarray(np.asarray(a), dtype=DTYPES[dtype])
    return {"dtype": dtype, "shape": list(arr.shape), "data": arr.tobytes()}


def array_from_wire(
    v: Any, name: str, lim: Limits, dtypes: tuple[str, ...], ndim: int, *, dims: tuple[int | None, ...] = (),
    finite: bool = True, min_rows: int = 0,
) -> np.ndarray:
    """Decode and check an array field: dtype in ``dtypes``, ``ndim`` dims, fixed ``dims`` where given,
    element caps, exact byte length, finite values. Returns a read-only view of the received bytes."""
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
        raise _fail(f"field {name!r} must be an array map with keys dtype, shape, data", "bad_array")
    dt, shape, data = v["dtype"], v["shape"], v["data"]
    if not isinstance(dt, str) or dt not in dtypes:
        raise _fail(f"field {name!r} has dtype {dt!r}; allowed {list(dtypes)}", "bad_dtype")
    if not isinstance(shape, list) or len(shape) != ndim or len(shape) > lim.max_ndim:
        raise _fail(f"field {name!r} must have {ndim} dimensions, got shape {shape!r}"[:300], "bad_shape")
    n = 1
    for i, s in enumerate(shape):
        if isinstance(s, bool) or not isinstance(s, int) or s < 0 or s > lim.max_dim:
            raise _fail(f"field {name!r} declares a bad dimension {s!r}"[:300], "bad_shape")
        if i < len(dims) and dims[i] is not None and s != dims[i]:
            raise _fail(f"field {name!r} dimension {i} is {s}, expected {dims[i]}", "bad_shape")
        n *= s
    if n > lim.max_array_elements:
        raise _fail(f"field {name!r} declares {n} elements > cap {lim.max_array_elements}", "too_large")
    if ndim and shape[0] < min_rows:
        raise _fail(f"field {name!r} has {shape[0]} rows, needs at least {min_rows}", "bad_shape")
    npdt = DTYPES[dt]
    if not isinstance(data, bytes) or len(data) != n * npdt.itemsize:
        got = len(data) if isinstance(data, bytes) else type(data).__name__
        raise _fail(f"field {name!r} data is {got} bytes, shape {shape} x {dt} needs {n * npdt.itemsize}", "bad_array")
    arr = np.frombuffer(data, dtype=npdt).reshape(shape)
    if finite and npdt.kind == "f" and not np.isfinite(arr).all():
        raise _fail(f"field {name!r} contains NaN or infinity", "not_finite")
    return arr


def _plain(v: Any, lim: Limits, depth: int, budget: list[int]) -> None:
    """Check that an inline scene dict is plain data (str/num/bool/None/list/map), bounded in size."""
    budget[0] -= 1
    if budget[0] < 0:
        raise _fail(f"inline scene has more than {lim.max_scene_items} items", "too_large")
    if depth > lim.max_scene_depth:
        raise _fail(f"inline scene nests deeper than {lim.max_scene_depth}", "too_large")
    if isinstance(v, dict):
        for k, x in v.items():
            if not isinstance(k, str):
                raise _fail("inline scene map keys must be strings")
            if len(k) > lim.max_text:
                raise _fail(f"inline scene has a key of {len(k)} characters (cap {lim.max_text})", "too_large")
            _plain(x, lim, depth + 1, budget)
    elif isinstance(v, list):
        for x in v:
            _plain(x, lim, depth + 1, budget)
    elif isinstance(v, float):
        if not math.isfinite(v):
            raise _fail("inline scene contains NaN or infinity", "not_finite")
    elif isinstance(v, str):
        # a queued request holds its decoded scene: bound each string, not only the node count
        if len(v) > lim.max_text:
            raise _fail(f"inline scene has a string of {len(v)} characters (cap {lim.max_text})", "too_large")
    elif v is not None and not isinstance(v, (int, bool)):
        raise _fail(f"inline scene contains a {type(v).__name__}")


def _nan_to_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


# ---------------------------------------------------------------------------------------------
# messages


class Message:
    """Base of the wire messages; ``TYPE`` is the ``type`` field on the wire."""

    TYPE: ClassVar[str] = ""

    def to_wire(self) -> dict[str, Any]:  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> Message:  # pragma: no cover
        raise NotImplementedError


@dataclass
class SampleBatch(Message):
    """A batch of configurations ``configs`` ``(B, dof)`` float32 for one (robot, map) stream.

    ``source`` says whether they were morphed through the map's diffeomorphism (paper eq. 5) or drawn
    from the uniform prior; ``map_version`` is the version of the weights that morphed them (0 = none),
    ``map_epoch`` their :attr:`MapWeights.epoch` (0: not said); receivers order them by both.
    """

    TYPE: ClassVar[str] = "SampleBatch"
    robot: str
    map_id: str
    map_version: int
    source: SampleTag
    configs: np.ndarray
    seq: int = 0
    sampler: str = ""
    stamp: float = 0.0
    map_epoch: int = 0

    def to_wire(self) -> dict[str, Any]:
        return {
            "robot": self.robot, "map_id": self.map_id, "map_version": int(self.map_version),
            "source": SampleTag(self.source).value, "configs": array_to_wire(self.configs, "float32"),
            "seq": int(self.seq), "sampler": self.sampler, "stamp": float(self.stamp),
            "map_epoch": int(self.map_epoch),
        }

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> SampleBatch:
        configs = array_from_wire(d.get("configs"), "configs", lim, ("float32",), 2, min_rows=1)
        if not 1 <= configs.shape[1] <= lim.max_dof:
            raise _fail(f"field 'configs' has {configs.shape[1]} columns (dof), allowed 1..{lim.max_dof}", "bad_shape")
        return cls(
            robot=_id(d, "robot", lim), map_id=_id(d, "map_id", lim),
            map_version=_int(d, "map_version", lo=0, hi=2**62), source=_enum(d, "source", SampleTag),
            configs=configs, seq=_int(d, "seq", False, 0, lo=0, hi=2**63 - 1),
            sampler=_str(d, "sampler", lim, False, ""), stamp=_float(d, "stamp", False, 0.0, lo=0.0),
            map_epoch=_int(d, "map_epoch", False, 0, lo=0, hi=2**62),
        )


def timing_to_wire(t: TimingConfig) -> dict[str, Any]:
    """The ``timing`` map of a :class:`PlanRequest` (the :class:`~pdmp.trajectory.TimingConfig` fields a
    client sets; the blend's internals stay the planner's defaults)."""
    def limits(v):
        return None if v is None else [float(x) for x in np.atleast_1d(v)]

    return {"mode": t.mode, "velocity_scale": float(t.velocity_scale), "acceleration_scale": float(t.acceleration_scale),
            "dt": float(t.dt), "max_acceleration": limits(t.max_acceleration), "max_jerk": limits(t.max_jerk)}


def timing_from_wire(d: Any, lim: Limits = DEFAULT_LIMITS) -> TimingConfig:
    if not isinstance(d, dict):
        raise _fail("field 'timing' must be a map (mode, velocity_scale, acceleration_scale, dt, ...) or nil")
    out: dict[str, Any] = {"mode": _str(d, "mode", lim, False, "stop")}
    for name, default in (("velocity_scale", 1.0), ("acceleration_scale", 1.0), ("dt", 0.01)):
        out[name] = _float(d, name, False, default)
    for name in ("max_acceleration", "max_jerk"):
        v = _get(d, name, False, None)
        if v is not None:
            if not isinstance(v, list) or not 1 <= len(v) <= lim.max_dof:
                raise _fail(f"field 'timing.{name}' must be a list of 1..{lim.max_dof} numbers or nil")
            v = tuple(_float({name: x}, name) for x in v)
        out[name] = v
    try:  # TimingConfig checks the bounds: scales, dt, limits, the mode
        return TimingConfig(**out)
    except ConfigurationError as exc:  # an unknown mode, a zero scale or limit
        raise _fail(f"timing: {exc}") from None


@dataclass
class TimedTrajectory:
    """A reply's timed path (:mod:`pdmp.trajectory`), sampled: ``t`` ``(T,)`` seconds from 0 to
    ``duration``; ``q``, ``qd``, ``qdd`` ``(T, dof)``; ``waypoint_times`` ``(N,)`` when each path
    waypoint is passed; ``mode`` ``stop`` or ``blend`` (what was used), ``note`` why."""

    mode: str
    duration: float
    waypoint_times: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    note: str = ""

    @classmethod
    def of(cls, traj: Any, dt: float | None = None) -> TimedTrajectory:
        """From a :class:`pdmp.trajectory.Trajectory`, sampled every ``dt`` (default its own)."""
        s = traj.sample(dt)
        return cls(traj.mode, traj.duration, traj.waypoint_times, s["t"], s["q"], s["qd"], s["qdd"], traj.note)

    def to_wire(self) -> dict[str, Any]:
        return {"mode": self.mode, "note": self.note[:DEFAULT_LIMITS.max_text], "duration": float(self.duration),
                **{k: array_to_wire(getattr(self, k), "float64") for k in ("waypoint_times", "t", "q", "qd", "qdd")}}

    @classmethod
    def from_wire(cls, d: Any, path_shape: tuple[int, int], lim: Limits = DEFAULT_LIMITS) -> TimedTrajectory:
        """Decode against the reply's path ``(N, dof)``: one waypoint time per waypoint, ``dof`` columns."""
        if not isinstance(d, dict):
            raise _fail("field 'trajectory' must be a map or nil")
        n, dof = path_shape
        if n < 1 or dof < 1:
            raise _fail(f"a trajectory needs a path with waypoints, got path shape {path_shape}", "bad_shape")
        mode = _str(d, "mode", lim)
        if mode not in ("stop", "blend"):
            raise _fail(f"trajectory mode {mode[:32]!r} is not stop or blend")
        duration = _float(d, "duration", lo=0.0)
        wt = array_from_wire(d.get("waypoint_times"), "waypoint_times", lim, ("float64",), 1, dims=(n,)).astype(float)
        t = array_from_wire(d.get("t"), "t", lim, ("float64",), 1).astype(float)
        if (not 1 <= len(t) <= lim.max_trajectory_samples or t[0] != 0.0 or np.any(np.diff(t) < 0)
                or not math.isclose(t[-1], duration, rel_tol=1e-9, abs_tol=1e-9)):
            raise _fail(f"trajectory 't' must be 1..{lim.max_trajectory_samples} non-decreasing times from 0 to "
                        "its duration", "bad_shape")
        arrays = [array_from_wire(d.get(k), k, lim, ("float64",), 2, dims=(len(t), dof)).astype(float)
                  for k in ("q", "qd", "qdd")]
        return cls(mode, duration, wt, t, *arrays, note=_str(d, "note", lim, False, "", max_len=lim.max_text))


@dataclass
class PlanRequest(Message):
    """One planning query. ``scene`` is a scene id (built-in name; also the map id) unless
    ``scene_inline`` carries a scene dict in the pdmp YAML format; ``map_id`` (default: ``scene``)
    picks the sample stream. ``start``/``goal`` are ``(dof,)`` float64 planning-joint vectors.
    ``wait_s``: how long the client waits for the reply from sending it (0: not said); a planner
    does not start a request that waited that long in its queue (nobody would read the reply).
    ``margin``: clearance in metres (0..1) the path must keep from the scene's obstacles; None: the
    planner's own ``--margin``, which is also the least it plans with. The reply's ``margin`` says
    what was used (a planner of before this field ignores it and replies 0: check). Both optional
    on the wire, so planners and clients of before them still understand each other.
    ``goal_pose``: a :class:`~pdmp.types.PoseGoal` instead of ``goal`` (which is then empty,
    ``(0,)``): the planner plans to the collision-free IK solutions (``rrtc``: any of them; the others:
    the one nearest ``start``). A planner of
    before this field refuses such a request as malformed (its goal has no values).
    ``timing``: a :class:`~pdmp.trajectory.TimingConfig`: a solved path also comes back timed
    (``PlanReply.trajectory``); a planner of before the field ignores it (the reply has none)."""

    TYPE: ClassVar[str] = "PlanRequest"
    request_id: str
    robot: str
    start: np.ndarray
    goal: np.ndarray
    scene: str = ""
    scene_inline: dict[str, Any] | None = None
    map_id: str = ""
    planner: str = "rrtc"
    budget_s: float = 5.0
    seed: int | None = None
    sampler: SamplerMode = SamplerMode.PDMP
    simplify: bool = True
    wait_s: float = 0.0
    margin: float | None = None
    goal_pose: PoseGoal | None = None
    timing: TimingConfig | None = None

    def to_wire(self) -> dict[str, Any]:
        return {
            "timing": None if self.timing is None else timing_to_wire(self.timing),
            "wait_s": float(self.wait_s), "margin": None if self.margin is None else float(self.margin),
            "goal_pose": None if self.goal_pose is None else pose_goal_to_wire(self.goal_pose),
            "request_id": self.request_id, "robot": self.robot, "scene": self.scene,
            "scene_inline": self.scene_inline, "map_id": self.map_id,
            "start": array_to_wire(np.asarray(self.start, dtype=float).reshape(-1), "float64"),
            "goal": array_to_wire(np.asarray(self.goal, dtype=float).reshape(-1), "float64"),
            "planner": self.planner, "budget_s": float(self.budget_s), "seed": self.seed,
            "sampler": SamplerMode(self.sampler).value, "simplify": bool(self.simplify),
        }

    @property
    def stream_map_id(self) -> str:
        """The map whose sample stream feeds this request ('' for an inline scene without ``map_id``)."""
        return self.map_id or self.scene

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> PlanRequest:
        rid = _str(d, "request_id", lim)
        if not rid or not all(c.isalnum() or c in "-_.:" for c in rid):
            raise _fail(f"field 'request_id' {rid[:64]!r} must be non-empty [A-Za-z0-9-_.:]")
        start = array_from_wire(d.get("start"), "start", lim, ("float64", "float32"), 1).astype(float)
        goal = array_from_wire(d.get("goal"), "goal", lim, ("float64", "float32"), 1).astype(float)
        goal_pose = d.get("goal_pose")
        if goal_pose is not None:
            goal_pose = pose_goal_from_wire(goal_pose, lim)
            if goal.shape != (0,):
                raise _fail(f"a request with 'goal_pose' must send an empty goal, got {goal.shape}", "bad_shape")
        if not 1 <= start.shape[0] <= lim.max_dof or (goal_pose is None and start.shape != goal.shape):
            raise _fail(f"start {start.shape} and goal {goal.shape} must both be (dof,) with dof 1..{lim.max_dof}", "bad_shape")
        scene = _str(d, "scene", lim, False, "")
        inline = d.get("scene_inline")
        if inline is not None:
            if not isinstance(inline, dict):
                raise _fail("field 'scene_inline' must be a map (the pdmp scene format) or nil")
            _plain(inline, lim, 0, [lim.max_scene_items])
        elif not scene:
            raise _fail("a request needs 'scene' (an id) or 'scene_inline' (a scene map)", "missing_field")
        if scene:
            from .keys import validate_id

            validate_id(scene, "scene")
        map_id = _str(d, "map_id", lim, False, "")
        if map_id:
            from .keys import validate_id

            validate_id(map_id, "map_id")
        seed = d.get("seed")
        if seed is not None:
            seed = _int(d, "seed", lo=0, hi=2**63 - 1)
        return cls(
            request_id=rid, robot=_id(d, "robot", lim), start=start, goal=goal, scene=scene,
            scene_inline=inline, map_id=map_id, planner=_id(d, "planner", lim, False) if "planner" in d else "rrtc",
            budget_s=_float(d, "budget_s", lo=1e-3, hi=lim.max_budget_s), seed=seed,
            sampler=_enum(d, "sampler", SamplerMode, False, SamplerMode.PDMP),
            simplify=_bool(d, "simplify", False, True),
            wait_s=_float(d, "wait_s", False, 0.0, lo=0.0, hi=1e6),
            margin=_float(d, "margin", False, None, lo=0.0, hi=MAX_MARGIN_M, nullable=True), goal_pose=goal_pose,
            timing=None if d.get("timing") is None else timing_from_wire(d["timing"], lim),
        )


@dataclass
class PlanReply(Message):
    """Answer to a :class:`PlanRequest`: the :class:`~pdmp.types.PlanResult` fields, which stream fed it
    (``map_id``, ``map_version``; -1 = no morphed samples), the answering ``instance`` and, for typed
    errors, ``error_kind`` + ``error_message`` (``status`` is then ``error``)."""

    TYPE: ClassVar[str] = "PlanReply"
    request_id: str
    status: PlanStatus
    path: np.ndarray
    planner: str = ""
    sampler: str = ""
    instance: str = ""
    time_to_solution: float | None = None
    planning_time: float = 0.0
    cost: float | None = None
    iterations: int = 0
    checks: int = 0
    samples_morphed: int = 0
    samples_prior: int = 0
    morphed_share: float = 0.0
    map_id: str = ""
    map_version: int = -1
    error_kind: ErrorKind = ErrorKind.NONE
    error_message: str = ""
    queue_s: float = 0.0  # time the request waited in the planner's queue
    margin: float = 0.0  # clearance (m) from the obstacles the path was planned and checked with
    trajectory: TimedTrajectory | None = None  # the timed path, when the request asked for timing

    @property
    def ok(self) -> bool:
        return self.error_kind is ErrorKind.NONE

    def to_wire(self) -> dict[str, Any]:
        path = np.asarray(self.path, dtype=float)
        if path.ndim != 2:
            path = path.reshape(0, 0)
        return {
            "request_id": self.request_id, "status": PlanStatus(self.status).value,
            "path": array_to_wire(path, "float64"), "planner": self.planner, "sampler": self.sampler,
            "instance": self.instance, "time_to_solution": _nan_to_none(self.time_to_solution),
            "planning_time": float(self.planning_time), "cost": _nan_to_none(self.cost),
            "iterations": int(self.iterations), "checks": int(self.checks),
            "samples_morphed": int(self.samples_morphed), "samples_prior": int(self.samples_prior),
            "morphed_share": float(self.morphed_share), "map_id": self.map_id, "map_version": int(self.map_version),
            "error_kind": ErrorKind(self.error_kind).value, "error_message": self.error_message[:DEFAULT_LIMITS.max_text],
            "queue_s": float(self.queue_s), "margin": float(self.margin),
            "trajectory": None if self.trajectory is None else self.trajectory.to_wire(),
        }

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> PlanReply:
        path = array_from_wire(d.get("path"), "path", lim, ("float64", "float32"), 2).astype(float)
        if path.shape[1] > lim.max_dof:
            raise _fail(f"field 'path' has {path.shape[1]} columns > {lim.max_dof}", "bad_shape")
        big = 2**62
        return cls(
            request_id=_str(d, "request_id", lim), status=_enum(d, "status", PlanStatus), path=path,
            planner=_str(d, "planner", lim, False), sampler=_str(d, "sampler", lim, False),
            instance=_str(d, "instance", lim, False),
            time_to_solution=_float(d, "time_to_solution", False, None, lo=0.0, nullable=True),
            planning_time=_float(d, "planning_time", False, 0.0, lo=0.0),
            cost=_float(d, "cost", False, None, lo=0.0, nullable=True),
            iterations=_int(d, "iterations", False, 0, lo=0, hi=big), checks=_int(d, "checks", False, 0, lo=0, hi=big),
            samples_morphed=_int(d, "samples_morphed", False, 0, lo=0, hi=big),
            samples_prior=_int(d, "samples_prior", False, 0, lo=0, hi=big),
            morphed_share=_float(d, "morphed_share", False, 0.0, lo=0.0, hi=1.0),
            map_id=_str(d, "map_id", lim, False), map_version=_int(d, "map_version", False, -1, lo=-1, hi=big),
            error_kind=_enum(d, "error_kind", ErrorKind, False, ErrorKind.NONE),
            error_message=_str(d, "error_message", lim, False, "", max_len=lim.max_text),
            queue_s=_float(d, "queue_s", False, 0.0, lo=0.0),
            margin=_float(d, "margin", False, 0.0, lo=0.0, hi=MAX_MARGIN_M),
            trajectory=None if d.get("trajectory") is None else TimedTrajectory.from_wire(d["trajectory"], path.shape, lim),
        )

    @classmethod
    def from_result(cls, request_id: str, result: PlanResult, **kw: Any) -> PlanReply:
        """Reply carrying a planner's :class:`PlanResult` (``kw``: instance, map_id, map_version, ...)."""
        path = np.asarray(result.path, dtype=float)
        return cls(
            request_id=request_id, status=result.status, path=path if path.ndim == 2 else path.reshape(0, 0),
            planner=result.planner, sampler=result.sampler, time_to_solution=_nan_to_none(result.time_to_solution),
            planning_time=float(result.planning_time), cost=_nan_to_none(result.cost),
            iterations=int(result.iterations), checks=int(result.checks),
            samples_morphed=int(result.samples_morphed), samples_prior=int(result.samples_prior),
            morphed_share=float(result.morphed_share), error_message=result.message[:DEFAULT_LIMITS.max_text], **kw,
        )

    @classmethod
    def error(cls, request_id: str, kind: ErrorKind, message: str, **kw: Any) -> PlanReply:
        """A typed error reply (``status`` = ``error``, empty path)."""
        return cls(request_id=request_id or "-", status=PlanStatus.ERROR, path=np.zeros((0, 0)),
                   error_kind=kind, error_message=message[:DEFAULT_LIMITS.max_text], **kw)

    def to_result(self) -> PlanResult:
        """The :class:`PlanResult` this reply carries (``extra`` holds instance/map/error fields)."""
        return PlanResult(
            status=self.status, path=np.asarray(self.path, dtype=float), planner=self.planner, sampler=self.sampler,
            time_to_solution=float("nan") if self.time_to_solution is None else self.time_to_solution,
            planning_time=self.planning_time, cost=float("inf") if self.cost is None else self.cost,
            iterations=self.iterations, checks=self.checks, samples_morphed=self.samples_morphed,
            samples_prior=self.samples_prior, message=self.error_message,
            extra={"instance": self.instance, "map_id": self.map_id, "map_version": self.map_version,
                   "error_kind": self.error_kind.value, "queue_s": self.queue_s},
        )


@dataclass
class PointBatch(Message):
    """Labelled points for a map: ``xyz`` ``(N, 3)`` float32 (world frame, metres), ``labels`` ``(N,)``
    uint8 (1 = occupied surface point, 0 = free space along the ray), ``origin`` ``(3,)`` sensor origin."""

    TYPE: ClassVar[str] = "PointBatch"
    map_id: str
    xyz: np.ndarray
    labels: np.ndarray
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    seq: int = 0
    sensor: str = ""
    stamp: float = 0.0

    def to_wire(self) -> dict[str, Any]:
        return {
            "map_id": self.map_id, "xyz": array_to_wire(self.xyz, "float32"),
            "labels": array_to_wire(self.labels, "uint8"), "origin": array_to_wire(self.origin, "float64"),
            "seq": int(self.seq), "sensor": self.sensor, "stamp": float(self.stamp),
        }

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> PointBatch:
        xyz = array_from_wire(d.get("xyz"), "xyz", lim, ("float32",), 2, dims=(None, 3), min_rows=1)
        labels = array_from_wire(d.get("labels"), "labels", lim, ("uint8",), 1, dims=(xyz.shape[0],))
        if labels.max(initial=0) > 1:
            raise _fail("field 'labels' must hold only 0 (free) and 1 (occupied)", "bad_field")
        origin = array_from_wire(d.get("origin"), "origin", lim, ("float64",), 1, dims=(3,))
        return cls(
            map_id=_id(d, "map_id", lim), xyz=xyz, labels=labels, origin=origin,
            seq=_int(d, "seq", False, 0, lo=0, hi=2**63 - 1), sensor=_str(d, "sensor", lim, False),
            stamp=_float(d, "stamp", False, 0.0, lo=0.0),
        )


@dataclass
class MapWeights(Message):
    """Version ``version`` (>= 1, increasing per map) of the occupancy net of ``map_id``: ``weights``
    is the byte blob of ``pdmp.occupancy.map_to_bytes`` (no pickle); ``metrics`` e.g. accuracy, loss.

    ``epoch``: when the trainer's count of this map began (ms since the UNIX epoch; 0: not said).
    Receivers order maps with :func:`compare_maps`, so a trainer restarted without its state, which
    counts from version 1 again under a later epoch, supersedes what it published before.
    """

    TYPE: ClassVar[str] = "MapWeights"
    map_id: str
    version: int
    weights: bytes
    metrics: dict[str, float] = field(default_factory=dict)
    trainer: str = ""
    n_points: int = 0
    stamp: float = 0.0
    epoch: int = 0

    def to_wire(self) -> dict[str, Any]:
        return {
            "map_id": self.map_id, "version": int(self.version), "weights": bytes(self.weights),
            "metrics": {str(k): float(v) for k, v in self.metrics.items()}, "trainer": self.trainer,
            "n_points": int(self.n_points), "stamp": float(self.stamp), "epoch": int(self.epoch),
        }

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> MapWeights:
        w = _get(d, "weights")
        if not isinstance(w, bytes) or not w:
            raise _fail("field 'weights' must be non-empty binary", "bad_field")
        if len(w) > lim.max_weights_bytes:
            raise _fail(f"field 'weights' is {len(w)} bytes > cap {lim.max_weights_bytes}", "too_large")
        return cls(
            map_id=_id(d, "map_id", lim), version=_int(d, "version", lo=1, hi=2**62), weights=w,
            metrics=_num_map(d, "metrics", lim, integer=False), trainer=_str(d, "trainer", lim, False),
            n_points=_int(d, "n_points", False, 0, lo=0, hi=2**62), stamp=_float(d, "stamp", False, 0.0, lo=0.0),
            epoch=_int(d, "epoch", False, 0, lo=0, hi=2**62),
        )


@dataclass
class Stats(Message):
    """Periodic status of one service instance: monotone ``counters`` (e.g. ``requests``), ``rejected``
    messages by reason (``bad_version``, ``not_finite``, ...), ``gauges`` (throughput, queue depths,
    morphed share) and ``info`` strings (robots served, map versions)."""

    TYPE: ClassVar[str] = "Stats"
    service: str
    instance: str
    counters: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    gauges: dict[str, float] = field(default_factory=dict)
    info: dict[str, str] = field(default_factory=dict)
    uptime_s: float = 0.0
    stamp: float = 0.0

    def to_wire(self) -> dict[str, Any]:
        return {
            "service": self.service, "instance": self.instance,
            "counters": {k: int(v) for k, v in self.counters.items()},
            "rejected": {k: int(v) for k, v in self.rejected.items()},
            "gauges": {k: float(v) for k, v in self.gauges.items() if math.isfinite(float(v))},
            "info": {k: str(v)[:DEFAULT_LIMITS.max_string] for k, v in self.info.items()},
            "uptime_s": float(self.uptime_s), "stamp": float(self.stamp),
        }

    @classmethod
    def from_wire(cls, d: dict[str, Any], lim: Limits = DEFAULT_LIMITS) -> Stats:
        info = _get(d, "info", False, {})
        if not isinstance(info, dict) or len(info) > 256 or not all(
            isinstance(k, str) and isinstance(v, str) and len(v) <= lim.max_string for k, v in info.items()
        ):
            raise _fail("field 'info' must be a map of at most 256 short strings")
        return cls(
            service=_id(d, "service", lim), instance=_id(d, "instance", lim),
            counters=_num_map(d, "counters", lim, integer=True), rejected=_num_map(d, "rejected", lim, integer=True),
            gauges=_num_map(d, "gauges", lim, integer=False), info=dict(info),
            uptime_s=_float(d, "uptime_s", False, 0.0, lo=0.0), stamp=_float(d, "stamp", False, 0.0, lo=0.0),
        )


MESSAGE_TYPES: dict[str, type[Message]] = {
    c.TYPE: c for c in (SampleBatch, PlanRequest, PlanReply, PointBatch, MapWeights, Stats)
}
