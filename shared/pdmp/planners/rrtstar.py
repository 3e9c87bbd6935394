"""RRT* (Karaman & Frazzoli, IJRR 2011) with k-nearest rewiring, anytime, following OMPL's RRTstar.

Each iteration draws ``q_rand`` (the goal itself with probability ``goal_bias`` = 0.05, else a
Sampler sample), steers from the nearest node by at most ``range`` to ``q_new`` and, if that edge is
free, connects ``q_new`` to the neighbour minimising ``c(q_near) + d(q_near, q_new)`` among its
``k = ceil(k_rrg log(n + 1))`` nearest nodes, ``k_rrg = rewire_factor (e + e / dof)`` (OMPL's
k-nearest RRG constant, ``rewire_factor`` 1.1). Neighbours are tried cheapest first and the first
free edge wins (OMPL's delayed collision checking). Then every neighbour ``x`` with
``c(q_new) + d(q_new, x) < c(x)`` is rewired through ``q_new`` (cost changes propagate to its
subtree). The goal is a node of the tree once a goal-biased sample reaches it; the planner keeps
improving until the budget (or the iteration cap) and records ``(t, best cost)`` at every improvement.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ..space import JointSpace
from ..types import PlanResult, PlanStatus, Sampler, StateValidator
from .common import (
    GOAL_TOL,
    CommonConfig,
    NearestNeighbors,
    SampleLog,
    check_budget,
    check_query,
    checks_of,
    draw,
    finish,
    max_extent,
    space_of,
    steer,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RRTStarConfig(CommonConfig):
    """``goal_bias`` 0.05 and ``range`` 0.2 x max extent as OMPL; ``stop_on_first`` ends at the first
    solution (default: anytime, run the whole budget / iteration cap)."""

    range: float | None = None
    range_fraction: float = 0.2
    goal_bias: float = 0.05
    rewire_factor: float = 1.1
    stop_on_first: bool = False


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
        self.range = self.config.range or self.config.range_fraction * max_extent(self.space)
        d = self.space.dof
        self.k_rrg = self.config.rewire_factor * (math.e + math.e / d)

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float) -> PlanResult:
        """Plan from ``start`` to ``goal`` (``(dof,)``); anytime within ``budget_s`` seconds."""
        budget = check_budget(budget_s)
        cfg = self.config
        sp, val = self.space, self.validator
        t0 = time.perf_counter()
        checks0 = checks_of(val)
        q = check_query(sp, val, start, goal)
        if isinstance(q, PlanResult):
            q.planner = self.name
            q.checks = checks_of(val) - checks0
            return q
        qs, qg = q
        rng = np.random.default_rng(cfg.seed)
        slog = SampleLog(t0, cfg.trace_every_s, cfg.trace_every_n)
        nn = NearestNeighbors(sp)
        nn.add(qs)
        parent: list[int] = [-1]
        cost = np.zeros(1024)  # growing; cost[i] = path length from the start to node i
        children: list[list[int]] = [[]]
        goal_nodes: list[int] = []
        best = math.inf
        history: list[tuple[float, float]] = []
        t_first = math.nan
        it = 0
        goal_samples = 0
        while True:
            if time.perf_counter() - t0 >= budget:
                break
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                break
            it += 1
            if rng.random() < cfg.goal_bias:
                q_rand, q_valid = qg, True
                goal_samples += 1
            else:
                q_rand, src = draw(self.sampler, sp)
                q_valid = val.is_valid(q_rand) if cfg.record_sample_validity else None
                slog.record(src, q_valid)
            i_near, d = nn.nearest(q_rand)
            if d < 1e-12:
                continue
            q_new, reached = steer(sp, nn.points[i_near], q_rand, d, self.range)
            ok = q_valid if (reached and q_valid is not None) else val.is_valid(q_new)
            if not ok or not val.motion_valid(nn.points[i_near], q_new):
                continue
            n = nn.n
            k = int(math.ceil(self.k_rrg * math.log(n + 1)))
            nbrs, dists = nn.k_nearest(q_new, k)
            costs = cost[nbrs] + dists
            order = np.argsort(costs, kind="stable")
            edge_ok: dict[int, bool] = {i_near: True}
            best_parent, best_c = i_near, float(cost[i_near]) + float(sp.distance(nn.points[i_near], q_new))
            for j in order:
                nb = int(nbrs[j])
                if costs[j] >= best_c:
                    break  # the nearest node's edge is free already; nothing cheaper remains
                okj = val.motion_valid(nn.points[nb], q_new)
                edge_ok[nb] = okj
                if okj:
                    best_parent, best_c = nb, float(costs[j])
                    break
            new = nn.add(q_new)
            parent.append(best_parent)
            if new == len(cost):
                cost = np.concatenate([cost, np.zeros_like(cost)])
            cost[new] = best_c
            children.append([])
            children[best_parent].append(new)
            # Rewire: neighbours reached more cheaply through q_new.
            for j in range(len(nbrs)):
                nb = int(nbrs[j])
                if nb == best_parent:
                    continue
                c_via = best_c + float(dists[j])
                if c_via >= cost[nb] - 1e-12:
                    continue
                okj = edge_ok.get(nb)
                if okj is None:
                    okj = val.motion_valid(q_new, nn.points[nb])
                if not okj:
                    continue
                children[parent[nb]].remove(nb)
                parent[nb] = new
                children[new].append(nb)
                delta = c_via - cost[nb]
                stack = [nb]
                while stack:  # propagate the cost change through the subtree
                    x = stack.pop()
                    cost[x] += delta
                    stack.extend(children[x])
            if float(sp.distance(q_new, qg)) < GOAL_TOL:
                goal_nodes.append(new)
            if goal_nodes:
                c = float(cost[goal_nodes].min())
                if c < best - 1e-12:
                    best = c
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
        result.extra.update(nodes=nn.n, range=self.range, goal_samples=goal_samples)
        result.cost_history = history
        if goal_nodes:
            g = goal_nodes[int(np.argmin(cost[goal_nodes]))]
            idx = []
            while g >= 0:
                idx.append(g)
                g = parent[g]
            result.path = nn.points[idx[::-1]].copy()
            result.status = PlanStatus.SOLVED
            result.time_to_solution = t_first
            result.message = "solved"
        elif cfg.max_iterations is not None and it >= cfg.max_iterations:
            result.message = f"no solution within the iteration cap of {cfg.max_iterations}"
        else:
            result.message = f"no solution within the budget of {budget:g} s"
        return finish(result, val, sp, cfg, checks0, slog)
