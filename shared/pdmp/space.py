"""The planning joint space: a box of joint limits, some joints continuous (angles wrapped to [-pi, pi]).

Distances and interpolation take the short way round on continuous joints, so a straight
joint-space segment is well defined for every robot. Planners search on wrapped angles, but the
paths they return are *unwrapped* (:meth:`JointSpace.unwrap_path`): consecutive waypoints differ by
the short-way step their segment was checked along, so a controller interpolating them as plain
numbers moves along the checked segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigurationError

TWO_PI = 2.0 * np.pi


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(x) + np.pi) % TWO_PI - np.pi


@dataclass(frozen=True)
class JointSpace:
    """``lower``/``upper`` are ``(dof,)``; ``continuous`` marks joints planned as angles in [-pi, pi].

    Configurations inside the planners are wrapped (:meth:`normalize`); a returned path is unwrapped
    on continuous joints (:meth:`unwrap_path`): its waypoint 0 is the start as the caller gave it and
    each next waypoint is the previous one plus the short-way :meth:`difference`, so values may leave
    [-pi, pi) there. Bounded joints are never unwrapped.
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    continuous: np.ndarray

    def __post_init__(self) -> None:
        # asked on every difference / normalize of the planners' inner loops: a plain bool, not a numpy call
        object.__setattr__(self, "_any_continuous", bool(np.any(self.continuous)))

    @property
    def dof(self) -> int:
        return len(self.names)

    @property
    def extent(self) -> np.ndarray:
        return self.upper - self.lower

    def sample_uniform(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` samples of the uniform prior over the box: ``(n, dof)``."""
        return rng.uniform(self.lower, self.upper, size=(n, self.dof))

    def difference(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``b - a`` with continuous joints taking the short way round. Broadcasts over leading dims."""
        d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
        if self._any_continuous:
            d = np.where(self.continuous, wrap_angle(d), d)
        return d

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Euclidean joint-space distance (wrapped on continuous joints); broadcasts, reduces the last axis."""
        return np.linalg.norm(self.difference(a, b), axis=-1)

    def interpolate(self, a: np.ndarray, b: np.ndarray, t: np.ndarray | float,
                    difference: np.ndarray | None = None) -> np.ndarray:
        """Points ``a + t (b - a)`` along the short way; ``t`` of shape ``(K,)`` gives ``(K, dof)``.
        ``difference``: ``self.difference(a, b)`` when the caller has it already."""
        t = np.asarray(t, dtype=float)
        d = self.difference(a, b) if difference is None else difference
        q = np.asarray(a, dtype=float) + np.multiply.outer(t, d)
        return self.normalize(q)

    def normalize(self, q: np.ndarray) -> np.ndarray:
        """Wrap continuous joints into [-pi, pi)."""
        if not self._any_continuous:
            return q
        return np.where(self.continuous, wrap_angle(q), q)

    def clip(self, q: np.ndarray) -> np.ndarray:
        """Clamp bounded joints to their limits and wrap continuous ones (never clamp those: 3.5 rad
        is the angle -2.78, not the limit pi)."""
        q = np.asarray(q, dtype=float)
        clamped = np.clip(q, self.lower, self.upper)
        if not self._any_continuous:
            return clamped
        return np.where(self.continuous, wrap_angle(q), clamped)

    def unwrap_path(self, path: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The ``(K, dof)`` path with its continuous joints unwrapped: ``(K, dof)``.

        Waypoint 0 is ``start`` (``(dof,)``) exactly as given, not wrapped; waypoint ``i > 0`` is
        ``q_{i-1} + difference(p_{i-1}, p_i)``, the short-way step the segment ``p_{i-1} -> p_i`` was
        checked along, so continuous joints change continuously (no ~2 pi jumps at the seam) and the
        last waypoint equals ``p_{K-1}`` (the goal) modulo 2 pi. A step of exactly pi (both ways
        equally short) is taken as -pi, since :func:`wrap_angle` maps +pi to -pi, as
        :meth:`interpolate` and the motion checks do. On continuous joints each waypoint is computed
        as ``p_i + 2 pi k_i`` (integer ``k_i``), so rounding does not accumulate along the path.
        Bounded joints keep the path's values (waypoint 0 too, unless ``start`` differs there).
        """
        path = np.asarray(path, dtype=float)
        start = np.asarray(start, dtype=float)
        if path.ndim != 2 or path.shape[1] != self.dof or start.shape != (self.dof,):
            raise ConfigurationError(f"unwrap_path: expected a (K, {self.dof}) path and a ({self.dof},) start, "
                                     f"got {path.shape} and {start.shape}")
        out = path.copy()
        if len(out) == 0:
            return out
        cont = np.flatnonzero(self.continuous)
        if len(cont) and len(out) > 1:
            steps = wrap_angle(path[1:, cont] - path[:-1, cont])  # (K-1, C): difference() on these joints
            target = start[cont] + np.cumsum(steps, axis=0)
            k = np.round((target - path[1:, cont]) / TWO_PI)
            out[1:, cont] = path[1:, cont] + TWO_PI * k
        out[0] = start
        return out

    def check(self, q: object, what: str = "configuration") -> np.ndarray:
        """Validate a ``(dof,)`` configuration: length, finiteness, limits. Returns it as float64.

        Raises ConfigurationError naming the offending joint.
        """
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"{what}: not a numeric vector ({exc})") from None
        if arr.ndim != 1 or arr.shape[0] != self.dof:
            raise ConfigurationError(
                f"{what}: expected {self.dof} joint values ({', '.join(self.names)}), got shape {arr.shape}"
            )
        bad = ~np.isfinite(arr)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ConfigurationError(f"{what}: joint {self.names[j]!r} is {arr[j]} (not finite)")
        arr = self.normalize(arr)
        tol = 1e-9
        out = (arr < self.lower - tol) | (arr > self.upper + tol)
        if out.any():
            j = int(np.flatnonzero(out)[0])
            raise ConfigurationError(
                f"{what}: joint {self.names[j]!r} = {arr[j]:.6g} outside its limits "
                f"[{self.lower[j]:.6g}, {self.upper[j]:.6g}]"
            )
        return arr

    def within_limits(self, Q: np.ndarray) -> np.ndarray:
        """``(B, dof)`` -> ``(B,)`` bool: finite and inside the box."""
        Q = np.asarray(Q, dtype=float)
        return np.isfinite(Q).all(-1) & (Q >= self.lower - 1e-9).all(-1) & (Q <= self.upper + 1e-9).all(-1)
