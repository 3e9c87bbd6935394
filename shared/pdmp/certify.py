"""Certified straight motions: a proof that no collision pair touches anywhere on ``q1 -> q2``.

A motion check at resolution ``r`` (:meth:`pdmp.collision.CollisionChecker.motion_valid`) tests
states ``r`` rad apart; between two of them a link may cut the corner of an obstacle, or pass
through a wall thinner than the distance the link travels in one step. This module closes that gap
by conservative advancement (Schwarzer, Saha, Latombe, "Exact collision checking of robot paths",
WAFR 2002): for the straight motion ``q(t) = q1 + t dq``, ``t in [0, 1]`` (the short way round on
continuous joints), it proves that every pair stays apart over the whole continuum.

**Motion bound.** A point ``p`` rigidly attached to link ``a`` moves, along ``q(t)``, with velocity
``dp/dt = sum_k dq_k w_k x (p - o_k)`` over the revolute joints ``k`` that carry ``a`` (axis ``w_k``
through ``o_k``), so ``|p(t') - p(t)| <= |t' - t| sum_k |dq_k| r_{k,a}`` where ``r_{k,a}`` bounds the
distance of ``a``'s points from joint ``k``'s axis: for ``a``'s own joint the largest distance of
the geometry's hull points from the axis (a mesh's vertices: exact; a primitive's local bounding-box
corners), and for an ancestor ``k`` the sum of the joint offsets from
``o_k`` down to ``a``'s joint plus ``a``'s radius about that joint (triangle inequality). A pair
``(a, b)`` moves relative to itself only through the joints below the two links' common ancestor
``C`` (a robot-obstacle pair: through all of ``a``'s joints), so its separation changes by at most
``|t' - t| Lambda_ab``, ``Lambda_ab = sum_{k in A \\ C} |dq_k| r_{k,a} + sum_{k in B \\ C} |dq_k| r_{k,b}``.

**Interval test.** If ``d_ab(t0) > m`` and ``d_ab(t1) > m`` with ``m = Lambda_ab (t1 - t0) / 2``, then
``d_ab(t) >= max(d(t0) - Lambda (t - t0), d(t1) - Lambda (t1 - t)) > 0`` on all of ``[t0, t1]``.
"``d > m``" is one coal collision query with a per-pair security margin ``m``, through the same
broad phase as an ordinary check (about as cheap; no distance computation). The motion is
certified when every interval of a bisection passes for every pair at once; an interval that fails
is halved (its margins halve too), so the work concentrates where the robot comes close.

**Outcome** (:class:`Certificate`): CERTIFIED; COLLIDES (a state on the motion is in contact: the
first state that fails a margin test is also checked at margin 0); TOO_CLOSE (every margin fell
below ``tolerance`` and an interval still fails: some pair comes within ``tolerance`` of contact
there, which this test does not tell from touching; a pair that keeps a larger gap is proved free
at a coarser level, so this only happens within ``tolerance``. Only the motion's own states count:
where just ``q1`` or ``q2`` is that close -- a goal in near contact, valid as the caller checked it --
the bisection goes on towards it, each level adding about two states, until the margins fall below
its gap); UNDECIDED (``max_checks`` states were tested first, or the certifier's ``deadline``, a
``time.perf_counter()`` value set by :meth:`pdmp.collision.CollisionChecker.time_limit`, passed). Only
CERTIFIED counts as free. Endpoints are assumed valid (the caller checked them; they are not
re-checked for contact), and the joint box is convex, so interpolated states stay inside it. The
proof holds up to coal's narrow-phase precision (micrometres).

The bound is conservative (measured in ``benchmarks/bench_certify.py``): it grows with the arm's
reach, so a certificate costs more checks than a dense check where the arm swings far, and fewer
where it moves little.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .collision import set_security_margins
from .errors import ConfigurationError

log = logging.getLogger(__name__)

_BROADPHASE = "BroadPhaseManager_DynamicAABBTreeCollisionManager"
# m: the largest security margin of a first level. Probe (60 random motions per pair, Panda cupboard /
# divider, Jaco lab): 0.02 cost 2.3-3.8 ms per motion, 0.05 2.5-5.7 ms, 0.1 2.2-19 ms (mesh pairs).
MAX_MARGIN = 0.02
# bisection levels at most: 2^-60 of the motion is far below any distance coal resolves
MAX_LEVEL = 60
_REVOLUTE_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


class CertificateStatus(enum.Enum):
    CERTIFIED = "certified"
    COLLIDES = "collides"
    TOO_CLOSE = "too_close"
    UNDECIDED = "undecided"


@dataclass(frozen=True)
class Certificate:
    """Outcome of :meth:`MotionCertifier.certify`.

    ``checks``: states tested (margin queries plus contact re-checks); ``levels``: bisection depth
    reached; ``t``: where the motion failed (fraction of the way from ``q1``), None when certified;
    ``pair``: the names of a pair in contact (COLLIDES) or closest (TOO_CLOSE) there; ``distance``: that
    pair's distance (m) at ``t`` (TOO_CLOSE only)."""

    status: CertificateStatus
    checks: int
    levels: int
    t: float | None = None
    pair: tuple[str, str] | None = None
    distance: float | None = None

    @property
    def ok(self) -> bool:
        return self.status is CertificateStatus.CERTIFIED

    def describe(self) -> str:
        if self.ok:
            return f"certified ({self.checks} checks, {self.levels} levels)"
        where = "" if self.t is None else f" at t={self.t:.6g}"
        who = "" if self.pair is None else f": {self.pair[0]} <-> {self.pair[1]}"
        dist = "" if self.distance is None else f" ({self.distance * 1e3:.3g} mm)"
        return f"{self.status.value}{where}{who}{dist} after {self.checks} checks"


