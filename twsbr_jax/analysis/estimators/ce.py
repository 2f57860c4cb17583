"""``ce``: importance sampling with a cross-entropy-adapted Gaussian proposal ``N(mu, diag
sigma^2)`` in standard-normal space, levelled towards the failure region, then frozen."""

from __future__ import annotations

import math
from collections.abc import Generator
from typing import NamedTuple, cast

import numpy as np
import pandas as pd

from twsbr_jax.analysis.estimators.loop import Draws, Spent
from twsbr_jax.analysis.estimators.options import Estimate, RareSearch
from twsbr_jax.study.maps import Z95, wilson_interval

#: CE's bounds on the proposal's standard deviations (standard-normal units): never narrower than
#: the prior, so ``log(phi / q)`` grows at most linearly and every moment of the weights is finite
#: (at ``sigma < 1`` it grows like ``z^2 (1 / sigma^2 - 1) / 2`` where failures extend).
CE_SIGMA = (1.0, 3.0)


def _log_ratio(Z, mu, sd):
    """``log phi(z) - log q(z)`` of the prior over the proposal ``N(mu, diag sd^2)``."""
    u = (Z - mu) / sd
    return np.sum(-0.5 * Z * Z + 0.5 * u * u + np.log(sd), axis=1)


class _Adapted(NamedTuple):
    """The proposal after the levels: ``mu``, ``sd``, the levels' ``rows``, ``frozen`` (the
    level that reached the failure region: its estimate and standard error; None if none did),
    why the levels stopped short, the last level's standard error and the first, plain level's
    Wilson bound."""

    mu: np.ndarray
    sd: np.ndarray
    rows: list
    frozen: tuple[float, float] | None
    why: str
    se: float
    plain: float


def _levels(spent: Spent, d: int, search: RareSearch, rng) -> Generator[np.ndarray, np.ndarray, _Adapted]:
    """Levels of ``batch`` samples, each refitting the proposal to the likelihood-ratio-weighted
    samples below its threshold (the ``p0``-quantile of robustness, or 0), until one reaches 0."""
    M = search.batch
    mu, sd = np.zeros(d), np.ones(d)
    rows: list[dict] = []
    scale, stalls, prev, plain, se, why = None, 0, math.inf, 1.0, math.nan, ""
    for level in range(search.max_levels + 1):
        if search.budget - spent() < M:
            why = "the budget"
            break
        Z = mu + sd * rng.standard_normal((M, d))
        G = yield Z
        lw = _log_ratio(Z, mu, sd)
        if scale is None:  # the first level: the prior itself, plain Monte-Carlo
            scale = 1e-3 * max(abs(float(np.median(G))), 1e-9)
            plain = wilson_interval(int(np.sum(G < 0)), M)[1]
        gam = max(float(np.quantile(G, search.p0)), 0.0)
        elite = G < 0 if gam == 0 else G <= gam
        w = np.exp(lw) * elite
        est = float(np.mean(w))  # the probability of robustness <= gam under the prior
        rows.append(dict(level=level, threshold=gam, p_level=est, simulations=spent(),
                         **{f"mean_{j}": float(mu[j]) for j in range(d)},
                         **{f"std_{j}": float(sd[j]) for j in range(d)}))
        if w.sum() > 0:
            wn = w / w.sum()
            mu = wn @ Z
            sd = np.clip(np.sqrt(wn @ (Z - mu) ** 2), *CE_SIGMA)
        se = float(np.std(w, ddof=1)) / math.sqrt(M)
        if gam == 0:
            return _Adapted(mu.copy(), sd.copy(), rows, (est, se), why, se, plain)
        stalls = stalls + 1 if gam > prev - scale else 0
        prev = gam
        if stalls >= 2 or level == search.max_levels:
            why = "its threshold stopped falling" if stalls >= 2 else f"{search.max_levels} levels"
            break
    return _Adapted(mu, sd, rows, None, why, se, plain)


