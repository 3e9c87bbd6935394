"""Toy validators and samplers for planner tests: a point robot in a box with box obstacles.

Motion checks mirror ``pdmp.collision.CollisionChecker``: per-joint (L-inf) step ``resolution``,
endpoints excluded, every state tested counts in ``checks``.
"""

from __future__ import annotations

import math

import numpy as np
from pdmp.space import JointSpace
from pdmp.types import SampleSource


class BoxWorld:
    """Point robot in ``[lo, hi]^dof``; obstacles are axis-aligned boxes ``(name, lo (dof,), hi (dof,))``."""

    def __init__(self, dof=2, obstacles=(), lo=0.0, hi=1.0, resolution=0.01, continuous=None):
        cont = np.zeros(dof, bool) if continuous is None else np.asarray(continuous, bool)
        lower = np.where(cont, -np.pi, lo).astype(float)
        upper = np.where(cont, np.pi, hi).astype(float)
        self.space = JointSpace(tuple(f"j{i}" for i in range(dof)), lower, upper, cont)
        self.dof = dof
        self.obstacles = [(n, np.asarray(a, float), np.asarray(b, float)) for n, a, b in obstacles]
        self.resolution = resolution
        self.checks = 0

    def _hit(self, q):
        for name, a, b in self.obstacles:
            if np.all(q > a) and np.all(q < b):
                return name
        return None

    def _free(self, Q):
        """``(B, dof)`` -> ``(B,)`` inside the box and outside every obstacle (vectorised). Continuous
        joints are wrapped first, as the real checker does (returned paths are unwrapped there)."""
        Q = self.space.normalize(np.asarray(Q, float))
        ok = self.space.within_limits(Q)
        for _, a, b in self.obstacles:
            ok &= ~(np.all(Q > a, axis=1) & np.all(Q < b, axis=1))
        return ok

    def is_valid(self, q) -> bool:
        self.checks += 1
        return bool(self._free(np.asarray(q, float)[None])[0])

    def is_valid_batch(self, Q):
        Q = np.atleast_2d(np.asarray(Q, float))
        self.checks += len(Q)
        return self._free(Q)

    def motion_valid(self, q1, q2, resolution=None) -> bool:
        """Counts the states a checker at ``resolution`` would test, but tests the segment at a fixed
        2e-4 step (near exact), so planner tests do not hinge on corner cutting between steps."""
        r = resolution or self.resolution
        span = float(np.abs(self.space.difference(q1, q2)).max())
        self.checks += max(0, int(math.ceil(span / r)) - 1)
        n = max(2, int(math.ceil(span / 2e-4)))
        return bool(self._free(self.space.interpolate(q1, q2, np.arange(1, n) / n)).all())

    def first_collision(self, q):
        name = self._hit(np.asarray(q, float))
        return ("robot", name) if name else None


def wall_world(dof=2, resolution=0.01):
    """A wall at x in [0.45, 0.55] from y=0 to y=0.8 (gap above): start left, goal right."""
    lo = [0.45] + [-1.0] * (dof - 1)
    hi = [0.55] + [0.8] + [2.0] * (dof - 2)
    w = BoxWorld(dof, [("wall", lo, hi)], resolution=resolution)
    start = np.array([0.1] + [0.1] * (dof - 1))
    goal = np.array([0.9] + [0.1] * (dof - 1))
    return w, start, goal


class UniformToySampler:
    """Seeded uniform sampler over a space; tags a fraction of samples MORPHED to test the counts."""

    def __init__(self, space: JointSpace, seed=0, morphed_every=0):
        self.space = space
        self.dof = space.dof
        self.rng = np.random.default_rng(seed)
        self.morphed_every = morphed_every
        self.n = 0

    def sample(self):
        self.n += 1
        q = self.space.sample_uniform(self.rng, 1)[0]
        src = SampleSource.MORPHED if self.morphed_every and self.n % self.morphed_every == 0 else SampleSource.PRIOR
        return q, src


class StopAfter:
    """A stop signal (``is_set``) that reads set from its ``n``-th look on: a stop mid-search,
    deterministic, unlike a timer. ``looks`` counts the calls."""

    def __init__(self, n: int) -> None:
        self.n, self.looks = n, 0

    def is_set(self) -> bool:
        self.looks += 1
        return self.looks > self.n
