"""The planner service's per-request planner config: sample statistics off unless asked for."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
from pdmp.errors import PlanningError
from pdmp.planners import make_planner
from pdmp.protocol import PlanRequest
from pdmp_services.planner import planner_config, register_args
from planner_toys import UniformToySampler, wall_world


def _req(planner="rrtc", simplify=False):
    return PlanRequest(request_id="r", robot="toy", start=np.zeros(2), goal=np.ones(2), scene="s",
                       planner=planner, simplify=simplify)


def test_statistics_off_by_default_and_on_by_flag_or_env(monkeypatch):
    p = argparse.ArgumentParser()
    register_args(p)
    assert p.parse_args([]).sample_statistics is False
    assert p.parse_args(["--sample-statistics"]).sample_statistics is True
    monkeypatch.setenv("PDMP_SAMPLE_STATISTICS", "1")
    p2 = argparse.ArgumentParser()
    register_args(p2)
    assert p2.parse_args([]).sample_statistics is True
    cfg = planner_config(_req(simplify=True), seed=3)
    assert cfg.record_sample_validity is False and cfg.seed == 3 and cfg.simplify is True
    assert planner_config(_req(), 3, sample_statistics=True).record_sample_validity is True
    assert planner_config(_req("ompl-rrtc"), 3).record_sample_validity is False
    with pytest.raises(PlanningError):
        planner_config(_req("nope"), 3)


def test_without_statistics_the_search_is_the_same_with_fewer_checks():
    runs = {}
    for stats in (True, False):
        world, s, g = wall_world(2)
        cfg = planner_config(_req(), seed=4, sample_statistics=stats)
        cfg = dataclasses.replace(cfg, max_iterations=5000)
        runs[stats] = make_planner("rrtc", world, UniformToySampler(world.space, 4), cfg).plan(s, g, 20.0)
    on, off = runs[True], runs[False]
    assert on.solved and off.solved
    np.testing.assert_array_equal(on.path, off.path)
    assert on.iterations == off.iterations
    # the drawn samples are checked after the search (defer_sample_checks), so the search's checks are
    # the same; the statistics cost one check per sample there
    assert off.checks == on.checks and on.extra["sample_checks"] > 0 and "sample_checks" not in off.extra
    assert off.samples_prior_valid == 0 and on.samples_prior_valid > 0
