"""The groups of a streamed summary: the keys of the ``by`` columns seen batch by batch, numbered
in order of appearance, and their final order (``pandas.groupby(sort=True, dropna=False)``'s)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc


def _norm(v):
    return None if v is None or (isinstance(v, float) and v != v) or v is pd.NA else v


class GroupIndex:
    """Group keys seen so far, numbered in order of appearance."""

    def __init__(self, by: Sequence[str], max_groups: int) -> None:
        self.by, self.max_groups = list(by), max_groups
        self.ids: dict[tuple, int] = {}
        self.keys: list[tuple] = []

    def codes(self, batch: pa.RecordBatch) -> np.ndarray:
        codes, uniques = [], []
        for c in self.by:  # missing values encoded as a value of their own, as dropna=False
            d = pc.dictionary_encode(batch.column(c), null_encoding="encode")
            codes.append(d.indices.to_numpy(zero_copy_only=False).astype(np.int64))
            uniques.append(np.asarray(d.dictionary.to_pylist() + [None], dtype=object)[:-1])
        if len(codes) == 1:
            combo, local = codes[0], np.arange(len(uniques[0]))
            local_keys = [(u,) for u in uniques[0]]
        else:
            dims = [len(u) for u in uniques]
            flat = np.ravel_multi_index(codes, dims)
            present = np.flatnonzero(np.bincount(flat, minlength=math.prod(dims)))
            lut = np.zeros(math.prod(dims), np.int64)
            lut[present] = np.arange(len(present))
            local, combo = present, lut[flat]
            idx = np.unravel_index(local, dims)
            local_keys = [tuple(uniques[i][idx[i][j]] for i in range(len(dims)))
                          for j in range(len(local))]
        table = np.empty(len(local_keys), np.int64)
        for j, key in enumerate(local_keys):
            nk = tuple(_norm(v) for v in key)
            g = self.ids.get(nk)
            if g is None:
                if len(self.keys) >= self.max_groups:
                    raise ValueError(f"more than {self.max_groups} groups of {', '.join(self.by)}; "
                                     "group by fewer or coarser columns")
                g = self.ids[nk] = len(self.keys)
                self.keys.append(tuple(np.nan if _norm(v) is None and isinstance(v, float) else v
                                       for v in key))
            table[j] = g
        return table[combo]


def split_groups(codes: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """``(group, row positions in order)`` of each group present in a batch."""
    small = codes.astype(np.int16) if len(codes) and codes.max() < 1 << 15 else codes
    order = np.argsort(small, kind="stable")  # a radix sort for 16-bit codes
    sc = codes[order]
    cuts = np.flatnonzero(np.diff(sc)) + 1
    starts = np.concatenate(([0], cuts))
    return [(int(sc[s]), part) for s, part in zip(starts, np.split(order, cuts))]


def group_order(keys: list[tuple], by: Sequence[str]) -> list[int]:
    """The groups in ``pandas.groupby(sort=True, dropna=False)`` order: by each column
    ascending, missing values last."""
    if not keys:
        return []
    k = pd.DataFrame(keys, columns=list(by))
    return k.sort_values(list(by), na_position="last", kind="mergesort").index.tolist()