def _axis(joint: pin.JointModel) -> np.ndarray | None:
    """Unit axis of a revolute joint in its own frame; None for a prismatic one. Other kinds raise."""
    name = joint.shortname()
    for prefix in ("JointModelRUB", "JointModelR"):
        if name.startswith(prefix) and name[len(prefix):] in _REVOLUTE_AXES:
            return np.array(_REVOLUTE_AXES[name[len(prefix):]])
    if name in ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned"):
        a = np.asarray(joint.extract().axis, dtype=float)  # the generic JointModel has no axis
        return a / np.linalg.norm(a)
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"):
        return None
    raise ConfigurationError(f"motion certification: cannot bound the motion of a {name} joint")


def _hull_points(geometry_object: pin.GeometryObject) -> np.ndarray:
    """``(n, 3)`` points, in the parent joint's frame, whose convex hull contains the geometry: a mesh's
    vertices, else the corners of the shape's local bounding box."""
    geo = geometry_object.geometry
    pts = None
    if hasattr(geo, "vertices"):
        try:
            pts = np.asarray(geo.vertices(), dtype=float).reshape(-1, 3)
        except (TypeError, RuntimeError, ValueError):
            pts = None
    if pts is None or len(pts) == 0:
        geo.computeLocalAABB()
        lo, hi = np.asarray(geo.aabb_local.min_), np.asarray(geo.aabb_local.max_)
        pts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    M = geometry_object.placement
    return pts @ np.asarray(M.rotation).T + np.asarray(M.translation)


def motion_rates(model: pin.Model, gmodel: pin.GeometryModel, joint_ids: np.ndarray) -> np.ndarray:
    """``(P, dof)`` matrix ``W`` with ``Lambda = W |dq|`` (metres per unit ``t``) per collision pair.

    ``joint_ids``: the pinocchio joint id of each planning joint. See the module docstring for the
    bound; a prismatic joint moves every point below it by ``|dq_k|`` (rate 1), and one between
    ``k`` and a link lengthens the chain by its largest travel."""
    pos = {int(j): i for i, j in enumerate(joint_ids)}
    offset = np.array([np.linalg.norm(model.jointPlacements[j].translation) for j in range(model.njoints)])
    for j in range(1, model.njoints):
        if _axis(model.joints[j]) is None:  # prismatic: the offset grows by up to its travel
            iq = model.idx_qs[j]
            travel = max(abs(model.lowerPositionLimit[iq]), abs(model.upperPositionLimit[iq]))
            offset[j] += travel if travel < 1e3 else np.inf  # pinocchio's default limits are +-1.8e308
    geoms = gmodel.geometryObjects
    rates: dict[int, dict[int, float]] = {}  # geometry -> {joint id: r_{k, g}}
    for gi, go in enumerate(geoms):
        j = int(go.parentJoint)
        if j == 0:
            rates[gi] = {}
            continue
        pts = _hull_points(go)
        radius = float(np.linalg.norm(pts, axis=1).max())
        r: dict[int, float] = {}
        support = [int(k) for k in model.supports[j]][1:]  # without the universe
        for k in support:
            w = _axis(model.joints[k])
            if w is None:
                r[k] = 1.0
            elif k == j:
                along = pts @ w
                r[k] = float(np.sqrt(np.maximum((pts ** 2).sum(1) - along ** 2, 0.0)).max())
            else:
                below = [m for m in support if m > k]
                r[k] = float(offset[below].sum()) + radius
                if not math.isfinite(r[k]):
                    raise ConfigurationError(
                        f"motion certification: a prismatic joint between {model.names[k]!r} and "
                        f"{geoms[gi].name!r} has no finite position limits to bound its travel")
        rates[gi] = r
    W = np.zeros((len(gmodel.collisionPairs), len(joint_ids)))
    for p, cp in enumerate(gmodel.collisionPairs):
        a, b = int(cp.first), int(cp.second)
        ja, jb = int(geoms[a].parentJoint), int(geoms[b].parentJoint)
        common = set(int(k) for k in model.supports[ja]) & set(int(k) for k in model.supports[jb])
        for g in (a, b):
            for k, rk in rates[g].items():
                if k not in common:
                    if k not in pos:
                        raise ConfigurationError(
                            f"motion certification: joint {model.names[k]!r} moves geometry {geoms[g].name!r} "
                            "but is not a planning joint")
                    W[p, pos[k]] += rk
    return W


