"""Maps over any two axes, their colour scale and overlays, ``twsbr summary`` and the case
figures' disturbance window (issue 13, parts 4-6).

Covers: twsbr_jax.cli.paper, twsbr_jax.cli.summary, twsbr_jax.cli.sweep, twsbr_jax.io.provenance,
    twsbr_jax.study.cases, twsbr_jax.study.maps, twsbr_jax.study.plan, twsbr_jax.study.stats,
    twsbr_jax.viz.plots
"""

import json
import pathlib

import numpy as np
import pandas as pd
import pytest
from helpers import ROOT
from matplotlib.contour import ContourSet

from twsbr_jax.cli import main
from twsbr_jax.study.maps import axis_column, colour_scale, draw_map, mc_summary, pick_axes, wilson_interval


def _legend_texts(fig):
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def _colourbar_label(fig):
    return [ax.get_ylabel() for ax in fig.axes if "survivors" in ax.get_ylabel()][0]


def _grid(nx=6, ny=5, **cols):
    mp, d = np.meshgrid(np.linspace(1, 60, nx), np.linspace(0, 400, ny))
    df = pd.DataFrame({"sample": np.arange(mp.size), "controller": "lqr", "gains": "paper",
                       "Mp_kg": mp.ravel(), "disturbance_Nm": d.ravel()})
    df["fell"] = df.Mp_kg + df.disturbance_Nm / 10 > 70
    df["rms_tracking_error_m"] = 0.05 + df.Mp_kg / 100
    for k, f in cols.items():
        df[k] = f(df)
    return df


# --- the map command: any two axes, the gain set in the file names --------------------------


def test_map_over_gain_axes_names_files_by_gain_set(tmp_path, capsys):
    common = ["map", "--controller", "smc", "--gain", "c1=0.5:2:2", "--gain", "eta1=5:20:2",
              "--T", "0.1", "--x", "c1", "--y", "eta1", "--out", str(tmp_path)]
    assert main(common) == 0
    mine = tmp_path / "mine.json"
    mine.write_text(json.dumps({"controller": "smc", "name": "mine", "gains": {"k_v": 2.0}}))
    assert main(common + ["--gains", str(mine)]) == 0  # a second gain set beside the first
    capsys.readouterr()
    for g in ("paper", "mine"):
        stem = tmp_path / f"map_smc_{g}_c1_eta1"
        df = pd.read_csv(f"{stem}.csv")
        assert set(df.gains) == {g} and len(df) == 4
        assert pathlib.Path(f"{stem}_rms_tracking_error_m.png").stat().st_size > 0
        assert pd.read_csv(f"{stem}_summary.csv").gains.tolist() == [g]


