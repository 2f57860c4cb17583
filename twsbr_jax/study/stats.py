"""The statistics of Monte-Carlo summaries: the Wilson score interval of a fall share, the
upper-tail CVaR, and sample-size planning (:func:`samples_needed`: the samples a group needs for
its fall share's Wilson 95 % interval to be at most a given width)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

#: z of the two-sided 95 % normal quantile, for the Wilson score interval.
Z95 = 1.959963984540054


def cvar_count(n: int, alpha: float = 0.95) -> int:
    """How many of ``n > 0`` values the upper-tail CVaR at ``alpha`` averages: ``ceil((1 -
    alpha) n)``, at least one (rounded to 9 decimals first: 1 - 0.95 > 0.05 in binary)."""
    return max(1, int(np.ceil(round((1.0 - alpha) * n, 9))))


def cvar(x: np.ndarray, alpha: float = 0.95) -> float:
    """Mean of the worst ``1 - alpha`` fraction (upper tail), at least one value."""
    x = np.sort(np.asarray(x, float))
    if x.size == 0:
        return float("nan")
    k = cvar_count(x.size, alpha)
    return float(x[-k:].mean())


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` (95 % by default): stays inside [0, 1]
    and is not degenerate at ``k = 0`` or ``k = n``, unlike the normal approximation."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends: no round-off residue
    hi = 1.0 if k == n else min(1.0, centre + half)
    return float(lo), float(hi)


def wilson_width(p: float, n: int, z: float = Z95) -> float:
    """Width of the Wilson score interval at an observed share ``p`` of ``n`` samples (the
    unclipped formula: ``2 z sqrt(p (1 - p) n + z^2 / 4) / (n + z^2)``, which at ``p = 0`` or
    ``1`` is the one-sided bound ``z^2 / (n + z^2)`` that :func:`wilson_interval` gives)."""
    return 2.0 * z * math.sqrt(p * (1.0 - p) * n + z * z / 4.0) / (n + z * z)


def samples_needed(p: float, width: float, z: float = Z95) -> int:
    """The fewest samples ``n >= 1`` whose Wilson interval at the observed share ``p`` is at most
    ``width`` wide (:func:`wilson_width`; it falls with ``n`` for every ``p``, so the answer is
    where it crosses ``width``: the larger root of a quadratic, then checked against the width
    itself). At ``p = 0`` (no falls) this is where the Wilson upper bound ``z^2 / (n + z^2)``
    reaches ``width``: ``n = z^2 (1 / width - 1)`` (the rule of three would say ``3 / width``).
    ``ValueError`` for ``p`` outside [0, 1] or ``width`` outside (0, 1]."""
    if not 0.0 <= p <= 1.0 or not math.isfinite(p):
        raise ValueError(f"a fall share must lie in [0, 1], got {p!r}")
    if not 0.0 < width <= 1.0 or not math.isfinite(width):
        raise ValueError(f"an interval width must lie in (0, 1], got {width!r}")
    a, zz = p * (1.0 - p), z * z
    # w(n) <= W  <=>  W^2 n^2 + (2 W^2 z^2 - 4 z^2 a) n + W^2 z^4 - z^4 >= 0
    qa, qb, qc = width * width, 2 * width * width * zz - 4 * zz * a, width * width * zz * zz - zz * zz
    root = (-qb + math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
    n = max(1, math.ceil(root) - 1)
    while n > 1 and wilson_width(p, n - 1, z) <= width:  # the root's round-off, both ways
        n -= 1
    while wilson_width(p, n, z) > width:
        n += 1
    return n


def plan_samples(summary: pd.DataFrame, width: float | None = None,
                 rel_width: float | None = None, z: float = Z95) -> pd.DataFrame:
    """``summary`` (of :func:`summarise` or ``mc_summary``) with a column ``samples_needed``:
    per group, the samples (:func:`samples_needed`) its observed ``fall_probability`` needs for
    a Wilson 95 % interval at most ``width`` wide (absolute), or ``rel_width`` times the fall
    share (relative), or both (then the larger count, meeting both). A relative width has no
    answer at a fall share of 0 (the interval can never be narrower than 0 x 0): those groups
    get a missing value (``<NA>``); an absolute one at 0 is the Wilson upper bound's (see
    :func:`samples_needed`). ``ValueError`` when neither is given or one is out of range."""
    if width is None and rel_width is None:
        raise ValueError("give a target interval width, absolute or relative")
    if rel_width is not None and not (rel_width > 0 and math.isfinite(rel_width)):
        raise ValueError(f"a relative interval width must be a positive number, got {rel_width!r}")
    if width is not None:
        samples_needed(0.5, width, z)  # its range checked once, not per group
    need = []
    for p in summary["fall_probability"].to_numpy(float):
        ns: list[int | None] = []
        if width is not None:
            ns.append(samples_needed(float(p), width, z))
        if rel_width is not None:
            if p <= 0:
                ns.append(None)
            else:
                ns.append(samples_needed(float(p), min(1.0, rel_width * float(p)), z))
        need.append(None if None in ns else max(n for n in ns if n is not None))
    return summary.assign(samples_needed=pd.array(need, dtype="Int64"))
