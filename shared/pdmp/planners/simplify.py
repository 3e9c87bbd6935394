"""Seeded path simplification: random shortcuts on our checker, and OMPL's vertex collapsing.

Why not ``ompl.geometric.PathSimplifier.simplify``, used until the fifteenth session:

- Its vertex reduction and shortcutting draw from the simplifier's own RNG, which OMPL 2.0.1's Python
  bindings cannot seed (every new OMPL RNG takes the next seed of one process-wide sequence, seeded
  once), and it stops on wall time: one search result simplified to 12, 10 and 43 waypoints in three
  calls of one process, so a planner service could not reproduce a reply from its seed.
- It checks motions at the search resolution only. On 11 of 18 RRT-Connect paths (Jaco and Panda,
  three scenes, three seeds; ``benchmarks/bench_simplify.py``) its result failed the dense re-check at
  resolution / 5, and :func:`pdmp.planners.common.finish` then returned the raw path.

Here every random draw comes from ``numpy.random.default_rng(seed)``, every loop is bounded by a count,
and every motion the result keeps passes the fine re-check (``resolution``; certified by default). The same path, seed and
checker give the same simplified path on any machine and under any load:

1. **Shortcutting** (the random-shortcut method of Geraerts & Overmars 2007, as OMPL's
   ``shortcutPath``): two points ``p0``, ``p1`` are drawn along the path's arc length, ``p1`` within
   ``range_ratio x`` the length of ``p0``, each snapped to a waypoint closer than ``snap x`` the length.
   When the straight motion between them is valid, it replaces the stretch of path between them; with
   at least one waypoint in between, that is strictly shorter (triangle inequality). Validity is
   checked at the validator's own resolution first, where most blocked shortcuts fail cheaply, then at
   ``resolution``; a new point inside a segment splits it, and both pieces are checked again at
   ``resolution`` (a piece is checked at other states than the whole was) -- unless the segment is
   certified (``resolution`` ``EXACT``): a piece of a straight motion proved free is proved free, so a
   segment that the validator remembers proving (``known_free``: the search's re-check of its path)
   or that this round certified splits without a new check, and the validator remembers the pieces
   (``remember_piece``, which checks that they lie on the proved motion). On Jaco lab seed 0 that
   left 1 of 24 piece certificates (they had taken 1.4 s of its 3.4 s, sixteenth-session code). A round makes
   ``max(min_steps, steps_per_waypoint x N)`` draws for a path of ``N`` waypoints.
2. **OMPL ``collapseCloseVertices``**: the closest pair of non-adjacent waypoints is joined when the
   motion between them is valid. It draws nothing, so it is deterministic.
3. Rounds 1-2 repeat, at most ``rounds`` times, while the length falls by more than 0.1 %.

There is no B-spline smoothing: OMPL's ``smoothBSpline`` (deterministic) added about 0.2 s per path
for under 1 % of length; :mod:`pdmp.trajectory`'s blend mode is the smoothing step. Continuous joints
are interpolated the short way round (:meth:`pdmp.space.JointSpace.interpolate`, and OMPL's SO(2)).
``max_time`` is a backstop for a service, not the stopping rule: when it ends the work early the result
says so (``truncated``) and is the path of the rounds completed before it (the round it cut short is
dropped), so the same seed gives the same path again unless the backstop ends a different round (or the
first: then the partial round's path is kept). The caller re-validates
the result (:func:`pdmp.planners.common.verify_path`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass

import numpy as np

from ..space import JointSpace
from ..types import EXACT, StateValidator

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimplifyConfig:
    """Bounds of :func:`simplify_path` (see the module docstring for the steps they bound)."""

    rounds: int = 3
    steps_per_waypoint: int = 2
    min_steps: int = 32
    range_ratio: float = 0.33
    snap: float = 0.005

    def __post_init__(self) -> None:
        for name in ("rounds", "steps_per_waypoint", "min_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"SimplifyConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.range_ratio <= 1.0:
            raise ValueError(f"SimplifyConfig.range_ratio must be in (0, 1], got {self.range_ratio}")
        if not 0.0 <= self.snap < 0.5:
            raise ValueError(f"SimplifyConfig.snap must be in [0, 0.5), got {self.snap}")


@dataclass(frozen=True)
class Simplified:
    """``path`` ``(M, dof)`` with the input's endpoints; ``shortcuts`` accepted of ``attempts`` drawn;
    ``truncated``: ``max_time`` ended the work; ``rounds``: rounds completed (shortcuts and vertex
    collapsing). A truncated result is the path of the completed rounds, which a seed reproduces as
    long as the backstop ends the same round; only when it ends the first does the partial round's
    path come back (shorter than the input, but timing dependent)."""

    path: np.ndarray
    shortcuts: int
    attempts: int
    truncated: bool
    rounds: int = 0


def _locate(cum: np.ndarray, s: float, thr: float) -> tuple[int, int, float]:
    """Where arc length ``s`` lies on a path of cumulative lengths ``cum`` ``(N,)``: ``(k, v, t)`` with
    segment ``k`` (``cum[k] <= s <= cum[k + 1]``), ``v`` the waypoint it snaps to (-1: none) and ``t``
    the fraction along segment ``k``."""
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2))
    if s - cum[k] <= thr:  # (<=: a point on a waypoint or a zero-length segment snaps even at snap 0)
        return k, k, 0.0
    if cum[k + 1] - s <= thr:
        return k, k + 1, 1.0
    return k, -1, (s - cum[k]) / (cum[k + 1] - cum[k])


def _motion_ok(validator: StateValidator, a: np.ndarray, b: np.ndarray, resolution: float) -> bool:
    """Whether ``a -> b`` is valid at ``resolution``: at the validator's own (coarser) resolution first,
    where most blocked shortcuts fail cheaply, then at ``resolution``."""
    return bool(validator.motion_valid(a, b)) and bool(validator.motion_valid(a, b, resolution))


def shortcut(validator: StateValidator, space: JointSpace, path: np.ndarray, rng: np.random.Generator,
             config: SimplifyConfig, resolution: float, deadline: float
             ) -> tuple[np.ndarray, int, int, bool]:
    """One round of random shortcuts (step 1 of the module docstring) on ``path`` ``(N, dof)``.

    Returns ``(path (M, dof), shortcuts, attempts, timed_out)``: ``timed_out`` when ``deadline``
    (``time.perf_counter``) ended the round before its count did."""
    P = np.asarray(path, dtype=float).copy()
    max_steps = max(config.min_steps, config.steps_per_waypoint * len(P))
    accepted = attempts = 0
    # proved[k]: segment k is certified free, so each piece of it is too (a sub-motion of a proved
    # straight motion) and a split needs no new check; the validator remembers such a piece when it
    # can check the claim itself (remember_piece), so the caller's re-check does not prove it again
    exact = resolution == EXACT
    known = getattr(validator, "known_free", None) if exact else None
    remember = getattr(validator, "remember_piece", None) if exact else None
    proved = [bool(known(P[i], P[i + 1])) for i in range(len(P) - 1)] if known else [False] * (len(P) - 1)
    cum = np.concatenate([[0.0], np.cumsum(space.distance(P[:-1], P[1:]))])  # arc length at each waypoint
    while attempts < max_steps and len(P) > 2:
        if time.perf_counter() >= deadline:
            return P, accepted, attempts, True
        length = float(cum[-1])
        if not length > 0.0:
            break  # every waypoint the same configuration
        attempts += 1
        s0 = rng.uniform(0.0, length)
        rd = config.range_ratio * length
        s1 = rng.uniform(max(0.0, s0 - rd), min(length, s0 + rd))
        if s1 < s0:
            s0, s1 = s1, s0
        thr = config.snap * length
        k0, v0, t0 = _locate(cum, s0, thr)
        k1, v1, t1 = _locate(cum, s1, thr)
        first_inside = v0 + 1 if v0 >= 0 else k0 + 1  # waypoints strictly between the two points
        last_inside = v1 - 1 if v1 >= 0 else k1
        if last_inside < first_inside:
            continue  # both on one segment: nothing to cut
        a = P[v0] if v0 >= 0 else space.interpolate(P[k0], P[k0 + 1], t0)
        b = P[v1] if v1 >= 0 else space.interpolate(P[k1], P[k1 + 1], t1)
        arc = (cum[v1] if v1 >= 0 else s1) - (cum[v0] if v0 >= 0 else s0)  # path length between a and b
        if float(space.distance(a, b)) >= arc - 1e-9 * max(1.0, length):
            continue  # a straight stretch already
        if (v0 < 0 and not validator.is_valid(a)) or (v1 < 0 and not validator.is_valid(b)):
            continue
        if not _motion_ok(validator, a, b, resolution):
            continue
        # A new point splits its segment, and a piece is checked at other states than the whole was
        # (unless the whole is proved free over its continuum).
        if (v0 < 0 and not proved[k0] and not validator.motion_valid(P[k0], a, resolution)) or (
                v1 < 0 and not proved[k1] and not validator.motion_valid(b, P[k1 + 1], resolution)):
            continue
        if remember is not None:  # inherited pieces keep their proof for the caller's re-check
            if v0 < 0 and proved[k0]:
                remember(P[k0], P[k0 + 1], P[k0], a)
            if v1 < 0 and proved[k1]:
                remember(P[k1], P[k1 + 1], b, P[k1 + 1])
        head = P[:v0 + 1] if v0 >= 0 else np.vstack([P[:k0 + 1], a[None]])
        tail = P[v1:] if v1 >= 0 else np.vstack([b[None], P[k1 + 1:]])
        proved = ((proved[:v0] if v0 >= 0 else proved[:k0] + [exact]) + [exact]
                  + (proved[v1:] if v1 >= 0 else [exact] + proved[k1 + 1:]))
        P = np.vstack([head, tail])
        cum = np.concatenate([[0.0], np.cumsum(space.distance(P[:-1], P[1:]))])
        accepted += 1
    return P, accepted, attempts, False


def simplify_path(
    validator: StateValidator,
    space: JointSpace,
    path: np.ndarray,
    max_time: float = 0.5,
    seed: int = 0,
    resolution: float | None = None,
    config: SimplifyConfig | None = None,
) -> Simplified:
    """Shorten an ``(N, dof)`` path, reproducibly for ``seed`` (module docstring); the endpoints are
    kept exactly.

    ``resolution``: every motion the result keeps is checked at it (None:
    :func:`pdmp.planners.common.fine_resolution`, certified with a collision checker -- the re-check of
    :func:`pdmp.planners.common.finish`, so that check does not throw the result away). ``max_time``: the backstop (``Simplified.truncated``)."""
    from .common import fine_resolution
    from .ompl_backend import OMPLSpace, _ompl, seed_ompl

    cfg = config or SimplifyConfig()
    path = np.asarray(path, dtype=float)
    if len(path) <= 2:
        return Simplified(path.copy(), 0, 0, False, 0)
    deadline = time.perf_counter() + float(max_time)
    fine = fine_resolution(validator) if resolution is None else float(resolution)
    rng = np.random.default_rng(seed)
    _, og, _ = _ompl()
    # OMPL's process-wide seed takes effect only before its first random number, and the PathSimplifier
    # makes one: seed it first, as every OMPL user here does (OMPL logs an error for a later seed)
    seed_ompl(seed)
    osp = OMPLSpace(space, validator, fine)
    ps = og.PathSimplifier(osp.si)
    P, shortcuts, attempts, truncated = path.copy(), 0, 0, False
    done = (P, 0, 0)  # the path and counts at the end of the last completed round
    rounds = 0
    # certificates give up at the backstop (UNDECIDED: the shortcut is not taken), so one slow proof
    # cannot hold the answer past it
    limit = getattr(validator, "time_limit", None) if fine == EXACT else None
    with limit(deadline) if callable(limit) else contextlib.nullcontext():
        for _ in range(cfg.rounds):
            before = float(space.distance(P[:-1], P[1:]).sum())
            P, n_ok, n_try, truncated = shortcut(validator, space, P, rng, cfg, fine, deadline)
            shortcuts, attempts = shortcuts + n_ok, attempts + n_try
            if len(P) > 2 and not truncated:
                if time.perf_counter() >= deadline:
                    truncated = True
                else:
                    p = osp.path_from_array(P)
                    ps.collapseCloseVertices(p)
                    P = osp.path_to_array(p)
                    truncated = time.perf_counter() >= deadline  # its proofs may have given up: not a full round
            if truncated:
                break
            rounds += 1
            done = (P, shortcuts, attempts)
            if float(space.distance(P[:-1], P[1:]).sum()) > (1.0 - 1e-3) * before:
                break
    if truncated:
        if rounds:  # the completed rounds' path: it repeats whenever the backstop ends the same round
            P, shortcuts, attempts = done
        log.info("simplification stopped by its %.3g s backstop in round %d: %s", max_time, rounds + 1,
                 "the completed rounds' path is kept" if rounds else "the result may differ for the same seed")
    P[0], P[-1] = path[0], path[-1]
    return Simplified(P, shortcuts, attempts, truncated, rounds)
