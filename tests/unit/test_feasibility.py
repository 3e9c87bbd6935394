"""Coverage measure of the feasibility benchmark (periodic metric, nearest distances, ratio)."""

from __future__ import annotations

import numpy as np
from pdmp.bench.feasibility import coverage, nearest_distances
from pdmp.space import JointSpace

SPACE = JointSpace(("a", "b", "c"), np.array([-np.pi, -2.0, -1.0]), np.array([np.pi, 2.0, 0.5]),
                   np.array([True, False, False]))


def test_nearest_distances_use_the_wrapped_joint_metric():
    rng = np.random.default_rng(0)
    refs, samples = SPACE.sample_uniform(rng, 200), SPACE.sample_uniform(rng, 300)
    brute = SPACE.distance(refs[:, None], samples[None]).min(axis=1)
    np.testing.assert_allclose(nearest_distances(SPACE, refs, samples), brute, atol=1e-9)
    # across the +-pi seam of the continuous joint the distance is short; bounded joints never wrap
    a = np.array([[3.1, -1.9, 0.0]])
    np.testing.assert_allclose(nearest_distances(SPACE, a, np.array([[-3.1, -1.9, 0.0]])), [2 * np.pi - 6.2])
    np.testing.assert_allclose(nearest_distances(SPACE, a, np.array([[3.1, 1.9, 0.0]])), [3.8])
    assert np.isinf(nearest_distances(SPACE, a, np.zeros((0, 3)))).all()


def test_coverage_ratio_detects_collapse():
    rng = np.random.default_rng(1)
    refs = SPACE.sample_uniform(rng, 400)
    prior = SPACE.sample_uniform(rng, 500)
    same = coverage(SPACE, refs, prior, prior)
    assert same["ratio"] == 1.0 and same["covered_prior"] >= 200  # r is the median distance
    other = coverage(SPACE, refs, prior, SPACE.sample_uniform(rng, 500))
    assert 0.8 < other["ratio"] < 1.2
    basin = (prior[:5][None] + rng.normal(0, 0.01, (100, 5, 3))).reshape(500, 3)  # 500 samples in 5 basins
    collapsed = coverage(SPACE, refs, prior, SPACE.clip(basin))
    assert collapsed["ratio"] < 0.2
