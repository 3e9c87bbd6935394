"""Typed results and the Protocols at the seams of the library (Sampler, StateValidator, Planner).

Shapes: a configuration is a ``(dof,)`` float64 array of *planning* joint values (continuous joints
as angles in [-pi, pi]); a batch is ``(B, dof)``. A returned path is the exception: unwrapped on
continuous joints (see :class:`PlanResult`).
"""

from __future__ import annotations

import enum
import numbers
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


class SampleSource(enum.IntEnum):
    """Where a configuration sample came from."""

    PRIOR = 0  # uniform prior over the joint box (the bucket was empty, or epsilon-mixture)
    MORPHED = 1  # prior sample pushed through the diffeomorphism (paper eq. 5)


class PlanStatus(str, enum.Enum):
    """Outcome of a planning query."""

    SOLVED = "solved"
    TIMEOUT = "timeout"
    INVALID_START = "invalid_start"
    INVALID_GOAL = "invalid_goal"
    ERROR = "error"
    CANCELLED = "cancelled"  # the caller's stop signal was set before a path was found


MAX_POSITION_TOLERANCE_M = 0.1  # a looser "pose" is a region, not a goal
MAX_POSE_DISTANCE_M = 100.0  # no arm reaches further; bounds what a peer can ask IK to chase
FRAME_NAME_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_.:/")
DEFAULT_POSITION_TOLERANCE_M = 1e-3
DEFAULT_ORIENTATION_TOLERANCE_RAD = 1e-2


@dataclass(frozen=True)
class PoseGoal:
    """A goal given as the pose of one robot frame in the robot's world (base) frame; an inverse-kinematics
    solution (:func:`pdmp.ik.solve_ik`) turns it into a joint goal.

    ``position`` ``(3,)`` metres; ``orientation`` ``(4,)`` quaternion ``(x, y, z, w)`` (normalised here),
    or None for a position-only goal (any orientation); ``frame`` a frame of the robot's model, ``""``
    its end effector (:attr:`pdmp.robots.Robot.ee_frame`). A configuration reaches the pose when the
    frame's origin lies within ``position_tolerance`` (m) of ``position`` and, with an orientation,
    the rotation between the frame's and the goal's is at most ``orientation_tolerance`` (rad).
    Raises :class:`~pdmp.errors.ConfigurationError` naming the bad field.
    """

    position: np.ndarray
    orientation: np.ndarray | None = None
    frame: str = ""
    position_tolerance: float = DEFAULT_POSITION_TOLERANCE_M
    orientation_tolerance: float = DEFAULT_ORIENTATION_TOLERANCE_RAD

    def __post_init__(self) -> None:
        from .errors import ConfigurationError

        p = _finite_vector(self.position, 3, "pose goal position (x, y, z)")
        if np.abs(p).max() > MAX_POSE_DISTANCE_M:
            raise ConfigurationError(f"pose goal position {p.tolist()} is over {MAX_POSE_DISTANCE_M:g} m from the base")
        object.__setattr__(self, "position", p)
        if self.orientation is not None:
            o = _finite_vector(self.orientation, 4, "pose goal orientation (qx, qy, qz, qw)")
            n = float(np.linalg.norm(o))
            if not 0.5 <= n <= 2.0:
                raise ConfigurationError(f"pose goal orientation: quaternion norm {n:.3g} is not near 1")
            object.__setattr__(self, "orientation", o / n)
        if not isinstance(self.frame, str) or len(self.frame) > 256 or not set(self.frame) <= FRAME_NAME_CHARS:
            raise ConfigurationError(f"pose goal frame: {str(self.frame)[:64]!r} is not a frame name "
                                     "([A-Za-z0-9-_.:/], at most 256)")
        for name, value, hi in (("position_tolerance", self.position_tolerance, MAX_POSITION_TOLERANCE_M),
                                ("orientation_tolerance", self.orientation_tolerance, float(np.pi))):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 < float(value) <= hi:
                raise ConfigurationError(f"pose goal {name}: {value!r} is not a number in (0, {hi:g}]")  # NaN too
            object.__setattr__(self, name, float(value))


def _finite_vector(v: object, n: int, what: str) -> np.ndarray:
    from .errors import ConfigurationError

    try:
        arr = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{what}: not a numeric vector ({exc})") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise ConfigurationError(f"{what}: expected {n} finite values, got {np.asarray(v).tolist()!r}")
    return arr


@runtime_checkable
class StopSignal(Protocol):
    """What a planner polls to stop early: a :class:`threading.Event` fits (a service shutting down,
    an operator's cancel)."""

    def is_set(self) -> bool: ...