def _stalled(a: _Adapted, search: RareSearch) -> Estimate:
    """No level reached the failure region: a bound, not an estimate."""
    if not a.rows:
        raise ValueError(f"the budget {search.budget} is too small for one level of {search.batch} simulations")
    last = a.rows[-1]
    bound = min(last["p_level"] + Z95 * a.se, a.plain)
    last["stop"] = a.why
    return Estimate(p=0.0, ci95=(0.0, bound), converged=False, levels=pd.DataFrame(a.rows),
                    proposal=dict(mean=a.mu.tolist(), std=a.sd.tolist()), cov=None,
                    statement=f"no progress towards the failure region after {len(a.rows)} levels ({a.why}; "
                              f"last threshold: robustness <= {last['threshold']:.4g}): p < {bound:.3g} "
                              "at 95 %, a bound (the smaller of that level's event's probability and "
                              "the first, plain level's Wilson bound)")


def _sample(spent: Spent, d: int, n: int, rng, a: _Adapted, M: int) -> Generator[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` weighted indicators ``w 1{violation}`` drawn from the frozen proposal in batches of
    ``M``, a row per batch with its running interval."""
    ys: list[np.ndarray] = []
    for i in range(0, n, M):
        Z = a.mu + a.sd * rng.standard_normal((min(M, n - i), d))
        G = yield Z
        ys.append(np.exp(_log_ratio(Z, a.mu, a.sd)) * (G < 0))
        y = np.concatenate(ys)
        p = float(y.mean())
        se = float(y.std(ddof=1)) / math.sqrt(len(y)) if len(y) > 1 else math.inf
        a.rows.append(dict(level=len(a.rows), threshold=0.0, p_level=p, simulations=spent(),
                           stage="estimate", ci_lo=max(0.0, p - Z95 * se), ci_hi=p + Z95 * se))
    return np.concatenate(ys) if ys else np.zeros(0)


def _estimate(spent: Spent, d: int, search: RareSearch, rng, a: _Adapted) -> Draws:
    """A sample from the frozen proposal of a size set in advance: what the target width needs at
    the last level's coefficient of variation (the whole budget without a target). Stopping once
    the sample's own interval is narrow would read low: a low estimate's standard error is low
    too."""
    M, mu, sd, rows = search.batch, a.mu, a.sd, a.rows
    n = search.budget - spent()
    est0, se0 = cast(tuple, a.frozen)
    if search.target_rel_width is not None and est0 > 0:
        n = min(n, M * max(1, math.ceil((2 * Z95 * se0 / est0 / search.target_rel_width) ** 2)))
    y = yield from _sample(spent, d, n, rng, a, M)
    ys = [y] if len(y) else []
    if not ys or float(np.concatenate(ys).sum()) == 0:  # no estimation batch (or no hit in it)
        p, se = cast(tuple, a.frozen)
        note = "from the level that reached the failure region (the budget left no estimation batch)"
    else:
        y = np.concatenate(ys)
        p = float(y.mean())
        se = float(y.std(ddof=1)) / math.sqrt(len(y))
        hits = int(np.count_nonzero(y))
        note = f"{len(y)} samples from the frozen proposal, {hits} of them violations"
        if hits < 30:  # the weighted mean's spread rests on a few weights
            note += " (few: the central-limit interval is rough)"
    ci = (max(0.0, p - Z95 * se), p + Z95 * se)
    return Estimate(p=p, ci95=ci, converged=True, levels=pd.DataFrame(rows),
                    proposal=dict(mean=mu.tolist(), std=sd.tolist()), cov=se / p if p > 0 else None,
                    statement=f"cross-entropy importance sampling, {note}; central-limit 95 % interval")


def cross_entropy(spent: Spent, d: int, search: RareSearch, rng) -> Draws:
    """The cross-entropy method: the levels adapt the proposal, then batches from it estimate."""
    a = yield from _levels(spent, d, search, rng)
    if a.frozen is None:
        return _stalled(a, search)
    return (yield from _estimate(spent, d, search, rng, a))
