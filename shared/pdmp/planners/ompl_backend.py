"""OMPL 2.0.1 (nanobind Python bindings) on our validity checker: baselines, PDMP-PRM*, simplification.

State space: a ``RealVectorStateSpace`` over the joint box when no joint is continuous (the same
Euclidean metric as ours); otherwise a ``CompoundStateSpace`` of one component per joint in joint
order -- ``RealVectorStateSpace(1)`` for bounded joints and ``SO2StateSpace`` for continuous ones --
so OMPL interpolates continuous joints the short way round exactly as
:meth:`pdmp.space.JointSpace.interpolate` does (OMPL's compound metric is then the sum of the
per-joint distances, an L1 metric: it only shapes OMPL's neighbour search, not validity).

Validity: a ``StateValidityChecker`` callback calls our ``validator.is_valid`` and a Python
``MotionValidator`` our ``validator.motion_valid`` (the same edges as our planners); the fallback
resolution (used only with ``use_our_motion_check=False``) is ``setStateValidityCheckingResolution(r / maxExtent)`` for the checker's per-joint
resolution ``r``, so OMPL's longest valid segment is ``r`` in its metric -- at least as dense as our
checker's per-joint (L-inf) step, as ``|d|_inf <= |d|_2 <= |d|_1``.

Every found path is re-checked edge by edge (certified by default, ``fine_resolution``) before it is
returned: OMPL's trees cannot drop an edge that clipped an obstacle between its coarse states, so such
a path restarts the planner (``SimpleSetup.clear``) within the budget, counted in ``extra['repairs']``.

Quirks of the 2.0.1 wheel handled here: RRT-family planners have no sampler hook (no
``setStateSamplerAllocator``), so PDMP sampling goes through ``setValidStateSamplerAllocator`` with a
Python ``ValidStateSampler`` and works for PRM / PRM* only; ``LazyPRMstar`` is not in the bindings;
allocated samplers must be kept alive from Python; ``ompl.util.RNG.setSeed`` only takes effect
before OMPL's first random number, so OMPL runs are not reproducible within a process; OMPL logs
to stdout unless its level is lowered (done on import).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import PlanningError
from ..space import JointSpace
from ..types import EXACT, PlanResult, PlanStatus, Sampler, StateValidator, StopSignal
from .common import (
    STOP_POLL_S,
    CommonConfig,
    Deadline,
    SampleLog,
    check_budget,
    check_query,
    checks_of,
    draw,
    fine_resolution,
    finish,
    space_of,
    validator_resolution,
    verify_path,
)

log = logging.getLogger(__name__)

OMPL_ALGORITHMS = ("rrtc", "rrtstar", "prmstar", "lazyprmstar")
_SEEDED = False


def _ompl():
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    return ob, og, ou


def seed_ompl(seed: int) -> bool:
    """Seed OMPL's global RNG; effective only before OMPL's first random number (returns whether
    this call was the first)."""
    global _SEEDED
    _, _, ou = _ompl()
    if _SEEDED:
        return False
    ou.RNG.setSeed(int(seed) + 1)  # OMPL treats seed 0 as "unset"
    _SEEDED = True
    return True


def _converters(space: JointSpace):
    """``(to_array(state) -> (dof,), fill(state, q))`` for our OMPL layout of ``space``.

    Plain closures over the joint layout, so callbacks handed to OMPL never reference the
    SpaceInformation (a cycle through nanobind objects is never collected)."""
    dof = space.dof
    if not np.any(space.continuous):
        def to_array(s) -> np.ndarray:
            return np.array([s[i] for i in range(dof)])

        def fill(s, q) -> None:
            for i in range(dof):
                s[i] = float(q[i])
        return to_array, fill
    cont = [bool(c) for c in space.continuous]

    def to_array_c(s) -> np.ndarray:
        return np.array([s[i].value if cont[i] else s[i][0] for i in range(dof)])

    def fill_c(s, q) -> None:
        for i in range(dof):
            if cont[i]:
                s[i].value = float(q[i])
            else:
                s[i][0] = float(q[i])
    return to_array_c, fill_c


def ompl_metric(space: JointSpace) -> str:
    """The metric of the OMPL space :class:`OMPLSpace` builds, in our names: ``"l1"`` for the compound
    space of a robot with a continuous joint (OMPL sums the per-joint distances), ``"l2"`` for the
    ``RealVectorStateSpace`` otherwise (see the module docstring)."""
    return "l1" if np.any(space.continuous) else "l2"


class OMPLSpace:
    """An OMPL ``SpaceInformation`` over ``space`` whose validity is ``validator.is_valid``.

    ``use_our_motion_check`` (default): OMPL's motion checks go to ``validator.motion_valid`` (plus
    the end state, as OMPL's DiscreteMotionValidator), so OMPL and our planners accept exactly the
    same edges; otherwise OMPL discretises at the matched resolution itself.
    """

    def __init__(self, space: JointSpace, validator: StateValidator, resolution: float | None = None,
                 use_our_motion_check: bool = True) -> None:
        ob, og, _ = _ompl()
        self.space = space
        self.validator = validator
        self.compound = ompl_metric(space) == "l1"
        if not self.compound:
            ss = ob.RealVectorStateSpace(space.dof)
            b = ob.RealVectorBounds(space.dof)
            for i in range(space.dof):
                b.setLow(i, float(space.lower[i]))
                b.setHigh(i, float(space.upper[i]))
            ss.setBounds(b)
        else:
            ss = ob.CompoundStateSpace()
            for i in range(space.dof):
                if space.continuous[i]:
                    ss.addSubspace(ob.SO2StateSpace(), 1.0)
                else:
                    sub = ob.RealVectorStateSpace(1)
                    b = ob.RealVectorBounds(1)
                    b.setLow(float(space.lower[i]))
                    b.setHigh(float(space.upper[i]))
                    sub.setBounds(b)
                    ss.addSubspace(sub, 1.0)
        self.state_space = ss
        self.si = ob.SpaceInformation(ss)
        self._to_array, self._fill = to_array, fill = _converters(space)

        def is_valid(s) -> bool:
            return bool(validator.is_valid(to_array(s)))

        self.si.setStateValidityChecker(is_valid)
        self.resolution = float(validator_resolution(validator) if resolution is None else resolution)
        # EXACT (0) certifies our motion checks; OMPL's own discretisation then uses the dense re-check's
        sv_res = self.resolution if self.resolution > 0 else validator_resolution(validator) / 5.0
        self.si.setStateValidityCheckingResolution(min(1.0, sv_res / ss.getMaximumExtent()))
        self._keep: list[object] = []  # Python objects OMPL holds raw pointers to
        if use_our_motion_check:
            mv = _make_motion_validator_class()(self.si, validator, to_array, self.resolution)
            self._keep.append(mv)
            self.si.setMotionValidator(mv)
        self.si.setup()

    def to_array(self, s) -> np.ndarray:
        """OMPL state -> ``(dof,)``."""
        return self._to_array(s)

    def fill(self, s, q: np.ndarray) -> None:
        """Write ``(dof,)`` ``q`` into OMPL state ``s``."""
        self._fill(s, q)

    def state(self, q: np.ndarray):
        s = self.state_space.allocState()
        self.fill(s, q)
        return s

    def path_from_array(self, path: np.ndarray):
        _, og, _ = _ompl()
        p = og.PathGeometric(self.si)
        for q in path:
            p.append(self.state(q))
        return p

    def path_to_array(self, p) -> np.ndarray:
        return np.array([self.to_array(p.getState(i)) for i in range(p.getStateCount())]).reshape(-1, self.space.dof)


def _make_motion_validator_class():
    ob, _, _ = _ompl()

    class OurMotionValidator(ob.MotionValidator):
        """OMPL MotionValidator calling our checker: end state valid and ``motion_valid`` between."""

        def __init__(self, si, validator, to_array, resolution: float) -> None:
            super().__init__(si)
            self.validator, self.to_array, self.resolution = validator, to_array, resolution

        def checkMotion(self, s1, s2) -> bool:  # noqa: N802 (OMPL's name)
            a, b = self.to_array(s1), self.to_array(s2)
            v = self.validator
            return bool(v.is_valid(b)) and bool(v.motion_valid(a, b, self.resolution))

    return OurMotionValidator


def _make_valid_sampler_class():
    ob, _, _ = _ompl()

    class BucketValidStateSampler(ob.ValidStateSampler):
        """OMPL ValidStateSampler drawing from a pdmp Sampler (the bucket): up to ``attempts`` draws
        until one is valid; every draw is counted by source and validity."""

        def __init__(self, si, space: JointSpace, validator, sampler: Sampler, slog: SampleLog,
                     attempts: int) -> None:
            super().__init__(si)
            self.space, self.validator, self.sampler, self.slog = space, validator, sampler, slog
            self.attempts = attempts
            self.fill = _converters(space)[1]
            self.setName("pdmp_bucket")

        def sample(self, state) -> bool:
            for _ in range(self.attempts):
                q, src = draw(self.sampler, self.space)
                ok = bool(self.validator.is_valid(q))
                self.slog.record(src, ok)
                if ok:
                    self.fill(state, q)
                    return True
            return False

        def sampleNear(self, state, near, distance) -> bool:  # noqa: N802 (OMPL's name)
            return self.sample(state)

    return BucketValidStateSampler


@dataclass(frozen=True)
class OMPLConfig(CommonConfig):
    """``range``: RRT step (None: OMPL's own default, 0.2 x max extent); ``sampler_attempts``: draws per
    valid sample for the bucket ValidStateSampler (PRM family); ``anytime``: RRT*/PRM* run the whole
    budget (False: stop at the first exact solution, as our planners' time-to-solution).

    ``requery_s`` (PRM*; None: never, OMPL's own behaviour): OMPL's PRM tries the start's and the goal's
    own edges, to their k nearest milestones, once, when the first ``solve`` adds them; after that only
    later milestones that count them among their k nearest link to them. A start in a pocket (a hand in
    a shelf) whose first neighbours it cannot see is then seldom reached. Without a solution after
    ``requery_s`` seconds, then after ``requery_growth`` times as long again, and so on (the roadmap
    grows meanwhile), the planner calls ``clearQuery`` between solve slices (of ``requery_s``, or
    :data:`STOP_POLL_S` with a stop signal), and the next slice adds start and goal again, joined to
    their k nearest in the roadmap as it is then. The roadmap is kept (PRM's multi-query use), with the
    earlier copies of start and goal in it at distance 0; the growing interval keeps those copies fewer
    than k (15 in 120 s at 1 s and 1.25x), so they do not fill a new copy's k nearest. Slices much
    shorter than 0.1 s starve the roadmap's growth (OMPL starts its construction thread anew each
    slice)."""

    range: float | None = None
    sampler_attempts: int = 100
    anytime: bool = False
    requery_s: float | None = 1.0
    requery_growth: float = 1.25

    def __post_init__(self) -> None:
        if self.requery_s is not None and not (math.isfinite(self.requery_s) and self.requery_s > 0):
            raise ValueError(f"OMPLConfig.requery_s must be a positive number of seconds or None, got {self.requery_s}")
        if not (math.isfinite(self.requery_growth) and self.requery_growth >= 1.0):
            raise ValueError(f"OMPLConfig.requery_growth must be a finite number >= 1, got {self.requery_growth}")


class OMPLPlanner:
    """One OMPL geometric planner (``rrtc``, ``rrtstar``, ``prmstar``) on our validator.

    ``sampler``: None = OMPL's uniform sampling; a pdmp Sampler is accepted for ``prmstar`` only
    (PDMP-PRM*), through :class:`BucketValidStateSampler`.
    """

    def __init__(
        self,
        algorithm: str,
        validator: StateValidator,
        config: OMPLConfig | None = None,
        sampler: Sampler | None = None,
        space: JointSpace | None = None,
    ) -> None:
        if algorithm == "lazyprmstar":
            raise PlanningError("OMPL 2.0.1's Python bindings do not expose LazyPRMstar; use our 'lazyprmstar'")
        if algorithm not in ("rrtc", "rrtstar", "prmstar"):
            raise PlanningError(f"unknown OMPL algorithm {algorithm!r}; one of rrtc, rrtstar, prmstar")
        if sampler is not None and algorithm != "prmstar":
            raise PlanningError(
                f"OMPL 2.0.1 has no sampler hook for {algorithm!r} (no setStateSamplerAllocator); "
                "a pdmp sampler works with 'prmstar' only"
            )
        self.algorithm = algorithm
        self.validator = validator
        self.config = config or OMPLConfig()
        self.sampler = sampler
        self.space = space_of(validator, space)
        # With our sampler this is make_planner's 'prmstar' (PDMP-PRM* when the sampler is the bucket).
        self.name = "prmstar" if sampler is not None else "ompl-" + algorithm

    def plan(self, start: np.ndarray, goal: np.ndarray, budget_s: float, stop: StopSignal | None = None) -> PlanResult:
        """Plan with OMPL within ``budget_s`` seconds; the path is re-validated densely by our checker.

        With ``stop``, OMPL solves in slices of :data:`STOP_POLL_S` (its planners keep their trees
        and roadmap from one ``solve`` to the next) and the signal is looked at between slices; PRM*
        with ``requery_s`` solves in slices of at most that too (:class:`OMPLConfig`)."""
        budget = check_budget(budget_s)
        ob, og, _ = _ompl()
        cfg = self.config
        t0 = time.perf_counter()
        dl = Deadline(t0, budget, stop)
        checks0 = checks_of(self.validator)
        q = check_query(self.space, self.validator, start, goal, planner=self.name)
        if isinstance(q, PlanResult):
            return q
        qs, qg = q
        seed_ompl(cfg.seed)
        osp = OMPLSpace(self.space, self.validator)
        slog = SampleLog(t0, cfg.trace_every_s, cfg.trace_every_n)
        if self.sampler is not None:
            cls = _make_valid_sampler_class()

            keep = osp._keep
            space, validator, sampler, attempts = self.space, self.validator, self.sampler, cfg.sampler_attempts

            def alloc(si):
                vs = cls(si, space, validator, sampler, slog, attempts)
                keep.append(vs)
                return vs

            osp._keep.append(alloc)
            osp.si.setValidStateSamplerAllocator(alloc)
        ss = og.SimpleSetup(osp.si)
        s_state, g_state = osp.state(qs), osp.state(qg)
        ss.setStartAndGoalStates(s_state, g_state)
        if self.algorithm == "rrtc":
            planner = og.RRTConnect(osp.si)
        elif self.algorithm == "rrtstar":
            planner = og.RRTstar(osp.si)
        else:
            planner = og.PRMstar(osp.si)
        if cfg.range is not None and hasattr(planner, "setRange"):
            planner.setRange(float(cfg.range))
        ss.setPlanner(planner)
        if not cfg.anytime:
            # Any path satisfies an infinite threshold: RRT* / PRM* return their first solution.
            obj = ob.PathLengthOptimizationObjective(osp.si)
            obj.setCostThreshold(ob.Cost(math.inf))
            ss.setOptimizationObjective(obj)
        ss.setup()
        fine = fine_resolution(self.validator, cfg)
        improving = cfg.anytime and self.algorithm != "rrtc"  # RRTConnect returns at its first solution
        t_solve = t_query = time.perf_counter()
        wait = cfg.requery_s  # until the next requery; grows by requery_growth after each
        repairs = 0
        path = None
        status = "not started: no budget left"
        requery = self.algorithm == "prmstar" and cfg.requery_s is not None
        slice_s = min(STOP_POLL_S if stop is not None else math.inf, cfg.requery_s if requery else math.inf)
        requeries = 0
        while True:
            # Termination in C++ only: OMPL's PRM checks the condition from a second thread, and a Python
            # condition there would wait forever for the GIL that solve() holds.
            remaining = dl.remaining()
            if remaining > 1e-3 and not dl.stopped():
                sliced = remaining > slice_s
                ptc = ob.timedPlannerTerminationCondition(slice_s if sliced else remaining)
                if not cfg.anytime:
                    ptc = ob.plannerOrTerminationCondition(
                        ptc, ob.exactSolnPlannerTerminationCondition(ss.getProblemDefinition()))
                status = ss.solve(ptc)
                # search on from where it was after a slice that only ran out of time: not after an
                # invalid start or a crash, nor after RRTConnect's solution (it is not anytime)
                more = (improving if ss.haveExactSolutionPath()
                        else str(status) in ("Timeout", "Approximate solution"))
                if sliced and more and not dl.stopped():
                    if requery and not ss.haveExactSolutionPath() and time.perf_counter() - t_query >= wait:
                        # the next solve() adds start and goal again, joined to their k nearest now
                        planner.clearQuery()
                        requeries += 1
                        t_query, wait = time.perf_counter(), cfg.requery_growth * wait
                    continue
            # out of time or stopped: an (anytime) solution found so far is still checked and returned
            if not ss.haveExactSolutionPath():
                break
            path = osp.path_to_array(ss.getSolutionPath())
            if verify_path(self.validator, self.space, path, fine)[0]:
                break
            # An edge OMPL accepted at the coarse resolution clips an obstacle between its checked
            # states; OMPL's trees cannot drop it, so start over within the budget (ours cut the edge).
            path = None
            repairs += 1
            ss.clear()
            t_query, wait = time.perf_counter(), cfg.requery_s  # a fresh roadmap: its first requery again
        t = time.perf_counter() - t0
        result = PlanResult.failure(PlanStatus.TIMEOUT, self.space.dof, "", planner=self.name,
                                    sampler="" if self.sampler is not None else "uniform")
        result.planning_time = t
        result.extra["ompl_status"] = str(status)
        result.extra["repairs"] = repairs
        if requery:
            result.extra["requeries"] = requeries
        pd = ob.PlannerData(osp.si)
        planner.getPlannerData(pd)
        result.extra["nodes"] = int(pd.numVertices())
        result.iterations = int(pd.numVertices())  # OMPL exposes no iteration count: its graph size
        if path is not None:
            result.status = PlanStatus.SOLVED
            result.path = path
            # Anytime runs cannot observe the first solution's time from Python (see above).
            result.time_to_solution = t if not cfg.anytime or self.algorithm == "rrtc" else math.nan
            result.extra["solve_time"] = time.perf_counter() - t_solve
            result.message = "solved"
            c = float(self.space.distance(path[:-1], path[1:]).sum())
            result.cost_history = [(result.time_to_solution, c)]
        else:
            result.message = f"no exact solution within the budget of {budget:g} s ({status})"
            if repairs:
                how = "certified" if fine == EXACT else f"at {fine:g} rad"
                result.message += f"; {repairs} found path(s) failed the fine re-check ({how})"
        return finish(result, self.validator, self.space, cfg, checks0, slog if self.sampler else None,
                      start=np.asarray(start, dtype=float), t0=t0, deadline=dl)
