"""Exact validity checking of configurations and straight joint-space motions (coal through pinocchio).

A configuration ``q`` is *valid* when it lies inside the joint box of ``robot.space`` and no active
collision pair of ONE pinocchio ``GeometryModel`` is in contact. That model holds

- the robot's collision geometry with its self-collision pairs (``Robot.self_collision_pairs``: all
  pairs minus the SRDF's disabled ones, same-joint and adjacent-link pairs), when
  ``CheckerConfig.self_collision`` is set;
- every scene obstacle, attached to the universe (joint 0) at its pose, paired with every robot
  geometry that moves. Robot geometry fixed to the universe (the base link) never changes its
  distance to an obstacle, so such a pair is configuration independent: it is kept when free and
  dropped with a warning when it already touches (a base bolted onto a table would otherwise make
  every configuration invalid, where MoveIt would list it in the allowed-collision matrix).

This is the free space ``C_free`` of the paper: the planner only ever accepts states and edges that
this checker accepts; the learned occupancy map merely shapes where samples go.

A straight motion ``q(t) = q1 + t (q2 - q1)``, ``t in [0, 1]`` (the short way round on continuous
joints, ``JointSpace.interpolate``), is discretised into ``n = ceil(max_j |q2_j - q1_j| / resolution)``
steps, so consecutive states differ by at most ``resolution`` rad on every joint; the ``n - 1``
intermediate states (endpoints excluded: callers have checked them) are tested in van der Corput
(bisection) order ``1/2, 1/4, 3/4, 1/8, ...`` so a colliding edge is usually rejected after a few
checks. Every state tested, joint-limit failures included, increments ``checks``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import ConfigurationError
from .robots import Robot
from .scenes.model import Scene
from .types import EXACT

log = logging.getLogger(__name__)

_BROADPHASE = "BroadPhaseManager_DynamicAABBTreeCollisionManager"
_BROADPHASE_POOL = "BroadPhaseManagerPool_DynamicAABBTreeCollisionManager"


@dataclass(frozen=True)
class CheckerConfig:
    """Settings of :class:`CollisionChecker`.

    ``resolution``: largest per-joint step (rad) between consecutive states of a motion check.
    The default 0.05 rad is coarse next to a 4 cm divider wall (seven joints stepping 0.05 rad can
    move the hand several cm), so the planners re-check every found path's edges -- certified over
    the whole motion by default (``EXACT``, :mod:`pdmp.certify`) -- and cut edges that fail there
    (and search on). Measured (``benchmarks/bench_resolution.py``, RRT-Connect,
    jaco + panda built-in scenes, 3 seeds, 10 s, 2 shared cores): 0.05 rad solved 16/18, median
    1.65 s, 10.1 k checks/s, a repair needed in 1 run of 18; 0.025 rad solved 12/18, median 3.93 s,
    7.1 k checks/s, also 1 run of 18 -- halving the step doubles the checks per edge without
    removing the (cheap) repairs, so 0.05 stays the default.
    ``self_collision``: check the robot's self-collision pairs too.
    ``num_threads``: C++ threads for ``is_valid_batch`` (``pin.computeCollisionsInParallel``).
    ``batch_min``: batches smaller than this are checked one by one (the pool has a fixed overhead).
    ``broadphase``: cull pairs with coal's dynamic AABB tree before the narrow phase (same answers,
    about 10x faster on the built-in scenes; the active pair list is respected). Off: every active
    pair goes through the narrow phase.
    ``certify_tolerance`` (m) and ``certify_max_checks``: settings of the certified motion check
    (``motion_valid(..., resolution=EXACT)``, :mod:`pdmp.certify`): a motion that passes within
    ``certify_tolerance`` of contact, or needs more than ``certify_max_checks`` states, is not certified.
    ``proof_cache``: how many certified motions the checker remembers (least recently used dropped
    first; 0: none). A planner certifies its path's edges during the search, simplification certifies
    its shortcuts, and the final re-check certifies the result's edges again: a proof that is
    remembered is not recomputed (:meth:`CollisionChecker.certify_motion`, :meth:`~CollisionChecker.known_free`).
    The planners forget them at the start of each query (:meth:`~CollisionChecker.clear_proofs`), so
    a query's checks and time do not depend on the queries before it.
    ``margin``: clearance (metres) the robot keeps from every scene obstacle: primitive obstacles
    are checked grown by it (:meth:`~pdmp.scenes.model.Obstacle.inflated`: closed form, a box's
    corners a little beyond the true offset), a mesh obstacle through a coal security margin on each
    of its pairs (exact: closer than ``margin`` counts as contact). 0, the default, is contact: a
    path may pass within micrometres of an obstacle. Self-collision pairs are not padded. The broad
    phase sees the grown shapes and the margins too; certified motions keep the margin as well.
    """

    resolution: float = 0.05
    self_collision: bool = True
    num_threads: int = 1
    batch_min: int = 8
    broadphase: bool = True
    margin: float = 0.0
    certify_tolerance: float = 1e-4
    certify_max_checks: int = 20_000
    proof_cache: int = 4096

    def __post_init__(self) -> None:
        if self.proof_cache < 0:
            raise ValueError(f"CheckerConfig.proof_cache must be >= 0 motions, got {self.proof_cache!r}")
        if not (math.isfinite(self.certify_tolerance) and 0 < self.certify_tolerance <= 0.01):
            raise ValueError(f"CheckerConfig.certify_tolerance must be in (0, 0.01] m, got {self.certify_tolerance!r}")
        if self.certify_max_checks < 1:
            raise ValueError(f"CheckerConfig.certify_max_checks must be >= 1, got {self.certify_max_checks!r}")
        if not (math.isfinite(self.margin) and 0 <= self.margin <= 1.0):
            raise ValueError(f"CheckerConfig.margin must be a clearance of 0 to 1 m, got {self.margin!r}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"CheckerConfig.resolution must be a positive number of rad, got {self.resolution!r}")
        if self.num_threads < 1:
            raise ValueError(f"CheckerConfig.num_threads must be >= 1, got {self.num_threads!r}")


def bisection_order(n: int) -> np.ndarray:
    """Indices ``1..n-1`` of the intermediate states of an ``n``-step motion in coarse-to-fine order.

    The order is that of the van der Corput sequence (midpoint first, then quarter points, ...),
    with ties broken towards the start. ``(n - 1,)`` int array; empty for ``n <= 1``. A fresh copy
    of the cached order (:func:`_bisection_fractions` is what the motion check uses).
    """
    return _bisection_order(int(n)).copy()


@functools.lru_cache(maxsize=4096)
def _bisection_order(n: int) -> np.ndarray:
    if n <= 1:
        return np.zeros(0, dtype=int)
    order: list[int] = []
    seen = np.zeros(n + 1, dtype=bool)
    seen[0] = seen[n] = True
    segments = [(0, n)]
    while segments:
        nxt = []
        for lo, hi in segments:
            if hi - lo < 2:
                continue
            mid = (lo + hi) // 2
            if not seen[mid]:
                seen[mid] = True
                order.append(mid)
            nxt.append((lo, mid))
            nxt.append((mid, hi))
        segments = nxt
    out = np.asarray(order, dtype=int)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=4096)
def _bisection_fractions(n: int) -> np.ndarray:
    """``bisection_order(n) / n`` (read-only, cached: every motion check of ``n`` steps needs it)."""
    out = _bisection_order(n) / n
    out.flags.writeable = False
    return out


def _pair_margins(gm: pin.GeometryModel, padded: set[int], margin: float) -> np.ndarray:
    """``(P,)`` security margin (m) per collision pair: ``margin`` where one side is a padded obstacle."""
    return np.array([margin if (cp.first in padded or cp.second in padded) else 0.0 for cp in gm.collisionPairs])


def set_security_margins(requests, margins: np.ndarray) -> None:
    """Set ``margins`` ``(P,)`` (m) as the ``security_margin`` of each pair's coal collision request."""
    for req, m in zip(requests, margins.tolist(), strict=True):
        req.security_margin = m


