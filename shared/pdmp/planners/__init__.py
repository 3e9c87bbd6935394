"""The planners: ours (RRT-Connect, RRT*, Lazy-PRM*) drawing every sample from a ``Sampler``, OMPL 2.0.1
baselines on the same checker, PDMP-PRM* through OMPL, and the STOMP trajectory optimiser.

``make_planner(name, checker, sampler, config)`` builds one by name (:data:`PLANNER_NAMES`):

- ``rrtc``, ``rrtstar``, ``lazyprmstar``: ours, samples from ``sampler`` (bucket or uniform);
- ``prmstar``: OMPL's PRM* with its valid samples drawn from ``sampler`` (PDMP-PRM* with a bucket);
- ``ompl-rrtc``, ``ompl-rrtstar``, ``ompl-prmstar``: OMPL with its own uniform sampling
  (``sampler`` unused); ``ompl-lazyprmstar`` is not in OMPL 2.0.1's bindings (PlanningError);
- ``stomp``: needs ``cost=`` (a :class:`pdmp.planners.stomp.StompCost`), see :mod:`.stomp`.
"""

from __future__ import annotations

from typing import Any

from ..errors import PlanningError
from .common import CommonConfig, NearestNeighbors, path_cost, verify_path
from .lazyprm import LazyPRMStar, LazyPRMStarConfig
from .ompl_backend import OMPLConfig, OMPLPlanner
from .rrtconnect import RRTConnect, RRTConnectConfig
from .rrtstar import RRTStar, RRTStarConfig

PLANNER_NAMES = (
    "rrtc", "rrtstar", "lazyprmstar", "prmstar", "stomp",
    "ompl-rrtc", "ompl-rrtstar", "ompl-lazyprmstar", "ompl-prmstar",
)

# planners whose plan() takes a goal set (G, dof) as well as one goal: a pose goal's IK solutions
GOAL_SET_PLANNERS = ("rrtc", "rrtstar", "lazyprmstar")

CONFIG_TYPES: dict[str, type] = {
    "rrtc": RRTConnectConfig,
    "rrtstar": RRTStarConfig,
    "lazyprmstar": LazyPRMStarConfig,
    "prmstar": OMPLConfig,
    "ompl-rrtc": OMPLConfig,
    "ompl-rrtstar": OMPLConfig,
    "ompl-prmstar": OMPLConfig,
    "ompl-lazyprmstar": OMPLConfig,
}


def default_config(name: str, **overrides: Any):
    """The config dataclass of planner ``name`` with ``overrides`` (e.g. ``seed``, ``simplify``)."""
    if name == "stomp":
        from .stomp import StompConfig

        return StompConfig(**overrides)
    if name not in CONFIG_TYPES:
        raise PlanningError(f"unknown planner {name!r}; one of {', '.join(PLANNER_NAMES)}")
    return CONFIG_TYPES[name](**overrides)


def make_planner(name: str, checker, sampler=None, config=None, **kw: Any):
    """Build planner ``name`` over ``checker`` (a StateValidator with a ``space``) and ``sampler``.

    ``config`` is the planner's config dataclass (None: defaults). Extra keywords go to the
    planner (``space=``; ``cost=`` for ``stomp``).
    """
    if name not in PLANNER_NAMES:
        raise PlanningError(f"unknown planner {name!r}; one of {', '.join(PLANNER_NAMES)}")
    if config is None:
        config = default_config(name)
    if name in ("rrtc", "rrtstar", "lazyprmstar") and sampler is None:
        raise PlanningError(f"planner {name!r} draws every sample from a Sampler: pass sampler=")
    if name == "rrtc":
        return RRTConnect(checker, sampler, config, **kw)
    if name == "rrtstar":
        return RRTStar(checker, sampler, config, **kw)
    if name == "lazyprmstar":
        return LazyPRMStar(checker, sampler, config, **kw)
    if name == "prmstar":
        if sampler is None:
            raise PlanningError("planner 'prmstar' draws its samples from a Sampler: pass sampler=")
        return OMPLPlanner("prmstar", checker, config, sampler=sampler, **kw)
    if name.startswith("ompl-"):
        return OMPLPlanner(name[5:], checker, config, sampler=None, **kw)
    from .stomp import Stomp

    return Stomp(checker, kw.pop("cost", None), config=config, **kw)


__all__ = [
    "PLANNER_NAMES", "CommonConfig", "LazyPRMStar", "LazyPRMStarConfig", "NearestNeighbors", "OMPLConfig",
    "OMPLPlanner", "RRTConnect", "RRTConnectConfig", "RRTStar", "RRTStarConfig", "default_config",
    "make_planner", "path_cost", "verify_path",
]
