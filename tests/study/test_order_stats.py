"""Order statistics by 64-bit keys (study/order_stats.py): the keys keep the floats' order, and
NumPy's ``linear`` percentile from its two order statistics is NumPy's bit for bit.

Covers: twsbr_jax.study.order_stats
"""

from __future__ import annotations

import numpy as np

from twsbr_jax.study.order_stats import float_keys, key_floats, percentile_from, percentile_ranks


def test_percentile_convention_against_numpy():
    rng = np.random.default_rng(5)
    for n in list(range(1, 120)) + [1000, 4097, 65537]:
        x = np.sort(rng.normal(size=n) * 10.0 ** rng.integers(-5, 5))
        for q in (50, 95, 0, 100, 33.3):
            i, j = percentile_ranks(n, q)
            assert percentile_from(x[i], x[j], n, q) == np.percentile(x, q), (n, q)


def test_float_keys_preserve_order():
    rng = np.random.default_rng(1)
    v = np.concatenate([rng.normal(size=500) * 10.0 ** rng.integers(-300, 300, 500),
                        [0.0, -0.0, np.inf, -np.inf, 5e-324, -5e-324]])
    k = float_keys(v)
    np.testing.assert_array_equal(v[np.argsort(k, kind="stable")], np.sort(v, kind="stable"))
    np.testing.assert_array_equal(key_floats(k), v + 0.0)  # -0.0 read as 0.0
