"""Inverse kinematics for pose goals: collision-free joint configurations that put a frame at a pose.

A :class:`~pdmp.types.PoseGoal` asks for frame ``f`` at ``T* = (R*, p*)``. For a planning
configuration ``q`` with frame placement ``T_f(q)`` (pinocchio forward kinematics), the residual is

- with an orientation: ``r(q) = W log6(T*^-1 T_f(q))``, the twist that takes the goal frame onto the
  robot's, expressed in the frame ``f`` (linear part in m, angular part in rad, weighted by
  ``W = diag(1, 1, 1, w, w, w)``); its Jacobian is ``W Jlog6(T*^-1 T_f) J_f(q)``, with ``J_f`` the
  frame Jacobian in the LOCAL frame (pinocchio's ``getFrameJacobian``, one column per joint
  velocity, which is the planning joint's derivative for revolute and continuous joints alike);
- position only: ``r(q) = p_f(q) - p*``, Jacobian the linear rows of ``J_f`` in LOCAL_WORLD_ALIGNED.

Each optimisation is damped least squares (Levenberg-Marquardt; pinocchio's CLIK example, with an
adaptive damping): ``dq = -J^T (J J^T + lambda I)^-1 r``, taken when it lowers ``|r|`` (then ``lambda``
shrinks) and refused otherwise (``lambda`` grows), bounded joints clamped into the joint box after
every step, continuous ones wrapped. ``scipy.optimize.least_squares`` solves the same problem, but
its trust-region bookkeeping cost 20x the kinematics here (panda: ~1 ms per evaluation). It starts
from ``reference`` (the start, so the first solution tried is the one the arm reaches with the least
motion) and then from uniform samples of the joint box (seeded ``numpy.random.Generator``): random
restarts, as a redundant arm has many solutions and a pose in a shelf has some in collision. A solution counts when it meets both
tolerances and the exact validity checker (the planner's, margin included) accepts it; solutions
closer than ``IKConfig.distinct`` (rad) are one. The result lists the distinct valid solutions
nearest ``reference`` first (joint-space distance, short way round on continuous joints).
"""

from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .errors import ConfigurationError, PlanningError
from .robots import Robot
from .types import PlanResult, PlanStatus, PoseGoal, StateValidator, StopSignal

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IKConfig:
    """``restarts``: optimisations at most (the first from ``reference`` when given); ``solutions``:
    stop after this many distinct valid ones; ``iterations``: residual evaluations per optimisation;
    ``budget_s``: wall-time cap over all restarts; ``orientation_weight``: ``w`` above (rad -> m);
    ``distinct``: joint-space distance (rad) under which two solutions are the same; ``converged``:
    an optimisation stops once both errors are this fraction of the goal's tolerances; ``local_share``:
    once some solution collided, this share of the restarts starts near one of those (Gaussian,
    ``local_sigma`` rad per joint) instead of anywhere in the joint box."""

    restarts: int = 200
    solutions: int = 4
    iterations: int = 100
    budget_s: float = 2.0
    orientation_weight: float = 0.5
    distinct: float = 1e-2
    converged: float = 0.01
    local_share: float = 0.5
    local_sigma: float = 0.3

    def __post_init__(self) -> None:
        if self.restarts < 1 or self.solutions < 1 or self.iterations < 1:
            raise PlanningError("IKConfig: restarts, solutions and iterations must be >= 1")
        if not 0 < self.converged <= 1 or not 0 <= self.local_share <= 1 or not self.local_sigma > 0:
            raise PlanningError("IKConfig: converged must be in (0, 1], local_share in [0, 1], local_sigma > 0")
        if not self.budget_s > 0 or not self.orientation_weight > 0 or not self.distinct > 0:
            raise PlanningError("IKConfig: budget_s, orientation_weight and distinct must be > 0")


class IKStatus(str, enum.Enum):
    SOLVED = "solved"
    UNREACHABLE = "unreachable"  # no optimisation met the tolerances
    IN_COLLISION = "in_collision"  # some did, and the checker refused every one


