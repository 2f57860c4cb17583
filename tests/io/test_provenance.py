"""Provenance of result files, ``twsbr info`` and ``twsbr replay`` (twsbr_jax.io.provenance,
twsbr_jax.study.replay).

Covers: twsbr_jax.cli.info, twsbr_jax.cli.paper, twsbr_jax.cli.replay, twsbr_jax.cli.sweep,
    twsbr_jax.control.base, twsbr_jax.core.version, twsbr_jax.io.provenance, twsbr_jax.io.store,
    twsbr_jax.model.params, twsbr_jax.sim.rollout, twsbr_jax.study.plan, twsbr_jax.study.replay
"""

from __future__ import annotations

import hashlib
import json
import logging

import jax
import jaxlib
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from helpers import text_sweep

import twsbr_jax
from twsbr_jax.cli import main
from twsbr_jax.control import smc
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import ChunkStore
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.replay import replay

INVOCATION = {"argv": ["twsbr", "sweep", "--controller", "lqr"], "note": "test"}


def _one_line_error(capsys, *fragments):
    err = capsys.readouterr().err
    assert err.startswith("twsbr: error: ") and err.count("\n") == 1, err
    for f in fragments:
        assert f in err, err


@pytest.fixture(scope="module")
def lqr_sweep(tmp_path_factory):
    """An ideal LQR sweep with a user's gains file: ``(csv path, gains)``. (Not T = 1: the
    replays add programs to the sweep's cache, which test_sweep.py counts for T = 1.) In chunks
    of 2 on one device: the batch a replay runs a sample in, so its program is the sweep's (a
    replay of a sweep in other chunks on two devices: ``hardware_sweep``)."""
    d = tmp_path_factory.mktemp("lqr")
    K = (np.array([[-27.0, -51.0, -334.0, -50.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 40.0, 9.0]])
         * 1.1).tolist()
    gfile = d / "mine.json"
    gfile.write_text(json.dumps({"controller": "lqr", "name": "mine", "gains": {"K": K}}))
    out = d / "s.csv"
    text_sweep("lqr", mp="2:6:3", disturbance="0:1:2", gains=str(gfile), gain_axes={"k_scale": "0.9:1.1:2"},
          T=0.8, disturbance_start=0.2, disturbance_duration=0.3, chunk=2, devices=1, out=out,
          invocation=INVOCATION)
    return out, K


