"""The defensive mixture: its schedule, its parsing, and how a BucketSampler draws with it."""

from __future__ import annotations

import numpy as np
import pytest
from pdmp.bucket import Bucket, BucketSampler
from pdmp.errors import ConfigurationError, PlanningError
from pdmp.inprocess import InProcessConfig
from pdmp.mixture import DEFAULT, OFF, DefensiveMixture, from_option
from pdmp.space import JointSpace
from pdmp.types import SampleSource


def _space(dof: int = 2) -> JointSpace:
    return JointSpace(tuple(f"j{i}" for i in range(dof)), np.zeros(dof), np.ones(dof), np.zeros(dof, bool))


def _morphed_bucket(n: int, capacity: int | None = None) -> Bucket:
    """A bucket holding ``n`` samples tagged MORPHED whose joint 0 is ``2 + i`` (outside the prior's box)."""
    b = Bucket(capacity or max(n, 1), _space(), np.random.default_rng(0))
    Q = np.zeros((n, 2))
    Q[:, 0] = 2 + np.arange(n)
    b.push_batch(Q, np.full(n, SampleSource.MORPHED, dtype=np.uint8))
    return b


class _Clock:
    """A hand-driven monotonic clock: ``sample`` reads it, the test moves it."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_share_is_zero_then_ramps_linearly_then_holds():
    d = DefensiveMixture(start_s=1.0, ramp_s=2.0, max_share=0.5)
    assert d.share(0.0) == 0.0 and d.share(0.999) == 0.0 and d.share(1.0) == 0.0
    assert d.share(2.0) == pytest.approx(0.25)
    assert d.share(3.0) == pytest.approx(0.5) and d.share(1e6) == pytest.approx(0.5)
    step = DefensiveMixture(start_s=0.5, ramp_s=0, max_share=0.3)
    assert step.share(0.49) == 0.0 and step.share(0.5) == pytest.approx(0.3)
    assert not OFF.enabled and OFF.share(1e9) == 0.0
    assert DefensiveMixture() == DefensiveMixture(1.0, 2.0, 1.0)  # the documented default


def test_parse_and_validation():
    assert DefensiveMixture.parse("0.5,2,0.25") == DefensiveMixture(0.5, 2.0, 0.25)
    for off in ("off", "None", "0", " "):
        assert not DefensiveMixture.parse(off).enabled
    for bad in ("1,2", "a,b,c", "1,2,1.5", "-1,1,0.5", "1,2,3,4", "inf,1,1"):
        with pytest.raises(ConfigurationError, match="defensive|DefensiveMixture"):
            DefensiveMixture.parse(bad)
    with pytest.raises(ConfigurationError, match="ramp_s"):
        DefensiveMixture(ramp_s=-5)
    with pytest.raises(ConfigurationError, match="start_s"):
        DefensiveMixture(start_s="1")
    with pytest.raises(ConfigurationError, match="max_share"):
        DefensiveMixture(max_share=True)
    assert DefensiveMixture(1, 2, 0.5).to_dict() == {"start_s": 1.0, "ramp_s": 2.0, "max_share": 0.5}
    assert from_option(None) is DEFAULT and from_option("off") == OFF  # an absent option is the default
    assert from_option("0.5,2,0.25") == DefensiveMixture(0.5, 2.0, 0.25)


def test_without_a_mixture_the_sampler_only_pops():
    b = _morphed_bucket(50)
    s = BucketSampler(b)
    got = [s.sample() for _ in range(50)]
    assert [q[0] for q, _ in got] == list(range(2, 52))  # FIFO, every held sample handed out
    assert all(src is SampleSource.MORPHED for _, src in got)
    assert b.stats().prior_defensive == 0
    assert BucketSampler(b, OFF).defensive is None  # a disabled mixture needs no rng


def test_after_start_the_prior_share_follows_the_schedule_and_held_samples_stay():
    clock = _Clock()
    b = _morphed_bucket(5000)
    s = BucketSampler(b, DefensiveMixture(start_s=1.0, ramp_s=0, max_share=0.5), rng=np.random.default_rng(1),
                      clock=clock)
    early = [s.sample() for _ in range(100)]
    assert all(x is SampleSource.MORPHED for _, x in early)  # the paper's sampler until start_s
    clock.t += 1.0
    got = [s.sample() for _ in range(4000)]
    src = np.array([int(x) for _, x in got])
    share = float((src == SampleSource.PRIOR).mean())
    assert 0.46 < share < 0.54  # binomial: 4000 coins at p = 0.5, sd 0.008
    prior_q = np.stack([q for q, x in got if x is SampleSource.PRIOR])
    assert (prior_q < 1).all()  # drawn from the box, not taken from the bucket
    morphed_q = [q[0] for q, x in early + got if x is SampleSource.MORPHED]
    assert morphed_q == list(range(2, 2 + len(morphed_q)))  # in order: none skipped or lost
    st = b.stats()
    n_prior = int((src == SampleSource.PRIOR).sum())
    assert st.prior_defensive == n_prior and st.popped_prior == n_prior and st.prior_fallback == 0
    assert len(b) == 5000 - 100 - (4000 - n_prior)  # what the coin left in the bucket is still there


def test_the_ramp_follows_the_clock_reset_restarts_it_and_the_coin_is_seeded():
    def run(seed: int) -> tuple[list[int], list[int]]:
        clock = _Clock()
        s = BucketSampler(_morphed_bucket(3000), DefensiveMixture(start_s=1.0, ramp_s=2.0, max_share=1.0),
                          rng=np.random.default_rng(seed), clock=clock)
        shares = []
        for t in (0.5, 1.5, 2.5, 3.5):  # share 0, 0.25, 0.75, 1
            clock.t = 100.0 + t
            shares.append(sum(int(s.sample()[1]) == SampleSource.PRIOR for _ in range(400)))
        s.reset()  # a new query: the clock starts again (t = 0 now)
        after = [int(s.sample()[1]) for _ in range(100)]
        return shares, after

    shares, after = run(3)
    assert shares[0] == 0 and shares[3] == 400
    assert 70 < shares[1] < 130 and 270 < shares[2] < 330  # 400 coins at p 0.25 / 0.75, sd 9
    assert all(x == SampleSource.MORPHED for x in after)
    assert run(3) == run(3) and run(3) != run(4)


def test_an_enabled_mixture_needs_a_generator_and_the_config_checks_its_type():
    with pytest.raises(ConfigurationError, match="rng"):
        BucketSampler(_morphed_bucket(1), DefensiveMixture())
    with pytest.raises(PlanningError, match="defensive"):
        InProcessConfig(defensive="1,2,1")


class _NoFeed:
    """A producer that never pushes: every pop of the bucket falls back to the prior."""

    def start(self):
        return self

    def stop(self, timeout=None):
        pass


def test_inprocess_queries_each_restart_the_mixture_and_report_its_draws():
    from pdmp.inprocess import InProcessPDMP
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene
    from pdmp.types import PlanStatus

    robot, scene = load_robot("jaco"), builtin_scene("cupboard", "jaco")
    cfg = InProcessConfig(planner="rrtc", sampler="pdmp", seed=0,
                          defensive=DefensiveMixture(start_s=0.0, ramp_s=0.0, max_share=1.0))
    with InProcessPDMP(robot, scene, None, cfg, producer_factory=lambda b: _NoFeed()) as pd:
        resets, reset = [], pd.sampler.reset
        pd.sampler.reset = lambda rng=None: (resets.append(rng), reset(rng))
        for i in range(2):
            r = pd.plan(budget_s=30.0)  # the scene's own query: hundreds of samples
            assert r.status is PlanStatus.SOLVED, r.message
            b = r.extra["bucket"]
            # from t = 0 every sample is the mixture's: none meets the empty bucket as a fallback
            assert b["popped"] > 0 and b["prior_defensive"] == b["popped"] and b["prior_fallback"] == 0
            assert r.samples_prior == b["popped"] and r.samples_morphed == 0
            assert len(resets) == i + 1  # each query starts the mixture's clock again
