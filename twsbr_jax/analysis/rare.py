"""Rare-event probabilities: how probable it is that a requirement is violated (``no-fall`` by
default: a fall) under a sweep's distributions, with a 95 % interval and the simulations spent
(docs/rare-events.md).

**The space.** Each random axis of a :class:`~twsbr_jax.SweepPlan` (uniform, log-uniform,
normal, truncated normal, log-normal) is one coordinate ``z_j`` of a standard-normal space,
mapped to its value by the axis's inverse CDF, ``x_j = F_j^{-1}(Phi(z_j))`` (a normal axis:
``mean + std * z``; exact in both tails). Fixed values stay fixed; a grid or a set of several
values is refused (run one estimate per grid point). A value below an axis's physical domain
(a normal mass below 0) is clipped to it, as the worst-case box is. Sensor noise is not a
coordinate: every simulation gets a fresh sample index (``offset + i`` of the plan's seed), so a
fresh noise realisation from its prior; only the parameters are levelled or tilted.

**The event** is ``robustness < 0`` of the requirements' conjunction (no-fall always included;
:mod:`twsbr_jax.sim.requirements`).

**Estimators** (one compiled program of ``batch`` rows, reused by every batch of a run):

* ``mc``: plain Monte-Carlo in batches of ``batch``; the Wilson score 95 % interval.
* ``subset``: subset simulation (Au & Beck 2001) with conditional sampling in standard-normal
  space (Papaioannou et al. 2015: ``z' = rho z + sqrt(1 - rho^2) e``, accepted where its
  robustness is below the level's threshold; ``rho`` adapted towards 44 % acceptance). A level
  holds ``batch`` samples: ``batch * p0`` chains from the seeds below the ``p0``-quantile of
  robustness, each step of all chains one batch of ``batch * p0`` simulations. Its interval: Au &
  Beck's coefficient of variation, ``delta^2 = sum_i (1 - P_i) / (N P_i) (1 + gamma_i)``, the
  ``gamma_i`` estimated from the chains' indicator correlations (levels taken as uncorrelated,
  which Au & Beck note understates it a little), as a log-normal interval
  ``p exp(+-1.96 sqrt(log(1 + delta^2)))``. With ``target_rel_width``, independent runs are
  pooled (their mean, the variance of the mean from each run's) until the width is met.
* ``ce``: importance sampling with a cross-entropy-adapted Gaussian proposal ``N(mu, diag
  sigma^2)`` in standard-normal space: each level draws ``batch`` samples, its threshold the
  ``p0``-quantile of robustness (or 0), and refits ``mu, sigma`` to the likelihood-ratio-weighted
  samples below it; ``sigma`` is kept in ``[1, 3]``, never narrower than the prior (narrower, the
  log weight grows like ``z^2 (1/sigma^2 - 1) / 2`` where failures extend: heavy-tailed weights,
  a low estimate and too narrow an interval). Once a level reaches 0 the proposal is frozen and
  a sample of a size set in advance is drawn from it: what the target width needs at that level's
  coefficient of variation (the whole budget without a target); stopping once its own interval
  is narrow would read low, a low estimate's standard error being low too. Its interval: the
  central-limit one of the weighted mean, ``p +- 1.96 s / sqrt(n)`` (``s`` the weighted
  indicators' sample standard deviation), clipped at 0. A single Gaussian finds one failure
  region: where falls lie on both sides of the nominal (too light and too heavy), use
  ``subset`` or ``mc``.
* ``auto``: a plain Monte-Carlo pilot of ``batch`` simulations; if plain Monte-Carlo's need for
  the target width at the pilot's share, ``(2 * 1.96 / W)^2 (1 - p) / p``, fits the budget,
  Monte-Carlo goes on (the pilot counted), else ``ce`` with at most 5 random axes, ``subset``
  with more.

**No progress.** A level-based run (``subset``, ``ce``) whose threshold fails to fall by
``1e-3`` of the first level's median robustness on two levels running, that reaches
``max_levels``, or runs out of budget before reaching the failure region stops: its result is
``converged = False``, ``p = 0`` and ``ci95 = [0, bound]``, ``bound`` the smaller of the 95 %
upper end of the probability of the last level's event ``robustness <= threshold`` (which holds
the failure region) and the Wilson upper end of the first level, plain Monte-Carlo from the prior
(a bound, not an estimate).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.analysis.worst import Dim, Evaluator, Search
from twsbr_jax.core import validate
from twsbr_jax.sim.requirements import Requirements, parse_requirements
from twsbr_jax.study.axes import LogNormal, LogUniform, Normal, TruncNormal, Uniform
from twsbr_jax.study.batch import run_chunk
from twsbr_jax.study.maps import Z95, wilson_interval
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.sweep import parse_plan

METHODS = ("auto", "mc", "subset", "ce")
#: CE's bounds on the proposal's standard deviations (standard-normal units): never narrower than
#: the prior, so ``log(phi / q)`` grows at most linearly and every moment of the weights is finite
#: (at ``sigma < 1`` it grows like ``z^2 (1 / sigma^2 - 1) / 2``: issue 33).
CE_SIGMA = (1.0, 3.0)
#: auto: the most random axes for which it picks the cross-entropy method.
CE_MAX_AXES = 5


@dataclasses.dataclass(frozen=True)
class RareSearch:
    """How a violation probability is estimated (module docstring). Checked when built."""

    method: str = "auto"
    budget: int = 20000  # simulations at most
    target_rel_width: float | None = 0.3  # stop once (hi - lo) / p of the 95 % interval is below
    batch: int = 1000  # simulations per batch (mc, ce) / samples per level (subset)
    p0: float = 0.1  # conditional probability of a level (subset), elite share (ce)
    seed: int = 0  # of the estimator's own draws, and the noise samples' offset
    max_levels: int = 12

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        object.__setattr__(self, "budget", validate.count("budget", self.budget))
        object.__setattr__(self, "batch", validate.count("batch", self.batch))
        object.__setattr__(self, "seed", validate.integer("seed", self.seed, minimum=0))
        object.__setattr__(self, "max_levels", validate.count("max_levels", self.max_levels))
        p0 = validate.finite("p0", self.p0)
        if not 0.0 < p0 <= 0.5:
            raise ValueError(f"p0 must be in (0, 0.5], got {self.p0!r}")
        object.__setattr__(self, "p0", p0)
        if self.target_rel_width is not None:
            object.__setattr__(self, "target_rel_width",
                               validate.positive("target_rel_width", self.target_rel_width))
        if self.method in ("subset", "ce") and self.budget < self.batch:
            raise ValueError(f"the budget {self.budget} is too small for one level of {self.batch} "
                             "simulations (batch)")
        if self.method == "subset":
            nc = self.chains
            if nc < 2 or self.batch % nc:
                raise ValueError(f"subset simulation needs batch * p0 to be a whole number of chains "
                                 f">= 2 that divides batch; batch {self.batch}, p0 {p0:g} give "
                                 f"{self.batch * p0:g}")

    @property
    def chains(self) -> int:
        """Chains per subset level, ``batch * p0`` (rounded)."""
        return int(round(self.batch * self.p0))


class FallProbability(NamedTuple):
    """The result of :func:`fall_probability`."""

    p: float  # the estimate (0 where not converged)
    ci95: tuple[float, float]
    simulations: int
    method: str
    converged: bool  # False: the run stopped short of the failure region; ci95[1] bounds p
    statement: str
    wall_s: float
    columns: list  # the random axes' result columns, in the standard-normal space's order
    levels: pd.DataFrame  # one row per level (subset, ce) or batch (mc)
    proposal: dict | None  # ce: {"mean": [...], "std": [...]} in standard-normal units
    cov: float | None  # the estimate's coefficient of variation where the method gives one

    @property
    def rel_width(self) -> float:
        """``(hi - lo) / p`` of the 95 % interval (inf at ``p = 0``)."""
        return (self.ci95[1] - self.ci95[0]) / self.p if self.p > 0 else math.inf

    def to_json(self) -> dict:
        return {"p": self.p, "ci95": [self.ci95[0], self.ci95[1]], "simulations": self.simulations,
                "method": self.method, "converged": self.converged, "statement": self.statement,
                "rel_width": None if math.isinf(self.rel_width) else self.rel_width,
                "cov": self.cov, "wall_s": self.wall_s, "columns": self.columns,
                "proposal": self.proposal, "levels": _records(self.levels)}


def _records(df: pd.DataFrame) -> list[dict]:
    """Rows as JSON records, a missing value (NaN) as None."""
    out = []
    for r in df.to_dict(orient="records"):
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else
                        v.item() if isinstance(v, np.generic) else v) for k, v in r.items()})
    return out


# -- the standard-normal space -----------------------------------------------------------------


def _phi_cdf(z):
    from jax.scipy.special import ndtr

    return np.asarray(ndtr(np.asarray(z, np.float64)), np.float64)


def _phi_inv(p):
    from jax.scipy.special import ndtri

    return np.asarray(ndtri(np.asarray(p, np.float64)), np.float64)


def to_physical(axis, z: np.ndarray) -> np.ndarray:
    """The values of a random ``axis`` at standard-normal coordinates ``z``: ``F^{-1}(Phi(z))``,
    computed in whichever tail keeps its digits."""
    z = np.asarray(z, np.float64)
    if isinstance(axis, Normal):
        return axis.mean + axis.std * z
    if isinstance(axis, LogNormal):
        return axis.median * np.exp(axis.sigma * z)
    if isinstance(axis, Uniform):
        return axis.lo + (axis.hi - axis.lo) * _phi_cdf(z)
    if isinstance(axis, LogUniform):
        return np.exp(math.log(axis.lo) + (math.log(axis.hi) - math.log(axis.lo)) * _phi_cdf(z))
    if isinstance(axis, TruncNormal):
        a, b = (axis.lo - axis.mean) / axis.std, (axis.hi - axis.mean) / axis.std
        pa, pb, qa, qb = _phi_cdf([a, b, -a, -b])
        mass = qa - qb if a > 0 else pb - pa  # Phi(b) - Phi(a), from the tail it is small in
        lower = _phi_inv(pa + _phi_cdf(z) * mass)  # from below: exact as z -> -inf
        upper = -_phi_inv(qb + _phi_cdf(-z) * mass)  # from above: exact as z -> inf
        t = np.where(z < 0, lower, upper)
        return axis.mean + axis.std * np.clip(t, a, b)
    raise ValueError(f"{axis!r} is not a random axis")


class Space(NamedTuple):
    """The random axes of a plan (``columns``, ``axes``), its fixed columns' values and each
    random column's physical lower bound ``(value, strict)``."""

    columns: list
    axes: list
    fixed: dict
    lower: dict
    noisy: bool

    def physical(self, Z: np.ndarray) -> np.ndarray:
        """Rows of standard-normal coordinates as rows of values, clipped to the domain."""
        X = np.column_stack([to_physical(ax, Z[:, j]) for j, ax in enumerate(self.axes)]) \
            if self.axes else np.zeros((len(Z), 0))
        for j, c in enumerate(self.columns):
            low, strict = self.lower[c]
            if math.isfinite(low):
                X[:, j] = np.maximum(X[:, j], low + (1e-9 * max(1.0, abs(low)) if strict else 0.0))
        return X


