"""A column's physical domain (:class:`Domain`, declared once beside the column: its uncertainty
spec, ``twsbr_jax.study.uncertainty``) and one coordinate of a search box over it (:class:`Dim`,
what an axis's ``dims`` gives: the worst-case search's box, the gradient program's coordinates)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Domain(NamedTuple):
    """The meaningful values of a column: ``value > lower`` (``strict``) or ``value >= lower``;
    ``integer``: whole numbers only (a delay in periods)."""

    lower: float = -math.inf
    strict: bool = False
    integer: bool = False

    def outside(self, values) -> np.ndarray:
        """Which of ``values`` lie outside the domain."""
        values = np.asarray(values)
        return values <= self.lower if self.strict else values < self.lower

    @property
    def relation(self) -> str:
        """``"> lower"`` or ``">= lower"``'s operator."""
        return ">" if self.strict else ">="

    def clip(self, x):
        """``x`` moved into the domain: to ``lower`` (strict: just above it)."""
        if self.strict:
            return max(x, self.lower + 1e-9 * max(1.0, abs(self.lower)) if self.lower != 0 else 1e-9)
        return max(x, self.lower)

    def clip_array(self, x: np.ndarray) -> np.ndarray:
        """``x`` (an array) clipped into the domain (strict: ``1e-9`` of ``max(1, |lower|)`` above)."""
        if not math.isfinite(self.lower):
            return x
        return np.maximum(x, self.lower + (1e-9 * max(1.0, abs(self.lower)) if self.strict else 0.0))


#: A column without a declared domain: every value.
ANY = Domain()


class Dim(NamedTuple):
    """One coordinate of a search box: ``kind`` ``lin`` (``[lo, hi]``), ``log`` (the same in log
    space) or ``set`` (``values``); a point of the box is ``u`` in ``[0, 1]``."""

    column: str
    kind: str
    lo: float
    hi: float
    values: tuple = ()
    lower: float = -math.inf  # the physical domain: value > lower (strict) or >= lower
    strict: bool = False
    integer: bool = False

    @classmethod
    def over(cls, column: str, kind: str, lo: float, hi: float, domain: Domain, values: tuple = ()) -> Dim:
        """The coordinate of ``column`` with its ``domain``."""
        return cls(column, kind, lo, hi, values, domain.lower, domain.strict, domain.integer)

    @property
    def domain(self) -> Domain:
        return Domain(self.lower, self.strict, self.integer)

    def to_values(self, u, xp=np):
        if self.kind == "set":
            v = np.asarray(self.values, float)
            i = np.clip(np.floor(np.asarray(u) * len(v)), 0, len(v) - 1).astype(int)
            return v[i]
        if self.kind == "log":
            return xp.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """The unit coordinate of values ``x`` (continuous kinds; the inverse of :meth:`to_values`)."""
        if self.kind == "log":
            return (np.log(x) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (x - self.lo) / (self.hi - self.lo)

    @property
    def span(self) -> float:
        """The width of the coordinate: ``hi - lo``, in log space for a log one."""
        return self.hi - self.lo if self.kind == "lin" else math.log(self.hi) - math.log(self.lo)

    def centre(self) -> float:
        if self.kind == "log":
            return math.sqrt(self.lo * self.hi)
        if self.kind == "set":
            return 0.5 * (min(self.values) + max(self.values))
        return 0.5 * (self.lo + self.hi)

    def clipped(self) -> Dim:
        """The coordinate with ``lo`` and ``hi`` clipped to its domain."""
        return self._replace(lo=self.domain.clip(self.lo), hi=self.domain.clip(self.hi))

    def scaled(self, k: float) -> Dim:
        """The coordinate scaled by ``k`` about its centre, clipped to the physical domain."""
        c, clip = self.centre(), self.domain.clip
        if self.kind == "log":
            lo, hi = c * (self.lo / c) ** k, c * (self.hi / c) ** k
            return self._replace(lo=clip(lo), hi=clip(hi))
        if self.kind == "set":
            vals = [clip(c + k * (v - c)) for v in self.values]
            if self.integer:
                vals = [float(round(v)) for v in vals]
            return self._replace(values=tuple(sorted(set(vals))))
        return self._replace(lo=clip(c - k * (c - self.lo)), hi=clip(c + k * (self.hi - c)))

    def centred(self) -> Dim:
        """The coordinate held at its centre (a set: its value nearest the centre)."""
        c = self.centre()
        if self.kind == "set":
            vals = np.asarray(self.values)
            return self._replace(values=(float(vals[np.argmin(np.abs(vals - c))]),))
        return self._replace(lo=c, hi=c)

    def text(self) -> str:
        if self.kind == "set":
            return "{" + ", ".join(f"{v:g}" for v in self.values) + "}"
        return f"[{self.lo:g}, {self.hi:g}]" + (" (log)" if self.kind == "log" else "")
