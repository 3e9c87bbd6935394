"""A defensive mixture for long queries: the uniform prior's share grows with the time a query has run.

The morph (paper eq. 5) moves samples away from what the map calls occupied. Its sampler keeps the
whole box as support (the producer's ``epsilon`` share of prior samples, and the empty-bucket
fallback), so the planner stays probabilistically complete, but where a query's solution needs
configurations *near* obstacles (a narrow passage, a goal deep in a compartment) the morphed
density there is small, and a few queries take many times uniform's time or miss the budget.

Defensive importance sampling (Hesterberg, Technometrics 1995) mixes the proposal with the nominal
density so that no region is ever sampled much less than under the nominal one. Here the mixture
weight depends on how long the query has run, ``t`` seconds since the sampler's :meth:`reset`:

    share(t) = max_share * clip((t - start_s) / ramp_s, 0, 1)

so a query solved within ``start_s`` (the typical one) draws exactly what the paper's planner
draws, and one that has not is handed over gradually to the uniform prior, whose density is at
least ``max_share`` times uniform's everywhere once the ramp is done. With ``max_share = 1`` (the
default) a query still unsolved after ``start_s + ramp_s`` goes on as uniform sampling would, from
the trees or roadmap it has grown, so the morph's misses (a passage it emptied) cost at most that
long. ``max_share = 0`` (:data:`OFF`) is the paper's sampler.

Seconds, not samples: the planners draw at very different rates (RRT-Connect 4000-4500 samples/s
here, RRT* about 2300, Lazy-PRM* 350-4400), and what a robot's user bounds is time. The default
(1 s, then over 2 s more) leaves the typical query alone: PDMP-RRT-Connect's median query on the
Jaco's built-in scenes takes 0.3-0.9 s here.
"""

from __future__ import annotations

import argparse
import math
import numbers
import os
from dataclasses import dataclass

import numpy as np

from .errors import ConfigurationError


@dataclass(frozen=True)
class DefensiveMixture:
    """``share(t)``: the probability that a sample drawn ``t`` seconds into a query comes from the prior
    instead of the bucket (see the module docstring).

    ``start_s``: seconds before the share begins to grow; ``ramp_s``: seconds over which it grows
    from 0 to ``max_share`` (0: at once); ``max_share`` in [0, 1] (0 disables the mixture).
    """

    start_s: float = 1.0
    ramp_s: float = 2.0
    max_share: float = 1.0

    def __post_init__(self) -> None:
        for name in ("start_s", "ramp_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v < 0:
                raise ConfigurationError(f"DefensiveMixture.{name} = {v!r}: finite seconds >= 0")
        m = self.max_share
        if isinstance(m, bool) or not isinstance(m, numbers.Real) or not 0.0 <= m <= 1.0:
            raise ConfigurationError(f"DefensiveMixture.max_share = {self.max_share!r}: must be in [0, 1]")

    @property
    def enabled(self) -> bool:
        return self.max_share > 0.0

    def share(self, t: float) -> float:
        """Prior share ``t`` seconds into a query."""
        if t < self.start_s:
            return 0.0
        if self.ramp_s == 0:
            return float(self.max_share)
        return float(self.max_share) * min(1.0, (t - self.start_s) / self.ramp_s)

    @classmethod
    def parse(cls, text: str) -> DefensiveMixture:
        """``"START_S,RAMP_S,MAX_SHARE"`` (e.g. ``1,2,1``), or ``off`` / ``none`` / ``0`` for none
        (``max_share`` 0). Raises ConfigurationError on anything else."""
        t = str(text).strip().lower()
        if t in ("off", "none", "0", ""):
            return cls(max_share=0.0)
        parts = t.split(",")
        if len(parts) != 3:
            raise ConfigurationError(f"defensive mixture {text!r}: 'START_S,RAMP_S,MAX_SHARE' or 'off'")
        try:
            start, ramp, share = (float(x) for x in parts)
        except ValueError as e:
            raise ConfigurationError(f"defensive mixture {text!r}: 'START_S,RAMP_S,MAX_SHARE' ({e})") from None
        return cls(start, ramp, share)

    def to_dict(self) -> dict[str, float]:
        return {"start_s": float(self.start_s), "ramp_s": float(self.ramp_s), "max_share": float(self.max_share)}


OFF = DefensiveMixture(max_share=0.0)
DEFAULT = DefensiveMixture()  # what InProcessConfig, the benchmarks and the planner service use unless told


def from_option(text: str | None) -> DefensiveMixture:
    """The mixture a ``--defensive`` option names: :data:`DEFAULT` when it was not given (None), else
    :meth:`DefensiveMixture.parse` of it."""
    return DEFAULT if text is None else DefensiveMixture.parse(text)


def add_defensive_argument(p: argparse.ArgumentParser, env: str | None = None) -> None:
    """``--defensive START_S,RAMP_S,MAX_SHARE | off`` on ``p``, its value read back by :func:`from_option`
    (absent: None, i.e. :data:`DEFAULT`). ``env``: an environment variable whose value, when set, is the
    option's default (the services are configured by environment)."""
    d = DEFAULT
    p.add_argument("--defensive", default=(os.environ.get(env) or None) if env else None,
                   metavar="START_S,RAMP_S,SHARE",
                   help="PDMP's defensive mixture (pdmp.mixture): START_S seconds into a query the prior's share "
                        "begins to grow, reaching SHARE RAMP_S seconds later; 'off' is the paper's sampler (default "
                        f"{d.start_s:g},{d.ramp_s:g},{d.max_share:g}" + (f"; env {env})" if env else ")"))


def coin_rng(seed: int) -> np.random.Generator:
    """The mixture's coin for a query of ``seed``: its own stream (``[seed, 0xDEF]``), so the prior
    fallback's samples stay those a ``seed`` without the mixture would draw."""
    return np.random.default_rng([int(seed), 0xDEF])