def space_of(plan) -> Space:
    """The standard-normal space of ``plan``'s random axes; a grid or a set of values is refused."""
    p = parse_plan(plan)
    domain = {"Mp_kg": (0.0, True)}
    for spec, _ in p["axes"]:
        domain[spec.column] = (spec.lower, spec.strict)
    columns, axes, fixed = [], [], {}
    for col, ax in p["columns"].items():
        if ax.random:
            columns.append(col)
            axes.append(ax)
        elif ax.fixed:
            fixed[col] = float(ax.points()[0])
        else:
            raise ValueError(f"{col}: {ax.text()!r} is a grid or a set of values; a fall probability "
                             "integrates over random axes only: run one estimate per grid point "
                             "(give it one value)")
    noisy = any(spec.target[0] == "noise" for spec, _ in p["axes"])
    return Space(columns, axes, fixed, {c: domain.get(c, (-math.inf, False)) for c in columns}, noisy)


class Simulator:
    """Robustness of rows of standard-normal coordinates, each simulation with its own fresh
    sample index (its noise realisation): one compiled program of ``batch`` rows."""

    def __init__(self, plan, reqs, space: Space, batch: int, offset: int):
        dims = [Dim(c, "lin", 0.0, 1.0) for c in space.columns]  # values pass through as they are
        self.ev = Evaluator(plan, reqs, dims, space.fixed, Search(population=batch, budget=batch))
        self.space, self.batch, self.next = space, batch, offset
        self.simulations = 0
        self.tick = lambda n: None

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        n = len(Z)
        idx = (self.next + np.arange(n)) % 2**32
        self.next += n
        rows = self.ev.rows(self.space.physical(Z), sample=idx)
        job = self.ev.prep.job._replace(config=self.ev.config)
        out = []
        for i in range(0, n, self.batch):
            df = run_chunk(job, rows.iloc[i:i + self.batch], chunk=self.batch, devices=self.ev.devices,
                           with_linear=False)
            out.append(df["robustness"].to_numpy())
            self.simulations += len(df)
            self.tick(len(df))
        g = np.concatenate(out) if out else np.zeros(0)
        return np.where(np.isfinite(g), g, -1.0)  # a non-finite robustness is a violation


