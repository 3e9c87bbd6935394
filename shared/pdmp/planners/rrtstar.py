"""RRT* (Karaman & Frazzoli, IJRR 2011) with k-nearest rewiring, anytime, following OMPL's RRTstar.

Each iteration draws ``q_rand`` (the goal itself with probability ``goal_bias`` = 0.05, else a
Sampler sample), steers from the nearest node by at most ``range`` to ``q_new`` and, if that edge is
free, connects ``q_new`` to the neighbour minimising ``c(q_near) + d(q_near, q_new)`` among its
``k = ceil(k_rrg log(n + 1))`` nearest nodes, ``k_rrg = rewire_factor (e + e / dof)`` (OMPL's
k-nearest RRG constant, ``rewire_factor`` 1.1). Neighbours are tried cheapest first and the first
free edge wins (OMPL's delayed collision checking). Then every neighbour ``x`` with
``c(q_new) + d(q_new, x) < c(x)`` is rewired through ``q_new`` (cost changes propagate to its
subtree).

Reaching the goal (OMPL's goal-region semantics with threshold ``range``): every new node within
``range`` of the goal tries the straight edge to it, and the goal node (one node of the tree) takes
the new node as parent whenever that is cheaper. A goal-biased sample is extended towards in
successive ``range`` steps (each a regular RRT* insertion) until reached or trapped, instead of one
step. The planner keeps improving until the budget (or the iteration cap) and records
``(t, best cost)`` at every improvement; ``time_to_solution`` is the first one.

Bidirectional (``bidirectional``, default; RRT*-Connect of Klemm et al. 2015, B-RRT* of Jordan &
Perez 2013): a single tree from the start must find its own way into a goal pocket (a hand deep in
a shelf), which uniform samples almost never open up -- the single tree solved 2 of the 6 jaco and
panda built-in queries in 20 s. Two RRT* trees, rooted at the start and at the goal, take turns as
in RRT-Connect: the active tree makes one RRT* insertion towards the sample (goal bias: the other
root), then the other tree makes RRT* insertions towards the new node until trapped or there
(CONNECT). Every insertion is a full RRT* step (cheapest free parent among the k nearest, then
rewiring), so each tree stays a shortest-path tree from its root; every meeting of the two trees
is kept, and the solution is the cheapest meeting ``c_start(x) + c_goal(x)``, improving as both
trees rewire -- anytime and asymptotically optimal as RRT*.

Direct edge (``try_direct``, default): before either search the straight motion start -> goal is
checked once; when it is free it is returned at once (0 iterations), also by the anytime planner:
a straight segment is the shortest path in joint space, so no later solution could be cheaper.

Goal sets: ``goal`` may be ``(G, dof)`` (a pose goal's IK solutions, :mod:`pdmp.ik`). Invalid goals
are dropped, the direct edges are tried nearest goal first, and the bidirectional goal tree is a
forest with one root of cost 0 per goal. Rewiring keeps each node's cost that of its cheapest way to
any goal through the forest, so the cheapest meeting is the cheapest path found to any goal, and the
anytime search improves over all goals at once. The start tree's goal-biased samples pick a goal
root at random. The path ends at whichever goal that is (``extra.goal_index``, the caller's
row). The single-tree mode plans to the goal nearest the start.

Fine re-check: a new best path is re-checked edge by edge at ``verify_resolution`` (by default
certified, :func:`~pdmp.planners.common.fine_resolution`) before it is accepted; a failing edge is cut
from the tree with its child's subtree (marked dead in the nearest-neighbour structure) and the search goes on. The best
verified path is kept, so later rewiring never invalidates what is returned.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ..space import JointSpace
from ..types import PlanResult, PlanStatus, Sampler, StateValidator, StopSignal
from .common import (
    GOAL_TOL,
    CommonConfig,
    Deadline,
    Goals,
    SampleLog,
    SearchTree,
    check_budget,
    check_goals,
    checks_of,
    draw,
    fine_resolution,
    finish,
    record_sample,
    space_of,
    steer,
    step_range,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RRTStarConfig(CommonConfig):
    """``goal_bias`` 0.05 as OMPL; ``range`` 0.05 x max extent, as our RRT-Connect (OMPL: 0.2; measured
    with uniform samples, 10 seeds x 10 s, first solution: jaco divider median 3.70 -> 0.62 s and 9 ->
    10 of 10 solved, panda lab 1.08 -> 0.15 s, panda cupboard mean 3.63 -> 1.93 s; jaco lab 0.55 ->
    0.80 s, the rest within noise); ``stop_on_first`` ends at the first
    solution (default: anytime, run the whole budget / iteration cap). ``goal_connect``: new nodes
    within ``range`` of the goal try the edge to it; ``max_goal_steps``: cap on the ``range`` steps
    of one goal-biased extension (or one CONNECT). ``bidirectional`` (default): RRT*-Connect, two
    RRT* trees (see the module docstring); False: the classic single tree from the start."""

    range: float | None = None
    range_fraction: float = 0.05
    goal_bias: float = 0.05
    rewire_factor: float = 1.1
    stop_on_first: bool = False
    goal_connect: bool = True
    max_goal_steps: int = 50
    bidirectional: bool = True


class RRTStar:
    """Asymptotically optimal RRT* over the joint-space path length; see the module docstring."""

    name = "rrtstar"

    def __init__(
        self,
        validator: StateValidator,
        sampler: Sampler,
        config: RRTStarConfig | None = None,
        space: JointSpace | None = None,
    ) -> None:
        self.validator = validator
        self.sampler = sampler
        self.config = config or RRTStarConfig()
        self.space = space_of(validator, space)
        self.range = step_range(self.config, self.space)
        d = self.space.dof
        self.k_rrg = self.config.rewire_factor * (math.e + math.e / d)

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float, stop: StopSignal | None = None) -> PlanResult:
        """Plan from ``start`` to ``goal`` (``(dof,)``); anytime within ``budget_s`` seconds, or until
        ``stop`` is set (the best path so far, else CANCELLED)."""
        budget = check_budget(budget_s)
        cfg = self.config
        sp, val = self.space, self.validator
        t0 = time.perf_counter()
        dl = Deadline(t0, budget, stop)
        checks0 = checks_of(val)
        q = check_goals(sp, val, start, goal, planner=self.name)
        if isinstance(q, PlanResult):
            return q
        qs, qg = q.start, q.states[0]
        q0 = np.asarray(start, dtype=float)  # the caller's start, unwrapped from in finish()
        rng = np.random.default_rng(cfg.seed)
        slog = SampleLog(t0, cfg.trace_every_s, cfg.trace_every_n)
        fine = fine_resolution(val, cfg)
        direct = q.direct_path(val, sp, fine, dl) if cfg.try_direct else None
        if direct is not None:
            # The straight edge is the shortest joint-space path there is: nothing left to improve,
            # so even the anytime search stops here (and the trees would never try it).
            t = time.perf_counter() - t0
            result = PlanResult.failure(PlanStatus.TIMEOUT, sp.dof, "", planner=self.name)
            result.planning_time = t
            result.extra.update(nodes=2 if cfg.bidirectional else 1, range=self.range, goal_samples=0, repairs=0,
                                dead_nodes=0, direct=True)
            if cfg.bidirectional:
                result.extra.update(meetings=0, bidirectional=True)
            result.cost_history = [(t, float(sp.distance(direct[0], direct[-1])))]
            return self._conclude(result, direct, t, 0, dl, checks0, slog, q0, q)
        if cfg.bidirectional:
            return self._plan_connect(q, dl, checks0, rng, slog, fine, q0)
        if len(q.states) > 1:  # (qg: the nearest; goal_index then names it)
            log.info("single-tree RRT* plans to the goal nearest the start of a set of %d", len(q.states))
        tr = _Tree(sp, qs)
        best, best_path = math.inf, None
        history: list[tuple[float, float]] = []
        t_first = math.nan
        it = goal_samples = repairs = 0
        while True:
            if dl.over():
                break
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                break
            it += 1
            to_goal = rng.random() < cfg.goal_bias
            if to_goal:
                q_rand, q_valid = qg, True
                goal_samples += 1
            else:
                q_rand, src = draw(self.sampler, sp)
                q_valid = record_sample(slog, cfg, val, src, q_rand)
            # One range step (a uniform sample) or successive steps up to the goal (goal bias).
            for _ in range(cfg.max_goal_steps if to_goal else 1):
                new, reached = self._extend(tr, q_rand, q_valid, qg)
                if new < 0 or reached or dl.over():
                    break
            if tr.goal >= 0 and tr.cost[tr.goal] < best - 1e-12:
                if not tr.verify_chain(tr.goal, val, fine):
                    repairs += 1
                    continue
                best = float(tr.cost[tr.goal])
                best_path = tr.nn.points[tr.chain(tr.goal)[::-1]].copy()
                t = time.perf_counter() - t0
                if math.isnan(t_first):
                    t_first = t
                history.append((t, best))
                if cfg.stop_on_first:
                    break
        t = time.perf_counter() - t0
        result = PlanResult.failure(PlanStatus.TIMEOUT, sp.dof, "", planner=self.name)
        result.iterations = it
        result.planning_time = t
        result.extra.update(nodes=tr.nn.n, range=self.range, goal_samples=goal_samples, repairs=repairs,
                            dead_nodes=tr.nn.n_dead, direct=False)
        result.cost_history = history
        return self._conclude(result, best_path, t_first, it, dl, checks0, slog, q0, q)

    def _plan_connect(self, q: Goals, dl: Deadline, checks0, rng, slog, fine, q0) -> PlanResult:
        """The bidirectional search (RRT*-Connect); see the module docstring. A goal set makes the goal
        tree a forest, one root (cost 0) per goal."""
        cfg, sp, val = self.config, self.space, self.validator
        t0 = dl.t0
        trees = (_Tree(sp, q.start), _Tree(sp, q.states[0]))
        for g in q.states[1:]:
            trees[1].add_root(g)
        roots = (1, len(q.states))
        meets: list[tuple[int, int]] = []  # (start-tree node, goal-tree node) at the same configuration
        best, best_path = math.inf, None
        history: list[tuple[float, float]] = []
        t_first = math.nan
        it = goal_samples = repairs = 0
        active = 0
        while True:
            if dl.over():
                break
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                break
            it += 1
            a, b = trees[active], trees[1 - active]
            b_roots = roots[1 - active]
            a_is_start = active == 0
            active = 1 - active
            if rng.random() < cfg.goal_bias:
                r = 0 if b_roots == 1 else int(rng.integers(b_roots))  # one goal: the old random stream
                q_rand, q_valid = b.nn.points[r], True  # a root of the other tree
                goal_samples += 1
            else:
                q_rand, src = draw(self.sampler, sp)
                q_valid = record_sample(slog, cfg, val, src, q_rand)
            new, _ = self._extend(a, q_rand, q_valid, None)
            if new < 0:
                continue
            q_new = a.nn.points[new].copy()
            for _ in range(cfg.max_goal_steps):  # CONNECT: RRT* insertions of b towards q_new
                k, reached = self._extend(b, q_new, True, None)
                if k < 0 or reached or dl.over():
                    break
            if k >= 0 and reached:
                meets.append((new, k) if a_is_start else (k, new))
            # The cheapest meeting, fine-checked before it counts (failing edges leave their tree).
            while meets:
                ts, tg = trees
                meets = [(i, j) for i, j in meets if ts.nn.alive(i) and tg.nn.alive(j)]
                if not meets:
                    break
                c = [ts.cost[i] + tg.cost[j] for i, j in meets]
                m = int(np.argmin(c))
                if c[m] >= best - 1e-12:
                    break
                i, j = meets[m]
                if not (ts.verify_chain(i, val, fine) and tg.verify_chain(j, val, fine)):
                    repairs += 1
                    continue
                best = float(c[m])
                best_path = np.concatenate([ts.nn.points[ts.chain(i)[::-1]], tg.nn.points[tg.chain(j)[1:]]])
                t = time.perf_counter() - t0
                if math.isnan(t_first):
                    t_first = t
                history.append((t, best))
                break
            if best_path is not None and cfg.stop_on_first:
                break
        t = time.perf_counter() - t0
        result = PlanResult.failure(PlanStatus.TIMEOUT, sp.dof, "", planner=self.name)
        result.iterations = it
        result.planning_time = t
        result.extra.update(nodes=trees[0].nn.n + trees[1].nn.n, range=self.range, goal_samples=goal_samples,
                            repairs=repairs, dead_nodes=trees[0].nn.n_dead + trees[1].nn.n_dead,
                            meetings=len(meets), bidirectional=True, direct=False)
        result.cost_history = history
        return self._conclude(result, best_path, t_first, it, dl, checks0, slog, q0, q)

    def _conclude(self, result: PlanResult, best_path, t_first: float, it: int, dl: Deadline, checks0: int,
                  slog: SampleLog, start: np.ndarray, q: Goals) -> PlanResult:
        """Fill the outcome shared by both modes (solved, or why not) and run the common final step
        (``start``: the caller's start as given; ``dl``: the call's deadline, from when ``plan()`` began;
        ``q``: the query's goals, for ``extra.goals`` / ``goal_index``)."""
        cfg = self.config
        q.note(result, self.space, best_path)
        if best_path is not None:
            result.path = best_path
            result.status = PlanStatus.SOLVED
            result.time_to_solution = t_first
            result.message = "solved"
        elif cfg.max_iterations is not None and it >= cfg.max_iterations:
            result.message = f"no solution within the iteration cap of {cfg.max_iterations}"
        else:
            result.message = f"no solution within the budget of {dl.budget:g} s"
        return finish(result, self.validator, self.space, cfg, checks0, slog, start=start, t0=dl.t0, deadline=dl)

    def _extend(self, tr: _Tree, q_rand: np.ndarray, q_valid: bool | None, qg: np.ndarray | None
                ) -> tuple[int, bool]:
        """One RRT* insertion towards ``q_rand``: steer from the nearest node by at most ``range``,
        choose the cheapest free parent among the k nearest, rewire them, then try the goal edge
        (``qg`` None: no goal region, the bidirectional trees).

        Returns ``(new node or -1 when trapped, q_rand reached)``; when ``q_rand`` is a node already,
        ``(that node, True)``.
        """
        sp, val = self.space, self.validator
        i_near, d = tr.nn.nearest(q_rand)
        if d < 1e-12:
            return i_near, True
        q_new, reached = steer(sp, tr.nn.points[i_near], q_rand, d, self.range)
        ok = q_valid if (reached and q_valid is not None) else val.is_valid(q_new)
        if not ok or not val.motion_valid(tr.nn.points[i_near], q_new):
            return -1, False
        k = int(math.ceil(self.k_rrg * math.log(tr.nn.n - tr.nn.n_dead + 1)))
        nbrs, dists = tr.nn.k_nearest(q_new, k)
        costs = tr.cost[nbrs] + dists
        order = np.argsort(costs, kind="stable")
        edge_ok: dict[int, bool] = {i_near: True}
        best_parent = i_near
        best_c = float(tr.cost[i_near]) + float(sp.distance(tr.nn.points[i_near], q_new))
        for j in order:
            nb = int(nbrs[j])
            if costs[j] >= best_c:
                break  # the nearest node's edge is free already; nothing cheaper remains
            okj = val.motion_valid(tr.nn.points[nb], q_new)
            edge_ok[nb] = okj
            if okj:
                best_parent, best_c = nb, float(costs[j])
                break
        new = tr.add(q_new, best_parent, best_c)
        if qg is not None and float(sp.distance(q_new, qg)) < GOAL_TOL and tr.goal < 0:
            tr.goal = new
        # Rewire: neighbours reached more cheaply through q_new.
        for j in range(len(nbrs)):
            nb = int(nbrs[j])
            if nb == best_parent:
                continue
            c_via = best_c + float(dists[j])
            if c_via >= tr.cost[nb] - 1e-12:
                continue
            okj = edge_ok.get(nb)
            if okj is None:
                okj = val.motion_valid(q_new, tr.nn.points[nb])
            if okj:
                tr.reparent(nb, new, c_via)
        # Goal region of radius range: link the goal through q_new when that is cheaper.
        if self.config.goal_connect and qg is not None and tr.goal != new:
            dg = float(sp.distance(q_new, qg))
            if dg <= self.range and best_c + dg < (tr.cost[tr.goal] if tr.goal >= 0 else math.inf) - 1e-12:
                if val.motion_valid(q_new, qg):
                    if tr.goal < 0:
                        tr.goal = tr.add(qg, new, best_c + dg)
                    else:
                        tr.reparent(tr.goal, new, best_c + dg)
        return new, reached


class _Tree(SearchTree):
    """The RRT* tree: nodes in a :class:`NearestNeighbors` (dead ones cut off), parents, children,
    costs from the start, the goal node (-1: none) and the edges verified at the fine resolution."""

    def __init__(self, space: JointSpace, root: np.ndarray) -> None:
        super().__init__(space, root)
        self.cost = np.zeros(1024)
        self.goal = -1

    def add(self, q: np.ndarray, parent: int, c: float) -> int:
        new = super().add(q, parent)
        if new == len(self.cost):
            self.cost = np.concatenate([self.cost, np.zeros_like(self.cost)])
        self.cost[new] = c
        return new

    def add_root(self, q: np.ndarray) -> int:
        """Another root at cost 0 (the goal tree of a goal set is a forest); rewiring never moves a
        root, as no path to it costs less than 0."""
        new = super().add_root(q)
        if new == len(self.cost):
            self.cost = np.concatenate([self.cost, np.zeros_like(self.cost)])
        self.cost[new] = 0.0
        return new

    def reparent(self, x: int, p: int, c: float) -> None:
        """Make ``p`` the parent of ``x`` at cost ``c``; the change propagates through x's subtree."""
        self.children[self.parent[x]].remove(x)
        self.parent[x] = p
        self.children[p].append(x)
        delta = c - self.cost[x]
        stack = [x]
        while stack:
            y = stack.pop()
            self.cost[y] += delta
            stack.extend(self.children[y])

    def _detached(self, dead: list[int]) -> None:
        if self.goal in dead:  # the goal node went with a cut subtree
            self.goal = -1
