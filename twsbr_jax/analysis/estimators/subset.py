"""``subset``: subset simulation (Au & Beck 2001) with conditional sampling in standard-normal
space (Papaioannou et al. 2015), independent runs pooled until the interval is narrow enough."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from twsbr_jax.analysis.estimators.loop import Draws, Spent
from twsbr_jax.analysis.estimators.options import Estimate, RareSearch, lognormal_interval, narrow
from twsbr_jax.study.maps import wilson_interval


def _gamma(ind: np.ndarray) -> float:
    """Au & Beck's correlation factor of a level's chains: ``ind`` is ``(steps, chains)`` of
    0/1, ``gamma = 2 sum_k (1 - k/Ns) rho_k``."""
    ns, nc = ind.shape
    p = ind.mean()
    r0 = p * (1 - p)
    if ns < 2 or r0 <= 0:
        return 0.0
    g = 0.0
    for k in range(1, ns):
        rk = float(np.mean(ind[:-k] * ind[k:])) - p * p
        g += 2 * (1 - k / ns) * rk / r0
    return max(g, 0.0)


def _subset_run(spent: Spent, d: int, search: RareSearch, rng, budget: int, run: int):
    """One subset-simulation run: ``(p, cov, converged, bound, rows)``."""
    N, nc = search.batch, search.chains
    ns = N // nc
    sigma = 0.6  # of the conditional-sampling step; rho = sqrt(1 - sigma^2)
    start = spent()
    Z = rng.standard_normal((N, d))
    G = yield Z
    plain = wilson_interval(int(np.sum(G < 0)), N)[1]  # level 0 is plain Monte-Carlo
    chains_ind = None  # the previous level's chain states, (steps, chains) of G
    prob, delta2 = 1.0, 0.0
    rows: list[dict[str, Any]] = []
    scale = 1e-3 * max(abs(float(np.median(G))), 1e-9)
    stalls, prev = 0, math.inf
    for level in range(search.max_levels + 1):
        order = np.argsort(G, kind="stable")
        b = float(G[order[nc - 1]])
        final = b < 0 or float(np.mean(G < 0)) >= search.p0
        thr = 0.0 if final else b
        inside = G < 0 if final else G <= b
        p_i = float(np.mean(inside))
        gam = 0.0 if chains_ind is None else _gamma((chains_ind < 0) if final else (chains_ind <= b))
        delta2 += (1 - p_i) / (N * p_i) * (1 + gam) if p_i > 0 else math.inf
        prob *= p_i
        rows.append(dict(run=run, level=level, threshold=thr, p=prob, p_level=p_i, gamma=gam,
                         simulations=spent(), sigma=sigma if level else None))
        if final:
            return prob, math.sqrt(delta2), True, None, rows
        stalls = stalls + 1 if b > prev - scale else 0
        prev = b
        # the event robustness <= b holds the failure region: its probability bounds p, as does
        # the first level's plain Monte-Carlo (Wilson); the smaller bound is kept
        bound = min(lognormal_interval(prob, math.sqrt(delta2))[1], plain)
        cost = N - nc
        if stalls >= 2 or level == search.max_levels or spent() - start + cost > budget:
            why = ("its threshold stopped falling" if stalls >= 2 else
                   f"{search.max_levels} levels" if level == search.max_levels else "the budget")
            rows[-1]["stop"] = why
            return 0.0, None, False, (bound, b, level + 1, why), rows
        seeds = order[:nc] if np.sum(G <= b) <= nc else rng.choice(np.flatnonzero(G <= b), nc, replace=False)
        zc, gc = Z[seeds].copy(), G[seeds].copy()
        Zs, Gs = [zc.copy()], [gc.copy()]
        acc = 0
        rho = math.sqrt(1 - sigma * sigma)
        for _ in range(ns - 1):
            cand = rho * zc + sigma * rng.standard_normal(zc.shape)
            gn = yield cand
            ok = gn <= b
            acc += int(ok.sum())
            zc[ok], gc[ok] = cand[ok], gn[ok]
            Zs.append(zc.copy())
            Gs.append(gc.copy())
        rate = acc / (nc * (ns - 1)) if ns > 1 else 0.44
        rows[-1]["acceptance"] = rate
        sigma = float(np.clip(sigma * math.exp(rate - 0.44), 0.05, 1.0))
        chains_ind = np.stack(Gs)  # (steps, chains)
        Z, G = np.concatenate(Zs), chains_ind.ravel()
    raise AssertionError("unreachable")  # pragma: no cover - the loop returns at its last level


def subset_simulation(spent: Spent, d: int, search: RareSearch, rng) -> Draws:
    """Independent runs of subset simulation, pooled until the interval is narrow enough."""
    runs: list[tuple[float, float]] = []
    rows: list[dict[str, Any]] = []
    while True:
        left = search.budget - spent()
        if runs and left < search.batch:
            break
        p, cov, ok, bound, r = yield from _subset_run(spent, d, search, rng, left, len(runs))
        rows += r
        if not ok:
            if runs:  # a later run fell short: the earlier ones stand
                break
            bnd, b, levels, why = bound
            return Estimate(p=0.0, ci95=(0.0, bnd), converged=False, levels=pd.DataFrame(rows),
                            proposal=None, cov=None,
                            statement=f"no progress towards the failure region after {levels} levels "
                                      f"({why}; last threshold: robustness <= {b:.4g}): p < {bnd:.3g} "
                                      "at 95 %, a bound (the smaller of that level's event's probability "
                                      "and the first, plain level's Wilson bound)")
        runs.append((p, cov))
        pm = float(np.mean([q for q, _ in runs]))
        var = sum((q * c) ** 2 for q, c in runs) / len(runs) ** 2
        cov_m = math.sqrt(var) / pm if pm > 0 else math.inf
        ci = lognormal_interval(pm, cov_m)
        if search.target_rel_width is None or narrow(ci, pm, search):
            break
    pm = float(np.mean([q for q, _ in runs]))
    var = sum((q * c) ** 2 for q, c in runs) / len(runs) ** 2
    cov_m = math.sqrt(var) / pm
    ci = lognormal_interval(pm, cov_m)
    return Estimate(p=pm, ci95=ci, converged=True, levels=pd.DataFrame(rows), proposal=None, cov=cov_m,
                    statement=f"subset simulation, {len(runs)} run(s) of {search.batch} samples a level "
                              f"(p0 {search.p0:g}); interval from Au & Beck's c.o.v. {cov_m:.3g}")
