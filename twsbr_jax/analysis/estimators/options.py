"""What a fall-probability estimator is told (:class:`RareSearch`), what it gives back
(:class:`Estimate`) and the intervals it states (docs/rare-events.md)."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import pandas as pd

from twsbr_jax.core import validate
from twsbr_jax.study.maps import Z95

METHODS = ("auto", "mc", "subset", "ce")


@dataclasses.dataclass(frozen=True)
class RareSearch:
    """How a violation probability is estimated (:mod:`twsbr_jax.analysis.rare`). Checked when built."""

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


class Estimate(NamedTuple):
    """An estimator's outcome: ``p`` (0 where not converged), its 95 % interval ``ci95``, its
    ``levels`` (a row per level or batch), the ``proposal`` (ce), the coefficient of variation
    where the method gives one, and what it shows in words."""

    p: float
    ci95: tuple[float, float]
    converged: bool
    statement: str
    levels: pd.DataFrame
    proposal: dict | None = None
    cov: float | None = None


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


def narrow(ci, p: float, search: RareSearch) -> bool:
    w = search.target_rel_width
    return w is not None and p > 0 and (ci[1] - ci[0]) / p <= w
