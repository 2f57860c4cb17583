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
import functools
import math
import time
from typing import NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.analysis.estimators.ce import cross_entropy
from twsbr_jax.analysis.estimators.loop import estimate
from twsbr_jax.analysis.estimators.mc import monte_carlo
from twsbr_jax.analysis.estimators.options import Estimate, RareSearch, lognormal_interval, needed_mc
from twsbr_jax.analysis.estimators.sampler import NormalSampler
from twsbr_jax.analysis.estimators.subset import subset_simulation
from twsbr_jax.analysis.evaluator import plan_requirements
from twsbr_jax.analysis.inputs import PlanInputs, plan_inputs
from twsbr_jax.core import validate
from twsbr_jax.study.maps import wilson_interval
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.viz.analysis import fall_probability_figure

__all__ = ["RareSearch", "FallProbability", "fall_probability", "save", "lognormal_interval", "needed_mc",
           "fall_inputs", "CE_MAX_AXES"]

#: auto: the most random axes for which it picks the cross-entropy method.
CE_MAX_AXES = 5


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


def fall_inputs(plan) -> PlanInputs:
    """The random inputs of ``plan``, the coordinates of its standard-normal space; a grid or a
    set of values is refused."""
    return plan_inputs(plan, random_only="a fall probability")


def _pilot(d: int, search: RareSearch, rng):
    """``auto``'s plain Monte-Carlo pilot of ``batch``: ``(m, k)``, its simulations and violations."""
    m = min(search.batch, search.budget)
    g = yield rng.standard_normal((m, d))
    return m, int(np.sum(g < 0))


def _auto(sim: NormalSampler, d: int, search: RareSearch, rng) -> tuple[str, Estimate]:
    """``auto``: the pilot; Monte-Carlo goes on where it can reach the target width in the
    budget, else ``ce`` (at most :data:`CE_MAX_AXES` axes) or ``subset``."""
    m, k = estimate(_pilot(d, search, rng), sim)
    spent = sim.spent
    need = needed_mc(k / m, search.target_rel_width or 0.3)
    if need <= search.budget or d == 0 or search.budget - m < search.batch:
        lo, hi = wilson_interval(k, m)
        rows = [dict(level=0, simulations=m, violations=k, p=k / m, ci_lo=lo, ci_hi=hi)]
        return "mc", estimate(monte_carlo(spent, d, search, rng, k, m, rows), sim)
    if d <= CE_MAX_AXES:
        method, rec = "ce", estimate(cross_entropy(spent, d, search, rng), sim)
    else:
        sim.batch = search.chains
        method = "subset"
        rec = estimate(subset_simulation(spent, d, dataclasses.replace(search, method="subset"), rng), sim)
    return method, rec._replace(statement=rec.statement + f" (auto: a pilot of {m} saw {k} violation(s); "
                                                          "its simulations counted)")


_ESTIMATORS = {"mc": monte_carlo, "subset": subset_simulation, "ce": cross_entropy}


def _run_estimator(method: str, sim, d: int, search: RareSearch, rng) -> dict:
    """``method``'s estimate as a record, its batches valued by ``sim`` (rows of ``d``
    standard-normal coordinates to robustness, counting its ``simulations``)."""
    return estimate(_ESTIMATORS[method](lambda: sim.simulations, d, search, rng), sim)._asdict()


#: The estimators by name, each ``(sim, d, search, rng) -> record``: ``sim`` maps rows of ``d``
#: standard-normal coordinates to robustness and counts its ``simulations`` (a
#: :class:`~twsbr_jax.analysis.estimators.sampler.NormalSampler`, or a plain limit-state
#: function: benchmarks/ce_bias.py, tests/analysis/test_rare_coverage.py).
ESTIMATORS = {m: functools.partial(_run_estimator, m) for m in _ESTIMATORS}


def fall_probability(plan: SweepPlan, search: RareSearch | None = None, *,
                     progress: bool = False) -> FallProbability:
    """The probability that the plan's requirements (``plan.requirements``, texts of
    :mod:`twsbr_jax.sim.requirements`; their conjunction, no-fall always included; ``no-fall``
    where it has none) are violated under ``plan``'s random axes, with a 95 % interval, estimated
    as ``search`` says (module docstring). Everything is checked before anything is compiled."""
    from tqdm.auto import tqdm

    search = RareSearch() if search is None else search
    if not validate.x64_enabled():
        raise ValueError("fall probabilities need JAX's 64-bit mode: "
                         "jax.config.update('jax_enable_x64', True) before computing anything")
    plan, _ = plan_requirements(plan)
    inputs = fall_inputs(plan)
    d = len(inputs.inputs)
    method = search.method
    if d == 0 and not (inputs.noisy and method in ("mc", "auto")):
        raise ValueError("no random axis: give at least one axis a distribution (e.g. --mp "
                         "truncnormal:3:0.5:0:inf); subset and ce level the random axes")
    if method == "auto" and d > CE_MAX_AXES:
        RareSearch(method="subset", batch=search.batch, p0=search.p0)  # its checks, before the pilot
    offset = (search.seed * 2**27) % 2**32
    rng = np.random.default_rng(search.seed)
    t0 = time.perf_counter()
    sim = NormalSampler(plan, inputs, search.batch if method != "subset" else search.chains, offset)
    bar = tqdm(total=search.budget, unit="sim", desc="fall probability", disable=not progress)
    sim.tick = bar.update
    if method == "auto":
        method, rec = _auto(sim, d, search, rng)
    else:
        rec = estimate(_ESTIMATORS[method](sim.spent, d, search, rng), sim)
    bar.close()
    lo, hi = rec.ci95
    w = search.target_rel_width
    if rec.converged and w is not None and not (rec.p > 0 and (hi - lo) / rec.p <= w):
        width = f"{(hi - lo) / rec.p:.3g}" if rec.p > 0 else "unbounded"
        rec = rec._replace(statement=rec.statement + f"; the target width {w:g} was not reached within the "
                                                     f"budget (width {width})")
    return FallProbability(p=float(rec.p), ci95=(float(lo), float(hi)),
                           simulations=sim.simulations, method=method, converged=rec.converged,
                           statement=rec.statement, wall_s=time.perf_counter() - t0,
                           columns=list(inputs.columns), levels=rec.levels,
                           proposal=rec.proposal, cov=rec.cov)


def save(result: FallProbability, plan, out) -> dict:
    """Write ``fall_probability.json`` (the result, its levels) and ``fall_probability.png``
    into directory ``out``; returns the JSON record."""
    import json
    import pathlib

    _, requirements = plan_requirements(plan)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = result.to_json()
    rec["requirements"] = [str(r) for r in requirements]
    rec["controller"] = plan.controller.name
    rec["files"] = [str(out / "fall_probability.json"), str(out / "fall_probability.png")]
    axes = [i.axis for i in fall_inputs(plan).inputs]
    lo, hi = result.ci95
    fall_probability_figure(result.method, result.levels, result.columns, result.proposal,
                            lambda j, z: axes[j].from_normal(z),
                            f"{result.method}: p = {result.p:.3g} [{lo:.3g}, {hi:.3g}] 95 %, "
                            f"{result.simulations} simulations", out / "fall_probability.png",
                            f"{plan.controller.name}: P(violated: {' and '.join(rec['requirements'])})")
    (out / "fall_probability.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    return rec