@dataclass(frozen=True)
class IKResult:
    """``q`` ``(dof,)`` the chosen solution (nearest ``reference``; ``(0,)`` unless solved);
    ``solutions`` ``(M, dof)`` every distinct valid one, nearest first; ``position_error`` (m) and
    ``orientation_error`` (rad, 0 for a position-only goal) of ``q``, or of the closest attempt when
    unsolved; ``restarts`` optimisations run, ``reached`` how many met the tolerances (valid or not)."""

    status: IKStatus
    q: np.ndarray
    solutions: np.ndarray
    position_error: float
    orientation_error: float
    restarts: int
    reached: int
    seconds: float
    message: str
    colliding: tuple[str, str] | None = field(default=None)
    solution_errors: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (M, 2): m, rad per solution

    @property
    def solved(self) -> bool:
        return self.status is IKStatus.SOLVED


class _PoseResidual:
    """``r(q)`` and its Jacobian for one goal; caches the kinematics of the last ``q`` (the solver asks
    for the residual, the errors and the Jacobian at the same point)."""

    def __init__(self, robot: Robot, goal: PoseGoal, orientation_weight: float) -> None:
        self.robot, self.model = robot, robot.model
        self.data = self.model.createData()
        frame = goal.frame or robot.ee_frame
        if not self.model.existFrame(frame):
            raise ConfigurationError(f"pose goal: robot {robot.name!r} has no frame {frame!r} "
                                     f"(its end effector is {robot.ee_frame!r})")
        self.frame, self.fid = frame, self.model.getFrameId(frame)
        self.with_rot = goal.orientation is not None
        quat = goal.orientation if self.with_rot else np.array([0.0, 0.0, 0.0, 1.0])
        self.target = pin.XYZQUATToSE3(np.concatenate([goal.position, quat]))
        self.target_inv = self.target.inverse()
        self.w = np.array([1.0, 1.0, 1.0] + [orientation_weight] * 3)
        self._q: np.ndarray | None = None

    def _update(self, q: np.ndarray) -> None:
        if self._q is not None and np.array_equal(q, self._q):
            return
        qp = self.robot.to_pin(q)
        rf = pin.LOCAL if self.with_rot else pin.LOCAL_WORLD_ALIGNED
        pin.computeJointJacobians(self.model, self.data, qp)  # runs the forward kinematics too
        self.M = pin.updateFramePlacement(self.model, self.data, self.fid).copy()
        self.J = pin.getFrameJacobian(self.model, self.data, self.fid, rf)[:, self.robot.idx_v]
        self._q = np.array(q, dtype=float)

    def residual(self, q: np.ndarray) -> np.ndarray:
        self._update(q)
        if not self.with_rot:
            return self.M.translation - self.target.translation
        return self.w * pin.log6(self.target_inv * self.M).vector

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        self._update(q)
        if not self.with_rot:
            return self.J[:3]
        return self.w[:, None] * (pin.Jlog6(self.target_inv * self.M) @ self.J)

    def errors(self, q: np.ndarray) -> tuple[float, float]:
        """(position error m, orientation error rad) at ``q``."""
        self._update(q)
        pos = float(np.linalg.norm(self.M.translation - self.target.translation))
        rot = float(np.linalg.norm(pin.log3(self.target.rotation.T @ self.M.rotation))) if self.with_rot else 0.0
        return pos, rot


def _damped_least_squares(res: _PoseResidual, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, goal: PoseGoal,
                          cfg: IKConfig, t_end: float) -> np.ndarray:
    """One optimisation from ``q`` (module docstring); ``lo``/``hi`` the box (``-inf``/``inf`` on
    continuous joints); it stops early at ``t_end`` (``time.perf_counter``). Returns the last accepted
    configuration, unwrapped."""
    r = res.residual(q)
    cost = float(r @ r)
    lam = 1e-3
    tol_p, tol_r = cfg.converged * goal.position_tolerance, cfg.converged * goal.orientation_tolerance
    for i in range(cfg.iterations - 1):
        pos, rot = res.errors(q)
        if (pos <= tol_p and rot <= tol_r) or (i % 16 == 15 and time.perf_counter() > t_end):
            break
        J = res.jacobian(q)
        dq = -J.T @ np.linalg.solve(J @ J.T + lam * np.eye(J.shape[0]), r)
        q_new = np.clip(q + dq, lo, hi)
        r_new = res.residual(q_new)
        c_new = float(r_new @ r_new)
        if c_new < cost:
            q, r, cost, lam = q_new, r_new, c_new, max(lam / 3.0, 1e-9)
        else:
            lam *= 5.0
            if lam > 1e6:  # stuck (a limit, a singularity): the next restart does better
                break
    return q


