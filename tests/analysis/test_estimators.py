"""The fall-probability estimators (twsbr_jax.analysis.estimators) in their ask/tell shape on a
closed form instead of the simulator: robustness ``2.5 - z_0``, so ``p = 1 - Phi(2.5)``.

Covers: twsbr_jax.analysis.estimators.ce, twsbr_jax.analysis.estimators.loop,
    twsbr_jax.analysis.estimators.mc, twsbr_jax.analysis.estimators.options,
    twsbr_jax.analysis.estimators.subset
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twsbr_jax.analysis.estimators.ce import cross_entropy
from twsbr_jax.analysis.estimators.loop import estimate
from twsbr_jax.analysis.estimators.mc import monte_carlo
from twsbr_jax.analysis.estimators.options import RareSearch
from twsbr_jax.analysis.estimators.subset import subset_simulation

P = 0.5 * math.erfc(2.5 / math.sqrt(2.0))  # 0.00621


class Tally:
    def __init__(self):
        self.n = 0

    def spent(self) -> int:
        return self.n

    def __call__(self, Z):
        self.n += len(Z)
        return 2.5 - Z[:, 0]


@pytest.mark.parametrize("method, make", [("mc", monte_carlo), ("ce", cross_entropy), ("subset", subset_simulation)])
def test_each_estimator_brackets_the_closed_form(method, make):
    search = RareSearch(method=method, budget=40_000, batch=2000, target_rel_width=0.3)
    t = Tally()
    r = estimate(make(t.spent, 2, search, np.random.default_rng(3)), t)
    assert r.converged and r.ci95[0] <= P <= r.ci95[1], r
    assert t.n <= search.budget and len(r.levels) >= 1


def test_a_stalled_level_search_gives_a_bound_not_an_estimate():
    """No failure region at all (robustness 1 everywhere): ce stops after its threshold stalls."""
    t = Tally()
    r = estimate(cross_entropy(t.spent, 1, RareSearch(method="ce", budget=10_000, batch=500),
                               np.random.default_rng(0)), lambda Z: t(Z) * 0 + 1.0)
    assert not r.converged and r.p == 0.0 and r.ci95[1] > 0
    assert "no progress towards the failure region" in r.statement
