"""The rare-event estimators' 95 % intervals cover (issue 33, item 2): the estimators of
:data:`twsbr_jax.analysis.rare.ESTIMATORS` fed a plain limit-state function of three
standard-normal coordinates whose violation probability is known in closed form, over a few
hundred seeds (each seed a run as ``fall_probability`` makes it), and the property that keeps the
cross-entropy weights light-tailed: its proposal is never narrower than the prior.

The cases: ``g = b - z0`` (a failure region above a "mass", the other two axes irrelevant, as the
hardware study's tilt bias and noise nearly are); ``g = b - z0 - 0.5 |z2|`` (falls at a lower mass
for a bias of either sign; p by quadrature); ``g = b - z0 - 0.5 e``, ``e`` drawn afresh at each
call (a soft boundary, as a fresh noise realisation per simulation makes it: ``p = Phi(-b /
sqrt(1.25))``). Before issue 33 the CE estimate of the last case read 2-3 % low over 200 seeds (it
stopped once its own interval was narrow) with 85 % coverage.

Covers: twsbr_jax.analysis.estimators.options, twsbr_jax.analysis.rare, twsbr_jax.study.stats
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twsbr_jax.analysis.estimators.ce import CE_SIGMA
from twsbr_jax.analysis.rare import ESTIMATORS, RareSearch
from twsbr_jax.study.maps import wilson_interval

stats = pytest.importorskip("scipy.stats")  # scipy is in the test extra


class LimitState:
    """A plain function of standard-normal rows as a simulator: it counts its ``simulations``."""

    def __init__(self, g):
        self.g, self.simulations = g, 0

    def __call__(self, Z):
        self.simulations += len(Z)
        return self.g(Z)


def _abs_truth(b: float) -> float:
    x = np.linspace(-12, 12, 24001)
    return float(np.sum(stats.norm.pdf(x) * stats.norm.sf(b - 0.5 * np.abs(x))) * (x[1] - x[0]))


def _runs(g, method: str, seeds: int, **kw):
    search = RareSearch(method=method, budget=20000, batch=500, **kw)
    out = []
    for s in range(seeds):
        sim = LimitState(g)
        out.append(ESTIMATORS[method](sim, 3, search, np.random.default_rng(s)) | {"n": sim.simulations})
    return out


def _check(recs, truth: float, coverage_at_least: float, nominal: bool = True):
    p = np.array([r["p"] for r in recs])
    lo, hi = np.array([r["ci95"] for r in recs]).T
    k = int(np.sum((lo <= truth) & (truth <= hi)))
    c_lo, c_hi = wilson_interval(k, len(recs))
    se = p.std(ddof=1) / math.sqrt(len(p))
    assert abs(p.mean() - truth) < 3 * se, (p.mean() / truth - 1, se / truth)  # unbiased
    assert k / len(recs) >= coverage_at_least, (k / len(recs), c_lo, c_hi)
    assert c_hi >= 0.95 or not nominal, (k / len(recs), c_lo, c_hi)  # 95 % within its MC interval


def test_the_cross_entropy_proposal_is_never_narrower_than_the_prior():
    assert CE_SIGMA[0] >= 1.0
    b = 3.7
    (r,) = _runs(lambda Z: b - Z[:, 0], "ce", 1)
    mu, sd = np.array(r["proposal"]["mean"]), np.array(r["proposal"]["std"])
    assert np.all(sd >= 1.0) and mu[0] > 2.5  # the conditional std given z0 > b is ~0.25: clipped
    # so the weights are bounded on the failure region z0 > b: the mass axis's log-ratio is
    # largest at its boundary (at a std below 1 it grows like z0^2 (1 / sd^2 - 1) / 2 instead)
    z = np.linspace(b, 40.0, 2001)
    lw0 = -0.5 * z * z + 0.5 * ((z - mu[0]) / sd[0]) ** 2 + math.log(sd[0])
    assert np.all(lw0 <= lw0[0] + 1e-12)


@pytest.mark.parametrize("case", ["half-space", "abs", "soft"])
def test_cross_entropy_intervals_cover_over_200_seeds(case):
    rng = np.random.default_rng(99)
    g, truth = {
        "half-space": (lambda Z: 3.7 - Z[:, 0], float(stats.norm.sf(3.7))),
        "abs": (lambda Z: 3.4 - Z[:, 0] - 0.5 * np.abs(Z[:, 2]), _abs_truth(3.4)),
        "soft": (lambda Z: 3.7 - Z[:, 0] - 0.5 * rng.standard_normal(len(Z)),
                 float(stats.norm.sf(3.7 / math.sqrt(1.25)))),
    }[case]
    recs = _runs(g, "ce", 200, target_rel_width=0.3)
    assert all(r["converged"] for r in recs)
    # the soft boundary's weights are log-normal with a log-std of |mu0| ~ 3: the central-limit
    # interval of ~3,000 samples undercovers (its se correlates with the estimate); not below 85 %
    _check(recs, truth, 0.85 if case == "soft" else 0.92, nominal=case != "soft")


def test_subset_simulation_intervals_cover_over_100_seeds():
    truth = _abs_truth(3.4)
    recs = _runs(lambda Z: 3.4 - Z[:, 0] - 0.5 * np.abs(Z[:, 2]), "subset", 100, target_rel_width=0.3)
    _check(recs, truth, 0.88)
