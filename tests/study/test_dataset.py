"""Sweeps of any size (issue 24, items 1 and 2): samples generated chunk by chunk, never as one
table; a partitioned Parquet dataset as output (resumable, checksummed, its provenance in its
metadata, read as one table by pandas, pyarrow and dask.dataframe); fewer columns on request;
one file refused beyond its limit.

Covers: twsbr_jax.cli.sweep, twsbr_jax.io.provenance, twsbr_jax.model.params, twsbr_jax.sim.rollout,
    twsbr_jax.study.axes, twsbr_jax.study.maps, twsbr_jax.study.outputs, twsbr_jax.study.plan,
    twsbr_jax.study.planning, twsbr_jax.study.replay, twsbr_jax.study.sweep, twsbr_jax.study.table
"""

from __future__ import annotations

import concurrent.futures as cf
import os

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
import pytest
from helpers import run_twsbr, twsbr_here

import twsbr_jax as tj
from twsbr_jax.io import provenance
from twsbr_jax.study import sweep as sweep_mod
from twsbr_jax.study import table as table_mod
from twsbr_jax.study.axes import draw
from twsbr_jax.study.planning import prepare

#: a small plan with a grid and a random axis (a normal one, whose draws are range-checked)
SPACE = tj.Space(plant=tj.PlantParams(Mp=tj.Grid(2.0, 30.0, 5)),
                 scenario=tj.Scenario(disturbance=tj.Normal(0.3, 0.2)),
                 gains={"k_scale": tj.Uniform(0.8, 1.2)})
T = 0.3
EX = tj.Execution(chunk=16)


def _plan(**kw):
    return tj.plan_sweep("lqr", SPACE, samples=9, seed=5, sim=tj.SimOptions(T=T), **kw)


@pytest.fixture(scope="module")
def in_memory() -> pd.DataFrame:
    return tj.sweep(_plan(), execution=EX)


def _rows(ds) -> pd.DataFrame:
    return ds.to_table().to_pandas().sort_values("sample").reset_index(drop=True)


def test_a_dataset_holds_the_same_rows_as_memory_and_as_one_file(tmp_path, in_memory):
    ds = tj.sweep(_plan(), out=f"{tmp_path}/big.parquet/", execution=EX)
    assert isinstance(ds, pads.Dataset) and ds.count_rows() == len(in_memory) == 45
    parts = sorted(p.name for p in (tmp_path / "big.parquet").glob("part-*.parquet"))
    assert parts == [f"part-{i:06d}.parquet" for i in range(3)]  # one a chunk: 16, 16, 13 rows
    # exact: the same program on the same rows, stored in binary
    pd.testing.assert_frame_equal(_rows(ds), in_memory)
    one = tj.sweep(_plan(), out=tmp_path / "one.parquet", execution=EX)
    pd.testing.assert_frame_equal(_rows(ds), one, check_dtype=False)  # a file's ints come back via CSV
    # every reader sees one table (files starting with _ or . are metadata)
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "big.parquet").sort_values("sample").reset_index(drop=True), in_memory)
    import dask.dataframe as dd  # the test extra has distributed, hence dask

    got = dd.read_parquet(str(tmp_path / "big.parquet")).compute()
    # dask reads texts as Arrow strings: the same values in another string dtype
    pd.testing.assert_frame_equal(got.sort_values("sample").reset_index(drop=True), in_memory, check_dtype=False)
    # the provenance sits in the dataset's metadata and records the plan
    rec = provenance.read(tmp_path / "big.parquet")
    assert rec["kind"] == "sweep" and rec["settings"]["samples_total"] == 45
    assert tj.SweepPlan.from_dict(rec["settings"]["plan"]) == _plan()


def test_a_finished_dataset_is_read_back_not_recomputed_and_another_plan_is_refused(tmp_path):
    out = f"{tmp_path}/d/"
    tj.sweep(_plan(), out=out, execution=EX)
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "d").iterdir()}
    again = tj.sweep(_plan(), out=out, execution=EX)
    assert again.count_rows() == 45
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "d").iterdir()} == stamps
    other = tj.plan_sweep("lqr", SPACE, samples=8, seed=5, sim=tj.SimOptions(T=T))
    with pytest.raises(ValueError, match="holds a finished sweep of another plan"):
        tj.sweep(other, out=out, execution=EX)
    part = tmp_path / "d" / "part-000001.parquet"
    part.write_bytes(part.read_bytes()[:-9] + b"tampered!")
    with pytest.raises(ValueError, match="changed after its provenance was written"):
        tj.sweep(_plan(), out=out, execution=EX)