def _apply_margins(gd: pin.GeometryData, margins: np.ndarray) -> None:
    if margins.any():
        set_security_margins(gd.collisionRequests, margins)


def _se3(pose) -> pin.SE3:
    T = pose.matrix()
    return pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())


class CollisionChecker:
    """Exact ``StateValidator`` for one robot in one scene (see the module docstring for the model).

    Not thread safe (it owns one ``pin.Data`` / ``pin.GeometryData``): give each thread a
    :meth:`clone`. ``checks`` counts every configuration tested since construction or
    :meth:`reset_counts`.
    """

    def __init__(self, robot: Robot, scene: Scene, config: CheckerConfig | None = None) -> None:
        self.robot = robot
        self.scene = scene
        self.config = config or CheckerConfig()
        self.space = robot.space
        self.dof = robot.dof
        self.checks = 0
        self._lo = self.space.lower - 1e-9
        self._hi = self.space.upper + 1e-9
        self._wrap = bool(self.space.continuous.any())
        self.model = robot.model
        self.gmodel = self._build_geometry()
        self._rates = None  # motion_rates(): computed once, shared by clones (same geometry model)
        self._init_data()
        try:
            # part of the model, like its BVHs: built with the checker (about 10 ms on the Jaco), not
            # inside the first query's first certificate
            self._get_certifier()
        except ConfigurationError:
            pass  # a robot it cannot bound: certifies_motions says so (with a warning) when asked

    # ------------------------------------------------------------------ construction
    def _build_geometry(self) -> pin.GeometryModel:
        gm = pin.GeometryModel(self.robot.collision_model)  # copy: the robot's model stays untouched
        if not self.config.self_collision:
            gm.removeAllCollisionPairs()
        n_robot = len(gm.geometryObjects)
        self.robot_geometry_names = tuple(g.name for g in gm.geometryObjects)
        robot_names = set(self.robot_geometry_names)
        margin = float(self.config.margin)
        obstacle_ids, padded = [], set()  # padded: meshes, kept apart by a security margin on their pairs
        for obs in self.scene.obstacles:
            if obs.name in robot_names:
                raise ConfigurationError(
                    f"scene {self.scene.name!r}: obstacle name {obs.name!r} clashes with a robot geometry"
                )
            as_mesh = obs.shape == "mesh"
            shape = obs if (as_mesh or margin == 0) else obs.inflated(margin)
            go = pin.GeometryObject(obs.name, 0, 0, _se3(obs.pose), shape.coal_geometry())
            obstacle_ids.append(gm.addGeometryObject(go))
            if as_mesh and margin > 0:
                padded.add(obstacle_ids[-1])
        self.obstacle_names = tuple(o.name for o in self.scene.obstacles)

        # Base geometry vs obstacles: configuration independent, so test once here.
        fixed = [i for i in range(n_robot) if gm.geometryObjects[i].parentJoint == 0]
        probe = pin.GeometryModel(gm)
        probe.removeAllCollisionPairs()
        for i in fixed:
            for j in obstacle_ids:
                probe.addCollisionPair(pin.CollisionPair(i, j))
        self.ignored_pairs: tuple[tuple[str, str], ...] = ()
        if fixed and obstacle_ids:
            pd = pin.GeometryData(probe)
            _apply_margins(pd, _pair_margins(probe, padded, margin))
            data = self.model.createData()
            pin.computeCollisions(self.model, data, probe, pd, pin.neutral(self.model), False)
            ignored = []
            for k, cp in enumerate(probe.collisionPairs):
                if pd.collisionResults[k].isCollision():
                    ignored.append((cp.first, cp.second))
            self.ignored_pairs = tuple(
                (gm.geometryObjects[a].name, gm.geometryObjects[b].name) for a, b in ignored
            )
            for a, b in self.ignored_pairs:
                log.warning(
                    "scene %s: robot base geometry %s already touches obstacle %s (or is within the margin); "
                    "that pair is ignored "
                    "(it cannot change with the configuration)", self.scene.name, a, b
                )
        ignored_set = {(a, b) for a, b in self.ignored_pairs}
        for i in range(n_robot):
            gi = gm.geometryObjects[i].name
            for j in obstacle_ids:
                if (gi, gm.geometryObjects[j].name) not in ignored_set:
                    gm.addCollisionPair(pin.CollisionPair(i, j))
        self.pair_margins = _pair_margins(gm, padded, margin)
        self.pair_margins.flags.writeable = False
        log.debug(
            "checker %s/%s: %d geometries, %d pairs", self.robot.name, self.scene.name,
            len(gm.geometryObjects), len(gm.collisionPairs)
        )
        return gm

    def _init_data(self) -> None:
        self.data = self.model.createData()
        self.gdata = pin.GeometryData(self.gmodel)  # per-pair results for first_collision / explain
        _apply_margins(self.gdata, self.pair_margins)
        self._pool = None  # built lazily: only batches need it
        self._certifier = None  # built lazily: only EXACT motion checks need it
        self._proofs: OrderedDict[tuple, object] = OrderedDict()  # certified motions, least recent first
        self._mgr = None
        if self.config.broadphase and hasattr(pin, _BROADPHASE):
            self._bp_gdata = pin.GeometryData(self.gmodel)
            _apply_margins(self._bp_gdata, self.pair_margins)
            self._mgr = getattr(pin, _BROADPHASE)(self.model, self.gmodel, self._bp_gdata)

    def _get_pool(self):
        if self._pool is None:
            n = self.config.num_threads
            if self._mgr is not None and hasattr(pin, _BROADPHASE_POOL):
                self._pool = getattr(pin, _BROADPHASE_POOL)(self.model, self.gmodel, n)
            elif hasattr(pin, "GeometryPool"):
                self._pool = pin.GeometryPool(self.model, self.gmodel, n)
            if self._pool is not None and self.pair_margins.any():
                for gd in self._pool.getGeometryDatas():
                    _apply_margins(gd, self.pair_margins)
        return self._pool

    def clone(self) -> CollisionChecker:
        """An independent checker (own pinocchio data and counter) sharing the same geometry model (and
        its motion bound; the clone's certifier is built when it first certifies)."""
        other = object.__new__(CollisionChecker)
        other.__dict__.update(self.__dict__)
        other.checks = 0
        other._init_data()
        return other

    # ------------------------------------------------------------------ queries
    @property
    def collision_pairs(self) -> list[tuple[str, str]]:
        """Names of every active pair (self-collision and robot-vs-obstacle)."""
        go = self.gmodel.geometryObjects
        return [(go[p.first].name, go[p.second].name) for p in self.gmodel.collisionPairs]

    def reset_counts(self) -> None:
        self.checks = 0

    def _as_config(self, q: np.ndarray) -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.dof,):
            raise ConfigurationError(
                f"{self.robot.name}: expected a configuration of {self.dof} joint values "
                f"({', '.join(self.space.names)}), got shape {arr.shape}"
            )
        return arr

    def _collides(self, q: np.ndarray) -> bool:
        return self._collides_pin(self.robot.to_pin(q))

    def is_valid(self, q: np.ndarray) -> bool:
        """``(dof,)`` -> inside the joint limits (continuous joints wrapped) and collision free.

        NaN / out-of-limit configurations are invalid (False); a wrong length raises ConfigurationError.
        """
        q = self._as_config(q)
        self.checks += 1
        # comparisons with NaN are False, so NaN fails here too; continuous joints span [-pi, pi], so
        # an unwrapped angle fails the box and is wrapped only then (planners pass wrapped states)
        if not self._inside(q):
            if not self._wrap:
                return False
            q = self.space.normalize(q)
            if not self._inside(q):
                return False
        return not self._collides(q)

    def _collides_pin(self, qp: np.ndarray) -> bool:
        if self._mgr is not None:
            return bool(pin.computeCollisions(self.model, self.data, self._mgr, qp, True))
        return bool(pin.computeCollisions(self.model, self.data, self.gmodel, self.gdata, qp, True))

    def is_valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """``(B, dof)`` -> ``(B,)`` bool, equal to ``is_valid`` row by row.

        Rows inside the limits are checked in C++ by ``pin.computeCollisionsInParallel`` over a
        broad-phase manager pool (or a ``GeometryPool`` without broad phase) with
        ``config.num_threads`` threads (a Python loop for small batches).
        """
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.dof:
            raise ConfigurationError(
                f"{self.robot.name}: expected a (B, {self.dof}) batch of configurations, got shape {Q.shape}"
            )
        Q = self.space.normalize(Q)
        out = self.space.within_limits(Q)
        self.checks += Q.shape[0]
        idx = np.flatnonzero(out)
        if idx.size == 0:
            return out
        pool = self._get_pool() if idx.size >= self.config.batch_min else None
        if pool is not None:
            qp = np.asfortranarray(self.robot.to_pin(Q[idx]).T)
            coll = np.asarray(
                pin.computeCollisionsInParallel(self.config.num_threads, pool, qp, True), dtype=bool
            )
            out[idx] = ~coll
        else:
            for i in idx:
                out[i] = not self._collides(Q[i])
        return out

    def motion_states(self, q1: np.ndarray, q2: np.ndarray, resolution: float | None = None) -> np.ndarray:
        """Intermediate states of the straight motion ``q1 -> q2`` in checking order: ``(n - 1, dof)``."""
        res = self.config.resolution if resolution is None else float(resolution)
        if not (math.isfinite(res) and res > 0):
            raise ValueError(f"motion resolution must be a positive number of rad (or EXACT for motion_valid), "
                             f"got {resolution!r}")
        d = self.space.difference(q1, q2)
        n = max(1, int(math.ceil(float(np.abs(d).max()) / res - 1e-12)))
        return self.space.interpolate(q1, q2, _bisection_fractions(n), difference=d)

    def _inside(self, q: np.ndarray) -> bool:
        """``(dof,)`` finite and inside the joint box as given (continuous joints not wrapped)."""
        return bool((q >= self._lo).all() and (q <= self._hi).all())

    def motion_valid(self, q1: np.ndarray, q2: np.ndarray, resolution: float | None = None) -> bool:
        """Whether every intermediate state of the straight motion ``q1 -> q2`` is valid.

        Endpoints are not checked (the caller checked them). States are tested coarse to fine
        (``bisection_order``), stopping at the first invalid one; each counts in ``checks``.
        ``resolution=EXACT`` (0): the motion is certified instead (:meth:`certify_motion`).
        """
        q1 = self._as_config(q1)
        q2 = self._as_config(q2)
        if not (np.isfinite(q1).all() and np.isfinite(q2).all()):
            return False
        if resolution is not None and float(resolution) == EXACT:
            return self.certify_motion(q1, q2).ok
        states = self.motion_states(q1, q2, resolution)
        if len(states) == 0:
            return True
        # the box is convex: between two endpoints inside it every state is inside (wrapped ones too),
        # so the states are tested against it only when an endpoint is not
        inside = None if (self._inside(q1) and self._inside(q2)) else self.space.within_limits(states)
        Qp = self.robot.to_pin(states)  # one conversion for the whole edge
        for k in range(len(states)):
            self.checks += 1
            if (inside is not None and not inside[k]) or self._collides_pin(Qp[k]):
                return False
        return True

    @property
    def certifies_motions(self) -> bool:
        """Whether :meth:`certify_motion` works for this robot (every joint revolute or prismatic);
        :func:`pdmp.planners.common.fine_resolution` certifies returned edges only then."""
        try:
            self._get_certifier()
        except ConfigurationError as exc:
            if not getattr(self, "_certify_warned", False):
                self._certify_warned = True
                log.warning("%s: returned edges are re-checked by sampling, not certified: %s", self.robot.name, exc)
            return False
        return True

    def motion_rates(self) -> np.ndarray:
        """``(P, dof)`` per-pair motion bound of :func:`pdmp.certify.motion_rates` for this checker's pairs
        (read-only; computed once and shared with every :meth:`clone`). Raises ConfigurationError for a
        robot whose motion it cannot bound."""
        if self._rates is None:
            from .certify import motion_rates

            ids = np.array([self.model.getJointId(n) for n in self.space.names], dtype=int)
            W = motion_rates(self.model, self.gmodel, ids)
            W.flags.writeable = False
            self._rates = W
        return self._rates

    def _get_certifier(self):
        if self._certifier is None:
            from .certify import MotionCertifier

            self._certifier = MotionCertifier(self)
        return self._certifier

    def certify_motion(self, q1: np.ndarray, q2: np.ndarray):
        """A :class:`pdmp.certify.Certificate` for the straight motion ``q1 -> q2`` (both assumed valid):
        CERTIFIED proves that no active pair touches anywhere on it, not only at sampled states.
        Raises ConfigurationError for a non-finite configuration or a robot it cannot bound
        (:attr:`certifies_motions`).

        A motion certified before (either way round, among the last ``config.proof_cache``) returns
        its remembered certificate: nothing is tested and ``checks`` does not grow (the certificate's
        own ``checks`` are those of its proof). Only CERTIFIED outcomes are remembered."""
        n1, n2 = self._normalized_pair(q1, q2)
        key = self._proof_key(n1, n2)
        cert = self._proofs.get(key)
        if cert is not None:
            self._proofs.move_to_end(key)
            return cert
        cert = self._get_certifier().certify(n1, n2)
        if cert.ok:
            self._remember(key, cert)
        return cert

    @contextlib.contextmanager
    def time_limit(self, deadline: float | None):
        """Within the block, a certificate still unproved at ``deadline`` (a ``time.perf_counter()``
        value; None: no limit) ends UNDECIDED -- not free -- within a few state checks. What
        simplification's backstop uses, so that a slow proof near an obstacle (a Jaco hand near a can:
        up to 0.4 s) cannot carry an answer past its budget; the planners' own re-checks run without it."""
        cert = self._get_certifier()
        before, cert.deadline = cert.deadline, deadline
        try:
            yield self
        finally:
            cert.deadline = before

    def certify_curve(self, points, rates: np.ndarray):
        """A :class:`pdmp.certify.Certificate` for a curve ``t -> points(t)`` (``(n,) -> (n, dof)``,
        ``t in [0, 1]``) whose joints move at most ``rates`` ``(dof,)`` per unit ``t``
        (:meth:`pdmp.certify.MotionCertifier.certify_curve`: its ends valid and every state inside the
        joint limits, the caller's to prove). Not remembered. Raises ConfigurationError like
        :meth:`certify_motion`."""
        rates = np.asarray(rates, dtype=float)
        if rates.shape != (self.dof,) or not np.isfinite(rates).all() or (rates < 0).any():
            raise ConfigurationError(f"{self.robot.name}: a curve's rates must be {self.dof} finite bounds >= 0, "
                                     f"got {rates!r}")
        return self._get_certifier().certify_curve(points, rates)

    def clear_proofs(self) -> None:
        """Forget every remembered certified motion."""
        self._proofs.clear()

    def remember_piece(self, p1: np.ndarray, p2: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
        """Remember the motion ``a -> b`` as certified when it is a piece of the remembered certified
        straight motion ``p1 -> p2``: ``a`` and ``b`` on it (within 1e-9 rad of the points at their
        fractions), in its direction. A piece of a motion proved free is free; nothing is tested.
        Returns whether it was remembered (False: ``p1 -> p2`` not remembered, or ``a -> b`` not a piece
        of it)."""
        if not self.config.proof_cache:
            return False
        n1, n2 = self._normalized_pair(p1, p2)
        parent = self._proofs.get(self._proof_key(n1, n2))
        if parent is None:
            return False
        d = self.space.difference(n1, n2)
        dd = float(d @ d)
        if not dd > 0.0:
            return False
        na, nb = self._normalized_pair(a, b)
        ta = float(self.space.difference(n1, na) @ d) / dd
        tb = float(self.space.difference(n1, nb) @ d) / dd
        if not (-1e-12 <= ta <= tb <= 1.0 + 1e-12):
            return False
        on = self.space.interpolate(n1, n2, np.clip(np.array([ta, tb]), 0.0, 1.0))
        if np.abs(self.space.difference(on, np.stack([na, nb]))).max() > 1e-9:
            return False
        from .certify import Certificate, CertificateStatus

        key = self._proof_key(na, nb)
        if key not in self._proofs:
            self._remember(key, Certificate(CertificateStatus.CERTIFIED, 0, parent.levels))
        return True

    def _remember(self, key: tuple, cert) -> None:
        """Keep ``cert`` under ``key``, dropping the least recently used past ``config.proof_cache``."""
        if self.config.proof_cache:
            self._proofs[key] = cert
            if len(self._proofs) > self.config.proof_cache:
                self._proofs.popitem(last=False)

    def known_free(self, q1: np.ndarray, q2: np.ndarray) -> bool:
        """Whether the straight motion ``q1 -> q2`` is among the remembered certified ones
        (:meth:`certify_motion`); tests nothing. Raises ConfigurationError like it."""
        return self._proof_key(*self._normalized_pair(q1, q2)) in self._proofs

    def _normalized_pair(self, q1: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q1, q2 = self._as_config(q1), self._as_config(q2)
        if not (np.isfinite(q1).all() and np.isfinite(q2).all()):
            raise ConfigurationError(f"{self.robot.name}: cannot certify a motion between non-finite configurations")
        return self.space.normalize(q1), self.space.normalize(q2)

    def _proof_key(self, n1: np.ndarray, n2: np.ndarray) -> tuple:
        """The proof cache's key of the normalized motion ``n1 -> n2``: the same for ``n2 -> n1``,
        which passes through the same states, unless a continuous joint turns by half a turn (the
        short way round is a tie, and the two directions go round opposite ways)."""
        a, b = n1.tobytes(), n2.tobytes()
        if self._wrap:
            d = self.space.difference(n1, n2)[self.space.continuous]
            if (np.abs(d) >= math.pi - 1e-9).any():
                return (a, b, "directed")
        return (a, b) if a <= b else (b, a)

    def first_invalid_state(
        self, q1: np.ndarray, q2: np.ndarray, resolution: float | None = None
    ) -> np.ndarray | None:
        """The first invalid intermediate state of ``q1 -> q2`` in checking order, or None."""
        for q in self.motion_states(self._as_config(q1), self._as_config(q2), resolution):
            if not self.is_valid(q):
                return q
        return None

    def colliding_pairs(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Every active pair in contact at ``q`` (names), in pair order. Does not count as a check."""
        q = self.space.normalize(self._as_config(q))
        pin.computeCollisions(self.model, self.data, self.gmodel, self.gdata, self.robot.to_pin(q), False)
        go = self.gmodel.geometryObjects
        return [
            (go[p.first].name, go[p.second].name)
            for k, p in enumerate(self.gmodel.collisionPairs)
            if self.gdata.collisionResults[k].isCollision()
        ]

    def first_collision(self, q: np.ndarray) -> tuple[str, str] | None:
        """Names ``(robot geometry, other geometry)`` of one pair in contact at ``q``, or None."""
        q = self.space.normalize(self._as_config(q))
        if not pin.computeCollisions(self.model, self.data, self.gmodel, self.gdata, self.robot.to_pin(q), True):
            return None
        go = self.gmodel.geometryObjects
        for k, p in enumerate(self.gmodel.collisionPairs):
            if self.gdata.collisionResults[k].isCollision():
                return go[p.first].name, go[p.second].name
        return None  # pragma: no cover - computeCollisions said True

    def explain(self, q: np.ndarray) -> str:
        """A one-line reason why ``q`` is invalid, or ``"valid"``."""
        q = self.space.normalize(self._as_config(q))
        bad = ~np.isfinite(q)
        if bad.any():
            return f"joint {self.space.names[int(np.flatnonzero(bad)[0])]!r} is not finite"
        try:
            self.space.check(q)
        except ConfigurationError as exc:
            return str(exc)
        pairs = self.colliding_pairs(q)
        if not pairs:
            return "valid"
        shown = ", ".join(f"{a} <-> {b}" for a, b in pairs[:5])
        more = f" (+{len(pairs) - 5} more)" if len(pairs) > 5 else ""
        return f"collision: {shown}{more}"