def test_sidecar_records_the_settings_and_the_environment(lqr_sweep):
    out, K = lqr_sweep
    rec = json.loads(_provenance.sidecar_path(out).read_text())
    assert rec["kind"] == "sweep" and rec["invocation"] == INVOCATION  # verbatim
    assert rec["data_file"] == out.name
    assert rec["data_sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    env = rec["environment"]
    assert (env["twsbr_jax"], env["jax"], env["jaxlib"], env["backend"], env["x64"]) == \
        (twsbr_jax.__version__, jax.__version__, jaxlib.__version__, jax.default_backend(), True)
    assert "xla_cpu_use_multi_output_fusion" in rec["xla"]["XLA_FLAGS"]
    assert rec["xla"]["package_options"]["backend_options"]  # conftest's configure_cpu set them
    s = rec["settings"]
    assert s["gains"] == "mine" and s["gains_values"]["K"] == K  # the values, not only a name
    assert (s["T"], s["dt"], s["dtype"], s["plant"], s["seed"]) == (0.8, 0.001, "float64", "paper", 0)
    assert (s["disturbance_start"], s["disturbance_duration"]) == (0.2, 0.3)
    assert s["reference_path"]["type"] == "Figure8" and s["reference_path"]["A"] == 2.0
    assert s["program"]["hardware"] is False and s["samples_total"] == 12
    plan = s["plan"]  # the typed plan, from which replay rebuilds the sweep
    assert plan["space"]["plant"]["Mp"] == {"axis": "grid", "lo": 2.0, "hi": 6.0, "n": 3}
    assert plan["space"]["gains"] == {"k_scale": {"axis": "grid", "lo": 0.9, "hi": 1.1, "n": 2}}
    assert twsbr_jax.SweepPlan.from_dict(plan).gains.name == "mine"
    if "git" in rec:  # run from a checkout
        assert len(rec["git"]["commit"]) == 40 and isinstance(rec["git"]["dirty"], bool)


def test_csv_bytes_do_not_depend_on_the_provenance(lqr_sweep, tmp_path):
    out, _ = lqr_sweep
    df = pd.read_csv(out)
    plain = tmp_path / "plain.csv"
    store = ChunkStore(plain, {"x": 1}, 1)  # no provenance: what the store wrote before
    store.save(0, df)
    store.finish()
    assert plain.read_bytes() == out.read_bytes()
    assert not _provenance.sidecar_path(plain).exists()
    # the other outputs' writer: DataFrame.to_csv's bytes, whatever the record holds
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    df.to_csv(a, index=False, float_format="%.10g")
    _provenance.write_csv(df, b, {"twsbr_provenance": 1, "anything": [1, 2]}, "%.10g")
    assert a.read_bytes() == b.read_bytes()
    assert json.loads(_provenance.sidecar_path(b).read_text())["anything"] == [1, 2]


def test_info_prints_the_record(lqr_sweep, capsys, tmp_path):
    out, _ = lqr_sweep
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "kind: sweep" in text and "invocation:\n  argv: [\"twsbr\", \"sweep\"" in text
    assert "\n  gains: mine\n" in text and "\n  jax: " + jax.__version__ in text
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == _provenance.read(out)
    assert main(["info", str(_provenance.sidecar_path(out))]) == 0  # the sidecar itself
    assert "kind: sweep" in capsys.readouterr().out
    bare = tmp_path / "bare.csv"
    bare.write_text("a,b\n1,2\n")
    assert main(["info", str(bare)]) == 2
    _one_line_error(capsys, "has no twsbr provenance")
    pd.DataFrame({"a": [1]}).to_parquet(tmp_path / "bare.parquet")
    assert main(["info", str(tmp_path / "bare.parquet")]) == 2
    _one_line_error(capsys, "has no twsbr provenance")


class _Stop(Exception):
    pass


def test_resume_refuses_another_environment(tmp_path, monkeypatch, capsys, caplog):
    out = tmp_path / "r.csv"
    # four chunks of the lqr_sweep fixture's size, at its horizon: its compiled program
    kw = dict(mp="2:4:8", T=0.8, chunk=2, devices=1, out=out)

    def interrupted():
        with monkeypatch.context() as m:
            m.setattr(ChunkStore, "finish", lambda self, provenance=None: (_ for _ in ()).throw(_Stop()))
            with pytest.raises(_Stop):
                text_sweep("lqr", **kw)

    interrupted()
    manifest = out.with_name("r.csv.parts") / "manifest.json"
    doc = json.loads(manifest.read_text())
    assert doc["environment"] == _provenance.environment()
    doc["environment"]["jax"] = "0.0.1"  # as if started with another JAX
    manifest.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"another environment \(jax '0.0.1' -> .*--fresh"):
        text_sweep("lqr", **kw)
    assert main(["sweep", "--controller", "lqr", "--mp", "2:4:8", "--T", "0.8", "--chunk", "2",
                 "--devices", "1", "--out", str(out)]) == 2
    _one_line_error(capsys, "another environment", "--fresh")
    del doc["environment"]  # a manifest of an older twsbr: resumes, with a note
    manifest.write_text(json.dumps(doc))
    with caplog.at_level(logging.INFO, logger="twsbr_jax"):  # a note is a logging record
        df = text_sweep("lqr", **kw)
    assert len(df) == 8 and "recorded no environment" in caplog.text
    assert _provenance.read(out)["kind"] == "sweep"


def _check_trajectory(traj_file, row, dt_record):
    df = pd.read_parquet(traj_file) if traj_file.suffix == ".parquet" else pd.read_csv(traj_file)
    for c in ("t_s", "X_m", "theta_rad", "v_m_s", "x_d_m", "s_d_m", "phi_d_rad", "c_theta_Nm", "alive"):
        assert c in df
    assert df["t_s"].iloc[1] == pytest.approx(dt_record, rel=1e-12)
    if bool(row["fell"]):
        # the record at which the fall was seen is the first not alive, at most one record late
        first_dead = df["t_s"][~df["alive"].astype(bool)].iloc[0]
        assert row["fell_at_s"] <= first_dead < row["fell_at_s"] + dt_record + 1e-9
    else:
        assert df["alive"].astype(bool).all()
    return df


