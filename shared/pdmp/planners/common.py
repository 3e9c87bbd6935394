"""Shared machinery of the planners: nearest neighbours, query validation, sample bookkeeping, paths.

Nearest neighbours use a growing ``(capacity, dof)`` numpy array and one vectorised distance pass
per query (``O(n dof)`` in C, ~0.1 ms at 1e4 nodes, fast up to ~1e5), with the short way round on
continuous joints: by default the Euclidean metric of :meth:`pdmp.space.JointSpace.distance`, or
(``metric="l1"``) the sum of per-joint distances, which is the metric of OMPL's compound state space
(one ``SO2StateSpace`` / ``RealVectorStateSpace(1)`` per joint, as for the Jaco).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigurationError, PlanningError
from ..space import TWO_PI, JointSpace
from ..types import EXACT, PlanResult, PlanStatus, SampleSource, StateValidator, StopSignal

log = logging.getLogger(__name__)

GOAL_TOL = 1e-9  # a node this close to the goal (joint-space distance) is the goal
METRICS = ("l2", "l1")


def check_metric(metric: str) -> str:
    """``metric`` if it is one of :data:`METRICS`, else a :class:`ConfigurationError`."""
    if metric not in METRICS:
        raise ConfigurationError(f"metric must be one of {', '.join(METRICS)}, got {metric!r}")
    return metric


def max_extent(space: JointSpace) -> float:
    """Largest distance between two configurations: the norm of the per-joint extents (pi on wrapped
    joints, the farthest two angles are apart the short way round)."""
    ext = np.where(space.continuous, np.pi, space.extent)
    return float(np.linalg.norm(ext))


def step_range(config, space: JointSpace) -> float:
    """An RRT planner's extension step: ``config.range``, else ``config.range_fraction`` x
    :func:`max_extent` (what the OMPL baselines are given so that both step alike)."""
    return float(config.range or config.range_fraction * max_extent(space))


def space_of(validator: StateValidator, space: JointSpace | None) -> JointSpace:
    """The planning space: given explicitly, or the validator's ``space`` attribute."""
    if space is not None:
        return space
    sp = getattr(validator, "space", None)
    if not isinstance(sp, JointSpace):
        raise PlanningError("planner needs a JointSpace: pass space=... or use a validator with a .space")
    return sp


def validator_resolution(validator: StateValidator, default: float = 0.05) -> float:
    """The validator's motion resolution (``config.resolution`` or ``resolution``), else ``default``."""
    cfg = getattr(validator, "config", None)
    res = getattr(cfg, "resolution", None) or getattr(validator, "resolution", None)
    return float(res) if res else default


def fine_resolution(validator: StateValidator, config: CommonConfig | None = None) -> float:
    """Resolution of the re-check every returned edge passes (``motion_valid(a, b, resolution=...)``).

    ``config.verify_resolution`` when set; else ``EXACT`` (0: certified free over the whole motion,
    :mod:`pdmp.certify`) for a validator that certifies motions (``certifies_motions``), and the
    validator's resolution / 5 for any other. An explicit ``EXACT`` for a validator that cannot
    certify raises ConfigurationError."""
    res = None if config is None else config.verify_resolution
    can = bool(getattr(validator, "certifies_motions", False))
    if res is not None:
        if float(res) == EXACT and not can:
            raise ConfigurationError(
                "verify_resolution=0 asks for certified edges, which this validator cannot give; "
                "give a positive resolution (rad) or None")
        return float(res)
    return EXACT if can else validator_resolution(validator) / 5.0


def checks_of(validator: StateValidator) -> int:
    """The validator's cumulative ``checks`` counter (0 when it has none)."""
    return int(getattr(validator, "checks", 0))