def test_a_directory_of_other_files_is_not_overwritten(tmp_path):
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(ValueError, match="holds other files and is not a twsbr sweep dataset"):
        tj.sweep(_plan(), out=tmp_path, execution=EX, fresh=True)
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_a_killed_dataset_sweep_resumes_and_a_damaged_part_is_recomputed(tmp_path, in_memory):
    out = tmp_path / "k.parquet"
    args = ["sweep", "--controller", "lqr", "--mp", "2:30:5", "--disturbance", "normal:0.3:0.2",
            "--gain", "k_scale=uniform:0.8:1.2", "--samples", "9", "--seed", "5", "--T", str(T),
            "--chunk", "16", "--out", f"{out}/"]
    r = run_twsbr(args, fault="after_save:1", timeout=300)
    assert r.returncode == -9  # killed once part 1 was saved
    assert sorted(p.name for p in out.glob("part-*")) == ["part-000000.parquet", "part-000001.parquet"]
    assert not (out / provenance.DATASET_METADATA).exists()  # unfinished: no metadata yet
    (out / ".part-000000.parquet.sha256").write_text("sha256=0 rows=16\n")  # a damaged checksum
    r = twsbr_here(args)  # the resume: in this process
    assert r.returncode == 0, r.stderr
    assert "part-000000.parquet is damaged or unfinished; recomputing it" in r.stderr
    pd.testing.assert_frame_equal(_rows(pads.dataset(str(out), format="parquet")), in_memory)


def test_the_driver_builds_no_more_rows_than_a_chunk_at_once(monkeypatch, tmp_path):
    asked = []
    real = table_mod.sample_table

    def spy(axes, samples, seed, replicate=False, start=0, stop=None):
        n = table_mod.sample_count(axes, samples, replicate)
        asked.append(min(n, n if stop is None else stop) - start)
        return real(axes, samples, seed, replicate, start, stop)

    monkeypatch.setattr(table_mod, "sample_table", spy)
    ds = tj.sweep(_plan(), out=f"{tmp_path}/s/", execution=EX)
    assert ds.count_rows() == 45 and asked and max(asked) <= EX.chunk


def test_drawn_values_out_of_range_are_found_block_by_block():
    """A normal mass draws non-positive values: the sweep's check draws only that column, a block
    at a time, and finds them wherever they are (here in the last block)."""
    space = tj.Space(plant=tj.PlantParams(Mp=tj.Normal(3.0, 1.0)))
    layout = prepare(tj.plan_sweep("lqr", space, samples=1, sim=tj.SimOptions(T=T)),
                     design=False).layout
    assert [c for c, _, _ in layout.checks] == ["Mp_kg"]
    n = 4000
    masses = draw(tj.Normal(3.0, 1.0), 0, "Mp_kg", np.arange(n))
    first_bad = int(np.argmax(masses <= 0))
    assert masses[first_bad] <= 0 < first_bad  # the seed's draws: fine at first, then one <= 0
    layout = layout._replace(samples=n)
    layout.check_all(stop=first_bad)  # the rows before it pass
    with pytest.raises(ValueError, match=r"mp: 'normal:3:1' drew 1 non-positive value"):
        layout.check_all(block=first_bad + 1)  # its block
    # a plan_sweep of it is refused before anything runs (its first 10^6 rows are checked)
    with pytest.raises(ValueError, match="non-positive value"):
        tj.plan_sweep("lqr", space, samples=n, sim=tj.SimOptions(T=T))


def test_columns_and_no_linear_keep_only_what_is_asked(tmp_path, in_memory):
    plan = _plan(metrics=["rms_tracking_error_m", "peak_torque_Nm"], linear=False)
    ds = tj.sweep(plan, out=f"{tmp_path}/c/", execution=EX)
    got = _rows(ds)
    axes = ["sample", "seed", "controller", "gains", "Mp_kg", "disturbance_Nm", "k_scale"]
    assert list(got.columns) == [*axes, "rms_tracking_error_m", "fell", "peak_torque_Nm"]
    pd.testing.assert_frame_equal(got, in_memory[list(got.columns)])
    r = twsbr_here(["sweep", "--controller", "lqr", "--T", "0.1", "--columns", "rms,fell",
                   "--out", str(tmp_path / "x.csv")])
    assert r.returncode == 2 and r.stderr.startswith("twsbr: error: unknown metric rms;")
    with pytest.raises(ValueError, match="twice"):
        _plan(metrics=["fell", "fell"])


def test_a_float32_dataset_has_the_schema_of_a_float64_one(tmp_path):
    plan = tj.plan_sweep("lqr", SPACE, samples=2, sim=tj.SimOptions(T=T, dtype="float32"))
    # on one device: its float32 program compiled once, not once per device (the schema is the point)
    ds = tj.sweep(plan, out=f"{tmp_path}/f/", execution=tj.Execution(chunk=EX.chunk, devices=1))
    assert str(ds.schema.field("rms_tracking_error_m").type) == "double"