def solve_ik(robot: Robot, goal: PoseGoal, validator: StateValidator | None, rng: np.random.Generator,
             reference: np.ndarray | None = None, config: IKConfig | None = None,
             stop: StopSignal | None = None) -> IKResult:
    """Collision-free configurations of ``robot`` that reach ``goal`` (module docstring).

    ``validator``: the exact checker the plan will use (None: joint limits only); ``reference``
    ``(dof,)``: the first restart and what "nearest" is measured from (typically the start);
    ``stop``: polled between restarts (a service shutting down). The restarts are seeded by ``rng``,
    but how many run depends on the wall-time cap: when the reference does not reach the pose, a
    loaded machine may return a different (fewer-restart) solution for the same seed.
    Raises :class:`ConfigurationError` for an unknown frame or a bad ``reference``; an unreachable or
    colliding pose is an :class:`IKResult` status, not an exception.
    """
    cfg = config or IKConfig()
    t0 = time.perf_counter()
    space = robot.space
    res = _PoseResidual(robot, goal, cfg.orientation_weight)
    if reference is not None:
        reference = space.check(reference, "IK reference")
    cont = space.continuous
    lo = np.where(cont, -np.inf, space.lower)
    hi = np.where(cont, np.inf, space.upper)

    found: list[np.ndarray] = []
    reached = restarts = 0
    best_err = (np.inf, np.inf)
    colliding: tuple[str, str] | None = None
    in_collision: list[np.ndarray] = []  # solutions that reached the pose and collide: local restarts start there
    t_end = t0 + cfg.budget_s
    while restarts < cfg.restarts and len(found) < cfg.solutions:
        if restarts and (time.perf_counter() > t_end or (stop is not None and stop.is_set())):
            break
        if restarts == 0 and reference is not None:
            x0 = reference
        elif in_collision and rng.random() < cfg.local_share:
            # near a solution that collides: a redundant arm's other solutions along its self-motion lie
            # close by, and the obstacle that blocks one posture spares a neighbouring one
            x0 = space.normalize(in_collision[rng.integers(len(in_collision))]
                                 + rng.normal(0.0, cfg.local_sigma, space.dof))
            x0 = np.where(cont, x0, np.clip(x0, space.lower, space.upper))
        else:
            x0 = space.sample_uniform(rng, 1)[0]
        restarts += 1
        q = space.normalize(_damped_least_squares(res, x0, lo, hi, goal, cfg, t_end))
        err = res.errors(q)
        if err[0] + err[1] < best_err[0] + best_err[1]:
            best_err = err
        if err[0] > goal.position_tolerance or err[1] > goal.orientation_tolerance:
            continue
        reached += 1
        if validator is not None and not validator.is_valid(q):
            if colliding is None and hasattr(validator, "first_collision"):
                colliding = validator.first_collision(q)
            in_collision.append(q)
            continue
        if any(float(space.distance(q, f)) < cfg.distinct for f in found):
            continue
        found.append(q)
    seconds = time.perf_counter() - t0
    what = f"frame {res.frame!r} at {np.round(goal.position, 4).tolist()}" + (
        f", orientation {np.round(goal.orientation, 4).tolist()}" if goal.orientation is not None else "")
    if found:
        sols = np.array(found)
        if reference is not None:
            sols = sols[np.argsort(space.distance(reference, sols), kind="stable")]
        errs = np.array([res.errors(q) for q in sols])
        pos, rot = errs[0]
        msg = (f"IK: {len(sols)} valid solution(s) for {what} in {restarts} restart(s), {seconds:.2f} s; "
               f"the nearest the start within {pos * 1e3:.2f} mm, {rot:.4f} rad")
        return IKResult(IKStatus.SOLVED, sols[0], sols, float(pos), float(rot), restarts, reached, seconds, msg,
                        solution_errors=errs)
    empty = np.zeros((0, robot.dof))
    if reached:
        pair = f" (e.g. {colliding[0]} with {colliding[1]})" if colliding else ""
        msg = (f"IK: {reached} of {restarts} restart(s) reached {what}, but every solution is in "
               f"collision{pair}")
        return IKResult(IKStatus.IN_COLLISION, np.zeros(0), empty, *best_err, restarts, reached, seconds, msg,
                        colliding)
    msg = (f"IK: none of {restarts} restart(s) reached {what} within {goal.position_tolerance * 1e3:g} mm"
           + (f" / {goal.orientation_tolerance:g} rad" if goal.orientation is not None else "")
           + f" in {seconds:.2f} s; closest {best_err[0] * 1e3:.1f} mm, {best_err[1]:.3f} rad (out of reach?)")
    return IKResult(IKStatus.UNREACHABLE, np.zeros(0), empty, *best_err, restarts, reached, seconds, msg)