class NearestNeighbors:
    """Growing set of configurations with (wrapped) nearest-neighbour queries.

    ``metric``: ``"l2"`` (Euclidean, :meth:`pdmp.space.JointSpace.distance`) or ``"l1"`` (sum of the
    per-joint distances ``sum_j |d_j|``, OMPL's compound-space metric).

    Points live in ``points`` ``(n, dof)``; indices are insertion order and never change. A point can
    be marked dead (:meth:`kill`): it keeps its index but is never returned by :meth:`nearest` /
    :meth:`k_nearest` again (how the trees drop a subtree whose edge failed the fine re-check).

    **Structure.** A scan costs ``O(n)`` per query (measured on this 2-core VM, 6 joints: 25 us at 300
    points, 50 us at 1,000, 110 us at 3,000, 300-390 us at 10,000), so the long anytime searches (RRT*
    over a 20 s budget grows past 10^4 nodes) slow down as they grow. From ``TREE_MIN`` points, the
    points ``[0, built)`` are held in one static kd-tree (scipy's ``cKDTree``, periodic on continuous
    joints: its ``boxsize`` gives the short way round, and the points are shifted from ``[-pi, pi)``
    to ``[0, 2 pi)``), the newer ones ``[built, n)`` in a tail that is scanned. The tree is rebuilt
    over all points when the tail outgrows ``max(TAIL, n / 8)`` (``O(log n)`` amortised per point)
    and after a :meth:`kill` (rare: a repair). A query takes the nearer of the tree's answer and the
    tail's, and the distance it returns is computed by the formula of :meth:`distances` (the tree
    only picks the candidate), so the answer does not depend on where a point is held, up to ties
    within rounding (~1e-15). Below ``TREE_MIN`` every query is a scan: a ``cKDTree`` query costs
    30-60 us in 6-7 dimensions at any size, so the tree only pays for thousands of points.
    """

    TAIL = 512  # the tail's least size before a rebuild
    TREE_MIN = 4096  # points before the first tree: below, a scan is faster (scipy's query costs ~30 us in 6-7 D)
    K_TREE_MIN = 8192  # k_nearest uses the tree from here (k candidates cost more to merge)

    def __init__(self, space: JointSpace, capacity: int = 1024, metric: str = "l2") -> None:
        self.space = space
        self.metric = check_metric(metric)
        self._Q = np.empty((max(16, capacity), space.dof))
        self._dead = np.zeros(self._Q.shape[0], dtype=bool)
        self.n = 0
        self.n_dead = 0
        self._cont = np.flatnonzero(space.continuous)
        self._p = 1 if self.metric == "l1" else 2
        self._box = np.where(space.continuous, TWO_PI, 0.0)  # cKDTree: 0 = not periodic
        self._period = np.where(space.continuous, TWO_PI, np.inf)
        self._tree = None  # cKDTree over the alive points of [0, _built)
        self._tree_idx = np.zeros(0, dtype=int)  # tree row -> point index
        self._built = 0

    def _grow_to(self, need: int) -> None:
        cap = self._Q.shape[0]
        if need <= cap:
            return
        while cap < need:
            cap *= 2
        grown = np.empty((cap, self.space.dof))
        grown[: self.n] = self._Q[: self.n]
        dead = np.zeros(cap, dtype=bool)
        dead[: self.n] = self._dead[: self.n]
        self._Q, self._dead = grown, dead

    def kill(self, idx) -> None:
        """Mark the points ``idx`` (int or int array) dead: excluded from every later query."""
        idx = np.atleast_1d(np.asarray(idx, dtype=int))
        fresh = idx[~self._dead[idx]]
        self._dead[fresh] = True
        self.n_dead += len(np.unique(fresh))
        if self._tree is not None and (fresh < self._built).any():
            self._build()

    def alive(self, i: int) -> bool:
        return not bool(self._dead[i])

    @property
    def points(self) -> np.ndarray:
        return self._Q[: self.n]

    def __len__(self) -> int:
        return self.n

    def add(self, q: np.ndarray) -> int:
        self._grow_to(self.n + 1)
        self._Q[self.n] = self.space.normalize(q) if len(self._cont) else q
        self.n += 1
        if self.n >= self.TREE_MIN and self.n - self._built > max(self.TAIL, self.n // 8):
            self._build()
        return self.n - 1

    def add_batch(self, Q: np.ndarray) -> np.ndarray:
        """Add ``(B, dof)``; returns their ``(B,)`` indices."""
        Q = np.atleast_2d(Q)
        need = self.n + len(Q)
        self._grow_to(need)
        self._Q[self.n : need] = self.space.normalize(Q) if len(self._cont) else Q
        idx = np.arange(self.n, need)
        self.n = need
        if self.n >= self.TREE_MIN and self.n - self._built > max(self.TAIL, self.n // 8):
            self._build()
        return idx

    def _kd(self, Q: np.ndarray) -> np.ndarray:
        """Points ``(..., dof)`` (wrapped) in the tree's coordinates: continuous joints in ``[0, 2 pi)``."""
        K = np.array(Q, dtype=float)
        if len(self._cont):
            c = K[..., self._cont] + np.pi
            c[c >= TWO_PI] = 0.0  # a guard: cKDTree rejects 2 pi (wrapped angles + pi stay below it); 0 is the same angle
            c[c < 0.0] = 0.0
            K[..., self._cont] = c
        return K

    def _build(self) -> None:
        """(Re)build the tree over every alive point: the tail becomes empty."""
        from scipy.spatial import cKDTree

        self._built = self.n
        alive = np.flatnonzero(~self._dead[: self.n])
        self._tree_idx = alive
        self._tree = cKDTree(self._kd(self._Q[alive]), boxsize=self._box) if len(alive) else None

    def distances(self, q: np.ndarray, upto: int | None = None, start: int = 0) -> np.ndarray:
        """``(m - start,)`` distances from ``q`` to the points ``[start, m)``, ``m = upto`` (default all);
        inf for dead ones. A scan (what every query is measured against)."""
        m = self.n if upto is None else upto
        return self._scan(self.space.normalize(q) if len(self._cont) else q, self._Q[start:m], self._dead[start:m])

    def _scan(self, q: np.ndarray, Q: np.ndarray, dead: np.ndarray) -> np.ndarray:
        """Distances ``(len(Q),)`` from the wrapped ``q`` to the stored rows ``Q``; inf where ``dead``."""
        A = np.abs(Q - q)
        if len(self._cont):
            # stored points and q are wrapped, so |difference| <= 2 pi: the short way is min(a, 2 pi - a);
            # the period is inf on bounded joints, where this keeps a
            A = np.minimum(A, self._period - A)
        d = A.sum(axis=1) if self.metric == "l1" else np.sqrt(np.einsum("ij,ij->i", A, A))
        if self.n_dead:
            d[dead] = np.inf
        return d

    def nearest(self, q: np.ndarray) -> tuple[int, float]:
        """The nearest alive point: ``(index, distance)``."""
        qn = self.space.normalize(q) if len(self._cont) else q
        if self._tree is None:
            d = self._scan(qn, self._Q[: self.n], self._dead[: self.n])
            i = int(np.argmin(d))
            return i, float(d[i])
        row = int(self._tree.query(self._kd(qn), k=1, p=self._p)[1])
        i = int(self._tree_idx[row])
        di = float(self._scan(qn, self._Q[i : i + 1], self._dead[i : i + 1])[0])
        if self.n > self._built:
            d = self._scan(qn, self._Q[self._built : self.n], self._dead[self._built : self.n])
            j = int(np.argmin(d))
            if d[j] < di or (d[j] == di and self._built + j < i):
                return self._built + j, float(d[j])
        return i, di

    def k_nearest(self, q: np.ndarray, k: int, upto: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest alive points among the first ``upto`` (default all), ascending distance:
        ``(idx (k,), dist (k,))``."""
        if self._tree is None or self.n < self.K_TREE_MIN or (upto is not None and upto < self.n):
            d = self.distances(q, upto)
            k = min(k, len(d) - (int(self._dead[: len(d)].sum()) if self.n_dead else 0))
            if k <= 0:
                return np.zeros(0, dtype=int), np.zeros(0)
            if k < len(d):
                idx = np.argpartition(d, k - 1)[:k]
            else:
                idx = np.arange(len(d))
            idx = idx[np.argsort(d[idx], kind="stable")]
            return idx, d[idx]
        k = min(int(k), self.n - self.n_dead)
        if k <= 0:
            return np.zeros(0, dtype=int), np.zeros(0)
        qn = self.space.normalize(q) if len(self._cont) else q
        kt = min(k, self._tree.n)
        rows = np.atleast_1d(self._tree.query(self._kd(qn), k=kt, p=self._p)[1])
        cand = [self._tree_idx[rows]]
        if self.n > self._built:
            d = self._scan(qn, self._Q[self._built : self.n], self._dead[self._built : self.n])
            kk = min(k, len(d))
            cand.append(self._built + (np.argpartition(d, kk - 1)[:kk] if kk < len(d) else np.arange(len(d))))
        cand = np.unique(np.concatenate(cand))
        dist = self._scan(qn, self._Q[cand], self._dead[cand])
        order = np.lexsort((cand, dist))[:k]  # ascending distance, ties to the lower index
        order = order[np.isfinite(dist[order])]
        return cand[order], dist[order]


class SearchTree:
    """A tree over a :class:`NearestNeighbors`: parents, children, and the edges ``(parent, child)``
    already verified at the fine resolution. Cutting a node (:meth:`detach`) marks its whole subtree
    dead in the nearest-neighbour structure, so a search can drop an edge that failed the dense
    re-check and go on. Shared by RRT-Connect and RRT* (which adds costs and rewiring)."""

    def __init__(self, space: JointSpace, root: np.ndarray, metric: str = "l2") -> None:
        self.nn = NearestNeighbors(space, metric=metric)
        self.nn.add(root)
        self.parent: list[int] = [-1]
        self.children: list[list[int]] = [[]]
        self.fine_ok: set[tuple[int, int]] = set()

    def add(self, q: np.ndarray, parent: int) -> int:
        j = self.nn.add(q)
        self.parent.append(parent)
        self.children.append([])
        self.children[parent].append(j)
        return j

    def add_root(self, q: np.ndarray) -> int:
        """Another root (a tree grown from a goal set is a forest): a node without a parent."""
        j = self.nn.add(q)
        self.parent.append(-1)
        self.children.append([])
        return j

    def chain(self, i: int) -> list[int]:
        """Node indices from ``i`` up to the root."""
        idx = []
        while i >= 0:
            idx.append(i)
            i = self.parent[i]
        return idx

    def detach(self, i: int) -> int:
        """Cut node ``i`` (not the root) and its whole subtree from the tree; returns how many died."""
        self.children[self.parent[i]].remove(i)
        dead, stack = [], [i]
        while stack:
            x = stack.pop()
            dead.append(x)
            stack.extend(self.children[x])
            self.children[x] = []
        self.nn.kill(dead)
        self._detached(dead)
        return len(dead)

    def _detached(self, dead: list[int]) -> None:
        """Hook: ``dead`` nodes were just cut (subclasses drop what refers to them)."""

    def verify_chain(self, i: int, validator: StateValidator, fine: float) -> bool:
        """Fine-check the edges from the root to node ``i``; the first failing edge is cut with its
        child's subtree (:meth:`detach`) and False returned. Edges are remembered by ``(parent,
        child)``, so a rewired node's new edge is checked again."""
        for child in reversed(self.chain(i)[:-1]):
            key = (self.parent[child], child)
            if key in self.fine_ok:
                continue
            if not validator.motion_valid(self.nn.points[key[0]], self.nn.points[child], resolution=fine):
                self.detach(child)
                return False
            self.fine_ok.add(key)
        return True

def steer(space: JointSpace, q_from: np.ndarray, q_to: np.ndarray, d: float, max_step: float
          ) -> tuple[np.ndarray, bool]:
    """Move from ``q_from`` towards ``q_to`` by at most ``max_step`` (distance ``d`` between them).

    The step is measured in whatever metric ``d`` was: ``q_from + (max_step / d) (q_to - q_from)``.

    Returns ``(q_new, reached)``; ``reached`` when ``q_new`` is ``q_to`` itself.
    """
    if d <= max_step:
        return np.array(q_to, dtype=float), True
    return space.normalize(q_from + (max_step / d) * space.difference(q_from, q_to)), False


def path_cost(space: JointSpace, path: np.ndarray) -> float:
    """Joint-space length ``sum_i d(q_i, q_{i+1})`` of an ``(N, dof)`` path."""
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return 0.0
    return float(space.distance(path[:-1], path[1:]).sum())


def collision_message(validator: StateValidator, q: np.ndarray, what: str) -> str:
    """``'<what> in collision: a vs b'`` using ``first_collision`` when the validator has it."""
    fc = getattr(validator, "first_collision", None)
    if callable(fc):
        try:
            pair = fc(q)
        except Exception as exc:  # a diagnostic must never mask the status
            log.debug("first_collision failed: %s", exc)
            pair = None
        if pair:
            margin = getattr(getattr(validator, "config", None), "margin", 0.0)
            padded = margin and pair[1] in getattr(validator, "obstacle_names", ())  # self-collision is not padded
            close = f" (closer than the {margin:g} m margin, or touching)" if padded else ""
            return f"{what} in collision: {pair[0]} vs {pair[1]}{close}"
    return f"{what} is invalid (in collision or outside the validator's limits)"


def check_query(
    space: JointSpace, validator: StateValidator, start: object, goal: object, planner: str | None = None
) -> tuple[np.ndarray, np.ndarray] | PlanResult:
    """Validate a query: lengths, finiteness, limits (naming the joint) and collisions (naming the pair).

    Returns ``(start, goal)`` as float64 ``(dof,)`` arrays, or a failed :class:`PlanResult` with status
    INVALID_START / INVALID_GOAL. With ``planner`` given, the failure carries that planner's name and
    the validity checks this query check spent.
    """
    _new_query(validator)
    checks0 = checks_of(validator)
    out = []
    for what, q, status in (("start", start, PlanStatus.INVALID_START), ("goal", goal, PlanStatus.INVALID_GOAL)):
        arr = _check_state(space, validator, q, what, status, planner, checks0)
        if isinstance(arr, PlanResult):
            return arr
        out.append(arr)
    return out[0], out[1]


def _new_query(validator: StateValidator) -> None:
    """A query starts with no remembered proofs (:meth:`pdmp.collision.CollisionChecker.clear_proofs`),
    so its checks and its time do not depend on the queries the validator served before."""
    clear = getattr(validator, "clear_proofs", None)
    if callable(clear):
        clear()


def _check_state(space: JointSpace, validator: StateValidator, q: object, what: str, status: PlanStatus,
                 planner: str | None, checks0: int) -> np.ndarray | PlanResult:
    """One query state as ``(dof,)`` float64, or the failed result naming the joint or the pair."""
    try:
        arr = space.check(q, what)
    except ConfigurationError as exc:
        failure = PlanResult.failure(status, space.dof, str(exc))
    else:
        if validator.is_valid(arr):
            return arr
        failure = PlanResult.failure(status, space.dof, collision_message(validator, arr, what))
    if planner is not None:
        failure.planner = planner
        failure.checks = checks_of(validator) - checks0
    return failure


def check_goal_set(
    space: JointSpace, validator: StateValidator, start: object, goals: np.ndarray, planner: str | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | PlanResult:
    """:func:`check_query` for a goal set ``(G, dof)``, G >= 1: ``(start, valid goals (G', dof), their
    indices (G',))`` with the invalid goals dropped (logged), or the failed result: the start's, or
    ``INVALID_GOAL`` naming every goal's fault when none is valid."""
    _new_query(validator)
    checks0 = checks_of(validator)
    qs = _check_state(space, validator, start, "start", PlanStatus.INVALID_START, planner, checks0)
    if isinstance(qs, PlanResult):
        return qs
    valid, index, faults = [], [], []
    for i, g in enumerate(goals):
        q = _check_state(space, validator, g, f"goal {i}", PlanStatus.INVALID_GOAL, planner, checks0)
        if isinstance(q, PlanResult):
            faults.append(q.message)
            continue
        valid.append(q)
        index.append(i)
    if not valid:
        failure = PlanResult.failure(PlanStatus.INVALID_GOAL, space.dof,
                                     f"none of the {len(goals)} goals is valid: " + "; ".join(faults))
        if planner is not None:
            failure.planner = planner
            failure.checks = checks_of(validator) - checks0
        return failure
    if faults:
        log.info("goal set: %d of %d goals dropped (%s)", len(faults), len(goals), "; ".join(faults))
    return qs, np.array(valid), np.array(index)



@dataclass(frozen=True)
class Goals:
    """A checked query with one goal or a goal set: ``start`` ``(dof,)``; ``states`` ``(G, dof)`` the
    valid goals, nearest the start first; ``index`` ``(G,)`` their rows in the caller's goal set;
    ``given_set`` whether the caller gave a set (a single goal is ``G = 1``)."""

    start: np.ndarray
    states: np.ndarray
    index: np.ndarray
    given_set: bool

    def reached(self, space: JointSpace, q_end: np.ndarray) -> int:
        """The caller's row of the goal that a path ending at ``q_end`` reached."""
        return int(self.index[int(np.argmin(space.distance(q_end, self.states)))])

    def direct_path(self, validator: StateValidator, space: JointSpace, fine: float, deadline: Deadline
                    ) -> np.ndarray | None:
        """:func:`direct_path` from the start to the goals, nearest first: the first free straight edge
        ``(2, dof)``, or None (also once ``deadline`` is over)."""
        for g in self.states:
            path = direct_path(validator, space, self.start, g, fine)
            if path is not None or deadline.over():
                return path
        return None

    def note(self, result: PlanResult, space: JointSpace, path: np.ndarray | None) -> None:
        """Record ``extra.goals`` (how many were valid) and, for a given set and a path,
        ``extra.goal_index`` (the caller's row of the goal the path ends at)."""
        result.extra["goals"] = len(self.states)
        if self.given_set and path is not None and len(path):
            result.extra["goal_index"] = self.reached(space, path[-1])


def check_goals(space: JointSpace, validator: StateValidator, start: object, goal: object,
                planner: str | None = None) -> Goals | PlanResult:
    """:func:`check_query` for a goal ``(dof,)`` or, for a 2-D ``goal``, :func:`check_goal_set`; the
    valid goals come sorted nearest the start first (stable)."""
    try:
        arr = np.asarray(goal, dtype=float)
    except (TypeError, ValueError):  # check_query names what is wrong with it
        arr = None
    if arr is not None and arr.ndim == 2 and len(arr) >= 1:
        q = check_goal_set(space, validator, start, arr, planner=planner)
        if isinstance(q, PlanResult):
            return q
        qs, states, index, given = q[0], q[1], q[2], True
    else:
        q = check_query(space, validator, start, goal, planner=planner)
        if isinstance(q, PlanResult):
            return q
        qs, states, index, given = q[0], q[1][None], np.zeros(1, dtype=int), False
    order = np.argsort(space.distance(qs, states), kind="stable")
    return Goals(qs, states[order], index[order], given)

# how often OMPL's planners (termination in C++ only) come back to look at a stop signal (seconds)
STOP_POLL_S = 0.25


class Deadline:
    """When one ``plan()`` call must end: ``budget`` seconds after ``t0`` (``time.perf_counter()``),
    or as soon as ``stop`` (a :class:`~pdmp.types.StopSignal`; None: never) is set. ``cancelled``:
    the search ended because the stop signal was seen (not a budget that ran out first)."""

    __slots__ = ("t0", "budget", "stop", "cancelled")

    def __init__(self, t0: float, budget: float, stop: StopSignal | None = None) -> None:
        if stop is not None and not callable(getattr(stop, "is_set", None)):
            raise PlanningError(f"stop must have is_set() (e.g. a threading.Event), got {type(stop).__name__}")
        self.t0, self.budget, self.stop = t0, budget, stop
        self.cancelled = False

    def over(self) -> bool:
        """The budget is spent or the stop signal is set."""
        return time.perf_counter() - self.t0 >= self.budget or self.stopped()

    def stopped(self) -> bool:
        """The stop signal is set (remembered in ``cancelled``)."""
        if not self.cancelled and self.stop is not None and self.stop.is_set():
            self.cancelled = True
        return self.cancelled

    def remaining(self) -> float:
        return self.budget - (time.perf_counter() - self.t0)


def check_budget(budget_s: float) -> float:
    """Budgets must be positive finite seconds."""
    try:
        b = float(budget_s)
    except (TypeError, ValueError):
        raise PlanningError(f"budget must be a number of seconds, got {budget_s!r}") from None
    if not (math.isfinite(b) and b > 0):
        raise PlanningError(f"budget must be positive finite seconds, got {budget_s!r}")
    return b


class SampleLog:
    """Counts samples by source and validity; keeps a trace ``(t, cum morphed, cum prior)``.

    The trace gets a point every ``every_s`` seconds of wall time or every ``every_n`` samples,
    whichever comes first (the trace is observation only: it never changes the search).

    A sample recorded with ``valid=None`` and its configuration ``q`` is *deferred*: its validity
    is checked in :meth:`fill`, after the search, in one batch (``is_valid_batch`` of the validator),
    so the feasibility statistics of the paper's Table 1 cost the timed search nothing.
    """

    def __init__(self, t0: float, every_s: float = 0.01, every_n: int = 256) -> None:
        self.t0 = t0
        self.every_s = every_s
        self.every_n = every_n
        self.morphed = self.prior = self.morphed_valid = self.prior_valid = 0
        self.trace: list[tuple[float, int, int]] = []
        self._last_t = t0
        self._last_n = 0
        self._deferred: list[np.ndarray] = []
        self._deferred_src: list[bool] = []  # morphed?

    def record(self, source: SampleSource, valid: bool | None, q: np.ndarray | None = None) -> None:
        morphed = source == SampleSource.MORPHED
        if morphed:
            self.morphed += 1
        else:
            self.prior += 1
        if valid is None and q is not None:
            self._deferred.append(np.array(q, dtype=float))
            self._deferred_src.append(morphed)
        elif morphed:
            self.morphed_valid += bool(valid)
        else:
            self.prior_valid += bool(valid)
        n = self.morphed + self.prior
        if n - self._last_n >= self.every_n:
            self._point()
        elif self.every_s > 0:
            now = time.perf_counter()
            if now - self._last_t >= self.every_s:
                self._point(now)

    def _point(self, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        self.trace.append((now - self.t0, self.morphed, self.prior))
        self._last_t = now
        self._last_n = self.morphed + self.prior

    def fill(self, result: PlanResult, validator: StateValidator | None = None) -> PlanResult:
        """Write the counts into ``result``; deferred samples are checked here by ``validator`` (their
        count goes to ``extra['sample_checks']``, not to ``checks``; their time to ``extra['sample_check_s']``,
        inside ``planning_time``, outside ``time_to_solution``)."""
        if not self.trace or self.trace[-1][1:] != (self.morphed, self.prior):
            self._point()
        if self._deferred and validator is not None:
            Q = np.stack(self._deferred)
            batch = getattr(validator, "is_valid_batch", None)
            t = time.perf_counter()
            ok = np.asarray(batch(Q) if callable(batch) else [validator.is_valid(q) for q in Q], dtype=bool)
            result.extra["sample_check_s"] = time.perf_counter() - t
            src = np.asarray(self._deferred_src, dtype=bool)
            self.morphed_valid += int(ok[src].sum())
            self.prior_valid += int(ok[~src].sum())
            result.extra["sample_checks"] = len(Q)
            self._deferred, self._deferred_src = [], []
        result.samples_morphed = self.morphed
        result.samples_prior = self.prior
        result.samples_morphed_valid = self.morphed_valid
        result.samples_prior_valid = self.prior_valid
        result.sample_trace = list(self.trace)
        return result


def record_sample(slog: SampleLog, config: CommonConfig, validator: StateValidator, source: SampleSource,
                  q: np.ndarray) -> bool | None:
    """Record the drawn sample ``q`` in ``slog``; returns its validity when checked now, else None:
    not recorded (``record_sample_validity`` off) or deferred to after the search
    (``defer_sample_checks``: ``slog`` keeps ``q`` for :meth:`SampleLog.fill`)."""
    if not config.record_sample_validity:
        slog.record(source, None)
        return None
    if config.defer_sample_checks:
        slog.record(source, None, q)
        return None
    valid = validator.is_valid(q)
    slog.record(source, valid)
    return valid


def draw(sampler, space: JointSpace) -> tuple[np.ndarray, SampleSource]:
    """One sample from ``sampler`` as a float64 ``(dof,)`` array (continuous joints wrapped)."""
    q, src = sampler.sample()
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape[0] != space.dof:
        raise PlanningError(f"sampler returned {q.shape[0]} values, the space has {space.dof} joints")
    return space.normalize(q), SampleSource(int(src))


def verify_path(
    validator: StateValidator, space: JointSpace, path: np.ndarray, resolution: float
) -> tuple[bool, str]:
    """Dense re-validation of a path: every waypoint and every segment at ``resolution`` (``EXACT``:
    every segment certified, :func:`fine_resolution`).

    Returns ``(ok, message)``; the message names the first failing waypoint or segment.
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != space.dof or len(path) == 0:
        return False, f"path has shape {path.shape}, expected (N, {space.dof})"
    if not np.isfinite(path).all():
        return False, "path has non-finite values"
    valid = np.asarray(validator.is_valid_batch(path), dtype=bool)
    if not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        return False, f"waypoint {i} of {len(path)} is invalid ({collision_message(validator, path[i], 'waypoint')})"
    certify = resolution == EXACT and bool(getattr(validator, "certifies_motions", False))
    for i in range(len(path) - 1):
        if certify:
            cert = validator.certify_motion(path[i], path[i + 1])
            if not cert.ok:
                return False, f"segment {i}->{i + 1} of {len(path)} is not certified free: {cert.describe()}"
        elif not validator.motion_valid(path[i], path[i + 1], resolution=resolution):
            return False, f"segment {i}->{i + 1} of {len(path)} collides at resolution {resolution:g}"
    return True, ""


@dataclass(frozen=True)
class CommonConfig:
    """Settings every planner of ours shares.

    ``seed``: the planner's own ``numpy.random.Generator`` (goal-bias coin; samples come from the
    Sampler). ``max_iterations``: cap (None: budget only) -- deterministic runs stop on it.
    ``record_sample_validity``: check each drawn sample once so results carry feasible shares by
    source (paper, Table 1). ``defer_sample_checks`` (RRT-Connect and RRT*, whose search only reuses
    a sample's validity when an extension reaches it): check them after the search, in one batch
    (``extra['sample_checks']``, ``extra['sample_check_s']``), so they are outside ``time_to_solution``
    and ``checks`` (``planning_time``, the whole call, includes them); the search is the same. Off:
    each sample is checked when drawn, during the search (before the eighteenth session, always).
    Lazy-PRM*'s search uses that check (a sample found invalid is not inserted), so it checks them
    when drawn either way.
    ``verify_resolution``: re-check of the returned path's edges (None: :func:`fine_resolution`, which
    certifies them with a :class:`~pdmp.collision.CollisionChecker`; a number: states that far apart).
    ``simplify``: shorten the result by seeded shortcuts (:func:`pdmp.planners.simplify.simplify_path`,
    drawing from ``seed``), reproducible like the search; ``simplify_time`` is its wall-time backstop
    (``extra["simplify_truncated"]`` says it fired; the result is then the path of the rounds it let
    finish, ``extra["simplify_rounds"]``, which the seed reproduces unless the backstop ends another
    round -- or the first, whose partial path is kept). With ``simplify_within_budget`` (default) the
    backstop is also what the budget has left after the search, so the answer comes within the
    budget, as MoveIt's ``allowed_planning_time`` bounds a whole request (plus the final re-check,
    whose certificates the search and the shortcuts mostly proved already); a search that spent the
    budget, or was stopped, returns its path unsimplified (``extra["simplify_skipped"]`` says why).
    The simplified path then depends on how long the search took whenever the backstop fires: it is
    reproducible for a seed only where the budget leaves simplification its time.
    Off: simplification may take ``simplify_time`` after the budget (before the eighteenth session,
    always).
    ``try_direct`` (RRT-Connect and RRT*; Lazy-PRM* links the goal itself and the OMPL planners
    and STOMP ignore it): before searching, check the straight motion start -> goal once (at the
    search's resolution, then by the fine re-check) and return ``[start, goal]`` when it is
    free -- the shortest joint-space path, so even an anytime planner is done.
    """

    seed: int = 0
    max_iterations: int | None = None
    record_sample_validity: bool = True
    defer_sample_checks: bool = True
    verify_resolution: float | None = None
    simplify: bool = False
    simplify_time: float = 2.0
    simplify_within_budget: bool = True
    trace_every_s: float = 0.01
    trace_every_n: int = 256
    try_direct: bool = True


def direct_path(validator: StateValidator, space: JointSpace, qs: np.ndarray, qg: np.ndarray, fine: float
                ) -> np.ndarray | None:
    """``[qs, qg]`` ``(2, dof)`` when the straight motion between them is free, else None.

    Checked at the validator's own (search) resolution first -- a blocked edge, the usual case,
    fails cheaply there -- then at ``fine``, the re-check every accepted path passes, so a
    returned edge never fails :func:`verify_path`. ``qs == qg`` (distance 0) needs no motion check.
    Both endpoints are assumed valid (:func:`check_query`)."""
    if float(space.distance(qs, qg)) > 0.0 and not (
            validator.motion_valid(qs, qg) and validator.motion_valid(qs, qg, resolution=fine)):
        return None
    return np.stack([qs, qg]).astype(float)


def simplify_allowance(config: CommonConfig, deadline: Deadline | None) -> tuple[float, str]:
    """``(seconds, why none)``: how long simplification may take after the search --
    ``config.simplify_time``, and with ``simplify_within_budget`` at most what the query's budget has
    left (0 once the stop signal is set: a cancelled query answers with the path it has) -- and, when
    that is no time at all, why (for ``extra['simplify_skipped']``)."""
    t = float(config.simplify_time)
    cancelled = deadline is not None and deadline.cancelled
    if deadline is not None and config.simplify_within_budget:
        t = 0.0 if cancelled else min(t, deadline.remaining())
    if t > 0:
        return t, ""
    if cancelled:
        return t, "the stop signal was set"
    return t, "simplify_time is 0" if config.simplify_time <= 0 else "the search spent the budget"


def finish(
    result: PlanResult,
    validator: StateValidator,
    space: JointSpace,
    config: CommonConfig,
    checks0: int,
    slog: SampleLog | None,
    start: np.ndarray | None = None,
    t0: float | None = None,
    deadline: Deadline | None = None,
) -> PlanResult:
    """Common epilogue: optional simplification (dropped when the simplified path fails the fine
    re-check while the planner's own path passes), the fine re-check of every waypoint and edge
    (:func:`fine_resolution`: certified edges by default; SOLVED only if it passes; recorded as
    ``extra['verify_resolution']``, 0 for certified),
    cost, checks and sample counts. ``checks`` counts the search only; the checks of simplification
    and re-validation go to ``extra['post_checks']``.

    Then, on the verified path (validation and cost are on the planner's wrapped waypoints), the
    continuous joints are unwrapped from ``start``, the caller's start as given (``(dof,)``; None:
    the path's own first waypoint), by :meth:`pdmp.space.JointSpace.unwrap_path`. ``t0``: the
    ``time.perf_counter()`` at which ``plan()`` began; ``planning_time`` becomes the wall time from
    it to the end of this epilogue (None: left as the planner set it). ``extra['search_time']``
    keeps the planner's own figure (the search alone). ``deadline``: a query without a path whose
    stop signal was set ends CANCELLED (a path found before the signal is still returned)."""
    result.checks = checks_of(validator) - checks0
    if deadline is not None and deadline.cancelled and result.status is PlanStatus.TIMEOUT:
        result.status = PlanStatus.CANCELLED
        result.message = f"cancelled after {time.perf_counter() - deadline.t0:.2f} s: the stop signal was set"
    if result.status is PlanStatus.SOLVED:
        raw = result.path
        res = fine_resolution(validator, config)
        result.extra["verify_resolution"] = res
        max_time, skipped = simplify_allowance(config, deadline)
        if config.simplify and len(result.path) > 2 and max_time <= 0:
            result.extra["simplify_skipped"] = skipped
        elif config.simplify and len(result.path) > 2:
            from .simplify import simplify_path

            try:
                simplified = simplify_path(validator, space, result.path, max_time=max_time,
                                           seed=config.seed, resolution=res)
            except Exception as exc:
                log.warning("simplification failed (%s); keeping the raw path", exc)
            else:
                result.extra["cost_unsimplified"] = path_cost(space, result.path)
                result.extra["simplify_shortcuts"] = simplified.shortcuts
                result.extra["simplify_truncated"] = simplified.truncated
                result.extra["simplify_rounds"] = simplified.rounds
                result.path = simplified.path
        ok, msg = verify_path(validator, space, result.path, res)
        if not ok and result.path is not raw:
            # a safety net (the shortcuts were checked at res): fall back to the planner's own path
            log.info("simplified path failed the fine re-check (%s); keeping the raw path", msg)
            result.extra["simplified_rejected"] = msg
            result.path = raw
            ok, msg = verify_path(validator, space, result.path, res)
        if ok:
            result.cost = path_cost(space, result.path)
            # after validation: a controller interpolating the waypoints as numbers must follow the
            # short-way segments just checked, not jump 2 pi at the seam of a continuous joint
            path = np.asarray(result.path, dtype=float)
            result.path = space.unwrap_path(path, path[0] if start is None else start)
        else:
            result.extra["unverified_path"] = np.asarray(result.path).tolist()
            result.status = PlanStatus.ERROR
            result.message = f"path failed the fine re-check: {msg}"
            result.path = np.zeros((0, space.dof))
            result.cost = float("inf")
    result.extra["post_checks"] = checks_of(validator) - checks0 - result.checks
    if slog is not None:
        slog.fill(result, validator)
    if t0 is not None:
        result.extra["search_time"] = result.planning_time
        result.planning_time = time.perf_counter() - t0
    return result
