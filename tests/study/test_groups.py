"""The streamed summary's groups: keys numbered in order of appearance across batches (missing
values a key of their own), the group cap, each batch's rows split by group, and the final order
pandas' ``groupby(sort=True, dropna=False)`` gives.

Covers: twsbr_jax.study.groups
"""

import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from twsbr_jax.study.groups import GroupIndex, group_order, split_groups


def test_keys_are_numbered_in_order_of_appearance_across_batches():
    g = GroupIndex(["a", "b"], max_groups=10)
    b1 = pa.record_batch({"a": [2.0, 1.0, 2.0], "b": ["x", "y", "x"]})
    b2 = pa.record_batch({"a": [1.0, None, 3.0], "b": ["y", "x", "x"]})
    assert g.codes(b1).tolist() == [0, 1, 0]
    assert g.codes(b2).tolist() == [1, 2, 3]
    assert g.keys[:2] == [(2.0, "x"), (1.0, "y")] and g.keys[3] == (3.0, "x")
    assert g.keys[2][0] is None or math.isnan(g.keys[2][0])  # a missing value: its own group


def test_more_groups_than_the_cap_is_an_error():
    g = GroupIndex(["a"], max_groups=2)
    with pytest.raises(ValueError, match="more than 2 groups of a"):
        g.codes(pa.record_batch({"a": [1, 2, 3]}))


def test_split_groups_gives_each_groups_rows_in_order():
    parts = split_groups(np.array([2, 0, 2, 1, 0]))
    assert [(k, rows.tolist()) for k, rows in parts] == [(0, [1, 4]), (1, [3]), (2, [0, 2])]


def test_group_order_is_pandas_sorted_order_with_missing_last():
    keys = [(2.0, "x"), (np.nan, "x"), (1.0, "y"), (1.0, "x")]
    df = pd.DataFrame(keys, columns=["a", "b"])
    expected = [tuple(k) for k in df.groupby(["a", "b"], sort=True, dropna=False).size().index]
    got = [keys[i] for i in group_order(keys, ["a", "b"])]
    assert [(None if a != a else a, b) for a, b in got] == [(None if a != a else a, b) for a, b in expected]
    assert group_order([], ["a"]) == []
