"""Streamed summaries of sweep tables and partitioned Parquet datasets (study/summaries.py, with
its sources.py, groups.py, order_stats.py, stats.py, cells.py and subsample.py): equal to the
in-memory ``mc_summary`` on the same rows, exact quantiles, maps from datasets, sample-size
planning, ``twsbr summary DIR/`` and its one-line errors.

Covers: twsbr_jax.cli.summary, twsbr_jax.io.provenance, twsbr_jax.study.maps,
    twsbr_jax.study.sources, twsbr_jax.study.stats, twsbr_jax.study.subsample,
    twsbr_jax.study.summaries
"""

from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from twsbr_jax.cli import main
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.study import summaries
from twsbr_jax.study.maps import draw_map, map_from_dataset, mc_summary, read_sweep_tables
from twsbr_jax.study.sources import open_sources
from twsbr_jax.study.stats import cvar_count, samples_needed
from twsbr_jax.study.subsample import sample_rows, splitmix64
from twsbr_jax.study.summaries import summarise


def _table(rng, n, controller, gains, p_fall, *, ties=False):
    x = rng.lognormal(size=n)
    return pd.DataFrame({
        "sample": np.arange(n), "seed": 0, "controller": controller, "gains": gains,
        "Mp_kg": rng.choice([2.0, 5.0, 20.0], n), "disturbance_Nm": rng.uniform(0, 1, n),
        "rms_tracking_error_m": np.round(x, 1) if ties else x,  # ties: many equal values
        "max_abs_theta_deg": rng.uniform(0, 20, n), "fell": rng.uniform(size=n) < p_fall})


def write_dataset(df: pd.DataFrame, path, parts: int = 5, metadata: bool = True):
    """``df`` as a partitioned Parquet dataset: ``parts`` part files, a ``_common_metadata``
    holding the provenance under b"twsbr" and a dot file, as the sweep writer leaves them."""
    path.mkdir()
    table = pa.Table.from_pandas(df, preserve_index=False)
    for i, idx in enumerate(np.array_split(np.arange(len(df)), parts)):
        pq.write_table(table.take(idx), path / f"part-{i:06d}.parquet")
    if metadata:
        schema = table.schema.with_metadata({b"twsbr": json.dumps({"kind": "sweep"}).encode()})
        pq.write_metadata(schema, path / "_common_metadata")
        (path / ".part-000005.parquet.tmp").write_bytes(b"half-written")
    return path


@pytest.fixture(scope="module")
def table():
    """Groups of every kind: falls at a few %, none, all, one survivor, a tied metric."""
    rng = np.random.default_rng(7)
    df = pd.concat([_table(rng, 3000, "lqr", "paper", 0.04), _table(rng, 900, "smc", "paper", 0.0),
                    _table(rng, 50, "pid", "search", 1.0),
                    _table(rng, 1, "pid", "one", 0.0),
                    _table(rng, 1200, "lqr", "tuned", 0.3, ties=True)], ignore_index=True)
    return df.sample(frac=1.0, random_state=3).reset_index(drop=True)  # groups interleaved


@pytest.fixture(scope="module")
def dataset(table, tmp_path_factory):
    return write_dataset(table, tmp_path_factory.mktemp("ds") / "sweep")


def test_streamed_equals_in_memory_bit_for_bit(table, dataset):
    """Groups that fit COLLECT_CAP are collected and computed as mc_summary does: identical."""
    for by in (["controller", "gains"], ["controller", "Mp_kg"]):
        pd.testing.assert_frame_equal(summarise(dataset, by, ci=True, batch_rows=777),
                                      mc_summary(table, by, ci=True), check_exact=True)
    # mc_summary and read_sweep_tables take a dataset directory as well
    pd.testing.assert_frame_equal(mc_summary(dataset), mc_summary(table), check_exact=True)
    pd.testing.assert_frame_equal(read_sweep_tables([dataset]), table.assign(seed=table.seed),
                                  check_dtype=False)


@pytest.mark.parametrize("cap", [64, 5])
def test_streamed_selection_route(table, dataset, monkeypatch, cap):
    """Groups larger than COLLECT_CAP go through the histogram selection (cap 5: refined down
    to single keys): counts and quantiles are exact, mean and CVaR95 summed otherwise."""
    monkeypatch.setattr(summaries, "COLLECT_CAP", cap)
    monkeypatch.setattr(summaries, "HIST_BITS", 4)  # few bins: several refinement passes
    got = summarise(dataset, ci=True, batch_rows=500)
    ref = mc_summary(table, ci=True)
    assert got.columns.tolist() == ref.columns.tolist()
    for c in ref.columns:
        if c.endswith(("_mean", "_cvar95")):
            # a compensated sum of per-batch sums (and of per-bin sums above the CVaR's
            # threshold) against NumPy's pairwise sum: the last bits differ
            np.testing.assert_allclose(got[c], ref[c], rtol=4e-16 * 8)
        else:  # counts, shares, Wilson bounds, p50, p95: the same doubles
            np.testing.assert_array_equal(got[c].to_numpy(), ref[c].to_numpy())