def test_replay_round_trip_ideal_lqr(lqr_sweep, tmp_path, capsys):
    out, _ = lqr_sweep
    rows = pd.read_csv(out)
    i = 7
    assert main(["replay", str(out), "--sample", str(i), "--out", str(tmp_path), "--decimate", "100"]) == 0
    line = capsys.readouterr().out
    assert line.startswith(f"twsbr replay: sample {i} reproduced") and line.count("\n") == 1
    df = _check_trajectory(tmp_path / f"s_sample{i}.csv", rows.iloc[i], 0.1)
    assert len(df) == 9 and (tmp_path / f"s_sample{i}.png").exists()
    rec = _provenance.read(tmp_path / f"s_sample{i}.csv")
    assert rec["kind"] == "replay" and rec["settings"]["sample"] == i
    assert rec["settings"]["source_provenance"]["settings"]["gains"] == "mine"
    # the library call returns the comparison: the same bits as the sweep (module docstring);
    # a record every 100 periods, as above: the recording program compiled once
    r = replay(out, i, out=tmp_path / "again", decimate=100)
    assert r.matches and r.max_rel_diff == 0.0 and r.recording_rel_diff == 0.0
    for c in METRIC_NAMES:
        assert np.array_equal(np.asarray(r.row[c], float), np.asarray(r.recomputed[c], float),
                              equal_nan=True)


def test_replay_scheduled_lqr(tmp_path):
    # the lqr_sweep fixture's horizon, chunks and devices, and test_replay_round_trip_ideal_lqr's
    # record: their compiled programs (the gains are the programs' inputs)
    out = tmp_path / "sch.csv"
    text_sweep("lqr", mp="2:20:2", gains="scheduled", gain_axes={"k_scale": "0.8:1.2:2"}, T=0.8, chunk=2,
               devices=1, out=out)
    r = replay(out, 3, out=tmp_path, decimate=100)
    # the per-sample Riccati design runs on a batch of another size here (the one sample) than in
    # the sweep's chunk (two), and its LAPACK calls may differ in the last bits (seen: 2e-15
    # relative): within rtol
    assert r.matches and r.max_rel_diff <= r.rtol


@pytest.fixture(scope="module")
def hardware_sweep(tmp_path_factory):
    """SMC with sensor noise, delay, a torque limit and an initial tilt, to Parquet: some fall."""
    out = tmp_path_factory.mktemp("hw") / "h.parquet"
    df = text_sweep("smc", mp="3:20:2", theta0="0.1:0.6:2", T=1.5, torque_limit="0.2:3:2",
               delay_steps="0:4:2", sensor_noise={"theta": "0.02", "v": "0.05"}, chunk=8, devices=2, out=out,
               invocation=INVOCATION)
    return out, df


def test_parquet_metadata(hardware_sweep):
    out, df = hardware_sweep
    meta = pq.read_schema(out).metadata
    assert b"pandas" in meta  # what to_parquet wrote before is kept
    rec = json.loads(meta[_provenance.PARQUET_KEY])
    assert rec == _provenance.read(out) and rec["invocation"] == INVOCATION
    s = rec["settings"]
    assert s["uncertainty"]["axes"]["torque_limit_Nm"] == "0.2:3:2"
    assert s["program"]["hardware"] is True and s["program"]["noisy"] == ["theta", "v"]
    assert s["gains_values"]["c"] == pytest.approx(list(np.asarray(smc().default_gains().c)))
    assert pd.read_parquet(out).equals(df)