@dataclass
class PlanResult:
    """Result of one planning query. ``path`` is ``(N, dof)`` (empty ``(0, dof)`` unless solved).

    ``path`` is unwrapped on continuous joints (:meth:`pdmp.space.JointSpace.unwrap_path`):
    ``path[0]`` is the start exactly as the caller gave it (not wrapped), and consecutive waypoints
    differ by the short-way difference, the segment the dense re-validation checked (a difference
    of exactly pi is taken as -pi: ``wrap_angle`` maps +pi to -pi). So a continuous joint may leave
    [-pi, pi), and ``path[-1]`` equals the goal modulo 2 pi there; bounded joints are as planned.
    Compare waypoints with ``space.distance`` (or ``space.normalize`` them first), not ``==``.

    ``planning_time`` is the wall time of the whole ``plan()`` call, simplification, the dense
    re-check and the sample-statistics checks deferred to after the search included (0 for a query
    refused before the search: invalid start or goal); ``time_to_solution`` is when the search first
    had a solution.
    """

    status: PlanStatus
    path: np.ndarray
    planner: str = ""
    sampler: str = ""
    time_to_solution: float = float("nan")  # seconds to the first solution (nan when unsolved)
    planning_time: float = 0.0  # wall seconds of the whole plan() call, post-processing included
    cost: float = float("inf")  # joint-space path length of the returned path
    iterations: int = 0
    checks: int = 0  # state validity checks (edge checks count their states)
    samples_morphed: int = 0
    samples_prior: int = 0
    samples_morphed_valid: int = 0
    samples_prior_valid: int = 0
    message: str = ""
    cost_history: list[tuple[float, float]] = field(default_factory=list)  # (t, best cost)
    sample_trace: list[tuple[float, int, int]] = field(default_factory=list)  # (t, morphed, prior)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.SOLVED

    def add_note(self, note: str) -> None:
        """Append ``note`` to ``message`` (``"; "`` between them)."""
        self.message = f"{self.message}; {note}" if self.message else note

    @property
    def search_time(self) -> float:
        """Seconds of the search alone (``planning_time`` less simplification and the dense
        re-check): what iteration and check rates are measured over."""
        return float(self.extra.get("search_time", self.planning_time))

    @property
    def morphed_share(self) -> float:
        n = self.samples_morphed + self.samples_prior
        return self.samples_morphed / n if n else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (``path`` as nested lists, ``status`` as its value)."""
        d = asdict(self)
        d["status"] = self.status.value
        d["path"] = np.asarray(self.path, dtype=float).tolist()
        d["cost_history"] = [list(map(float, c)) for c in self.cost_history]
        d["sample_trace"] = [[float(t), int(m), int(p)] for t, m, p in self.sample_trace]
        d["morphed_share"] = self.morphed_share
        for k in ("time_to_solution", "cost"):
            v = d[k]
            d[k] = None if not np.isfinite(v) else float(v)
        return d

    @classmethod
    def failure(cls, status: PlanStatus, dof: int, message: str, **kw: Any) -> PlanResult:
        return cls(status=status, path=np.zeros((0, dof)), message=message, **kw)


@runtime_checkable
class Sampler(Protocol):
    """A source of configuration samples. ``sample()`` never blocks."""

    dof: int

    def sample(self) -> tuple[np.ndarray, SampleSource]:
        """Return one ``(dof,)`` configuration and where it came from."""
        ...


EXACT = 0.0
"""``motion_valid(q1, q2, resolution=EXACT)``: the limit of ever finer checks. A validator that can
(:class:`pdmp.collision.CollisionChecker`, through :mod:`pdmp.certify`) proves the whole continuous
motion free instead of testing sampled states; planners use it for the re-check of returned edges
(:func:`pdmp.planners.common.fine_resolution`)."""


@runtime_checkable
class StateValidator(Protocol):
    """Exact validity of configurations and straight joint-space motions (``resolution``: the largest
    per-joint step between tested states; ``EXACT``: certified, where the validator offers it)."""

    dof: int

    def is_valid(self, q: np.ndarray) -> bool: ...

    def is_valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """``(B, dof)`` -> ``(B,)`` bool."""
        ...

    def motion_valid(self, q1: np.ndarray, q2: np.ndarray, resolution: float | None = None) -> bool: ...


@runtime_checkable
class Planner(Protocol):
    """A motion planner answering one query within a time budget.

    ``stop`` (optional): polled while planning; once set the planner returns what it has, within
    about one iteration (OMPL's planners: within :data:`pdmp.planners.common.STOP_POLL_S`): its best
    path if it found one (SOLVED), else status CANCELLED."""

    name: str

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float,
             stop: StopSignal | None = None) -> PlanResult: ...
