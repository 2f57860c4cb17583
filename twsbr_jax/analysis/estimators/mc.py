"""``mc``: plain Monte-Carlo in batches of ``batch`` from the prior; the Wilson score 95 %
interval."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from twsbr_jax.analysis.estimators.loop import Draws, Spent
from twsbr_jax.analysis.estimators.options import Estimate, RareSearch, narrow
from twsbr_jax.study.maps import wilson_interval


def monte_carlo(spent: Spent, d: int, search: RareSearch, rng, k: int = 0, n: int = 0, rows=None) -> Draws:
    """Batches of ``batch`` from the prior until the Wilson interval is narrow enough or the
    budget spent; ``k`` violations in ``n`` simulations (and their ``rows``) already drawn."""
    rows = [] if rows is None else rows
    while True:
        ci = wilson_interval(k, n) if n else (0.0, 1.0)
        if n and (narrow(ci, k / n, search) or n >= search.budget):
            break
        m = min(search.batch, search.budget - n)
        g = yield rng.standard_normal((m, d))
        k, n = k + int(np.sum(g < 0)), n + m
        rows.append(dict(level=len(rows), simulations=spent(), violations=k, p=k / n,
                         ci_lo=wilson_interval(k, n)[0], ci_hi=wilson_interval(k, n)[1]))
    p = k / n
    if k == 0:
        statement = (f"no violation in {n} simulations: p < {ci[1]:.3g} at 95 % (Wilson); plain "
                     "Monte-Carlo cannot resolve it with this budget, try --method ce or subset")
    else:
        statement = f"{k} violations in {n} simulations (plain Monte-Carlo, Wilson 95 % interval)"
    return Estimate(p=p, ci95=ci, converged=True, statement=statement, levels=pd.DataFrame(rows),
                    proposal=None, cov=math.sqrt((1 - p) / (n * p)) if k else None)
