"""A uniform, deterministic sample of the rows of sweep tables of any size, streamed: the rows of
the ``k`` smallest hashes of their ``sample`` column (a bottom-k sample), for scatter plots."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from twsbr_jax.study.sources import as_sources, iter_batches


def splitmix64(v: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser of unsigned 64-bit integers: a fixed, well-mixed hash."""
    z = np.asarray(v).astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def sample_rows(source, columns: Sequence[str], k: int = 200_000) -> tuple[pd.DataFrame, int]:
    """At most ``k`` rows of ``columns`` of sweep tables, streamed: the rows whose hash of the
    ``sample`` column (:func:`splitmix64`; the row's position where there is none) is among
    the ``k`` smallest, so the same rows whatever the batches (a bottom-k sample: uniform and
    deterministic), in table order; and the number of rows read. Every row when there are at
    most ``k``. Memory: about ``2 k`` rows."""
    sources = as_sources(source, columns)
    has_sample = all("sample" in s.columns for s in sources)
    need = list(dict.fromkeys([*columns, *(["sample"] if has_sample else [])]))
    kept: dict[str, np.ndarray] | None = None
    h_kept = np.zeros(0, np.uint64)
    pos_kept = np.zeros(0, np.int64)
    rows = 0

    def shrink(h, pos, cols, m):
        o = np.lexsort((pos, h))[:m]
        return h[o], pos[o], {c: a[o] for c, a in cols.items()}

    for _, b in iter_batches(sources, need):
        df = b.to_pandas()
        pos = np.arange(rows, rows + b.num_rows, dtype=np.int64)
        rows += b.num_rows
        ident = df["sample"].to_numpy(np.int64) if has_sample else pos
        h = splitmix64(ident.astype(np.uint64))
        if kept is not None and len(h_kept) >= k:
            thr = np.sort(h_kept)[k - 1]
            m = h <= thr
            df, pos, h = df[m], pos[m], h[m]
        cols = {c: df[c].to_numpy() for c in columns}
        if kept is None:
            kept, h_kept, pos_kept = cols, h, pos
        else:
            kept = {c: np.concatenate([kept[c], cols[c]]) for c in columns}
            h_kept, pos_kept = np.concatenate([h_kept, h]), np.concatenate([pos_kept, pos])
        if len(h_kept) > 2 * k:
            h_kept, pos_kept, kept = shrink(h_kept, pos_kept, kept, k)
    if kept is None:
        return pd.DataFrame({c: [] for c in columns}), 0
    if len(h_kept) > k:
        h_kept, pos_kept, kept = shrink(h_kept, pos_kept, kept, k)
    o = np.argsort(pos_kept, kind="stable")
    return pd.DataFrame({c: kept[c][o] for c in columns}), rows
