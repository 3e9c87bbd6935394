"""Time parameterisation of a planned path: a trajectory a controller can execute.

A planner returns waypoints ``(N, dof)`` joined by straight joint-space segments, the segments the exact
checker validated. Two modes (:class:`TimingConfig.mode`):

- ``"stop"`` (default): Ruckig (Berscheid & Kroeger, RSS 2021: time-optimal, jerk-limited motions under
  velocity, acceleration and jerk limits) times one segment at a time, **at rest at every waypoint**:
  ``q(t) = q_i + s(t) (q_{i+1} - q_i)`` with ``s`` one Ruckig degree of freedom rising from 0 to 1
  under the tightest joint's limits (:func:`_stop_at_waypoints`). The robot moves along exactly the
  segments that were checked (certified by default), so the trajectory is as collision free as the path.
- ``"blend"``: through the waypoints without stopping. A cubic spline through them (clamped: at rest at
  both ends) is timed by TOPP-RA (Pham & Pham, T-RO 2018; the ``toppra`` library: time-optimal under
  velocity and acceleration limits, acceleration piecewise constant, jerk not limited). The spline
  leaves the checked segments, so before it is used it is re-checked with the exact checker: at
  ``resolution / 5`` first (sampled states, cheap, where most collisions show), then, with a
  :class:`~pdmp.collision.CollisionChecker`, **certified piece by piece** (:func:`_certify_spline`):
  each cubic piece's exact extremes inside the joint limits, and conservative advancement along the
  curve (:meth:`pdmp.certify.MotionCertifier.certify_curve`) with the piece's exact bound on
  ``|dq/ds|`` (:func:`_piece_bounds`), so a blend is proved free like the planners' straight edges
  (a validator without certificates keeps the sampled re-check only; ``note`` says which). The
  geometric path is what is certified: the timing does not change which states the robot passes.
  Where it collides or is not certified, midpoints are inserted
  in the segments there and next to them (the spline then hugs the polyline there) and it is tried
  again, ``blend_attempts`` times in all;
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

from .errors import ConfigurationError, TimingError
from .types import StateValidator

if TYPE_CHECKING:  # the wire protocol imports TimingConfig: no pinocchio import at module level
    from .robots import Robot

log = logging.getLogger(__name__)

DEFAULT_VELOCITY_RAD_S = 1.0  # for a joint whose model says 0 or nothing
MODES = ("stop", "blend")
MIN_SCALE = 0.01  # a slower "trajectory" is a stand-still that would take hours to time and sample
MIN_LIMIT = 1e-3  # rad/s^2, rad/s^3
BLEND_CHECK_SAMPLES, BLEND_CHECK_DT = 20_000, 0.005  # the blend's limit check: every 5 ms, 20,000 at most


@dataclass(frozen=True)
class TimingConfig:
    """``velocity_scale``, ``acceleration_scale`` in [0.01, 1]: fractions of the limits (a cautious first run
    at 0.1; the default jerk follows the scaled acceleration). ``max_acceleration`` / ``max_jerk``: per-joint limits (rad/s^2, rad/s^3; one value for every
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
    blend_attempts: int = 6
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
            if not MIN_SCALE <= float(v) <= 1.0:
                raise ConfigurationError(f"TimingConfig.{name} must be in [{MIN_SCALE:g}, 1], got {v!r}")
        for name in ("acceleration_per_velocity", "jerk_per_acceleration"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigurationError(f"TimingConfig.{name} must be positive, got {v!r}")
        if not 1e-3 <= float(self.dt) <= 1.0:
            raise ConfigurationError(f"TimingConfig.dt must be in [0.001, 1] s, got {self.dt!r}")
        for name in ("max_acceleration", "max_jerk"):
            v = getattr(self, name)
            if v is not None:
                a = np.atleast_1d(np.asarray(v, dtype=float))
                if a.ndim != 1 or not (np.isfinite(a).all() and (a >= MIN_LIMIT).all()):
                    raise ConfigurationError(f"TimingConfig.{name} must be limits of at least {MIN_LIMIT:g}, got {v!r}")


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits ``(dof,)`` the trajectory keeps: velocity, acceleration, jerk."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


def joint_limits(robot: Robot, config: TimingConfig | None = None) -> JointLimits:
    """The :class:`JointLimits` of ``robot``'s planning joints under ``config`` (module docstring)."""
    cfg = config or TimingConfig()
    vel = np.array(robot.model.velocityLimit, dtype=float)[robot.idx_v]
    bad = ~(np.isfinite(vel) & (vel > 0))
    if bad.any():
        log.warning("robot %s: no velocity limit for %s; using %g rad/s", robot.name,
                    ", ".join(np.asarray(robot.joint_names)[bad]), DEFAULT_VELOCITY_RAD_S)
        vel[bad] = DEFAULT_VELOCITY_RAD_S
    acc = _per_joint(cfg.max_acceleration, robot.dof, "max_acceleration", cfg.acceleration_per_velocity * vel)
    acc = acc * cfg.acceleration_scale
    jerk = _per_joint(cfg.max_jerk, robot.dof, "max_jerk", cfg.jerk_per_acceleration * acc)  # default: of the scaled
    return JointLimits(vel * cfg.velocity_scale, acc, jerk)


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
    """A timed path: waypoint ``i`` of the path is passed at ``waypoint_times[i]`` (``(N,)``, from 0): at
    rest there in ``mode`` ``"stop"`` (each segment a one-dimensional Ruckig profile ``s(t)`` along the
    segment), moving in ``"blend"`` (the TOPP-RA timed spline). ``duration`` seconds in all; :meth:`at`
    evaluates it, :meth:`sample` samples it every ``dt``; ``note`` says how it was made."""

    def __init__(self, waypoints: np.ndarray, waypoint_times: np.ndarray, limits: JointLimits, dt: float,
                 mode: str, segments: list | None = None, spline=None, note: str = "", geometric=None) -> None:
        self.waypoints, self.waypoint_times, self.limits, self.dt = waypoints, waypoint_times, limits, dt
        self.geometric = geometric  # blend: the path q(s), s in [0, 1], a scipy CubicSpline (None: straight segments)
        self.duration = float(waypoint_times[-1])
        self.dof = waypoints.shape[1]
        self.mode, self.note = mode, note
        self._segments = segments or []  # stop: per segment (Ruckig trajectory of s, delta) or None
        self._spline = spline  # blend: toppra's parametrised path, q(t) with derivatives

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration ``(dof,)`` each at time ``t`` (clamped to ``[0, duration]``)."""
        t = min(max(float(t), 0.0), self.duration)
        if self._spline is not None:
            return (np.asarray(self._spline(t), dtype=float), np.asarray(self._spline(t, 1), dtype=float),
                    np.asarray(self._spline(t, 2), dtype=float))
        z = np.zeros(self.dof)
        if not self._segments:
            return self.waypoints[0].copy(), z, z.copy()
        i = int(np.clip(np.searchsorted(self.waypoint_times, t, side="right") - 1, 0, len(self._segments) - 1))
        if self._segments[i] is None:  # a zero-length segment: the robot stays at its waypoint
            return self.waypoints[i].copy(), z, z.copy()
        prof, delta = self._segments[i]
        (s,), (sd,), (sdd,) = prof.at_time(t - self.waypoint_times[i])[:3]
        return self.waypoints[i] + s * delta, sd * delta, sdd * delta

    def sample(self, dt: float | None = None) -> dict[str, np.ndarray]:
        """``{"t": (T,), "q": (T, dof), "qd": (T, dof), "qdd": (T, dof)}`` every ``dt`` (default the
        config's) from 0 to ``duration`` inclusive, and at every waypoint time."""
        step = float(dt or self.dt)
        ts = np.union1d(np.arange(0.0, self.duration, step), self.waypoint_times)
        if self._spline is not None:  # vectorised
            return {"t": ts, "q": np.asarray(self._spline(ts), float).reshape(-1, self.dof),
                    "qd": np.asarray(self._spline(ts, 1), float).reshape(-1, self.dof),
                    "qdd": np.asarray(self._spline(ts, 2), float).reshape(-1, self.dof)}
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

    Raises :class:`ConfigurationError` for a path of the wrong shape or with NaN/inf or a blend without a
    validator, :class:`~pdmp.errors.TimingError` when Ruckig refuses a segment (it names the segment). A
    blend that TOPP-RA cannot time falls back to stop mode (``note`` says why).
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
        try:
            traj, note = _blend(P, lim, cfg, validator)
        except Exception as exc:  # noqa: BLE001 -- toppra / scipy raise ValueError, AssertionError, their own
            traj, note = None, f"TOPP-RA failed ({type(exc).__name__}: {exc})"
        if traj is not None:
            return traj
        log.info("timing: %s; timed at rest at every waypoint instead", note)
    return _stop_at_waypoints(P, lim, cfg, note)


def _blend(P: np.ndarray, lim: JointLimits, cfg: TimingConfig, validator: StateValidator):
    """The TOPP-RA timed spline through ``P`` if it passes the exact re-check and keeps the limits at
    its samples (module docstring), else ``(None, why)``."""
    import toppra
    import toppra.algorithm
    import toppra.constraint
    import toppra.interpolator

    from .planners.common import validator_resolution

    keep = np.r_[True, np.any(np.diff(P, axis=0) != 0, axis=1)]  # repeated waypoints: one spline knot
    of_path = np.cumsum(keep) - 1  # path waypoint -> its knot among the originals
    W = P[keep]
    original = np.ones(len(W), dtype=bool)  # knots that are path waypoints (not inserted midpoints)
    if len(W) < 2:
        return None, "a path of one configuration has nothing to blend"
    fine = validator_resolution(validator) / 5.0
    certify = _certifies(validator)
    why = ""
    for attempt in range(int(cfg.blend_attempts)):
        seg = np.linalg.norm(np.diff(W, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg) / seg.sum()]
        s[-1] = 1.0  # exactly: toppra's grid must end where the path does
        spline = toppra.SplineInterpolator(s, W, bc_type="clamped")
        # dense states of the spline, consecutive ones at most `fine` apart on every joint
        probe = spline(np.linspace(0.0, 1.0, 64 * len(W)))
        n = int(np.ceil(np.abs(np.diff(probe, axis=0)).sum(axis=0).max() / fine * 1.2)) + 2  # per-joint travel
        u = np.linspace(0.0, 1.0, max(n, 2))
        Q = spline(u)
        step = np.abs(np.diff(Q, axis=0)).max()
        if step > fine:  # the estimate was short: sample finer once more
            u = np.linspace(0.0, 1.0, int(len(Q) * step / fine) + 2)
            Q = spline(u)
        ok = np.asarray(validator.is_valid_batch(Q), dtype=bool)
        bad: list[int] = []
        if ok.all() and certify:
            bad, why_not = _certify_spline(spline.cspl, validator)
            if bad:
                why = f"the blended path is not certified free ({why_not}; round {attempt + 1})"
        if ok.all() and not bad:
            k = 1.0 - cfg.blend_limit_margin
            cons = [toppra.constraint.JointVelocityConstraint(np.c_[-lim.velocity, lim.velocity] * k),
                    toppra.constraint.JointAccelerationConstraint(np.c_[-lim.acceleration, lim.acceleration] * k)]
            # the knots are grid points, so the waypoint times below are exact
            grid = np.union1d(toppra.interpolator.propose_gridpoints(
                spline, min_nb_points=cfg.blend_gridpoints_per_waypoint * len(W)), s)
            timed = toppra.algorithm.TOPPRA(cons, spline, gridpoints=grid,
                                            parametrizer="ParametrizeConstAccel").compute_trajectory()
            if timed is None or not np.isfinite(timed.duration):
                return None, "TOPP-RA found no parameterisation of the blended path"
            times = np.interp(s[original], timed._ss, timed._ts)[of_path]  # _ss/_ts: the grid and its times
            note = f"blended through {len(P)} waypoints" + (
                f" ({len(W) - len(original.nonzero()[0])} midpoints inserted in {attempt} round(s))" if attempt else "") + (
                ", certified free" if certify else ", re-checked at sampled states")
            traj = Trajectory(P.copy(), times, lim, cfg.dt, mode="blend", spline=timed, note=note,
                              geometric=spline.cspl)
            smp = traj.sample(max(traj.duration / BLEND_CHECK_SAMPLES, BLEND_CHECK_DT))
            over = max(float(np.max(np.abs(smp["qd"]) / lim.velocity)), float(np.max(np.abs(smp["qdd"]) / lim.acceleration)))
            if over > 1.0 + 1e-6:  # between TOPP-RA's grid points, past the margin: not what was asked
                return None, f"the blended timing exceeds a limit by {over - 1.0:.1%} between grid points"
            return traj, note
        if not bad:
            why = f"the blended path collides ({int((~ok).sum())} of {len(Q)} states, round {attempt + 1})"
        # where it collided, the spline hugs the polyline closer with midpoints in those segments and
        # their neighbours; elsewhere it keeps its pace (the spline's pieces are the segments)
        hit = np.asarray(bad, dtype=int) if bad else np.clip(np.searchsorted(s, u[~ok], side="right") - 1, 0, len(W) - 2)
        segs = np.unique(np.clip(np.concatenate([hit - 1, hit, hit + 1]), 0, len(W) - 2))
        W = np.insert(W, segs + 1, 0.5 * (W[segs] + W[segs + 1]), axis=0)
        original = np.insert(original, segs + 1, False)
    return None, why


def _piece_bounds(cspl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact bounds on each piece ``i`` of a cubic spline ``q(x) = sum_m c[m, i] (x - x_i)^(3 - m)``
    (scipy's ``CubicSpline``: ``c`` ``(4, n, dof)``), with ``u = x - x_i in [0, h_i]``:

    - ``rates`` ``(n, dof)``: ``h_i max_u |q'(u)|``, so ``|q(t') - q(t)| <= rates |t' - t|`` for the
      piece traversed as ``t = u / h_i in [0, 1]``. ``q'`` is a quadratic: its largest magnitude is at
      an end or at its vertex ``u = -c_1 / (3 c_0)``;
    - ``lo``, ``hi`` ``(n, dof)``: the smallest and largest ``q`` on the piece, at an end or at a root
      of ``q'``.
    """
    c0, c1, c2, c3 = np.asarray(cspl.c, dtype=float)
    h = np.diff(np.asarray(cspl.x, dtype=float))[:, None] + np.zeros_like(c0)

    def q_at(u):
        return ((c0 * u + c1) * u + c2) * u + c3

    def dq_at(u):
        return (3.0 * c0 * u + 2.0 * c1) * u + c2

    zero = np.zeros_like(c0)
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(c0 != 0, -c1 / (3.0 * c0), -1.0)
        inside = (vertex > 0) & (vertex < h)
        vmax = np.maximum(np.maximum(np.abs(dq_at(zero)), np.abs(dq_at(h))),
                          np.where(inside, np.abs(dq_at(np.where(inside, vertex, 0.0))), 0.0))
        A, B, C = 3.0 * c0, 2.0 * c1, c2
        disc = B * B - 4.0 * A * C
        # the roots of A u^2 + B u + C without cancellation: qq = -(B + sign(B) sqrt(disc)) / 2,
        # u = qq / A and C / qq (a linear q' when A = 0: u = -C / B)
        qq = -0.5 * (B + np.where(B >= 0, 1.0, -1.0) * np.sqrt(np.maximum(disc, 0.0)))
        roots = (np.where(A != 0, qq / A, np.where(B != 0, -C / B, -1.0)),
                 np.where(qq != 0, C / qq, -1.0))
        cands = [q_at(zero), q_at(h)]
        for r in roots:
            ok = (disc >= 0) & np.isfinite(r) & (r > 0) & (r < h)
            cands.append(np.where(ok, q_at(np.where(ok, r, 0.0)), np.nan))
    cands = np.stack(cands)
    # a little slack for rounding in the bound (rates only grow, so the proof stays sound)
    return h * vmax * (1.0 + 1e-9) + 1e-12, np.nanmin(cands, axis=0), np.nanmax(cands, axis=0)


def _certifies(validator) -> bool:
    """Whether ``validator`` proves curves free (a :class:`~pdmp.collision.CollisionChecker` whose robot
    the certifier can bound)."""
    return bool(getattr(validator, "certifies_motions", False)) and callable(getattr(validator, "certify_curve", None))


def _certify_spline(cspl, validator) -> tuple[list[int], str]:
    """Certify each piece of the blend's geometric path ``q(s)`` (a ``CubicSpline`` through valid
    knots: path waypoints and midpoints of its certified segments): its exact extremes inside the
    limits of every bounded joint, then :meth:`~pdmp.collision.CollisionChecker.certify_curve` with the
    piece's exact rate bound (:func:`_piece_bounds`). Returns ``(pieces not certified, why the
    first failed)``."""
    space = validator.space
    rates, lo, hi = _piece_bounds(cspl)
    bounded = ~np.asarray(space.continuous, dtype=bool)
    knots = np.asarray(cspl(cspl.x), dtype=float)
    valid = np.asarray(validator.is_valid_batch(knots), dtype=bool)
    bad, why = [], ""
    for i in range(len(cspl.x) - 1):
        if not (valid[i] and valid[i + 1]):
            bad.append(i)
            why = why or f"knot {i if not valid[i] else i + 1} is invalid"
            continue
        out = ((lo[i] < space.lower - 1e-9) | (hi[i] > space.upper + 1e-9)) & bounded
        if out.any():
            bad.append(i)
            why = why or f"piece {i} leaves the limits of joint {space.names[int(np.flatnonzero(out)[0])]}"
            continue
        x0, h = float(cspl.x[i]), float(cspl.x[i + 1] - cspl.x[i])
        cert = validator.certify_curve(lambda t, x0=x0, h=h: np.asarray(cspl(x0 + t * h), dtype=float), rates[i])
        if not cert.ok:
            bad.append(i)
            why = why or f"piece {i}: {cert.describe()}"
    return bad, why


def certify_trajectory(traj: Trajectory, validator) -> tuple[bool, str]:
    """Prove that ``traj`` moves through free space only: every straight segment certified
    (:meth:`~pdmp.collision.CollisionChecker.certify_motion`) in ``"stop"`` mode, every piece of the
    spline in ``"blend"`` (:func:`_certify_spline`). Returns ``(ok, why not)``. ``validator``: a
    :class:`~pdmp.collision.CollisionChecker` that certifies motions; ConfigurationError otherwise."""
    if not _certifies(validator):
        raise ConfigurationError("certifying a trajectory needs a collision checker that certifies motions")
    if traj.geometric is not None:
        bad, why = _certify_spline(traj.geometric, validator)
        return not bad, why
    P = np.asarray(traj.waypoints, dtype=float)
    valid = np.asarray(validator.is_valid_batch(P), dtype=bool)
    if not valid.all():
        return False, f"waypoint {int(np.flatnonzero(~valid)[0])} is invalid"
    for i in range(len(P) - 1):
        # the motion stop mode executes: q_i + s (q_{i+1} - q_i) in plain numbers, which on a continuous
        # joint is the long way round when a step exceeds pi (certify_motion would prove the short way)
        a, d = P[i], P[i + 1] - P[i]
        cert = validator.certify_curve(lambda t, a=a, d=d: a + np.multiply.outer(t, d), np.abs(d))
        if not cert.ok:
            return False, f"segment {i}: {cert.describe()}"
    return True, ""


def _stop_at_waypoints(P: np.ndarray, lim: JointLimits, cfg: TimingConfig, note: str = "") -> Trajectory:
    """Each segment ``q_i + s (q_{i+1} - q_i)`` timed as one Ruckig degree of freedom ``s`` from 0 to 1 at
    rest, under the tightest per-joint limit divided by that joint's share ``|delta_j|`` -- a straight
    line by construction, time-optimal for the path (Ruckig's own multi-joint phase synchronisation
    gives up the straight line whenever the limits are not in proportion)."""
    from ruckig import InputParameter, Result, Ruckig
    from ruckig import Trajectory as RuckigTrajectory

    otg = Ruckig(1)
    segments: list = []
    times = [0.0]
    for i in range(len(P) - 1):
        delta = P[i + 1] - P[i]
        moving = np.abs(delta) > 0
        if not moving.any():
            segments.append(None)
            times.append(times[-1])
            continue
        a = np.abs(delta[moving])
        inp = InputParameter(1)
        inp.current_position, inp.target_position = [0.0], [1.0]
        inp.current_velocity = inp.current_acceleration = inp.target_velocity = inp.target_acceleration = [0.0]
        inp.max_velocity = [float(np.min(lim.velocity[moving] / a))]
        inp.max_acceleration = [float(np.min(lim.acceleration[moving] / a))]
        inp.max_jerk = [float(np.min(lim.jerk[moving] / a))]
        prof = RuckigTrajectory(1)
        try:
            res = otg.calculate(inp, prof)
        except Exception as exc:  # noqa: BLE001 -- RuckigError derives from Exception only
            raise TimingError(f"timing segment {i}: Ruckig failed ({exc})") from None
        if res not in (Result.Working, Result.Finished) or not np.isfinite(prof.duration):
            raise TimingError(f"timing segment {i} ({P[i].round(4).tolist()} -> {P[i + 1].round(4).tolist()}): "
                              f"Ruckig says {res}")
        segments.append((prof, delta))
        times.append(times[-1] + float(prof.duration))
    return Trajectory(P.copy(), np.asarray(times), lim, cfg.dt, mode="stop", segments=segments, note=note)


__all__ = ["JointLimits", "TimingConfig", "Trajectory", "certify_trajectory", "joint_limits", "time_parameterize"]