def test_replay_of_a_fallen_noisy_delayed_limited_sample(hardware_sweep, tmp_path, capsys):
    out, df = hardware_sweep
    fell = df[df["fell"] & (df["delay_steps"] == 4)]
    assert len(fell) and not df["fell"].all()
    i = int(fell["sample"].iloc[-1])
    assert main(["replay", str(out), "--sample", str(i), "--out", str(tmp_path),
                 "--format", "parquet"]) == 0
    assert f"sample {i} reproduced (fell at" in capsys.readouterr().out
    traj = _check_trajectory(tmp_path / f"h_sample{i}.parquet", df.iloc[i], 0.05)
    for c in ("measured_theta_rad", "measured_v_m_s", "tau_l_Nm", "tau_r_Nm"):
        assert c in traj
    alive = traj["alive"].astype(bool)
    # the measurement differs from the truth by the noise on theta and v only
    assert (traj["measured_theta_rad"] != traj["theta_rad"])[alive].any()
    assert (traj["measured_phi_rad"] == traj["phi_rad"]).all()
    assert _provenance.read(tmp_path / f"h_sample{i}.parquet")["kind"] == "replay"
    # a sample that stayed up, from the same sweep
    j = int(df[~df["fell"] & (df["delay_steps"] == 4)]["sample"].iloc[0])
    r = replay(out, j, out=tmp_path)  # the default record, as above: its program compiled once
    assert r.matches and r.max_rel_diff == 0.0
    assert r.trajectory.to_pandas()["alive"].all()


def test_replay_detects_a_changed_result(lqr_sweep, tmp_path, capsys):
    out, _ = lqr_sweep
    dec = ["--decimate", "100"]  # test_replay_round_trip_ideal_lqr's record: its recording program
    edited = tmp_path / "s.csv"
    df = pd.read_csv(out)
    df.loc[2, "rms_tracking_error_m"] *= 1 + 1e-9  # beyond rtol 1e-12: not the same result
    edited.write_bytes(df.to_csv(index=False, float_format="%.17g").encode())
    _provenance.sidecar_path(edited).write_bytes(_provenance.sidecar_path(out).read_bytes())
    assert main(["replay", str(edited), "--sample", "2", "--out", str(tmp_path), *dec]) == 1
    err = capsys.readouterr().err.splitlines()
    assert "changed after its provenance was written" in err[0]  # the sidecar's SHA-256
    assert err[1].startswith("twsbr: error: sample 2 of") and "does NOT reproduce" in err[1]
    assert "rms_tracking_error_m" in err[1] and len(err) == 2
    assert main(["replay", str(edited), "--sample", "3", "--out", str(tmp_path), *dec]) == 0
    capsys.readouterr()
    df.loc[4, "Mp_kg"] = 3  # an input changed: not the sweep the provenance records
    data = df.to_csv(index=False, float_format="%.17g").encode()
    edited.write_bytes(data)  # with a sidecar that matches it, so that no note is printed
    _provenance.sidecar_path(edited).write_bytes(
        _provenance.sidecar_bytes(_provenance.read(out), data, edited.name))
    assert main(["replay", str(edited), "--sample", "4", "--out", str(tmp_path), *dec]) == 2
    _one_line_error(capsys, "column Mp_kg", "was the file edited?")


def test_replay_bad_inputs(lqr_sweep, tmp_path, capsys):
    out, _ = lqr_sweep
    assert main(["replay", str(out), "--sample", "99"]) == 2
    _one_line_error(capsys, "sample 99 is not in", "0..11")
    assert main(["replay", str(out), "--sample", "-1"]) == 2
    _one_line_error(capsys, "sample")
    assert main(["replay", str(out), "--sample", "1", "--format", "xlsx"]) == 2
    _one_line_error(capsys, "format must be csv or parquet")
    assert main(["replay", str(out), "--sample", "1", "--decimate", "0"]) == 2
    _one_line_error(capsys, "decimate")
    bare = tmp_path / "bare.csv"
    pd.read_csv(out).to_csv(bare, index=False)
    assert main(["replay", str(bare), "--sample", "1"]) == 2
    _one_line_error(capsys, "has no twsbr provenance")
    assert main(["replay", str(tmp_path / "missing.csv"), "--sample", "1"]) == 2
    _one_line_error(capsys, "does not exist")


def test_replay_refuses_a_users_controller(tmp_path, capsys):
    from twsbr_jax.control import LQR, Controller

    mine = Controller("mine", *LQR[1:])  # the built-in law, but a user's own object
    out = tmp_path / "u.csv"
    # one program, not one per device; the lqr_sweep fixture's horizon and chunks: its program
    # compiled (the same computation, loaded from the session's compilation cache)
    text_sweep(mine, mp="3", T=0.8, chunk=2, devices=1, out=out)
    assert _provenance.read(out)["settings"]["plan"]["builtin"] is False
    assert main(["replay", str(out), "--sample", "0"]) == 2
    _one_line_error(capsys, "cannot be replayed", "user's own Controller object")