def ik_config_for(budget_s: float, config: IKConfig | None = None) -> IKConfig:
    """``config`` (default :class:`IKConfig`) with its time cap at most half of a query's ``budget_s``:
    a pose goal's IK is charged to the query, and the planner keeps at least the other half."""
    from dataclasses import replace

    cfg = config or IKConfig()
    return replace(cfg, budget_s=max(1e-3, min(cfg.budget_s, 0.5 * float(budget_s))))


def resolve_pose_goal(robot: Robot, goal: PoseGoal, validator: StateValidator, start: np.ndarray,
                      budget_s: float, rng: np.random.Generator, planner: str = "",
                      config: IKConfig | None = None,
                      stop: StopSignal | None = None) -> tuple[IKResult | None, PlanResult | None]:
    """A query's pose goal as IK solutions: ``(ik, None)`` with ``ik.solutions`` the valid ones, nearest
    ``start`` first (:func:`goal_for` picks what a planner gets), or ``(ik or None, failure)`` with the
    typed result to return instead: ``INVALID_START``
    for a start of the wrong length or outside the limits (the planners' own check, which IK needs
    first), ``INVALID_GOAL`` when IK finds no valid solution. IK gets at most half of ``budget_s``
    (:func:`ik_config_for`); the caller plans with what is left (``budget_s - ik.seconds``)."""
    try:
        start = robot.space.check(start, "start")
    except ConfigurationError as exc:
        return None, PlanResult.failure(PlanStatus.INVALID_START, robot.dof, str(exc), planner=planner)
    ik = solve_ik(robot, goal, validator, rng, reference=start, config=ik_config_for(budget_s, config), stop=stop)
    if not ik.solved:
        return ik, pose_goal_failure(ik, robot.dof, planner=planner)
    log.info("%s", ik.message)
    return ik, None


def goal_for(ik: IKResult, planner: str):
    """What a planner plans to for a solved pose goal: every valid solution (a goal set ``(M, dof)``) for
    planners that take one (:data:`pdmp.planners.GOAL_SET_PLANNERS`, ours: the search reaches whichever
    is easiest to reach), else the solution nearest the start ``(dof,)``."""
    from .planners import GOAL_SET_PLANNERS

    return ik.solutions if planner in GOAL_SET_PLANNERS and len(ik.solutions) > 1 else ik.q


def note_reached(result: PlanResult, ik: IKResult) -> PlanResult:
    """Say in ``result`` which IK solution a goal-set path ends at (``extra['goal_index']``, set by the
    planner) and its errors; ``extra['ik']`` gets them too when present."""
    k = result.extra.get("goal_index")
    if result.solved and k is not None and 0 <= k < len(ik.solutions):
        pos, rot = ik.solution_errors[k]
        note = f"the path ends at IK solution {k + 1} of {len(ik.solutions)} ({pos * 1e3:.2f} mm, {rot:.4f} rad)"
        result.add_note(note)
        if isinstance(result.extra.get("ik"), dict):
            result.extra["ik"].update(reached_solution=int(k), position_error=float(pos), orientation_error=float(rot))
    return result


def pose_goal_failure(ik: IKResult, dof: int, planner: str = "") -> PlanResult:
    """The typed result of a query whose pose goal has no valid IK solution: ``INVALID_GOAL`` with IK's
    message (what was tried and the closest error, or a colliding pair)."""
    r = PlanResult.failure(PlanStatus.INVALID_GOAL, dof, ik.message, planner=planner)
    r.extra["ik"] = ik_summary(ik)
    return r


def ik_summary(ik: IKResult) -> dict:
    """JSON-friendly account of an IK run (``PlanResult.extra['ik']``)."""
    return {"status": ik.status.value, "solutions": int(len(ik.solutions)), "restarts": ik.restarts,
            "reached": ik.reached, "position_error": ik.position_error, "orientation_error": ik.orientation_error,
            "seconds": ik.seconds}


__all__ = ["IKConfig", "IKResult", "IKStatus", "goal_for", "ik_config_for", "ik_summary", "note_reached", "pose_goal_failure",
           "resolve_pose_goal",
           "solve_ik"]
