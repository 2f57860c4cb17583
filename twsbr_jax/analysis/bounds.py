"""Exact binomial bounds and sequential verdicts for a certificate (pure statistics: no JAX, no
simulation; ``twsbr_jax.analysis.certify`` runs the simulations, docs/certify.md).

A certificate reads a stream of independent violation indicators (1: the requirement was
violated) with an unknown probability ``p`` and states, at confidence ``C = 1 - beta``:

* **pass**: ``p <= epsilon``; **fail**: ``p > epsilon``; or **inconclusive** at the budget.

The stream is looked at after each batch: the looks are a fixed schedule ``n_j = min(j * batch,
budget)``, ``j = 1..L``, known before the first simulation (:func:`look_points`).

**Clopper-Pearson, sequential** (``cp``). At look ``j`` with ``k`` violations in ``n_j``, the
exact one-sided Clopper-Pearson bounds at level ``alpha_j``: ``upper`` solves
``P_p(X <= k) = alpha_j``, ``lower`` solves ``P_p(X >= k) = alpha_j`` (``X ~ Bin(n_j, p)``). Pass
once ``upper <= epsilon`` (equivalently ``P_eps(X <= k) <= alpha_j``), fail once ``lower > epsilon``
(``P_eps(X >= k) <= alpha_j``). The levels spend ``beta`` over the looks (:func:`spending`): half
of it at the last look, the other half evenly over the looks before it (a single look gets all
of it). *Guarantee*: by the union bound, ``P(upper_j < p for some j) <= sum_j alpha_j = beta``,
and the same for ``lower``; for any ``p`` only one wrong verdict is possible (``p > epsilon``: a
pass, which needs ``upper_j <= epsilon < p``; ``p <= epsilon``: a fail, which needs ``lower_j >
epsilon >= p``), so ``P(wrong verdict) <= beta`` for every ``p``, whenever the run stops. The
bounds reported at the stop are each a one-sided ``1 - beta`` bound valid at every look at once.
Cost of the looks: a zero-failure pass needs ``ceil(ln(beta / 2) / ln(1 - epsilon))`` simulations
at the last look (``ln 2 / epsilon`` more than one look's ``ln(beta) / ln(1 - epsilon)``: 76,006
for ``epsilon = 1e-4, beta = 1e-3`` against 69,075), and an earlier look passes with zero failures
once ``n_j >= ln(beta / (2 (L - 1))) / ln(1 - epsilon)``.

**Wald's SPRT** (``sprt``) of ``p >= p0 = epsilon`` against ``p <= p1 = epsilon / delta``
(``delta > 1``: the indifference region is ``(epsilon / delta, epsilon)``): the log likelihood
ratio ``llr = k ln(p1 / p0) + (n - k) ln((1 - p1) / (1 - p0))``; pass once ``llr >= ln(1 / beta)``,
fail once ``llr <= ln(beta)``, looked at after each batch. *Guarantee* (Ville's inequality: the
likelihood ratio is a non-negative supermartingale under every ``p >= p0``, its inverse under
every ``p <= p1``, so the thresholds hold at any stopping time, looked at after every sample or
every batch): ``P(pass) <= beta`` for every ``p >= epsilon``, ``P(fail) <= beta`` for every
``p <= epsilon / delta``. So a pass means ``p < epsilon`` at confidence ``C``; a fail means
``p > epsilon / delta`` at confidence ``C`` (inside the indifference region a fail is possible
and carries no guarantee). Wald's thresholds ``ln((1 - b) / a)`` are not used: these are the
conservative ones whose error bounds are exact inequalities. A zero-failure pass needs
``ceil(ln(1 / beta) / ln((1 - p1) / (1 - p0)))`` simulations (92,098 for ``epsilon = 1e-4``,
``beta = 1e-3``, ``delta = 4``); its strength is an early fail far above ``epsilon``.

The binomial tails are the regularised incomplete beta function (Lentz's continued fraction,
each tail from the side where it keeps its digits), tested against scipy's ``beta.ppf`` and
``binomtest``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

METHODS = ("cp", "sprt")
_TINY = 1e-300
_EPS = 1e-15


def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of the incomplete beta function (modified Lentz)."""
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, 100000):
        m2 = 2 * m
        for aa in (m * (b - m) * x / ((qam + m2) * (a + m2)),
                   -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > _TINY else _TINY)
            c = 1.0 + aa / c
            c = c if abs(c) > _TINY else _TINY
            h *= d * c
        if abs(d * c - 1.0) < _EPS:
            return h
    raise ArithmeticError(f"incomplete beta: no convergence at a={a}, b={b}, x={x}")  # pragma: no cover