# -- intervals ----------------------------------------------------------------------------------


def lognormal_interval(p: float, cov: float) -> tuple[float, float]:
    """``p exp(-+1.96 s)``, ``s^2 = log(1 + cov^2)``: a 95 % interval for an estimate with
    coefficient of variation ``cov`` that stays positive."""
    s = math.sqrt(math.log1p(cov * cov))
    return p * math.exp(-Z95 * s), p * math.exp(Z95 * s)


def needed_mc(p: float, rel_width: float) -> float:
    """Plain Monte-Carlo's simulations for a 95 % interval of relative width ``rel_width`` at a
    probability ``p``: ``(2 * 1.96 / rel_width)^2 (1 - p) / p`` (inf at ``p = 0``)."""
    return math.inf if p <= 0 else (2 * Z95 / rel_width) ** 2 * (1 - p) / p


def _narrow(ci, p: float, search: RareSearch) -> bool:
    w = search.target_rel_width
    return w is not None and p > 0 and (ci[1] - ci[0]) / p <= w


# -- the estimators -----------------------------------------------------------------------------


def _mc(sim: Simulator, d: int, search: RareSearch, rng, k: int = 0, n: int = 0, rows=None):
    rows = [] if rows is None else rows
    while True:
        ci = wilson_interval(k, n) if n else (0.0, 1.0)
        if n and (_narrow(ci, k / n, search) or n >= search.budget):
            break
        m = min(search.batch, search.budget - n)
        g = sim(rng.standard_normal((m, d)))
        k, n = k + int(np.sum(g < 0)), n + m
        rows.append(dict(level=len(rows), simulations=sim.simulations, violations=k, p=k / n,
                         ci_lo=wilson_interval(k, n)[0], ci_hi=wilson_interval(k, n)[1]))
    p = k / n
    if k == 0:
        statement = (f"no violation in {n} simulations: p < {ci[1]:.3g} at 95 % (Wilson); plain "
                     "Monte-Carlo cannot resolve it with this budget, try --method ce or subset")
    else:
        statement = f"{k} violations in {n} simulations (plain Monte-Carlo, Wilson 95 % interval)"
    return dict(p=p, ci95=ci, converged=True, statement=statement, levels=pd.DataFrame(rows),
                proposal=None, cov=math.sqrt((1 - p) / (n * p)) if k else None)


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


