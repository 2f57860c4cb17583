"""Map aggregates streamed from a sweep table: the axis columns' distinct values and ranges, and
per-cell samples, falls, fall share, survivors and the survivors' mean of a metric.

Covers: twsbr_jax.study.cells
"""

import numpy as np
import pandas as pd
import pytest

from twsbr_jax.study.cells import axis_profile, map_cells
from twsbr_jax.study.sources import open_sources

TABLE = pd.DataFrame({"Mp_kg": [1.0, 1.0, 2.0, 2.0, 1.0, 2.0],
                      "theta0_rad": [0.1, 0.2, 0.1, 0.2, 0.1, 0.2],
                      "fell": [False, True, False, False, False, True],
                      "ise_theta": [1.0, np.nan, 3.0, 4.0, 2.0, 9.0]})


@pytest.fixture
def table(tmp_path):
    path = tmp_path / "s.csv"
    TABLE.to_csv(path, index=False)
    return path


def test_axis_profile_reads_values_and_ranges(table):
    prof = axis_profile(open_sources(table), ["Mp_kg", "theta0_rad"])
    assert prof.rows == 6 and prof.values["Mp_kg"].tolist() == [1.0, 2.0]
    assert prof.ranges["theta0_rad"] == (0.1, 0.2) and prof.varying() == ["Mp_kg", "theta0_rad"]
    assert axis_profile(open_sources(table), ["Mp_kg"], max_distinct=1).values["Mp_kg"] is None


def test_map_cells_counts_and_averages_per_cell(table):
    cells = map_cells(table, "ise_theta", "Mp_kg", "theta0_rad")
    assert cells[["theta0_rad", "Mp_kg"]].values.tolist() == [[0.1, 1.0], [0.1, 2.0], [0.2, 1.0], [0.2, 2.0]]
    assert cells["samples"].tolist() == [2, 1, 1, 2] and cells["falls"].tolist() == [0, 0, 1, 1]
    assert cells["survivors"].tolist() == [2, 1, 0, 1]
    mean = cells["ise_theta_mean"].to_numpy()
    assert mean[0] == 1.5 and mean[1] == 3.0 and np.isnan(mean[2]) and mean[3] == 4.0  # survivors only
    assert cells["fall_share"].tolist() == [0.0, 0.0, 1.0, 0.5]


def test_too_many_cells_is_an_error(table):
    with pytest.raises(ValueError, match="is not a grid of at most 3 cells"):
        map_cells(table, "ise_theta", "Mp_kg", "theta0_rad", max_cells=3)
