"""Path simplification with OMPL's ``geometric::PathSimplifier`` on our validity checker.

``PathSimplifier.simplify`` alternates vertex reduction, (partial) shortcutting and B-spline
smoothing (with collision-checked subdivision) until ``max_time``; every candidate segment is
checked by our validator through :class:`pdmp.planners.ompl_backend.OMPLSpace` at the validator's
resolution. The caller re-validates the result densely (:func:`pdmp.planners.common.verify_path`).
"""

from __future__ import annotations

import logging

import numpy as np

from ..space import JointSpace
from ..types import StateValidator

log = logging.getLogger(__name__)


def simplify_path(
    validator: StateValidator,
    space: JointSpace,
    path: np.ndarray,
    max_time: float = 0.5,
    seed: int = 0,
    resolution: float | None = None,
) -> np.ndarray:
    """Shortcut + smooth an ``(N, dof)`` path; returns ``(M, dof)`` with the same endpoints.

    Falls back to the input when OMPL's result is not a valid path (``PathGeometric.check``).
    """
    from .ompl_backend import OMPLSpace, _ompl, seed_ompl

    path = np.asarray(path, dtype=float)
    if len(path) <= 2:
        return path.copy()
    _, og, _ = _ompl()
    seed_ompl(seed)
    osp = OMPLSpace(space, validator, resolution)
    p = osp.path_from_array(path)
    ps = og.PathSimplifier(osp.si)
    ps.simplify(p, float(max_time))
    if not p.check():
        log.warning("OMPL simplification produced an invalid path; keeping the original")
        return path.copy()
    out = osp.path_to_array(p)
    out[0], out[-1] = path[0], path[-1]
    return out
