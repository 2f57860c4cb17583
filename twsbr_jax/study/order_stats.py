"""Order statistics of float64 values by their order-preserving 64-bit keys, NumPy's ``linear``
percentile from its two order statistics, and a compensated sum: the arithmetic with which a
streamed summary finds p50 / p95 / CVaR95 bit for bit as NumPy does in memory."""

from __future__ import annotations

import numpy as np


def float_keys(v: np.ndarray) -> np.ndarray:
    """Order-preserving unsigned 64-bit keys of float64 values (``-0.0`` taken as ``0.0``):
    ``a < b`` exactly when ``key(a) < key(b)``, for all but NaN."""
    bits = (np.asarray(v, float) + 0.0).view(np.uint64)
    neg = (bits >> np.uint64(63)).astype(bool)
    return np.where(neg, ~bits, bits | np.uint64(1 << 63))


def key_floats(k) -> np.ndarray:
    """The float64 values of :func:`float_keys`' keys."""
    k = np.asarray(k, np.uint64)
    pos = (k >> np.uint64(63)).astype(bool)
    return np.where(pos, k & np.uint64((1 << 63) - 1), ~k).view(np.float64)


def percentile_from(prev: float, nxt: float, n: int, q: float) -> float:
    """``np.percentile(x, q)`` (method ``linear``) of ``n`` values from the two order statistics
    it interpolates between, ``prev = x[i]`` and ``nxt = x[i + 1]`` (sorted; ``i`` from
    :func:`percentile_ranks`), with NumPy's arithmetic: virtual index ``(n - 1) q / 100``,
    ``a + (b - a) t``, or ``b - (b - a) (1 - t)`` where ``t >= 0.5``."""
    virtual = (n - 1) * np.true_divide(q, 100)
    t = float(virtual - np.floor(virtual))
    a, b = np.float64(prev), np.float64(nxt)
    d = b - a
    return float(b - d * (1 - t)) if t >= 0.5 else float(a + d * t)


def percentile_ranks(n: int, q: float) -> tuple[int, int]:
    """The 0-based ranks of the two order statistics ``np.percentile(x, q)`` interpolates."""
    virtual = (n - 1) * np.true_divide(q, 100)
    i = int(np.floor(virtual))
    return min(max(i, 0), n - 1), min(max(i + 1, 0), n - 1)


class NeumaierSum:
    """A compensated (Neumaier) running sum of floats."""

    __slots__ = ("c", "s")

    def __init__(self) -> None:
        self.s = self.c = 0.0

    def add(self, x: float) -> None:
        t = self.s + x
        self.c += (self.s - t) + x if abs(self.s) >= abs(x) else (x - t) + self.s
        self.s = t

    @property
    def value(self) -> float:
        return self.s + self.c