def test_quantiles_exact_on_awkward_data(tmp_path, monkeypatch):
    """p50 / p95 / CVaR95 against NumPy on ties, one or two survivors, constant values, signed
    zeros and values across the whole double range, through several refinement passes."""
    monkeypatch.setattr(summaries, "COLLECT_CAP", 3)
    monkeypatch.setattr(summaries, "HIST_BITS", 3)
    rng = np.random.default_rng(11)
    cases = {
        "ties": rng.integers(0, 4, 1000).astype(float),
        "one": np.array([2.5]),
        "two": np.array([3.0, -1.0]),
        "constant": np.full(77, 0.125),
        "zeros": np.array([0.0, -0.0, 0.0, -0.0, 1.0, -1.0] * 9),
        "range": np.concatenate([rng.choice([-1, 1], 500) * 10.0 ** rng.uniform(-300, 300, 500),
                                 [5e-324, -5e-324, 1.7e308]]),
        "dense": 1.0 + rng.integers(0, 50, 3000) * np.finfo(float).eps,  # neighbouring doubles
    }
    frames = [pd.DataFrame({"controller": name, "gains": "g", "fell": False,
                            "rms_tracking_error_m": v, "max_abs_theta_deg": v[::-1].copy()})
              for name, v in cases.items()]
    f = tmp_path / "t.parquet"
    pd.concat(frames, ignore_index=True).to_parquet(f)
    got = summarise(f, batch_rows=97).set_index("controller")
    for name, v in cases.items():
        for q in (50, 95):
            assert got.loc[name, f"rms_tracking_error_m_p{q}"] == np.percentile(v, q), (name, q)
        tail = np.sort(v)[-cvar_count(len(v)):]
        # bit-equal where the tail was collected; else within the summation's round-off
        assert got.loc[name, "rms_tracking_error_m_cvar95"] == pytest.approx(
            tail.mean(), rel=1e-15, abs=1e-320)


def test_dataset_metadata_files_skipped_and_several_sources(table, dataset, tmp_path):
    """The _common_metadata and dot files are not rows; a dataset and a CSV concatenate."""
    extra = table.iloc[:300]
    extra.to_csv(tmp_path / "x.csv", index=False)
    got = summarise([dataset, tmp_path / "x.csv"], ci=True)
    ref = mc_summary(pd.concat([table, extra], ignore_index=True), ci=True)
    pd.testing.assert_frame_equal(got, ref, check_exact=True)
    assert got.samples.sum() == len(table) + 300


def test_cli_summary_of_a_dataset(table, dataset, tmp_path, capsys):
    out = tmp_path / "s.csv"
    assert main(["summary", str(dataset), "--out", str(out), "--target-width", "0.05"]) == 0
    printed = capsys.readouterr()
    assert "samples_needed" in printed.out and "rule of three" in printed.err
    ref = mc_summary(table, ci=True)
    ref = pd.read_csv(io.StringIO(ref.to_csv(index=False, float_format="%.6g")))
    s = pd.read_csv(out)
    pd.testing.assert_frame_equal(s.drop(columns="samples_needed"), ref)
    assert s.samples_needed.tolist() == [samples_needed(p, 0.05) for p in ref.fall_probability]
    rec = _provenance.read(out)["settings"]["inputs"][0]
    parts = sorted(dataset.glob("part-*.parquet"))
    assert rec["parts"] == len(parts) == 5
    assert rec["sha256"] == hashlib.sha256(b"".join(p.read_bytes() for p in parts)).hexdigest()