def test_map_over_mass_and_torque_limit(tmp_path, capsys):
    assert main(["map", "--controller", "lqr", "--mp", "2:60:2", "--torque-limit", "1:5:2",
                 "--T", "0.1", "--x", "mp", "--y", "torque-limit", "--metric",
                 "saturated_fraction", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    stem = tmp_path / "map_lqr_paper_Mp_kg_torque_limit_Nm"
    assert set(pd.read_csv(f"{stem}.csv").torque_limit_Nm) == {1.0, 5.0}
    assert pathlib.Path(f"{stem}_saturated_fraction.png").exists()
    assert pathlib.Path(f"{stem}_summary.csv").exists()


@pytest.mark.parametrize("extra,needle", [
    (["--x", "bogus"], "unknown map axis 'bogus'; choose from Mp_kg, disturbance_Nm"),  # listed
    (["--x", "mp", "--y", "Mp_kg"], "the map's two axes are both Mp_kg"),
    (["--x", "c1"], "unknown map axis 'c1'"),  # c1 is not swept here
])
def test_map_bad_axis_is_one_line_exit_2_before_anything_is_made(extra, needle, tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["map", "--controller", "smc", "--mp", "1:5:2", "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("twsbr: error: "), err
    assert needle.lower() in err[0].lower(), err
    assert not out.exists()


def test_axis_names_and_defaults():
    cols = ["Mp_kg", "disturbance_Nm", "c1", "torque_limit_Nm", "delay_steps", "Mw_kg"]
    assert axis_column("mp", cols) == "Mp_kg"
    assert axis_column("disturbance", cols) == "disturbance_Nm"
    assert axis_column("torque-limit", cols) == "torque_limit_Nm"
    assert axis_column("Mw", cols) == "Mw_kg"
    assert axis_column("delay_steps", cols) == "delay_steps"
    with pytest.raises(ValueError, match="choose from Mp_kg, disturbance_Nm, c1"):
        axis_column("slew_limit", cols)
    assert pick_axes(cols, ["Mp_kg", "disturbance_Nm", "c1"]) == ("Mp_kg", "disturbance_Nm")
    assert pick_axes(cols, ["c1", "delay_steps"]) == ("c1", "delay_steps")
    assert pick_axes(cols, ["Mp_kg", "c1"], y="mp") == ("c1", "Mp_kg")
    assert pick_axes(cols, ["c1"]) == ("c1", None)  # one swept axis: a line plot
    assert pick_axes(cols, []) == ("Mp_kg", None)


# --- colour scale ----------------------------------------------------------------------------


def test_colour_scale_choice():
    rng = np.random.default_rng(0)
    # one region dominates by decades: log
    dominated = np.concatenate([rng.uniform(0.01, 0.02, 90), rng.uniform(5, 10, 10)])
    assert colour_scale(dominated).note == "log scale"
    # a few outliers, under two decades: clipped to p1-p99
    outliers = np.concatenate([rng.uniform(1, 2, 995), [50.0, 60.0, 70.0, 80.0, 90.0]])
    s = colour_scale(outliers)
    assert s.note == "clipped to p1–p99" and s.extend in ("max", "both")
    assert s.norm.vmax == pytest.approx(np.percentile(outliers, 99))
    # even spread: linear over the full range
    even = np.linspace(1.0, 3.0, 50)
    s = colour_scale(even)
    assert s.note == "linear scale" and (s.norm.vmin, s.norm.vmax) == (1.0, 3.0)
    # zeros rule out a log scale however wide the rest
    assert colour_scale(np.r_[0.0, dominated]).note != "log scale"
    assert colour_scale([np.nan, np.nan]).note == "linear scale"  # all fell: nothing to scale


def test_map_colour_bar_states_the_scale():
    df = _grid()
    df["rms_tracking_error_m"] = 10.0 ** (df.Mp_kg / 15)  # four decades
    assert "log scale" in _colourbar_label(draw_map(df, "rms_tracking_error_m"))


# --- overlays --------------------------------------------------------------------------------


def test_stability_overlay_where_the_columns_exist():
    plain = draw_map(_grid(), "rms_tracking_error_m")
    ax = plain.axes[0]
    assert sum(isinstance(c, ContourSet) for c in ax.collections) == 1  # the fall boundary only
    assert not any("stability" in t for t in _legend_texts(plain))

    df = _grid(stable_linear=lambda d: d.Mp_kg < 40, stable_digital=lambda d: d.Mp_kg < 25)
    fig = draw_map(df, "rms_tracking_error_m")
    ax = fig.axes[0]
    contours = [c for c in ax.collections if isinstance(c, ContourSet)]
    assert len(contours) == 3  # fall, continuous and digital boundaries
    texts = _legend_texts(fig)
    assert "linear-stability boundary (stable_linear)" in texts
    assert "digital-stability boundary (stable_digital)" in texts
    dashed = [c for c in contours if c.get_linestyle()[0][1] is not None]
    assert len(dashed) == 2
    # the same boundary in both: drawn once, said once
    same = _grid(stable_linear=lambda d: d.Mp_kg < 40, stable_digital=lambda d: d.Mp_kg < 40)
    fig = draw_map(same, "rms_tracking_error_m")
    assert sum(isinstance(c, ContourSet) for c in fig.axes[0].collections) == 2
    assert "linear-stability boundary (stable_linear = stable_digital)" in _legend_texts(fig)


def test_paper_cases_marked_on_mass_maps():
    fig = draw_map(_grid(), "rms_tracking_error_m")
    assert "paper's cases (number)" in _legend_texts(fig)
    labels = {t.get_text() for t in fig.axes[0].texts}
    assert {"1,2", "3", "4", "5"} <= labels  # cases 1 and 2 share (3 kg, ~0 N m)
    assert "paper's cases (number)" not in _legend_texts(
        draw_map(_grid(), "rms_tracking_error_m", cases=False))
    # mass x another axis: the masses marked on the mass axis
    df = _grid().rename(columns={"disturbance_Nm": "torque_limit_Nm"})
    df["torque_limit_Nm"] = df.torque_limit_Nm / 100 + 0.5
    fig = draw_map(df, "rms_tracking_error_m", x="mp", y="torque_limit_Nm")
    assert "paper's cases' masses (case number)" in _legend_texts(fig)
    assert fig.axes[0].get_ylabel() == "torque limit per wheel [N m]"


def test_random_axes_scatter_and_one_axis_line():
    rng = np.random.default_rng(1)
    n = 200
    df = pd.DataFrame({"controller": "lqr", "gains": "paper",
                       "Mp_kg": np.exp(rng.uniform(np.log(0.5), np.log(100), n)),
                       "disturbance_Nm": rng.uniform(0, 5, n)})
    df["fell"] = df.Mp_kg > 70
    df["stable_linear"] = df.Mp_kg < 69.5
    df["rms_tracking_error_m"] = 0.1 + df.disturbance_Nm
    fig = draw_map(df, "rms_tracking_error_m")
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"  # 2.3 decades vs uniform
    assert any(t.startswith("fell (") for t in _legend_texts(fig))
    assert "linearly unstable (stable_linear false)" in _legend_texts(fig)
    line = draw_map(df.assign(disturbance_Nm=0.0).sort_values("Mp_kg"), "rms_tracking_error_m")
    assert line.axes[0].get_xlabel() == "Mp_kg"
    assert "linear-stability boundary (stable_linear)" in _legend_texts(line)


# --- summaries -------------------------------------------------------------------------------


def _mc(rng, n, controller, gains, p_fall):
    return pd.DataFrame({"sample": np.arange(n), "controller": controller, "gains": gains,
                         "torque_limit_Nm": rng.choice([1.0, 5.0], n),
                         "fell": rng.uniform(size=n) < p_fall,
                         "rms_tracking_error_m": rng.lognormal(size=n),
                         "max_abs_theta_deg": rng.uniform(0, 20, n)})


def test_summary_command_against_pandas(tmp_path, capsys):
    rng = np.random.default_rng(2)
    a = pd.concat([_mc(rng, 300, "lqr", "paper", 0.1), _mc(rng, 200, "smc", "paper", 0.0)])
    b = _mc(rng, 250, "lqr", "tuned", 0.3)
    a.to_csv(tmp_path / "a.csv", index=False)
    b.to_parquet(tmp_path / "b.parquet", index=False)
    out = tmp_path / "s.csv"
    assert main(["summary", str(tmp_path / "a.csv"), str(tmp_path / "b.parquet"),
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    s = pd.read_csv(out)
    assert "fall_probability_wilson95_lo" in printed and len(s) == 3
    import hashlib

    from twsbr_jax.io import provenance as _provenance

    rec = _provenance.read(out)  # the sidecar: which tables, as they were
    assert rec["kind"] == "summary" and rec["invocation"]["argv"][1] == "summary"
    assert [i["sha256"] for i in rec["settings"]["inputs"]] == [
        hashlib.sha256((tmp_path / f).read_bytes()).hexdigest() for f in ("a.csv", "b.parquet")]
    both = pd.concat([a, b], ignore_index=True)
    for (c, g), grp in both.groupby(["controller", "gains"]):
        row = s[(s.controller == c) & (s.gains == g)].iloc[0]
        ok = grp[~grp.fell]
        k, n = int(grp.fell.sum()), len(grp)
        assert row.samples == n and row.survivors == n - k
        # %.6g in the CSV: 6 significant digits
        assert row.fall_probability == pytest.approx(k / n, rel=1e-5)
        assert (row.fall_probability_wilson95_lo, row.fall_probability_wilson95_hi) == \
            pytest.approx(wilson_interval(k, n), rel=1e-5, abs=1e-12)
        for m in ("rms_tracking_error_m", "max_abs_theta_deg"):
            x = np.sort(ok[m].to_numpy())
            # the worst 5 %: ceil(0.05 n) values, counted exactly (not ceil((1 - 0.95) n),
            # which is one more where 0.05 n is whole, by the round-off of 1 - 0.95)
            tail = x[-max(1, -(-x.size * 5 // 100)):]
            assert row[f"{m}_mean"] == pytest.approx(x.mean(), rel=1e-5)
            assert row[f"{m}_p50"] == pytest.approx(np.median(x), rel=1e-5)
            assert row[f"{m}_p95"] == pytest.approx(np.quantile(x, 0.95), rel=1e-5)
            assert row[f"{m}_cvar95"] == pytest.approx(tail.mean(), rel=1e-5)
    # --by any columns
    assert main(["summary", str(tmp_path / "a.csv"), "--by", "controller,torque_limit_Nm",
                 "--out", str(out)]) == 0
    s = pd.read_csv(out)
    expect = a.groupby(["controller", "torque_limit_Nm"]).size()
    assert len(s) == len(expect)
    for r in s.itertuples():
        assert r.samples == expect[(r.controller, r.torque_limit_Nm)]
        grp = a[(a.controller == r.controller) & (a.torque_limit_Nm == r.torque_limit_Nm)]
        assert r.fall_probability == pytest.approx(grp.fell.mean(), rel=1e-5)


def test_summary_bad_inputs_one_line_exit_2(tmp_path, capsys):
    rng = np.random.default_rng(3)
    good = tmp_path / "good.csv"
    _mc(rng, 20, "lqr", "paper", 0.5).to_csv(good, index=False)
    (tmp_path / "table.csv").write_text("a,b\n1,2\n")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "bad.parquet").write_text("not parquet")
    (tmp_path / "x.txt").write_text("fell\nTrue\n")
    bad = [  # (argv, what its one line says)
        ([str(tmp_path / "missing.csv")], f"no such file: '{tmp_path / 'missing.csv'}'"),
        ([str(good), "--by", "controller,nope"], f"unknown column nope in '{good}'"),
        ([str(tmp_path / "table.csv")], "table.csv' is not a sweep table (no column 'fell')"),
        ([str(tmp_path / "empty.csv")], "empty.csv' as a sweep table: No columns to parse"),
        ([str(tmp_path / "bad.parquet")], "bad.parquet' as a sweep table: Could not open Parquet"),
        ([str(tmp_path / "x.txt")], "x.txt' as a sweep table: not .csv or .parquet"),
        ([str(good), "--by", "controller,,gains"],
         "--by expects comma-separated column names, got 'controller,,gains'"),
        ([str(good), "--metrics", "happiness"], f"unknown column happiness in '{good}'"),
        ([str(good), "--out", str(tmp_path / "s.txt")], "s.txt' must end in .csv"),
    ]
    for argv, needle in bad:
        assert main(["summary"] + argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("twsbr: error: "), (argv, err)
        assert needle.lower() in err[0].lower(), (argv, err)


def test_mc_summary_default_columns_reproduce_the_committed_file():
    """The default call keeps its columns and bytes: results/robustness/mc_summary.csv is
    recomputed from the Monte-Carlo tables beside it exactly as robustness_map.py writes it."""
    d = ROOT / "results" / "robustness"
    df = pd.concat([pd.read_csv(d / f"mc_{c}.csv") for c in ("lqr", "smc", "pid")],
                   ignore_index=True)
    text = mc_summary(df).to_csv(index=False, float_format="%.6g", lineterminator="\n")
    assert text.encode() == (d / "mc_summary.csv").read_bytes()


# --- case figures ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def case_trajs():
    import twsbr_jax as tj
    from twsbr_jax.study.cases import run_cases

    return run_cases(runs=(("lqr", "paper"),), sim=tj.SimOptions(T=0.2), record_every=20)


def _spans(ax):
    return [p for p in ax.patches if "disturbance" in str(p.get_label())]


def test_case_figure_marks_the_disturbance_window(case_trajs):
    from twsbr_jax.viz.plots import case_figure

    _, trajs = case_trajs
    fig = case_figure(1, trajs, 0.1, window=(10.0, 11.0), baseline=0)
    assert len(fig.axes) == 6  # the third row zooms on the pulse
    timed = [ax for ax in fig.axes if ax.get_xlabel() == "t [s]"]
    assert len(timed) == 5 and all(len(_spans(ax)) == 1 for ax in timed)
    span = _spans(timed[0])[0]
    xs = span.get_patch_transform().transform(span.get_path().vertices)[:, 0]  # data x
    assert (xs.min(), xs.max()) == pytest.approx((10.0, 11.0))
    assert fig.axes[4].get_xlim() == pytest.approx((8.0, 16.0))
    plain = case_figure(0, trajs, 0.1)
    assert len(plain.axes) == 4 and not any(_spans(ax) for ax in plain.axes)


def test_paper_passes_the_window_for_the_pulse_case_only(case_trajs, tmp_path, monkeypatch,
                                                         capsys):
    import twsbr_jax.cli.paper as paper
    import twsbr_jax.viz.plots as plots

    seen = {}
    real = plots.case_figure

    def record(i, trajs, a, title="", **kw):
        seen[i] = kw
        return real(i, trajs, a, title, **kw)

    monkeypatch.setattr(paper, "run_cases", lambda *a, **k: case_trajs)  # the names `twsbr paper` calls
    monkeypatch.setattr(paper, "case_figure", record)
    assert main(["paper", "--T", "0.2", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert seen[1] == {"window": (10.0, 11.0), "baseline": 0}  # case 2: 0.5 N m from 10 s
    assert all(seen[i] == {"window": None, "baseline": None} for i in (0, 2, 3, 4))
