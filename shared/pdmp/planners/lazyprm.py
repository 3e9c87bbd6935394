"""Lazy-PRM* (Bohlin & Kavraki, ICRA 2000; k-nearest PRM* connection of Karaman & Frazzoli 2011).

The roadmap grows in rounds of ``batch_size`` Sampler samples; each new vertex is joined to its
``k = ceil(k_prm log n)`` nearest vertices, ``k_prm = e (1 + 1 / dof)`` (OMPL's LazyPRMstar
constant), *without* checking the edges. Then, repeatedly: Dijkstra (``scipy.sparse.csgraph``) finds
the shortest start-goal path in the roadmap; its unchecked vertices and then its unchecked edges
are checked (edges from both ends inwards, as OMPL's LazyPRM); invalid ones are removed and the
search repeats until a path survives (solution) or start and goal come apart (next round). A
surviving path's edges are checked once more at the re-validation resolution (roadmap edges are
long, and a coarse check can miss a corner); edges failing that are removed as well.

With ``record_sample_validity`` (default) each vertex is checked once when inserted -- one state
check per sample, which gives the feasible shares by source and keeps invalid vertices from
taking k-nearest slots; edges stay lazy.

Expansion (the PRM expansion step of Kavraki et al. 1996, Lazy PRM's node enhancement in spirit):
a query vertex in a pocket (the start inside a shelf) has k nearest vertices it cannot see, its
lazy edges all fail and it stays cut off however dense the roadmap grows elsewhere. While start and
goal are in different components after a round's searches, ``expand_fraction`` of the next round's
Sampler samples are steered by at most ``range`` from their nearest vertex of the smaller of the two
components (as an RRT extension), so the roadmap grows out of the pocket. Each round the start and
goal also link to their own k nearest vertices. ``anytime`` keeps adding rounds until the budget and keeps
the cheapest verified path.

Goal sets: ``goal`` may be ``(G, dof)`` (a pose goal's IK solutions, :mod:`pdmp.ik`). Every valid goal
is a roadmap vertex (vertices ``1..G``; invalid goals are dropped), Dijkstra's search goes to the
nearest one the roadmap reaches, expansion grows the smaller of the start's component and the goals'
components together, and ``extra.goal_index`` names the caller's row of the goal reached.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from ..space import JointSpace
from ..types import PlanResult, PlanStatus, Sampler, StateValidator, StopSignal
from .common import (
    CommonConfig,
    Deadline,
    NearestNeighbors,
    SampleLog,
    check_budget,
    check_goals,
    checks_of,
    draw,
    fine_resolution,
    finish,
    max_extent,
    space_of,
    steer,
)

log = logging.getLogger(__name__)

UNKNOWN, VALID, INVALID, VALID_FINE = 0, 1, -1, 2


@dataclass(frozen=True)
class LazyPRMStarConfig(CommonConfig):
    """``batch_size`` samples per roadmap round; ``anytime``: improve until the budget.

    ``expand_fraction``: share of a round's samples spent on expansion while start and goal lie in
    different roadmap components (each such sample is steered by at most ``range_fraction x`` the
    max extent from its nearest vertex of the smaller component; see the module docstring). 0.1,
    half of OMPL's RRT-Connect range (ours is 0.05): steps of 2.6 rad (Panda) out of a shelf mostly collide; with
    0.1 the Panda cupboard and lab queries (seeds 0, 1) solved in 0.7-3.1 s, with 0.2 two of the four
    timed out at 20 s."""

    batch_size: int = 64
    anytime: bool = False
    expand_fraction: float = 0.5
    range_fraction: float = 0.1

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"LazyPRMStarConfig.batch_size must be >= 1, got {self.batch_size}")


class _Edges:
    """Growing edge arrays ``u, v`` (int), ``w`` (length) and ``state`` (UNKNOWN / VALID / INVALID)."""

    def __init__(self, capacity: int = 4096) -> None:
        self.u = np.zeros(capacity, dtype=np.int64)
        self.v = np.zeros(capacity, dtype=np.int64)
        self.w = np.zeros(capacity)
        self.state = np.zeros(capacity, dtype=np.int8)
        self.n = 0

    def add(self, u: int, v: int, w: float) -> int:
        if self.n == len(self.u):
            for name in ("u", "v", "w", "state"):
                a = getattr(self, name)
                setattr(self, name, np.concatenate([a, np.zeros_like(a)]))
        e = self.n
        self.u[e], self.v[e], self.w[e], self.state[e] = u, v, w, UNKNOWN
        self.n += 1
        return e


class LazyPRMStar:
    """Lazy roadmap planner; see the module docstring."""

    name = "lazyprmstar"

    def __init__(
        self,
        validator: StateValidator,
        sampler: Sampler,
        config: LazyPRMStarConfig | None = None,
        space: JointSpace | None = None,
    ) -> None:
        self.validator = validator
        self.sampler = sampler
        self.config = config or LazyPRMStarConfig()
        self.space = space_of(validator, space)
        self.k_prm = math.e * (1.0 + 1.0 / self.space.dof)
        self.range = self.config.range_fraction * max_extent(self.space)

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float, stop: StopSignal | None = None) -> PlanResult:
        """Plan from ``start`` to ``goal`` (``(dof,)``) within ``budget_s`` seconds, or until ``stop`` is
        set (the best path so far, else CANCELLED)."""
        budget = check_budget(budget_s)
        cfg = self.config
        sp, val = self.space, self.validator
        t0 = time.perf_counter()
        dl = Deadline(t0, budget, stop)
        checks0 = checks_of(val)
        q = check_goals(sp, val, start, goal, planner=self.name)
        if isinstance(q, PlanResult):
            return q
        n_goals = len(q.states)
        slog = SampleLog(t0, cfg.trace_every_s, cfg.trace_every_n)
        nn = NearestNeighbors(sp)
        nn.add_batch(np.vstack([q.start[None], q.states]))  # vertex 0 the start, 1..G the goals
        vstate = [VALID] * (1 + n_goals)
        vedges: list[list[int]] = [[] for _ in range(1 + n_goals)]  # edge ids per vertex
        E = _Edges()
        edge_of: dict[tuple[int, int], int] = {}
        best_path: np.ndarray | None = None
        best_cost = math.inf
        history: list[tuple[float, float]] = []
        t_first = math.nan
        it = 0
        searches = 0
        expansions = 0
        out_of_time = False
        expand: np.ndarray | None = None  # vertices of the smaller query component, when apart

        timeout = dl.over

        fine = fine_resolution(val, cfg)

        while not out_of_time:
            if cfg.max_iterations is not None and it >= cfg.max_iterations:
                break
            # --- grow the roadmap by one round (each sample counts as one iteration) ---
            n_new = cfg.batch_size
            if cfg.max_iterations is not None:
                n_new = min(n_new, cfg.max_iterations - it)
            n_expand = int(round(cfg.expand_fraction * n_new)) if expand is not None else 0
            for b in range(n_new):
                if timeout():
                    out_of_time = True
                    break
                it += 1
                qn, src = draw(self.sampler, sp)
                if b < n_expand:  # steer out of the cut-off component
                    d = nn.distances(qn, len(expand))
                    d[~expand] = np.inf
                    i = int(np.argmin(d))
                    qn = steer(sp, nn.points[i], qn, float(d[i]), self.range)[0]
                    expansions += 1
                else:
                    i = -1
                ok = val.is_valid(qn) if cfg.record_sample_validity else None
                slog.record(src, ok)
                if ok is False:
                    continue
                m = nn.n
                k = int(math.ceil(self.k_prm * math.log(m + 1)))
                nbrs, dists = nn.k_nearest(qn, k)
                if i >= 0 and i not in nbrs:  # an expansion keeps the edge it grew along
                    nbrs = np.append(nbrs, i)
                    dists = np.append(dists, float(sp.distance(nn.points[i], qn)))
                v = nn.add(qn)
                vstate.append(VALID if ok else UNKNOWN)
                vedges.append([])
                for u, w in zip(nbrs.tolist(), dists.tolist(), strict=True):
                    if vstate[u] == INVALID:
                        continue
                    e = E.add(u, v, max(w, 1e-12))
                    edge_of[(u, v)] = e
                    vedges[u].append(e)
                    vedges[v].append(e)
            if out_of_time:
                break
            # The start and goal joined the roadmap first, so only later samples that count them
            # among their k nearest link to them; in a pocket (a shelf) those links die and the
            # query vertices stay cut off. Each round they also link to their own k nearest (PRM*'s
            # k grows with n), which keeps the roadmap's k-nearest connectivity for the query.
            k = int(math.ceil(self.k_prm * math.log(nn.n)))
            for root in range(1 + n_goals):
                nbrs, dists = nn.k_nearest(nn.points[root], k + 1)
                for u, w in zip(nbrs.tolist(), dists.tolist(), strict=True):
                    if u == root or vstate[u] == INVALID or (u, root) in edge_of or (root, u) in edge_of:
                        continue
                    e = E.add(u, root, max(w, 1e-12))
                    edge_of[(u, root)] = e
                    vedges[u].append(e)
                    vedges[root].append(e)
            # --- lazy search: shortest path, check it, drop what is invalid, repeat ---
            expand = None
            while not timeout():
                searches += 1
                node_path = self._shortest(nn.n, E, n_goals)
                if node_path is None:
                    expand = self._smaller_component(nn.n, E, n_goals)
                    break
                if not self._check_path(node_path, nn, vstate, E.state, edge_of, vedges, timeout):
                    continue
                # Long roadmap edges can clip a corner between coarse steps: accept a path only when
                # its edges also pass at the re-validation resolution (failures leave the roadmap).
                if not self._check_fine(node_path, nn, E.state, edge_of, fine, timeout):
                    continue
                path = nn.points[node_path].copy()
                c = float(sp.distance(path[:-1], path[1:]).sum())
                if c < best_cost - 1e-12:
                    best_cost, best_path = c, path
                    t = time.perf_counter() - t0
                    if math.isnan(t_first):
                        t_first = t
                    history.append((t, c))
                break
            if best_path is not None and not cfg.anytime:
                break
            if timeout():
                out_of_time = True
        t = time.perf_counter() - t0
        result = PlanResult.failure(PlanStatus.TIMEOUT, sp.dof, "", planner=self.name)
        result.iterations = it
        result.planning_time = t
        result.cost_history = history
        result.extra.update(vertices=nn.n, edges=E.n, searches=searches, expansions=expansions,
                            edges_checked=int((E.state[: E.n] != UNKNOWN).sum()))
        q.note(result, sp, best_path)
        if best_path is not None:
            result.status = PlanStatus.SOLVED
            result.path = best_path
            result.time_to_solution = t_first
            result.message = "solved"
        elif cfg.max_iterations is not None and it >= cfg.max_iterations:
            result.message = f"no solution within the iteration cap of {cfg.max_iterations}"
        else:
            result.message = f"no solution within the budget of {budget:g} s"
        return finish(result, val, sp, cfg, checks0, slog, start=np.asarray(start, dtype=float), t0=t0, deadline=dl)

    @staticmethod
    def _shortest(n: int, E: _Edges, n_goals: int = 1) -> list[int] | None:
        """Dijkstra from vertex 0 (start) to the nearest of vertices ``1..n_goals`` (the goals) over the
        edges not known invalid."""
        if E.n == 0:
            return None
        keep = E.state[: E.n] != INVALID
        g = csr_matrix((E.w[: E.n][keep], (E.u[: E.n][keep], E.v[: E.n][keep])), shape=(n, n))
        dist, pred = dijkstra(g, directed=False, indices=0, return_predecessors=True)
        target = 1 + int(np.argmin(dist[1:1 + n_goals]))
        if not np.isfinite(dist[target]):
            return None
        path = [target]
        while path[-1] != 0:
            path.append(int(pred[path[-1]]))
        return path[::-1]

    @staticmethod
    def _smaller_component(n: int, E: _Edges, n_goals: int = 1) -> np.ndarray:
        """``(n,)`` mask of the smaller of the start's component and the goals' components (edges not
        invalid)."""
        keep = E.state[: E.n] != INVALID
        g = csr_matrix((E.w[: E.n][keep], (E.u[: E.n][keep], E.v[: E.n][keep])), shape=(n, n))
        _, lab = connected_components(g, directed=False)
        cs, cg = lab == lab[0], np.isin(lab, lab[1:1 + n_goals])
        return cs if cs.sum() <= cg.sum() else cg

    def _check_path(self, node_path, nn, vstate, estate, edge_of, vedges, timeout) -> bool:
        """Check the path's unknown vertices, then its unknown edges (outermost first, alternating
        ends). Marks what fails; True when the whole path is valid."""
        val = self.validator
        for v in node_path:
            if vstate[v] == UNKNOWN:
                vstate[v] = VALID if val.is_valid(nn.points[v]) else INVALID
            if vstate[v] == INVALID:
                for e in vedges[v]:  # an invalid vertex takes its edges with it
                    estate[e] = INVALID
                return False
        segs = list(zip(node_path[:-1], node_path[1:], strict=True))
        order = []
        lo, hi = 0, len(segs) - 1
        while lo <= hi:
            order.append(lo)
            if hi != lo:
                order.append(hi)
            lo, hi = lo + 1, hi - 1
        for s in order:
            if timeout():
                return False
            a, b = segs[s]
            e = self._edge(edge_of, a, b)
            if estate[e] == UNKNOWN:
                estate[e] = VALID if val.motion_valid(nn.points[a], nn.points[b]) else INVALID
            if estate[e] == INVALID:
                return False
        return True

    def _check_fine(self, node_path, nn, estate, edge_of, fine: float, timeout) -> bool:
        """Check the path's edges at resolution ``fine``; marks failures INVALID."""
        for a, b in zip(node_path[:-1], node_path[1:], strict=True):
            if timeout():
                return False
            e = self._edge(edge_of, a, b)
            if estate[e] == VALID_FINE:
                continue
            if not self.validator.motion_valid(nn.points[a], nn.points[b], resolution=fine):
                estate[e] = INVALID
                return False
            estate[e] = VALID_FINE
        return True

    @staticmethod
    def _edge(edge_of: dict[tuple[int, int], int], a: int, b: int) -> int:
        e = edge_of.get((a, b))
        return edge_of[(b, a)] if e is None else e