def test_cli_summary_bad_dataset_inputs_one_line_exit_2(table, dataset, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    strings = write_dataset(table.assign(fell=table.fell.map({True: "yes", False: "no"})),
                            tmp_path / "strings", parts=2)
    twos = write_dataset(table.assign(fell=table.fell.astype(int) * 2), tmp_path / "twos", parts=2)
    broken = write_dataset(table, tmp_path / "broken", parts=2)
    (broken / "part-000001.parquet").write_bytes(b"not parquet")
    bad = [
        ([str(tmp_path / "empty")], "empty' holds no part files (an empty dataset)"),
        ([str(dataset), "--by", "controller,nope"], f"unknown column nope in '{dataset}'"),
        ([str(dataset), "--metrics", "happiness"], "unknown column happiness"),
        ([str(strings)], "strings' is not a sweep table ('fell' is not true/false)"),
        ([str(twos)], "twos' is not a sweep table ('fell' is not true/false)"),
        ([str(broken)], "broken/part-000001.parquet' as a sweep table: Parquet magic bytes"),
        ([str(dataset), str(tmp_path / "missing")], "no such file or dataset"),
        ([str(dataset), "--target-width", "0"], "an interval width must lie in (0, 1], got 0.0"),
        ([str(dataset), "--target-width", "wide"], "--target-width: 'wide' is not a number"),
        ([str(dataset), "--target-rel-width", "-1"], "relative interval width must be a positive"),
    ]
    for argv, needle in bad:
        assert main(["summary"] + argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("twsbr: error: "), (argv, err)
        assert needle.lower() in err[0].lower(), (argv, err)


def test_too_many_groups_is_one_clear_error(dataset):
    with pytest.raises(ValueError, match="more than 10 groups of sample"):
        summarise(dataset, ["sample"], max_groups=10)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """A mass x pulse grid with 4 samples a cell, falls rising with both, stability columns."""
    rng = np.random.default_rng(4)
    mp, dist = np.geomspace(1, 100, 8), np.linspace(0, 5, 6)
    m, d = (np.repeat(a.ravel(), 4) for a in np.meshgrid(mp, dist, indexing="ij"))
    n = len(m)
    df = pd.DataFrame({"sample": np.arange(n), "seed": 0, "controller": "lqr", "gains": "paper",
                       "Mp_kg": m, "disturbance_Nm": d,
                       "rms_tracking_error_m": rng.lognormal(size=n) * m,
                       "max_abs_theta_deg": rng.uniform(0, 20, n),
                       "fell": rng.uniform(size=n) < m / 100 * d / 5,
                       "stable_linear": m < 50, "stable_digital": m < 30})
    return df, write_dataset(df, tmp_path_factory.mktemp("grid") / "ds", parts=3)


def _drawn(fig):
    return np.ma.filled(fig.axes[0].collections[0].get_array().astype(float), np.nan)


def test_map_from_dataset_heatmap_equals_draw_map(grid):
    df, ds = grid
    ref = draw_map(df, "rms_tracking_error_m", "t")
    for max_points in (10, 10**6):  # streamed cell aggregates; all rows read and drawn
        fig = map_from_dataset(ds, "rms_tracking_error_m", "t", max_points=max_points)
        # a cell's mean summed in another order than pandas' groupby mean: the last bits
        np.testing.assert_allclose(_drawn(fig), _drawn(ref), rtol=1e-15)
        assert [ln.get_label() for ln in fig.axes[0].lines] == [ln.get_label() for ln in ref.axes[0].lines]
        assert fig.axes[0].get_xscale() == ref.axes[0].get_xscale() == "log"
        assert len(fig.axes[0].collections) == len(ref.axes[0].collections)  # the contours


def test_map_from_dataset_scatter_is_a_deterministic_sample(grid, tmp_path):
    df, _ = grid
    rng = np.random.default_rng(9)
    mc = df.assign(Mp_kg=rng.uniform(1, 100, len(df)))  # a random axis: a scatter
    a = write_dataset(mc, tmp_path / "a", parts=1, metadata=False)
    b = write_dataset(mc, tmp_path / "b", parts=7)
    fig = map_from_dataset(a, "rms_tracking_error_m", "t", max_points=50)
    assert "a deterministic sample of 50 of 192 rows" in fig.axes[0].get_title()
    s1, n1 = sample_rows(open_sources(a), ["sample", "Mp_kg"], 50)
    s2, n2 = sample_rows(open_sources(b), ["sample", "Mp_kg"], 50)
    pd.testing.assert_frame_equal(s1, s2)  # the same rows however the table is split
    assert n1 == n2 == len(mc) and len(s1) == 50
    h = splitmix64(mc["sample"].to_numpy().astype(np.uint64))
    assert sorted(s1["sample"]) == sorted(mc["sample"][np.argsort(h)[:50]])  # the 50 smallest
    whole = map_from_dataset(a, "rms_tracking_error_m", "t")  # all rows: draw_map's picture
    ref = draw_map(mc, "rms_tracking_error_m", "t")
    np.testing.assert_array_equal(whole.axes[0].collections[0].get_offsets(),
                                  ref.axes[0].collections[0].get_offsets())


def test_missing_and_boolean_group_keys_as_pandas(tmp_path):
    """Missing group values form a group of their own, last, as groupby(dropna=False) does."""
    rng = np.random.default_rng(0)
    n = 2000
    df = pd.DataFrame({"controller": rng.choice(["a", "b", None], n), "gains": "g",
                       "Mp_kg": rng.choice([1.0, 2.0, np.nan], n), "ok": rng.uniform(size=n) < 0.5,
                       "fell": rng.uniform(size=n) < 0.1, "rms_tracking_error_m": rng.normal(size=n),
                       "max_abs_theta_deg": rng.normal(size=n)})
    write_dataset(df, tmp_path / "ds", parts=3)
    for by in (["controller", "Mp_kg"], ["ok"], ["Mp_kg", "ok"]):
        pd.testing.assert_frame_equal(summarise(tmp_path / "ds", by), mc_summary(df, by),
                                      check_exact=True)


def test_all_fallen_needs_one_pass(table, tmp_path):
    """No survivors anywhere: counts only, one pass over the rows, NaN statistics."""
    fallen = table.assign(fell=True)
    write_dataset(fallen, tmp_path / "ds", parts=2)
    read = []
    got = summarise(tmp_path / "ds", ci=True, progress=read.append)
    pd.testing.assert_frame_equal(got, mc_summary(fallen, ci=True), check_exact=True)
    assert read[-1] == len(fallen)  # rows read in all: one pass