def test_a_dataset_through_an_executor_is_the_same_rows(tmp_path, in_memory):
    """The worker formats each part (as it does a CSV chunk): a thread pool stands in for Dask."""
    with cf.ThreadPoolExecutor(2) as pool:
        ds = tj.sweep(_plan(), out=f"{tmp_path}/e/", execution=tj.Execution(chunk=16, executor=pool))
    pd.testing.assert_frame_equal(_rows(ds), in_memory)


def test_one_file_beyond_ten_million_samples_is_refused_naming_the_dataset_form(tmp_path):
    big = tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=tj.Uniform(1, 2))), samples=2 * 10**7,
                        sim=tj.SimOptions(T=0.01))
    with pytest.raises(ValueError, match=r"20,000,000 samples: a single .csv file .* --out .*big.parquet/"):
        tj.sweep(big, out=tmp_path / "big.csv")
    assert os.listdir(tmp_path) == []


def test_a_billion_sample_dataset_is_refused_for_the_disk_in_one_line(tmp_path):
    r = twsbr_here(["sweep", "--controller", "lqr", "--mp", "1:2:1000", "--disturbance", "0:1:1000",
                    "--gain", "k_scale=0.5:1.5:1000", "--T", "0.01", "--out", f"{tmp_path}/big/"])
    assert r.returncode == 2, r.stderr
    line, = r.stderr.strip().splitlines()
    # its driver would fit (it holds two chunks), its 26 columns of 10^9 rows would not fit here
    assert line.startswith("twsbr: error: the sweep has 1,000,000,000 samples: its output would take about")
    assert not (tmp_path / "big").exists()


def test_the_estimate_of_a_dataset_does_not_grow_with_its_samples(tmp_path):
    # a dataset path of this test's own: a shared /tmp directory may hold other files
    small, large = (sweep_mod.estimate_sweep(
        tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=tj.Uniform(1, 2))), samples=n,
                      sim=tj.SimOptions(T=0.01)), out=f"{tmp_path}/x/") for n in (10**5, 10**9))
    assert small.driver_bytes == large.driver_bytes and large.output_bytes == 10**4 * small.output_bytes
    assert np.isclose(large.output_bytes, 10**9 * large.columns * 8.0)


def test_a_map_beyond_one_files_limit_is_a_dataset_summarised_and_drawn_streaming(monkeypatch, tmp_path):
    """The limit lowered to 10 samples: the map's rows go to a dataset, its summary is the one of
    the same rows in memory (exact here: few survivors, summaries.py), its figure is drawn."""
    from twsbr_jax.study import maps

    plan = tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=tj.Grid(2.0, 80.0, 6)),
                                         scenario=tj.Scenario(disturbance=tj.Grid(0.0, 0.5, 3))),
                         sim=tj.SimOptions(T=T))
    small = tj.robustness_map(plan, out=tmp_path / "small", execution=EX)
    monkeypatch.setattr(maps, "MAX_FILE_SAMPLES", 10)
    big = tj.robustness_map(plan, out=tmp_path / "big", execution=EX)
    stem = "map_lqr_paper_Mp_kg_disturbance_Nm"
    assert [f.name for f in big.files] == [f"{stem}.parquet", f"{stem}_rms_tracking_error_m.png", f"{stem}_summary.csv"]
    assert isinstance(big.table, pads.Dataset) and big.table.count_rows() == 18
    pd.testing.assert_frame_equal(big.summary, small.summary)
    assert (tmp_path / "big" / f"{stem}_rms_tracking_error_m.png").stat().st_size > 10_000


def test_a_sample_of_a_dataset_replays_from_its_metadata(tmp_path):
    """twsbr replay reads only the asked sample's row of the parts (a filter) and recomputes it
    from the plan in _common_metadata."""
    from twsbr_jax.study.replay import replay

    out = tmp_path / "r.parquet"
    tj.sweep(_plan(), out=f"{out}/", execution=EX)
    r = replay(out, 21, out=tmp_path / "rep")
    assert r.matches and r.sample == 21 and int(r.row["sample"]) == 21
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["r_sample21.csv", "r_sample21.csv.meta.json",
                                                              "r_sample21.png"]


@pytest.mark.parametrize("name", ["results.csv", "results.parquet"])
def test_a_file_name_that_is_a_directory_is_refused(tmp_path, name):
    """``--out results.csv`` where ``results.csv`` is an existing directory: one line, exit 2,
    nothing written into it (not a Parquet dataset); ending the name in ``/`` asks for a dataset."""
    out = tmp_path / name
    out.mkdir()
    with pytest.raises(ValueError, match="is an existing directory"):
        tj.sweep(_plan(), out=out, execution=EX)
    r = twsbr_here(["sweep", "--controller", "lqr", "--mp", "2", "--T", "0.05", "--out", str(out)])
    assert r.returncode == 2 and r.stderr.startswith("twsbr: error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "is an existing directory" in r.stderr and not any(out.iterdir())
    assert sweep_mod.output_form(f"{out}/", create=False) == ("dataset", out)