def test_trajectory_to_pandas():
    from twsbr_jax.control import CONTROLLERS
    from twsbr_jax.sim.rollout import simulate

    m, tr = simulate(CONTROLLERS["lqr"], T=0.5, record_every=100)
    df = tr.to_pandas()
    assert list(df.columns[:3]) == ["t_s", "X_m", "Y_m"] and len(df) == 6
    assert "measured_theta_rad" not in df  # the ideal hardware measures the truth
    assert np.allclose(df["t_s"], np.arange(6) * 0.1)
    assert df["theta_rad"].iloc[-1] == float(tr.state.theta[-1])
    batch = jax.tree_util.tree_map(lambda x: np.stack([x, x]), tr).to_pandas()
    assert list(batch["sample"].unique()) == [0, 1] and len(batch) == 12


def test_replay_other_axes_and_a_waypoint_file(tmp_path):
    """Every other kind of axis: physical parameters (random), a reference path and its
    parameter, slew limit, motor lag, bias, quantum, initial heading and offset, another nominal
    model; then a waypoint file, changed after the sweep (the provenance holds the spline).
    In chunks of 2 on one device, the batch of a replay: one program each, not two (a replay
    across chunks and devices: the hardware sweep's)."""
    out = tmp_path / "o.csv"
    text_sweep("lqr", mp="3", params={"d": "uniform:0.4:0.5"}, samples=2, reference="circle",
          reference_params={"radius": "1:2:2"}, slew_limit="50", motor_tau="0.01",
          sensor_bias={"theta": "0.005"}, sensor_quantum={"s": "0.001"}, heading0="0.1",
          offset_x="0.05", model={"Mp": 4.0}, T=0.5, chunk=2, devices=1, out=out)
    r = replay(out, 3, out=tmp_path)
    assert r.matches and r.max_rel_diff == 0.0 and r.row["ref_radius_m"] == 2.0
    assert "measured_s_m" in r.trajectory.to_pandas()
    wp = tmp_path / "path.csv"
    wp.write_text("t,x,y\n0,0,0\n1,0.2,0.1\n2,0.5,0.1\n3,0.9,0.3\n")
    out = tmp_path / "w.csv"
    text_sweep("pid", mp="2:6:2", reference=str(wp), T=0.5, chunk=2, devices=1, out=out)
    wp.write_text("t,x,y\n0,0,0\n1,5,5\n2,9,9\n")  # the file changes; the sweep's path does not
    r = replay(out, 1, out=tmp_path)
    assert r.matches and r.max_rel_diff == 0.0


def test_paper_outputs_carry_provenance(tmp_path, monkeypatch):
    import jax.numpy as jnp
    from matplotlib.figure import Figure
    from PIL import Image

    from twsbr_jax.cli import paper
    from twsbr_jax.cli.paper import _run
    from twsbr_jax.io.store import guard_writes
    from twsbr_jax.sim.rollout import Scenario

    # the figures' provenance is under test, not their drawing (test_maps.py, the replays): an
    # empty figure each, saved as _run saves a case's (its layout was half of this test's time)
    monkeypatch.setattr(paper, "case_figure", lambda *a, **k: Figure())
    setting = dict(scenario=Scenario(), plant_params=twsbr_jax.PlantParams(),
                   model=twsbr_jax.PlantParams(), seed=0)
    _run(tmp_path, [("lqr", "paper"), ("lqr", "scheduled")], {}, 0.2, 0.001, jnp.float64, "paper",
         guard_writes, setting, INVOCATION)
    csv = tmp_path / "paper_cases.csv"
    rec = _provenance.read(csv)
    assert rec["kind"] == "paper" and rec["invocation"] == INVOCATION
    assert rec["data_sha256"] == hashlib.sha256(csv.read_bytes()).hexdigest()
    K = np.asarray(rec["settings"]["gains_values"]["lqr/scheduled"]["K"])
    assert K.shape == (5, 2, 6) and not np.allclose(K[0], K[4])  # designed per case
    assert rec["settings"]["scenario"]["hardware"]["torque_limit"] == "inf"
    text = Image.open(tmp_path / "case1.png").text
    assert text["twsbr data"] == "paper_cases.csv"
    assert text["twsbr provenance"] == "paper_cases.csv.meta.json"
