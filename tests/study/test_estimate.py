"""A sweep's size before it runs (issue 24, item 4): the rows of any part of a sample table are the
whole table's rows, the count is exact without the table, and a plan that cannot finish on this
machine is refused in one line (its estimate printed by ``--dry-run``) instead of being killed.

Covers: twsbr_jax.cli.sweep, twsbr_jax.model.params, twsbr_jax.study.axes, twsbr_jax.study.estimate,
    twsbr_jax.study.plan, twsbr_jax.study.planning, twsbr_jax.study.sweep, twsbr_jax.study.table
"""

from __future__ import annotations

import pytest
from helpers import twsbr_here

import twsbr_jax as tj
from twsbr_jax.study.axes import Grid, Normal, Uniform, Values
from twsbr_jax.study.estimate import check_fits, size_estimate
from twsbr_jax.study.sweep import estimate_sweep
from twsbr_jax.study.table import sample_count, sample_table

#: a 10^9-sample grid at a short horizon: a plan a cluster could run, not one driver
BILLION = ["sweep", "--controller", "lqr", "--mp", "1:2:1000", "--disturbance", "0:1:1000",
           "--gain", "k_scale=0.5:1.5:1000", "--T", "0.01"]

LAYOUTS = [
    ({"Mp_kg": Grid(1, 5, 7), "disturbance_Nm": Values(0.0, 0.5), "c1": Uniform(1, 2)}, 3, False),
    ({"Mp_kg": Uniform(3, 60), "disturbance_Nm": Values(0.0)}, 11, False),
    ({"Mp_kg": Grid(1, 5, 4), "disturbance_Nm": Grid(0, 1, 3)}, 5, True),  # noise: replicated points
    ({"Mp_kg": Grid(1, 5, 4), "disturbance_Nm": Grid(0, 1, 3)}, 5, False),
    ({"Mp_kg": Normal(3, 1), "disturbance_Nm": Grid(0, 1, 3), "k_scale": Values(1, 2, 3)}, 4, False),
]


@pytest.mark.parametrize("axes, samples, replicate", LAYOUTS)
def test_any_part_of_a_table_is_the_whole_tables_rows(axes, samples, replicate):
    whole = sample_table(axes, samples, 7, replicate)
    n = len(whole)
    assert sample_count(axes, samples, replicate) == n
    assert whole["sample"].tolist() == list(range(n))
    for start, stop in [(0, 3), (2, n), (n - 1, n + 5), (5, 9), (0, n)]:
        part = sample_table(axes, samples, 7, replicate, start, stop)
        # exact: each row is a function of the seed, the column and its index only
        assert part.reset_index(drop=True).equals(whole.iloc[start:stop].reset_index(drop=True))


def test_the_grid_is_the_product_with_the_last_axis_fastest():
    t = sample_table({"Mp_kg": Grid(1, 2, 2), "disturbance_Nm": Grid(0, 1, 3)}, 1, 0)
    assert t["Mp_kg"].tolist() == [1, 1, 1, 2, 2, 2]
    assert t["disturbance_Nm"].tolist() == [0, 0.5, 1, 0, 0.5, 1]


def test_a_billion_samples_are_counted_without_a_table():
    plan = tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=Grid(1, 2, 1000)),
                                         gains={"k_scale": Grid(0.5, 1.5, 1000)}),
                         samples=1, sim=tj.SimOptions(T=0.01))
    est = estimate_sweep(plan)
    assert est.samples == 10**6 and est.steps == 10
    big = tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=Uniform(1, 2)),
                                        gains={"k_scale": Grid(0.5, 1.5, 1000)}),
                        samples=10**6, sim=tj.SimOptions(T=0.01))
    est = estimate_sweep(big)
    assert est.samples == 10**9
    # the driver's model: ~38 bytes a result cell (measured), over 26 columns here
    assert est.driver_bytes > 10**9 * est.columns * 30
    with pytest.raises(ValueError, match=r"1,000,000,000 samples: its driver would need about .* of memory"):
        tj.sweep(big)


def test_an_output_that_would_not_fit_on_the_disk_is_refused(tmp_path):
    est = size_estimate(10**6, 30, 100, tmp_path / "x.csv")
    assert est.output_bytes == pytest.approx(10**6 * 30 * 19.0)
    check_fits(est)  # 570 MB: fits any test machine's disk and memory
    with pytest.raises(ValueError, match="on disk"):
        check_fits(est._replace(disk_free=10**6))
    with pytest.raises(ValueError, match="of memory"):
        check_fits(est._replace(memory_available=10**6))


def test_a_billion_sample_grid_is_refused_in_one_line_before_anything_runs(tmp_path):
    r = twsbr_here([*BILLION, "--out", str(tmp_path / "big.csv")])
    assert r.returncode == 2, r.stderr
    line, = r.stderr.strip().splitlines()
    # one file is assembled in memory: the message names the dataset form, which is not
    assert line.startswith("twsbr: error: the sweep has 1,000,000,000 samples: a single .csv file")
    assert line.endswith(f"--out {tmp_path / 'big'}.parquet/")
    assert not (tmp_path / "big.csv").exists()


def test_dry_run_prints_the_estimate_calibrated_here(tmp_path):
    # chunks of 64: the calibration runs the small sweep's program below (compiled once)
    r = twsbr_here([*BILLION, "--out", str(tmp_path / "big.csv"), "--dry-run", "--chunk", "64"])
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "samples: 1,000,000,000 (10 steps each" in out
    assert "driver memory:" in out and "output on disk:" in out and "would be refused" in out
    wall = [w for w in out.splitlines() if w.startswith("wall time:")]
    assert len(wall) == 1 and "calibrated on 64 samples" in wall[0]
    assert not (tmp_path / "big.csv").exists()


def test_dry_run_of_a_small_sweep_matches_its_size(tmp_path):
    """The estimate's output size, calibrated on one chunk, against the file the sweep writes."""
    # BILLION's axes, 4 values each: one chunk of 64, the dry run's calibration program above
    args = ["sweep", "--controller", "lqr", "--mp", "1:2:4", "--disturbance", "0:1:4", "--gain", "k_scale=0.5:1.5:4",
            "--T", "0.01", "--chunk", "64"]
    out = tmp_path / "s.csv"
    r = twsbr_here([*args, "--out", str(out), "--dry-run"])
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("output on disk:"))
    number, unit = line.split(":")[1].split()[:2]
    size = float(number) * {"B": 1, "KB": 1e3, "MB": 1e6}[unit]
    assert twsbr_here([*args, "--out", str(out)]).returncode == 0
    # the calibration chunk is the whole sweep here: the same rows, formatted the same way, less
    # the header (within a few per cent; the estimate prints 3 significant digits)
    assert size == pytest.approx(out.stat().st_size, rel=0.05)
