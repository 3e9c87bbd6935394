"""RRT-Connect (Kuffner & LaValle, ICRA 2000), following OMPL's ``geometric::RRTConnect``.

Two trees, rooted at the start and at the goal, take turns: the active tree grows one step of at
most ``range`` towards a random sample (EXTEND); if it advanced, the other tree greedily grows
towards the new node (CONNECT: repeated EXTEND until it is trapped or reaches it). Reaching it
joins the trees and the path is read off both. ``range`` defaults to ``0.05 x`` the space's
maximum extent (0.52 rad for the Jaco, 0.65 rad for the Panda), a quarter of OMPL's ``0.2 x``: an
arm in a shelf or behind a divider needs short steps, and most 2.1-2.6 rad steps from a tree node
collide. Measured (uniform samples, 10 seeds x 10 s; MotionBenchMaker 1 seed x 10 s per problem):
median time to solution 0.2 -> 0.05 on jaco divider 2.54 -> 0.51 s, jaco lab 0.95 -> 0.45 s, panda
cupboard 2.43 -> 0.29 s, panda lab 0.60 -> 0.09 s; slower on jaco cupboard (0.31 -> 0.49 s) and
panda divider (0.08 -> 0.14 s); bookshelf_small 100 / 100 problems solved (0.2: 94-95 / 100 in
earlier runs, 12 of 24 runs on its 8 hardest problems against 24 of 24), box and table_pick all
valid problems with lower medians (0.051 -> 0.036 s, 0.023 -> 0.017 s). Every random sample comes from the injected :class:`pdmp.types.Sampler`, which is
where PDMP plugs in its morphed samples (paper, section 3.3).

``metric`` picks the nearest-neighbour metric, and so the length of a ``range`` step: ``"l2"``
(default, Euclidean) or ``"l1"`` (the sum of per-joint distances, OMPL's metric for a compound space
such as the Jaco's, whose three continuous joints are ``SO2StateSpace`` components). Both take the
same numeric ``range``. Measured (uniform, 20 seeds x 10 s, median time to solution l2 / l1 / OMPL
RRTConnect at the same range): jaco divider 0.33-0.45 / 0.13-0.18 / 0.15-0.16 s, jaco cupboard
0.51 / 0.60 / 0.51 s, jaco lab 0.36 / 0.60 / 0.47 s; panda divider 0.14 / 0.20 s, panda cupboard
0.24 / 0.42 s. So L1 explains OMPL's lead on jaco divider, and is no better elsewhere: L2 stays the
default.

With ``try_direct`` (default) the straight edge start -> goal is checked first and, when free, is
the answer (``[start, goal]``, 0 iterations): the trees never try it and would return a detour.

``goal`` may be a goal *set* ``(G, dof)`` (a pose goal's IK solutions, :mod:`pdmp.ik`): the goal tree is
then a forest with a root at every valid goal (invalid ones are dropped), the direct edges are tried
nearest goal first, and the path ends at whichever goal the trees joined through.

Edges are checked at the validator's resolution while searching. A found path is re-checked edge
by edge by the fine re-check (``verify_resolution``, default certified: :func:`~pdmp.planners.common.fine_resolution`) before it
is returned; an edge that fails there (it clipped a corner between coarse states) is cut from its
tree -- the child's whole subtree is marked dead in the nearest-neighbour structure -- and the
search goes on within the budget, so the planner returns a valid path or a timeout, never a path
that fails re-validation. Verified edges are remembered, so a later path re-checks only new edges.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from ..space import JointSpace
from ..types import PlanResult, PlanStatus, Sampler, StateValidator, StopSignal
from .common import (
    CommonConfig,
    Deadline,
    SampleLog,
    SearchTree,
    check_budget,
    check_goals,
    check_metric,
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

TRAPPED, ADVANCED, REACHED = 0, 1, 2


@dataclass(frozen=True)
class RRTConnectConfig(CommonConfig):
    """``range``: largest extension step (joint-space distance in ``metric``); None = ``range_fraction`` x
    the space's Euclidean max extent (0.05; OMPL's default is 0.2, see the module docstring).
    ``metric``: ``"l2"`` or ``"l1"`` nearest-neighbour metric (see the module docstring)."""

    range: float | None = None
    range_fraction: float = 0.05
    metric: str = "l2"

    def __post_init__(self) -> None:
        check_metric(self.metric)


class _Tree(SearchTree):
    def path_to_root(self, i: int) -> np.ndarray:
        return self.nn.points[self.chain(i)]


class RRTConnect:
    """Bidirectional RRT drawing its samples from ``sampler``; see the module docstring."""

    name = "rrtc"

    def __init__(
        self,
        validator: StateValidator,
        sampler: Sampler,
        config: RRTConnectConfig | None = None,
        space: JointSpace | None = None,
    ) -> None:
        self.validator = validator
        self.sampler = sampler
        self.config = config or RRTConnectConfig()
        self.space = space_of(validator, space)
        self.range = step_range(self.config, self.space)

    def _grow(self, tree: _Tree, q: np.ndarray, q_valid: bool | None) -> tuple[int, int]:
        """EXTEND ``tree`` one step towards ``q``: ``(status, new node index or -1)``.

        ``q_valid`` is the known validity of ``q`` (None: unknown) so a reached sample is not checked twice.
        """
        i, d = tree.nn.nearest(q)
        if d < 1e-12:
            return REACHED, i
        q_new, reached = steer(self.space, tree.nn.points[i], q, d, self.range)
        ok = q_valid if (reached and q_valid is not None) else self.validator.is_valid(q_new)
        if not ok or not self.validator.motion_valid(tree.nn.points[i], q_new):
            return TRAPPED, -1
        j = tree.add(q_new, i)
        return (REACHED if reached else ADVANCED), j

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float, stop: StopSignal | None = None) -> PlanResult:
        """Plan from ``start`` to ``goal`` (each ``(dof,)``) within ``budget_s`` seconds (or until ``stop``
        is set: status CANCELLED)."""
        budget = check_budget(budget_s)
        cfg = self.config
        t0 = time.perf_counter()
        deadline = Deadline(t0, budget, stop)
        checks0 = checks_of(self.validator)
        q = check_goals(self.space, self.validator, start, goal, planner=self.name)
        if isinstance(q, PlanResult):
            return q
        qs, goal_set = q.start, q.states
        slog = SampleLog(t0, cfg.trace_every_s, cfg.trace_every_n)
        t_start, t_goal = _Tree(self.space, qs, cfg.metric), _Tree(self.space, goal_set[0], cfg.metric)
        for g in goal_set[1:]:
            t_goal.add_root(g)
        result = PlanResult.failure(PlanStatus.TIMEOUT, self.space.dof, "", planner=self.name)
        it = 0
        start_tree = True
        fine = fine_resolution(self.validator, cfg)
        # a free straight edge is the shortest path: the trees would only find a detour around it
        path = q.direct_path(self.validator, self.space, fine, deadline) if cfg.try_direct else None
        result.extra["direct"] = path is not None
        repairs = 0
        while path is None:
            if deadline.over():
                result.message = f"no solution within the budget of {budget:g} s"
                break
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                result.message = f"no solution within the iteration cap of {cfg.max_iterations}"
                break
            it += 1
            tree, other = (t_start, t_goal) if start_tree else (t_goal, t_start)
            tree_is_start = start_tree
            start_tree = not start_tree
            q_rand, src = draw(self.sampler, self.space)
            q_valid = record_sample(slog, cfg, self.validator, src, q_rand)
            gs, j = self._grow(tree, q_rand, q_valid)
            if gs == TRAPPED:
                continue
            q_added = tree.nn.points[j].copy()
            # CONNECT: the other tree advances towards the new node until trapped or there.
            while True:
                gc, k = self._grow(other, q_added, True)
                if gc != ADVANCED or deadline.over():
                    break
            if gc == REACHED:
                # Dense re-check before accepting: a failing edge leaves its tree and the search goes on.
                if not (tree.verify_chain(j, self.validator, fine) and other.verify_chain(k, self.validator, fine)):
                    repairs += 1
                    continue
                a, b = tree.path_to_root(j), other.path_to_root(k)
                # a ends at its root, b ends at its root; both start at the joint node.
                if tree_is_start:
                    path = np.concatenate([a[::-1], b[1:]])
                else:
                    path = np.concatenate([b[::-1], a[1:]])
        t = time.perf_counter() - t0
        result.iterations = it
        result.planning_time = t
        result.extra["nodes"] = t_start.nn.n + t_goal.nn.n
        result.extra["range"] = self.range
        result.extra["metric"] = cfg.metric
        result.extra["repairs"] = repairs
        result.extra["dead_nodes"] = t_start.nn.n_dead + t_goal.nn.n_dead
        q.note(result, self.space, path)
        if path is not None:
            result.status = PlanStatus.SOLVED
            result.path = path
            result.time_to_solution = t
            result.message = "solved"
            result.cost_history = [(t, float(self.space.distance(path[:-1], path[1:]).sum()))]
        return finish(result, self.validator, self.space, cfg, checks0, slog,
                      start=np.asarray(start, dtype=float), t0=t0, deadline=deadline)