def betainc_pair(a: float, b: float, x: float) -> tuple[float, float]:
    """``(I_x(a, b), 1 - I_x(a, b))``, the regularised incomplete beta function and its complement,
    each computed from the side where it keeps its relative digits."""
    if x <= 0.0:
        return 0.0, 1.0
    if x >= 1.0:
        return 1.0, 0.0
    lbt = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        v = math.exp(lbt) * _betacf(a, b, x) / a
        return v, 1.0 - v
    w = math.exp(lbt) * _betacf(b, a, 1.0 - x) / b
    return 1.0 - w, w


def binom_cdf(k: int, n: int, p: float) -> float:
    """``P(X <= k)``, ``X ~ Bin(n, p)``."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    return betainc_pair(k + 1.0, float(n - k), p)[1]


def binom_sf(k: int, n: int, p: float) -> float:
    """``P(X >= k)``, ``X ~ Bin(n, p)``."""
    if k <= 0:
        return 1.0
    if k > n:
        return 0.0
    return betainc_pair(float(k), n - k + 1.0, p)[0]


def _solve(f, target: float, increasing: bool) -> float:
    """The ``p`` in (0, 1) where the monotone ``f(p)`` crosses ``target`` (bisection in logit
    space: relative precision in either tail)."""
    lo, hi = -745.0, 745.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        v = f(1.0 / (1.0 + math.exp(-mid)))
        if (v < target) == increasing:  # below the crossing
            lo = mid
        else:
            hi = mid
    return 1.0 / (1.0 + math.exp(-0.5 * (lo + hi)))


def cp_upper(k: int, n: int, alpha: float) -> float:
    """The one-sided Clopper-Pearson upper bound at level ``alpha``: ``beta.ppf(1 - alpha, k + 1,
    n - k)`` (1 at ``k = n``; ``1 - alpha^(1/n)`` at ``k = 0``)."""
    if n == 0 or k >= n:
        return 1.0
    if k == 0:
        return -math.expm1(math.log(alpha) / n)
    return _solve(lambda p: binom_cdf(k, n, p), alpha, increasing=False)


def cp_lower(k: int, n: int, alpha: float) -> float:
    """The one-sided Clopper-Pearson lower bound at level ``alpha``: ``beta.ppf(alpha, k, n - k +
    1)`` (0 at ``k = 0``; ``alpha^(1/n)`` at ``k = n``)."""
    if n == 0 or k <= 0:
        return 0.0
    if k >= n:
        return math.exp(math.log(alpha) / n)
    return _solve(lambda p: binom_sf(k, n, p), alpha, increasing=True)


def look_points(budget: int, batch: int) -> tuple[int, ...]:
    """The looks' cumulative simulations ``min(j * batch, budget)``, ``j = 1..ceil(budget / batch)``."""
    return tuple(min(j * batch, budget) for j in range(1, -(-budget // batch) + 1))


def spending(looks: int, beta: float) -> tuple[float, ...]:
    """``beta`` spent over ``looks`` looks: half at the last, half evenly over the others (one
    look: all of it). The levels sum to ``beta``."""
    if looks == 1:
        return (beta,)
    return (beta / (2 * (looks - 1)),) * (looks - 1) + (beta / 2,)


def zero_failure_need(epsilon: float, alpha: float) -> int:
    """One look's zero-failure need at level ``alpha``: ``ceil(ln(alpha) / ln(1 - epsilon))``."""
    return math.ceil(math.log(alpha) / math.log1p(-epsilon) - 1e-9)


class Rule(NamedTuple):
    """A certificate's sequential rule: its looks and, at each, the largest violation count that
    passes (``-1``: none) and the smallest that fails (``n_j + 1``: none)."""

    method: str
    epsilon: float
    beta: float
    looks: tuple[int, ...]
    alphas: tuple[float, ...]  # each look's Clopper-Pearson level (the bounds' levels, every method)
    k_pass: tuple[int, ...]
    k_fail: tuple[int, ...]
    indifference: float | None = None  # sprt: delta, p1 = epsilon / delta

    def verdict(self, j: int, k: int) -> str | None:
        """``"pass"``, ``"fail"`` or None (go on) at look ``j`` with ``k`` violations."""
        if k <= self.k_pass[j]:
            return "pass"
        if k >= self.k_fail[j]:
            return "fail"
        return None

    def bounds(self, j: int, k: int) -> tuple[float, float]:
        """``(lower, upper)``: the Clopper-Pearson bounds of look ``j``, each ``1 - beta`` over
        every look at once."""
        n, a = self.looks[j], self.alphas[j]
        return cp_lower(k, n, a), cp_upper(k, n, a)

    @property
    def need(self) -> int | None:
        """The simulations a zero-failure pass needs on this schedule (None: more than the budget)."""
        return next((n for n, kp in zip(self.looks, self.k_pass) if kp >= 0), None)


def _largest(pred, lo: int, hi: int) -> int:
    """The largest ``k`` in ``[lo, hi]`` with ``pred(k)`` (monotone: true then false), else ``lo - 1``."""
    if not pred(lo):
        return lo - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if pred(mid) else (lo, mid - 1)
    return lo


def _sprt_thresholds(epsilon: float, beta: float, delta: float, n: int) -> tuple[int, int]:
    p0, p1 = epsilon, epsilon / delta
    a, b = math.log(p1 / p0), math.log1p(-p1) - math.log1p(-p0)  # a < 0 < b
    llr = lambda k: k * a + (n - k) * b  # noqa: E731
    kp = _largest(lambda k: llr(k) >= -math.log(beta), 0, n)
    kf = _largest(lambda k: llr(k) > math.log(beta), 0, n) + 1
    return kp, kf


def make_rule(method: str, epsilon: float, confidence: float, budget: int, batch: int,
              indifference: float = 4.0) -> Rule:
    """The rule of a certificate (module docstring); every value checked."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    for name, v in (("epsilon", epsilon), ("confidence", confidence)):
        if not (isinstance(v, (int, float)) and 0.0 < float(v) < 1.0):
            raise ValueError(f"{name} must lie in (0, 1), got {v!r}")
    if method == "sprt" and not (isinstance(indifference, (int, float)) and 1.0 < indifference < math.inf):
        raise ValueError(f"the indifference ratio delta must be a number > 1, got {indifference!r}")
    beta = 1.0 - float(confidence)
    looks = look_points(budget, batch)
    alphas = spending(len(looks), beta)
    kp, kf = [], []
    for n, a in zip(looks, alphas):
        if method == "cp":
            kp.append(_largest(lambda k: binom_cdf(k, n, epsilon) <= a, 0, n))
            kf.append(_largest(lambda k: binom_sf(k, n, epsilon) > a, 0, n) + 1)
        else:
            p, f = _sprt_thresholds(epsilon, beta, float(indifference), n)
            kp.append(p)
            kf.append(f)
    return Rule(method, float(epsilon), beta, looks, alphas, tuple(kp), tuple(kf),
                float(indifference) if method == "sprt" else None)


def budget_need(rule: Rule, batch: int) -> int:
    """The smallest budget whose schedule (at ``batch``) passes with zero failures: one look's need
    at ``beta`` when it fits one batch, else the last look's at ``beta / 2`` (cp); sprt's
    ``ceil(ln(1 / beta) / ln((1 - p1) / (1 - p0)))``."""
    eps, beta = rule.epsilon, rule.beta
    if rule.method == "sprt":
        p1 = eps / float(rule.indifference or 4.0)
        return math.ceil(-math.log(beta) / (math.log1p(-p1) - math.log1p(-eps)) - 1e-9)
    one = zero_failure_need(eps, beta)
    return one if one <= batch else max(zero_failure_need(eps, beta / 2), batch + 1)


class Outcome(NamedTuple):
    """Where a stream stopped: its verdict (``"inconclusive"`` at the budget), the look, the
    simulations and violations seen."""

    verdict: str
    look: int
    simulations: int
    violations: int


def run_streams(rule: Rule, violations) -> list[Outcome]:
    """Each stream's outcome under ``rule``: ``violations(m)`` returns, for the next ``m`` samples
    of every stream, the violation counts (an integer array, one per stream)."""
    k = None
    done: dict[int, Outcome] = {}
    prev = 0
    for j, n in enumerate(rule.looks):
        step = np.asarray(violations(n - prev), np.int64)
        k = step if k is None else k + step
        prev = n
        for s in np.flatnonzero((k <= rule.k_pass[j]) | (k >= rule.k_fail[j])):
            if int(s) not in done:
                done[int(s)] = Outcome(rule.verdict(j, int(k[s])) or "", j, n, int(k[s]))
    assert k is not None
    last = len(rule.looks) - 1
    return [done.get(s, Outcome("inconclusive", last, rule.looks[-1], int(k[s]))) for s in range(len(k))]
