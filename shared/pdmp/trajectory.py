"""Time parameterisation of a planned path: a trajectory a controller can execute.

A planner returns waypoints ``(N, dof)`` joined by straight joint-space segments, the segments the exact
checker validated. Two modes (:class:`TimingConfig.mode`):

- ``"stop"`` (default): Ruckig (Berscheid & Kroeger, RSS 2021: time-optimal, jerk-limited motions under
  velocity, acceleration and jerk limits) times one segment at a time, **at rest at every waypoint**,
  with *phase synchronisation*: every joint follows the same profile scaled by its share of the
  segment, ``q(t) = q_i + s(t) (q_{i+1} - q_i)`` with ``s`` rising from 0 to 1. The robot moves along
  exactly the segments that were checked, so the trajectory is as collision free as the path.
- ``"blend"``: through the waypoints without stopping. A cubic spline through them (clamped: at rest at
  both ends) is timed by TOPP-RA (Pham & Pham, T-RO 2018; the ``toppra`` library: time-optimal under
  velocity and acceleration limits, acceleration piecewise constant, jerk not limited). The spline
  leaves the checked segments, so before it is used it is re-checked with the exact checker at
  ``resolution / 5`` (the planners' own re-validation step). Where it collides, midpoints are inserted
  in every segment (the spline then hugs the polyline) and it is tried again, ``blend_attempts`` times;
  a blend that still collides, or whose sampled velocity or acceleration exceeds a limit (TOPP-RA keeps
  them at its grid points only), falls back to ``"stop"``. :attr:`Trajectory.mode` and ``note`` say
  which was used and why.

Limits per planning joint: velocity from the robot model (the URDF's ``velocity`` of each joint, times
``velocity_scale``); acceleration and jerk from :class:`TimingConfig` (URDFs carry none), by default
``acceleration_per_velocity`` and ``jerk_per_acceleration`` times the joint's velocity and acceleration
limits -- set the arm's real limits for deployment. Continuous joints are timed on the unwrapped path
as plain numbers (:class:`pdmp.types.PlanResult` paths are unwrapped for this).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import ConfigurationError
from .types import StateValidator

if TYPE_CHECKING:  # the wire protocol imports TimingConfig: no pinocchio import at module level
    from .robots import Robot

log = logging.getLogger(__name__)

DEFAULT_VELOCITY_RAD_S = 1.0  # for a joint whose model says 0 or nothing
MODES = ("stop", "blend")


@dataclass(frozen=True)
class TimingConfig:
    """``velocity_scale``, ``acceleration_scale`` in (0, 1]: fractions of the limits (a cautious first run
    at 0.1). ``max_acceleration`` / ``max_jerk``: per-joint limits (rad/s^2, rad/s^3; one value for every
    joint or one per joint); None: ``acceleration_per_velocity`` x the velocity limit and
    ``jerk_per_acceleration`` x the acceleration limit. ``dt``: period (s) of the samples of
    :meth:`Trajectory.sample` and of :func:`time_parameterize`'s ``samples``."""

    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    max_acceleration: float | tuple[float, ...] | None = None
    max_jerk: float | tuple[float, ...] | None = None
    acceleration_per_velocity: float = 2.0  # full speed within 0.5 s
    jerk_per_acceleration: float = 10.0  # full acceleration within 0.1 s
    dt: float = 0.01
    mode: str = "stop"
    blend_attempts: int = 3
    # TOPP-RA keeps the limits at its grid points; between them it overshoots by up to ~2 % (measured):
    # it is given limits this much lower
    blend_limit_margin: float = 0.03
    blend_gridpoints_per_waypoint: int = 50  # with 20 the acceleration overshot by 3 % (measured)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigurationError(f"TimingConfig.mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if int(self.blend_attempts) < 1 or not 0 <= self.blend_limit_margin < 0.5:
            raise ConfigurationError("TimingConfig: blend_attempts must be >= 1 and blend_limit_margin in [0, 0.5)")
        for name in ("velocity_scale", "acceleration_scale"):
            v = getattr(self, name)
            if not 0.0 < float(v) <= 1.0:
                raise ConfigurationError(f"TimingConfig.{name} must be in (0, 1], got {v!r}")
        for name in ("acceleration_per_velocity", "jerk_per_acceleration", "dt"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigurationError(f"TimingConfig.{name} must be positive, got {v!r}")
        for name in ("max_acceleration", "max_jerk"):
            v = getattr(self, name)
            if v is not None:
                a = np.atleast_1d(np.asarray(v, dtype=float))
                if a.ndim != 1 or not (np.isfinite(a).all() and (a > 0).all()):
                    raise ConfigurationError(f"TimingConfig.{name} must be positive limits, got {v!r}")


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits ``(dof,)`` the trajectory keeps: velocity, acceleration, jerk."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


def joint_limits(robot: Robot, config: TimingConfig | None = None) -> JointLimits:
    """The :class:`JointLimits` of ``robot``'s planning joints under ``config`` (module docstring)."""
    cfg = config or TimingConfig()
    m = robot.model
    vel = np.array([float(m.velocityLimit[m.idx_vs[m.getJointId(n)]]) for n in robot.joint_names])
    bad = ~(np.isfinite(vel) & (vel > 0))
    if bad.any():
        log.warning("robot %s: no velocity limit for %s; using %g rad/s", robot.name,
                    ", ".join(np.asarray(robot.joint_names)[bad]), DEFAULT_VELOCITY_RAD_S)
        vel[bad] = DEFAULT_VELOCITY_RAD_S
    acc = _per_joint(cfg.max_acceleration, robot.dof, "max_acceleration", cfg.acceleration_per_velocity * vel)
    jerk = _per_joint(cfg.max_jerk, robot.dof, "max_jerk", cfg.jerk_per_acceleration * acc)
    return JointLimits(vel * cfg.velocity_scale, acc * cfg.acceleration_scale, jerk)


def _per_joint(v, dof: int, name: str, default: np.ndarray) -> np.ndarray:
    if v is None:
        return default.copy()
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.shape == (1,):
        return np.full(dof, float(a[0]))
    if a.shape != (dof,):
        raise ConfigurationError(f"TimingConfig.{name}: expected 1 or {dof} values, got {a.shape[0]}")
    return a


class Trajectory:
    """A timed path: waypoint ``i`` is passed at ``waypoint_times[i]`` (``(N,)``, starting at 0; at rest
    there in ``mode`` ``"stop"``, where each segment is a Ruckig profile; ``"blend"``: the TOPP-RA timed
    spline). ``duration`` seconds in all; :meth:`at` evaluates it, :meth:`sample` samples it every ``dt``."""

    def __init__(self, waypoints: np.ndarray, segments: list, waypoint_times: np.ndarray, limits: JointLimits,
                 dt: float, mode: str = "stop", spline=None, note: str = "") -> None:
        self.waypoints, self.segments, self.limits, self.dt = waypoints, segments, limits, dt
        self.waypoint_times = waypoint_times
        self.duration = float(waypoint_times[-1])
        self.dof = waypoints.shape[1]
        self.mode, self._spline, self.note = mode, spline, note

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration ``(dof,)`` each at time ``t`` (clamped to ``[0, duration]``)."""
        t = min(max(float(t), 0.0), self.duration)
        if self._spline is not None:
            return (np.asarray(self._spline(t), dtype=float), np.asarray(self._spline(t, 1), dtype=float),
                    np.asarray(self._spline(t, 2), dtype=float))
        if not self.segments:
            z = np.zeros(self.dof)
            return self.waypoints[0].copy(), z, z.copy()
        i = int(np.clip(np.searchsorted(self.waypoint_times, t, side="right") - 1, 0, len(self.segments) - 1))
        seg = self.segments[i]
        if seg is None:  # a zero-length segment: the robot stays at its waypoint
            z = np.zeros(self.dof)
            return self.waypoints[i].copy(), z, z.copy()
        p, v, a = seg.at_time(t - self.waypoint_times[i])[:3]
        return np.asarray(p, dtype=float), np.asarray(v, dtype=float), np.asarray(a, dtype=float)

    def sample(self, dt: float | None = None) -> dict[str, np.ndarray]:
        """``{"t": (T,), "q": (T, dof), "qd": (T, dof), "qdd": (T, dof)}`` every ``dt`` (default the
        config's) from 0 to ``duration`` inclusive, and at every waypoint time."""
        step = float(dt or self.dt)
        ts = np.union1d(np.arange(0.0, self.duration, step), self.waypoint_times)
        rows = [self.at(t) for t in ts]
        return {"t": ts, "q": np.array([r[0] for r in rows]).reshape(-1, self.dof),
                "qd": np.array([r[1] for r in rows]).reshape(-1, self.dof),
                "qdd": np.array([r[2] for r in rows]).reshape(-1, self.dof)}

    def to_dict(self, dt: float | None = None) -> dict:
        """JSON-friendly: the samples, the waypoint times, the duration and the limits kept."""
        s = self.sample(dt)
        return {"mode": self.mode, "note": self.note, "duration": self.duration,
                "waypoint_times": self.waypoint_times.tolist(),
                **{k: v.tolist() for k, v in s.items()},
                "limits": {"velocity": self.limits.velocity.tolist(), "acceleration": self.limits.acceleration.tolist(),
                           "jerk": self.limits.jerk.tolist()}}


def time_parameterize(robot: Robot, path: np.ndarray, config: TimingConfig | None = None,
                      validator: StateValidator | None = None) -> Trajectory:
    """Time ``path`` ``(N, dof)`` (N >= 1; a planner's unwrapped path) for ``robot`` (module docstring).
    ``validator``: the exact checker the path was planned with; ``mode="blend"`` needs it to re-check the
    spline.

    Raises :class:`ConfigurationError` for a path of the wrong shape or with NaN/inf, a blend without a
    validator, or when Ruckig refuses a segment (it names the segment and Ruckig's result).
    """
    cfg = config or TimingConfig()
    P = np.asarray(path, dtype=float)
    if P.ndim != 2 or P.shape[1] != robot.dof or P.shape[0] < 1:
        raise ConfigurationError(f"{robot.name}: a path to time must be (N >= 1, {robot.dof}), got shape {P.shape}")
    if not np.isfinite(P).all():
        raise ConfigurationError("a path to time must be finite (no NaN / inf)")
    lim = joint_limits(robot, cfg)
    note = ""
    if cfg.mode == "blend":
        if validator is None:
            raise ConfigurationError("blended timing leaves the checked segments: it needs the validator to re-check")
        traj, note = _blend(P, lim, cfg, validator)
        if traj is not None:
            return traj
        log.info("timing: %s; timed at rest at every waypoint instead", note)
    return _stop_at_waypoints(P, lim, cfg, note)


def _dedupe(P: np.ndarray) -> np.ndarray:
    keep = np.r_[True, np.any(np.diff(P, axis=0) != 0, axis=1)]
    return P[keep]


def _blend(P: np.ndarray, lim: JointLimits, cfg: TimingConfig, validator: StateValidator):
    """The TOPP-RA timed spline through ``P`` if it passes the exact re-check (module docstring), else
    ``(None, why)``."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    from .planners.common import validator_resolution

    W = _dedupe(P)
    if len(W) < 2:
        return None, "a path of one configuration has nothing to blend"
    fine = validator_resolution(validator) / 5.0
    why = ""
    for attempt in range(int(cfg.blend_attempts)):
        seg = np.linalg.norm(np.diff(W, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)] / seg.sum()
        spline = toppra.SplineInterpolator(s, W, bc_type="clamped")
        # dense states of the spline, consecutive ones at most `fine` apart on every joint
        probe = spline(np.linspace(0.0, 1.0, 64 * len(W)))
        n = int(np.ceil(np.abs(np.diff(probe, axis=0)).sum(axis=0).max() / fine * 1.2)) + 2  # per-joint travel
        Q = spline(np.linspace(0.0, 1.0, max(n, 2)))
        step = np.abs(np.diff(Q, axis=0)).max()
        if step > fine:  # the estimate was short: sample finer once more
            Q = spline(np.linspace(0.0, 1.0, int(len(Q) * step / fine) + 2))
        ok = np.asarray(validator.is_valid_batch(Q), dtype=bool)
        if ok.all():
            k = 1.0 - cfg.blend_limit_margin
            cons = [toppra.constraint.JointVelocityConstraint(np.c_[-lim.velocity, lim.velocity] * k),
                    toppra.constraint.JointAccelerationConstraint(np.c_[-lim.acceleration, lim.acceleration] * k)]
            timed = toppra.algorithm.TOPPRA(cons, spline, parametrizer="ParametrizeConstAccel",
                                            gridpt_min_nb_points=cfg.blend_gridpoints_per_waypoint * len(W)
                                            ).compute_trajectory()
            if timed is None:
                return None, "TOPP-RA found no parameterisation of the blended path"
            # waypoint i sits at path position s_i; the parametrisation's grid maps positions to times
            times = np.interp(s, timed._ss, timed._ts)
            note = f"blended through {len(W)} waypoints" + (f" ({attempt} densification(s))" if attempt else "")
            traj = Trajectory(W, [], times, lim, cfg.dt, mode="blend", spline=timed, note=note)
            smp = traj.sample()
            over = max(float(np.max(np.abs(smp["qd"]) / lim.velocity)), float(np.max(np.abs(smp["qdd"]) / lim.acceleration)))
            if over > 1.0 + 1e-6:  # between TOPP-RA's grid points, past the margin: not what was asked
                return None, f"the blended timing exceeds a limit by {over - 1.0:.1%} between grid points"
            return traj, note
        why = f"the blended path collides ({int((~ok).sum())} of {len(Q)} states, attempt {attempt + 1})"
        mids = 0.5 * (W[:-1] + W[1:])  # the spline hugs the polyline closer with twice the waypoints
        W = np.insert(W, np.arange(1, len(W)), mids, axis=0)
    return None, why


def _stop_at_waypoints(P: np.ndarray, lim: JointLimits, cfg: TimingConfig, note: str = "") -> Trajectory:
    from ruckig import InputParameter, Result, Ruckig, Synchronization
    from ruckig import Trajectory as RuckigTrajectory

    dof = P.shape[1]
    otg = Ruckig(dof)
    segments: list = []
    times = [0.0]
    for i in range(len(P) - 1):
        if np.array_equal(P[i], P[i + 1]):
            segments.append(None)
            times.append(times[-1])
            continue
        inp = InputParameter(dof)
        inp.current_position, inp.target_position = P[i].tolist(), P[i + 1].tolist()
        zero = [0.0] * dof
        inp.current_velocity, inp.current_acceleration = zero, zero
        inp.target_velocity, inp.target_acceleration = zero, zero
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = (
            lim.velocity.tolist(), lim.acceleration.tolist(), lim.jerk.tolist())
        inp.synchronization = Synchronization.Phase  # rest to rest: every joint on the same profile (straight line)
        traj = RuckigTrajectory(dof)
        res = otg.calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise ConfigurationError(f"timing segment {i} ({P[i].round(4).tolist()} -> {P[i + 1].round(4).tolist()}): "
                                     f"Ruckig says {res}")
        segments.append(traj)
        times.append(times[-1] + float(traj.duration))
    return Trajectory(P.copy(), segments, np.asarray(times), lim, cfg.dt, mode="stop", note=note)


__all__ = ["JointLimits", "TimingConfig", "Trajectory", "joint_limits", "time_parameterize"]