class MotionCertifier:
    """Certifies straight motions of one :class:`pdmp.collision.CollisionChecker` (same model, pairs
    and obstacles, margins included). Not thread safe; the checker's ``checks`` counter counts its
    states. ``tolerance`` (m) and ``max_checks`` come from the checker's config."""

    def __init__(self, checker) -> None:
        self.checker = checker
        self.robot = checker.robot
        self.space = checker.space
        self.model = checker.model
        self.gmodel = checker.gmodel
        self.tolerance = float(checker.config.certify_tolerance)
        self.max_checks = int(checker.config.certify_max_checks)
        self.deadline: float | None = None  # time.perf_counter() past which a proof ends UNDECIDED
        self.W = checker.motion_rates()
        self.base = np.asarray(checker.pair_margins, dtype=float)  # a mesh obstacle's clearance
        self.data = self.model.createData()
        self.gdata = pin.GeometryData(self.gmodel)
        self._requests = list(self.gdata.collisionRequests)
        self._mgr = None
        if checker.config.broadphase and hasattr(pin, _BROADPHASE):
            self._mgr = getattr(pin, _BROADPHASE)(self.model, self.gmodel, self.gdata)

    def _apart(self, qp: np.ndarray) -> bool:
        """Every pair farther apart than its current security margin at pinocchio configuration ``qp``."""
        if self._mgr is not None:
            return not pin.computeCollisions(self.model, self.data, self._mgr, qp, True)
        return not pin.computeCollisions(self.model, self.data, self.gmodel, self.gdata, qp, True)

    def _states(self, points, ts) -> np.ndarray:
        """``points(ts)`` as finite ``(len(ts), dof)`` configurations, else ConfigurationError."""
        Q = np.asarray(points(np.asarray(ts, dtype=float)), dtype=float)
        if Q.shape != (len(ts), self.space.dof) or not np.isfinite(Q).all():
            raise ConfigurationError(f"{self.robot.name}: a curve to certify must give finite ({len(ts)}, "
                                     f"{self.space.dof}) configurations, got shape {Q.shape}")
        return Q

    def _closest_pair(self, q: np.ndarray) -> tuple[tuple[str, str], float]:
        """The closest active pair at ``q`` ``(dof,)`` and its distance (one full distance query)."""
        gd = pin.GeometryData(self.gmodel)
        pin.computeDistances(self.model, self.data, self.gmodel, gd, self.robot.to_pin(q))
        d = np.array([r.min_distance for r in gd.distanceResults])
        k = int(np.argmin(d - self.base))  # nearest to its own margin (a padded mesh pair's is M)
        cp, go = self.gmodel.collisionPairs[k], self.gmodel.geometryObjects
        return (go[cp.first].name, go[cp.second].name), float(d[k])

    def certify(self, q1: np.ndarray, q2: np.ndarray) -> Certificate:
        """Certify the straight motion ``q1 -> q2`` (``(dof,)`` each, both valid) by bisection levels.

        Level ``L`` tests intervals of length ``h = 2^-L`` with margins ``Lambda h / 2`` per pair; an
        interval passes when both its endpoints do. Failing intervals are halved for level ``L + 1``.
        """
        sp = self.space
        q1 = np.asarray(q1, dtype=float)
        q2 = np.asarray(q2, dtype=float)
        return self.certify_curve(lambda t: sp.interpolate(q1, q2, t), np.abs(sp.difference(q1, q2)))

    def certify_curve(self, points, rates: np.ndarray) -> Certificate:
        """Certify a curve ``q(t)``, ``t in [0, 1]``: ``points`` maps fractions ``(n,)`` to configurations
        ``(n, dof)`` (planning coordinates; continuous joints need not be wrapped), and ``rates``
        ``(dof,)`` bounds how fast each joint moves along it, ``|q_k(t') - q_k(t)| <= rates_k |t' - t|``
        (a straight motion: ``|q2 - q1|``; a spline piece: ``max |dq_k/dt|``). The motion bound holds
        for any such curve (the point velocity bound of the module docstring integrates to
        ``|t' - t| sum_k rates_k r_{k,a}``), so the bisection of :meth:`certify` applies unchanged.
        ``q(0)`` and ``q(1)`` are assumed valid, and every ``q(t)`` inside the joint limits: the caller
        proves that (a straight motion stays inside the box; a spline needs its extremes checked). The
        rates ``W`` of a prismatic joint's descendants hold within its limits only, so that is needed
        for the bound too. Raises ConfigurationError when ``points`` gives non-finite or misshapen states."""
        sp = self.space
        lam = self.W @ np.asarray(rates, dtype=float)
        checks, level = 0, 0
        if not lam.any():
            return Certificate(CertificateStatus.CERTIFIED, 0, 0)
        contact_checked: set[float] = set()
        # margins only shrink from level to level, so a state that passed once passes at every later level
        passed: dict[float, bool] = {}
        # start where no margin exceeds MAX_MARGIN: a large security margin makes coal's narrow phase
        # walk most of two meshes' triangles, so one such query costs more than many small ones
        level = max(0, math.ceil(math.log2(max(float(lam.max()) / (2.0 * MAX_MARGIN), 1.0))))
        if 2 ** min(level, 62) + 1 > self.max_checks:  # a first level past the cap: nothing to test
            return Certificate(CertificateStatus.UNDECIDED, 0, level, 0.0, None)
        n0 = 2 ** level
        intervals = [(i / n0, (i + 1) / n0) for i in range(n0)]
        try:
            while True:
                margins = lam * (0.5 ** level / 2.0)
                set_security_margins(self._requests, margins + self.base)
                todo = sorted({t for iv in intervals for t in iv if not passed.get(t, False)})
                Qp = self.robot.to_pin(self._states(points, todo)) if todo else []
                for t, qp in zip(todo, Qp, strict=True):
                    if checks >= self.max_checks or (self.deadline is not None and checks % 16 == 0
                                                     and time.perf_counter() >= self.deadline):
                        return Certificate(CertificateStatus.UNDECIDED, checks, level, t, None)
                    checks += 1
                    ok = self._apart(qp)
                    passed[t] = ok
                    if not ok and t not in contact_checked and 0.0 < t < 1.0:
                        contact_checked.add(t)
                        checks += 1
                        if self.checker._collides_pin(qp):
                            q = sp.normalize(self._states(points, [t])[0])
                            return Certificate(CertificateStatus.COLLIDES, checks, level, t,
                                               self.checker.first_collision(q))
                failing = [(a, b) for a, b in intervals if not (passed[a] and passed[b])]
                if not failing:
                    return Certificate(CertificateStatus.CERTIFIED, checks, level)
                if float(margins.max()) <= self.tolerance:
                    # a state of ours this close fails; the caller's endpoints (a goal in near contact)
                    # are valid, so halving towards them proves the rest within a few levels each
                    bad = [t for iv in failing for t in iv if not passed[t]]
                    inner = [t for t in bad if 0.0 < t < 1.0]
                    if inner or level >= MAX_LEVEL:
                        t = (inner or bad)[0]
                        pair, dist = self._closest_pair(sp.normalize(self._states(points, [t])[0]))
                        return Certificate(CertificateStatus.TOO_CLOSE, checks, level, t, pair, dist)
                intervals = [iv for a, b in failing for iv in ((a, (a + b) / 2), ((a + b) / 2, b))]
                level += 1
        finally:
            self.checker.checks += checks


__all__ = ["Certificate", "CertificateStatus", "MotionCertifier", "motion_rates"]
