"""Map aggregates of sweep tables of any size, streamed in batches: the distinct values and range
of axis columns (:func:`axis_profile`) and per-cell counts, fall shares and survivors' means of a
grid (:func:`map_cells`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.study.sources import Source, as_sources, fell_column, float_column, iter_batches


class AxisProfile(NamedTuple):
    """What one pass over a table says about its axis columns: rows, the distinct values of each
    column (sorted; None where there are more than ``max_distinct``), and each one's range."""

    rows: int
    values: dict
    ranges: dict

    def varying(self) -> list[str]:
        """The columns with more than one value, in the table's order."""
        return [c for c, v in self.values.items() if v is None or len(v) > 1]


def axis_profile(sources: Sequence[Source], columns: Sequence[str],
                 max_distinct: int = 4096) -> AxisProfile:
    """:class:`AxisProfile` of ``columns`` of ``sources`` in one pass of batches."""
    seen: dict = {c: set() for c in columns}
    ranges: dict = {c: (math.inf, -math.inf) for c in columns}
    rows = 0
    for _, b in iter_batches(sources, [*columns, "fell"]):
        rows += b.num_rows
        for c in columns:
            v = float_column(b, c)
            v = v[~np.isnan(v)]
            if not len(v):
                continue
            lo, hi = ranges[c]
            ranges[c] = (min(lo, float(v.min())), max(hi, float(v.max())))
            if seen[c] is not None:
                seen[c].update(np.unique(v).tolist())
                if len(seen[c]) > max_distinct:
                    seen[c] = None
    values = {c: None if s is None else np.array(sorted(s)) for c, s in seen.items()}
    return AxisProfile(rows, values, ranges)


#: The linear-stability columns a map outlines.
STABILITY_COLUMNS = ("stable_linear", "stable_digital")


def map_cells(source, metric: str, x: str, y: str, *, profile: AxisProfile | None = None,
              max_cells: int = 1 << 22) -> pd.DataFrame:
    """Per cell ``(y, x)`` of a sweep table's grid, streamed in batches: ``samples``, ``falls``,
    ``fall_share``, ``survivors`` and ``{metric}_mean`` (over the survivors, NaN skipped, NaN
    where all fell) and, where the table has them, the share of ``stable_linear`` /
    ``stable_digital``. One row per cell present, sorted by ``y`` then ``x``. ``ValueError``
    where an axis has too many distinct values or the grid more than ``max_cells`` cells."""
    sources = as_sources(source, [x, y, metric])
    prof = profile or axis_profile(sources, [x, y])
    xs, ys = prof.values[x], prof.values[y]
    if xs is None or ys is None or len(xs) * len(ys) > max_cells:
        raise ValueError(f"{x} x {y} is not a grid of at most {max_cells} cells")
    stab = [c for c in STABILITY_COLUMNS if all(c in s.columns for s in sources)]
    size = len(xs) * len(ys)
    acc = {k: np.zeros(size) for k in ("samples", "falls", "sum", "count", *stab)}
    for src, b in iter_batches(sources, [x, y, metric, "fell", *stab]):
        fell = fell_column(b, src.path)
        vx, vy, vm = float_column(b, x), float_column(b, y), float_column(b, metric)
        ix, iy = np.searchsorted(xs, vx), np.searchsorted(ys, vy)
        ix, iy = np.minimum(ix, len(xs) - 1), np.minimum(iy, len(ys) - 1)
        keep = (xs[ix] == vx) & (ys[iy] == vy)  # NaN axes dropped, as pivot_table does
        cell = (iy * len(xs) + ix)[keep]
        fell, vm = fell[keep], vm[keep]
        acc["samples"] += np.bincount(cell, minlength=size)
        acc["falls"] += np.bincount(cell, weights=fell, minlength=size)
        good = ~fell & ~np.isnan(vm)
        acc["sum"] += np.bincount(cell[good], weights=vm[good], minlength=size)
        acc["count"] += np.bincount(cell[good], minlength=size)
        for c in stab:
            s = float_column(b, c)[keep]
            acc[c] += np.bincount(cell, weights=np.nan_to_num(s), minlength=size)
    present = acc["samples"] > 0
    iy, ix = np.divmod(np.arange(size), len(xs))
    n = acc["samples"]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = {y: ys[iy], x: xs[ix], "samples": n.astype(np.int64), "falls": acc["falls"].astype(np.int64),
             "fall_share": acc["falls"] / n, "survivors": (n - acc["falls"]).astype(np.int64),
             f"{metric}_mean": np.where(acc["count"] > 0, acc["sum"] / acc["count"], np.nan)}
        d.update({c: acc[c] / n for c in stab})
    return pd.DataFrame(d)[present].reset_index(drop=True)