def _subset_run(sim: Simulator, d: int, search: RareSearch, rng, budget: int, run: int):
    """One subset-simulation run: ``(p, cov, converged, bound, rows)``."""
    N, nc = search.batch, search.chains
    ns = N // nc
    sigma = 0.6  # of the conditional-sampling step; rho = sqrt(1 - sigma^2)
    start = sim.simulations
    Z = rng.standard_normal((N, d))
    G = sim(Z)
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
                         simulations=sim.simulations, sigma=sigma if level else None))
        if final:
            return prob, math.sqrt(delta2), True, None, rows
        stalls = stalls + 1 if b > prev - scale else 0
        prev = b
        # the event robustness <= b holds the failure region: its probability bounds p, as does
        # the first level's plain Monte-Carlo (Wilson); the smaller bound is kept
        bound = min(lognormal_interval(prob, math.sqrt(delta2))[1], plain)
        cost = N - nc
        if stalls >= 2 or level == search.max_levels or sim.simulations - start + cost > budget:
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
            gn = sim(cand)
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


def _subset(sim: Simulator, d: int, search: RareSearch, rng):
    runs: list[tuple[float, float]] = []
    rows: list[dict[str, Any]] = []
    while True:
        left = search.budget - sim.simulations
        if runs and left < search.batch:
            break
        p, cov, ok, bound, r = _subset_run(sim, d, search, rng, left, len(runs))
        rows += r
        if not ok:
            if runs:  # a later run fell short: the earlier ones stand
                break
            bnd, b, levels, why = bound
            return dict(p=0.0, ci95=(0.0, bnd), converged=False, levels=pd.DataFrame(rows),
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
        if search.target_rel_width is None or _narrow(ci, pm, search):
            break
    pm = float(np.mean([q for q, _ in runs]))
    var = sum((q * c) ** 2 for q, c in runs) / len(runs) ** 2
    cov_m = math.sqrt(var) / pm
    ci = lognormal_interval(pm, cov_m)
    return dict(p=pm, ci95=ci, converged=True, levels=pd.DataFrame(rows), proposal=None, cov=cov_m,
                statement=f"subset simulation, {len(runs)} run(s) of {search.batch} samples a level "
                          f"(p0 {search.p0:g}); interval from Au & Beck's c.o.v. {cov_m:.3g}")


def _log_ratio(Z, mu, sd):
    """``log phi(z) - log q(z)`` of the prior over the proposal ``N(mu, diag sd^2)``."""
    u = (Z - mu) / sd
    return np.sum(-0.5 * Z * Z + 0.5 * u * u + np.log(sd), axis=1)


def _ce_sample(sim: Simulator, d: int, mu, sd, n: int, rng, rows: list, M: int) -> np.ndarray:
    """``n`` weighted indicators ``w 1{violation}`` drawn from the frozen proposal in batches of
    ``M``, a row per batch with its running interval."""
    ys: list[np.ndarray] = []
    for i in range(0, n, M):
        Z = mu + sd * rng.standard_normal((min(M, n - i), d))
        ys.append(np.exp(_log_ratio(Z, mu, sd)) * (sim(Z) < 0))
        y = np.concatenate(ys)
        p = float(y.mean())
        se = float(y.std(ddof=1)) / math.sqrt(len(y)) if len(y) > 1 else math.inf
        rows.append(dict(level=len(rows), threshold=0.0, p_level=p, simulations=sim.simulations,
                         stage="estimate", ci_lo=max(0.0, p - Z95 * se), ci_hi=p + Z95 * se))
    return np.concatenate(ys) if ys else np.zeros(0)


def _ce(sim: Simulator, d: int, search: RareSearch, rng):
    M = search.batch
    mu, sd = np.zeros(d), np.ones(d)
    rows: list[dict] = []
    scale, stalls, prev, plain = None, 0, math.inf, 1.0
    frozen = None
    for level in range(search.max_levels + 1):
        if search.budget - sim.simulations < M:
            why = "the budget"
            break
        Z = mu + sd * rng.standard_normal((M, d))
        G = sim(Z)
        lw = _log_ratio(Z, mu, sd)
        if scale is None:  # the first level: the prior itself, plain Monte-Carlo
            scale = 1e-3 * max(abs(float(np.median(G))), 1e-9)
            plain = wilson_interval(int(np.sum(G < 0)), M)[1]
        gam = max(float(np.quantile(G, search.p0)), 0.0)
        elite = G < 0 if gam == 0 else G <= gam
        w = np.exp(lw) * elite
        est = float(np.mean(w))  # the probability of robustness <= gam under the prior
        rows.append(dict(level=level, threshold=gam, p_level=est, simulations=sim.simulations,
                         **{f"mean_{j}": float(mu[j]) for j in range(d)},
                         **{f"std_{j}": float(sd[j]) for j in range(d)}))
        if w.sum() > 0:
            wn = w / w.sum()
            mu = wn @ Z
            sd = np.clip(np.sqrt(wn @ (Z - mu) ** 2), *CE_SIGMA)
        if gam == 0:
            se = float(np.std(w, ddof=1)) / math.sqrt(M)
            frozen = (mu.copy(), sd.copy(), est, se)
            break
        stalls = stalls + 1 if gam > prev - scale else 0
        prev = gam
        if stalls >= 2 or level == search.max_levels:
            why = "its threshold stopped falling" if stalls >= 2 else f"{search.max_levels} levels"
            break
    if frozen is None:
        last = rows[-1] if rows else None
        if last is None:
            raise ValueError(f"the budget {search.budget} is too small for one level of {M} simulations")
        se = float(np.std(w, ddof=1)) / math.sqrt(M)
        bound = min(last["p_level"] + Z95 * se, plain)
        rows[-1]["stop"] = why
        return dict(p=0.0, ci95=(0.0, bound), converged=False, levels=pd.DataFrame(rows),
                    proposal=dict(mean=mu.tolist(), std=sd.tolist()), cov=None,
                    statement=f"no progress towards the failure region after {len(rows)} levels ({why}; "
                              f"last threshold: robustness <= {last['threshold']:.4g}): p < {bound:.3g} "
                              "at 95 %, a bound (the smaller of that level's event's probability and "
                              "the first, plain level's Wilson bound)")
    mu, sd, est0, se0 = frozen
    n = search.budget - sim.simulations
    if search.target_rel_width is not None and est0 > 0:
        # the size set in advance from the last level's own draws: stopping once the estimation
        # sample's own interval is narrow would stop on low estimates (their se is low too)
        n = min(n, M * max(1, math.ceil((2 * Z95 * se0 / est0 / search.target_rel_width) ** 2)))
    y = _ce_sample(sim, d, mu, sd, n, rng, rows, M)
    if not len(y) or float(y.sum()) == 0:  # no estimation batch (or no hit in it)
        p, se = est0, se0
        note = "from the level that reached the failure region (the budget left no estimation batch)"
    else:
        p = float(y.mean())
        se = float(y.std(ddof=1)) / math.sqrt(len(y))
        hits = int(np.count_nonzero(y))
        note = f"{len(y)} samples from the frozen proposal, {hits} of them violations"
        if hits < 30:  # the weighted mean's spread rests on a few weights
            note += " (few: the central-limit interval is rough)"
    ci = (max(0.0, p - Z95 * se), p + Z95 * se)
    return dict(p=p, ci95=ci, converged=True, levels=pd.DataFrame(rows),
                proposal=dict(mean=mu.tolist(), std=sd.tolist()), cov=se / p if p > 0 else None,
                statement=f"cross-entropy importance sampling, {note}; central-limit 95 % interval")


#: The estimators by name, each ``(sim, d, search, rng) -> record``; ``sim`` maps rows of ``d``
#: standard-normal coordinates to robustness and counts its ``simulations`` (a :class:`Simulator`,
#: or a plain limit-state function: benchmarks/ce_bias.py, tests/analysis/test_rare_coverage.py).
ESTIMATORS = {"mc": _mc, "subset": _subset, "ce": _ce}


def fall_probability(plan: SweepPlan, requirements: Requirements = ("no-fall",),
                     search: RareSearch | None = None, *, progress: bool = False) -> FallProbability:
    """The probability that ``requirements`` (texts of :mod:`twsbr_jax.sim.requirements`; their
    conjunction, no-fall always included) are violated under ``plan``'s random axes, with a 95 %
    interval, estimated as ``search`` says (module docstring). Everything is checked before
    anything is compiled."""
    from tqdm.auto import tqdm

    search = RareSearch() if search is None else search
    if not validate.x64_enabled():
        raise ValueError("fall probabilities need JAX's 64-bit mode: "
                         "jax.config.update('jax_enable_x64', True) before computing anything")
    reqs = parse_requirements(requirements or ("no-fall",), plan.sim.T)
    space = space_of(plan)
    d = len(space.columns)
    method = search.method
    if d == 0 and not (space.noisy and method in ("mc", "auto")):
        raise ValueError("no random axis: give at least one axis a distribution (e.g. --mp "
                         "truncnormal:3:0.5:0:inf); subset and ce level the random axes")
    if method == "auto" and d > CE_MAX_AXES:
        RareSearch(method="subset", batch=search.batch, p0=search.p0)  # its checks, before the pilot
    offset = (search.seed * 2**27) % 2**32
    rng = np.random.default_rng(search.seed)
    t0 = time.perf_counter()
    sim = Simulator(plan, reqs, space, search.batch if method != "subset" else search.chains, offset)
    bar = tqdm(total=search.budget, unit="sim", desc="fall probability", disable=not progress)
    sim.tick = bar.update
    rec: dict[str, Any]
    if method == "auto":
        m = min(search.batch, search.budget)
        g = sim(rng.standard_normal((m, d)))
        k = int(np.sum(g < 0))
        need = needed_mc(k / m, search.target_rel_width or 0.3)
        if need <= search.budget or d == 0 or search.budget - m < search.batch:
            method = "mc"
            lo, hi = wilson_interval(k, m)
            rows = [dict(level=0, simulations=m, violations=k, p=k / m, ci_lo=lo, ci_hi=hi)]
            rec = _mc(sim, d, search, rng, k, m, rows)
        else:
            method = "ce" if d <= CE_MAX_AXES else "subset"
            if method == "subset":
                sim.batch = search.chains
                search = dataclasses.replace(search, method="subset")
            rec = (_ce if method == "ce" else _subset)(sim, d, search, rng)
            rec["statement"] += f" (auto: a pilot of {m} saw {k} violation(s); its simulations counted)"
    else:
        rec = ESTIMATORS[method](sim, d, search, rng)
    bar.close()
    lo, hi = rec["ci95"]
    w = search.target_rel_width
    if rec["converged"] and w is not None and not (rec["p"] > 0 and (hi - lo) / rec["p"] <= w):
        width = f"{(hi - lo) / rec['p']:.3g}" if rec["p"] > 0 else "unbounded"
        rec["statement"] += f"; the target width {w:g} was not reached within the budget (width {width})"
    return FallProbability(p=float(rec["p"]), ci95=(float(rec["ci95"][0]), float(rec["ci95"][1])),
                           simulations=sim.simulations, method=method, converged=rec["converged"],
                           statement=rec["statement"], wall_s=time.perf_counter() - t0,
                           columns=list(space.columns), levels=rec["levels"],
                           proposal=rec["proposal"], cov=rec["cov"])


# -- figure and files ---------------------------------------------------------------------------


def figure(result: FallProbability, space: Space, path, title: str = "") -> None:
    """The levels' thresholds and probabilities (subset, ce), the proposal against the prior in
    each standard-normal coordinate (ce), or the running estimate with its interval (mc)."""
    import matplotlib.pyplot as plt

    lv = result.levels
    if result.method == "ce" and result.proposal is not None:
        d = len(result.columns)
        fig, axs = plt.subplots(1, d + 1, figsize=(3.2 * (d + 1), 3.2), squeeze=False)
        m_, s_ = np.asarray(result.proposal["mean"]), np.asarray(result.proposal["std"])
        z = np.linspace(min(-5.0, float(np.min(m_ - 4 * s_))), max(5.0, float(np.max(m_ + 4 * s_))), 400)
        for j, col in enumerate(result.columns):
            ax = axs[0, j]
            m, s = result.proposal["mean"][j], result.proposal["std"][j]
            ax.plot(z, np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi), label="prior")
            ax.plot(z, np.exp(-0.5 * ((z - m) / s) ** 2) / (s * math.sqrt(2 * math.pi)), label="proposal")
            # the axis's values on a top scale, ticked at whole standard-normal coordinates
            top = ax.twiny()
            top.set_xlim(ax.get_xlim())
            ticks = np.arange(2 * math.ceil(z[0] / 2), z[-1], 2.0)
            top.set_xticks(ticks, [f"{v:.3g}" for v in to_physical(space.axes[j], ticks)], fontsize=7,
                           rotation=30)
            top.set_xlabel(col, fontsize=8)
            ax.set_xlabel("standard-normal coordinate")
            ax.legend(fontsize=7)
        levels = lv[lv["stage"] != "estimate"] if "stage" in lv.columns else lv
        ax = axs[0, d]
        ax.plot(levels["level"], levels["threshold"], "o-")
        ax.axhline(0.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("CE level")
        ax.set_ylabel("robustness threshold")
    else:
        fig, axs = plt.subplots(1, 2, figsize=(9.0, 3.4), squeeze=False)
        if result.method == "subset":
            for run, g in lv.groupby("run"):
                axs[0, 0].plot(g["level"], g["threshold"], "o-", label=f"run {run}")
                axs[0, 1].semilogy(g["level"], g["p"].clip(lower=1e-300), "o-")
            axs[0, 0].set_xlabel("subset level")
            axs[0, 1].set_xlabel("subset level")
            axs[0, 0].set_ylabel("robustness threshold")
            axs[0, 1].set_ylabel("P(robustness <= threshold)")
            axs[0, 0].legend(fontsize=7)
        else:
            axs[0, 0].plot(lv["simulations"], lv["p"], "o-")
            axs[0, 0].fill_between(lv["simulations"], lv["ci_lo"], lv["ci_hi"], alpha=0.3)
            axs[0, 0].set_xlabel("simulations")
            axs[0, 0].set_ylabel("violation share (Wilson 95 %)")
            axs[0, 1].axis("off")
        axs[0, 0].axhline(0.0, color="k", lw=0.8, ls=":")
    lo, hi = result.ci95
    fig.suptitle(f"{title}\n{result.method}: p = {result.p:.3g} [{lo:.3g}, {hi:.3g}] 95 %, "
                 f"{result.simulations} simulations", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save(result: FallProbability, plan, requirements, out) -> dict:
    """Write ``fall_probability.json`` (the result, its levels) and ``fall_probability.png``
    into directory ``out``; returns the JSON record."""
    import json
    import pathlib

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = result.to_json()
    rec["requirements"] = [str(r) for r in (requirements or ("no-fall",))]
    rec["controller"] = plan.controller.name
    rec["files"] = [str(out / "fall_probability.json"), str(out / "fall_probability.png")]
    figure(result, space_of(plan), out / "fall_probability.png",
           f"{plan.controller.name}: P(violated: {' and '.join(rec['requirements'])})")
    (out / "fall_probability.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    return rec
