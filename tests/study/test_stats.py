"""The statistics of summaries (study/stats.py): the Wilson interval against SciPy and the
formula, and sample-size planning against a brute-force search.

Covers: twsbr_jax.study.stats
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from twsbr_jax.study.stats import Z95, plan_samples, samples_needed, wilson_interval


def test_wilson_interval_against_scipy_and_the_formula():
    stats = pytest.importorskip("scipy.stats")  # scipy is in the test extra
    for k, n in ((0, 10), (3, 10), (10, 10), (77, 1000), (1, 3)):
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)
    p, n, z = 0.3, 50, 1.959963984540054  # the hand formula
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert wilson_interval(15, 50) == pytest.approx((c - h, c + h), rel=1e-12)


def _brute_needed(p: float, w: float, z: float = Z95) -> int:
    """The first n whose Wilson interval, written out by hand, is at most ``w`` wide."""
    n = 1
    while True:
        den = 1 + z * z / n
        half = z / den * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        if 2 * half <= w:
            return n
        n += 1


def test_samples_needed_against_brute_force():
    for p in (0.0, 1.0, 0.5, 0.03, 0.001, 0.25, 0.9):
        for w in (0.9, 0.3, 0.1, 0.02, 0.007):
            assert samples_needed(p, w) == _brute_needed(p, w), (p, w)
    for n in (1, 10, 1000):  # at p = 0 the width is the upper bound of wilson_interval(0, n)
        w = wilson_interval(0, n)[1]
        assert samples_needed(0.0, w) <= n and samples_needed(0.0, w * 0.999) > n
    with pytest.raises(ValueError, match="width"):
        samples_needed(0.1, 0.0)
    s = plan_samples(pd.DataFrame({"fall_probability": [0.0, 0.04, 0.5]}), 0.05, 0.5)
    assert s.samples_needed.isna().tolist() == [True, False, False]  # relative at 0: none
    assert s.samples_needed[1] == max(_brute_needed(0.04, 0.05), _brute_needed(0.04, 0.02))
