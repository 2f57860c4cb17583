"""Sweeps (issue 3) and their reliability (issue 7): the LQR fall boundary vs eigenvalues,
sharded vs one device, resumable output under SIGKILL, damaged chunks, byte-identical reruns.

Covers: twsbr_jax.cli.sweep, twsbr_jax.sim.programs, twsbr_jax.study.axes, twsbr_jax.study.maps,
    twsbr_jax.study.stats
"""

import shutil

import jax
import numpy as np
import pandas as pd
import pytest
from helpers import SWEEP_ARGS, run_twsbr, text_sweep, twsbr_here

from twsbr_jax.sim import programs
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study.axes import parse_axis
from twsbr_jax.study.maps import cvar, mc_summary


def test_lqr_first_fall_agrees_with_eigenvalue_boundary():
    # the boundary is near 70 kg: seen at 70 kg a fall at 78 s, at 71 kg at 43 s (a 1 kg grid,
    # 100 s: a first fall at 70 kg, the first linearly unstable mass 70 kg)
    df = text_sweep("lqr", mp="60:80:21", T=100.0, chunk=64, devices=1)
    first_fall = df.loc[df.fell, "Mp_kg"].min()
    first_unstable = df.loc[~df.stable_linear, "Mp_kg"].min()
    assert np.isfinite(first_fall) and abs(first_fall - first_unstable) <= 2.0
    # below the boundary nothing falls, above it everything does
    assert not df.loc[df.Mp_kg < first_fall - 1.0, "fell"].any()
    assert df.loc[df.Mp_kg > first_unstable, "fell"].all()


#: the SMC sweeps' horizon and chunk: test_design_product_and_monte_carlo compiles the programs
#: that test_sharded_equals_one_device's one-device run reuses (from the session's compilation cache)
SMC_T, SMC_CHUNK = 2.0, 6


def test_design_product_and_monte_carlo():  # on one device here: one program, not one per device
    kw = dict(mp="2:4:3", disturbance="0:1:2", gain_axes={"eta2": "uniform:5:20"}, samples=4, T=SMC_T,
              chunk=SMC_CHUNK, devices=1)
    df = text_sweep("smc", seed=3, **kw)
    assert len(df) == 3 * 2 * 4
    assert set(np.round(df.Mp_kg, 9)) == {2.0, 3.0, 4.0}
    assert df.eta2.between(5, 20).all() and df.eta2.nunique() == len(df)
    again = text_sweep("smc", seed=3, **kw)
    pd.testing.assert_frame_equal(df, again)
    other = text_sweep("smc", seed=4, **kw)
    assert not np.allclose(df.eta2, other.eta2)


def test_gain_sweep_changes_results_without_recompiling():
    programs.clear()  # a cache: what other tests compiled must not count here
    before = programs.compile_count()
    a = text_sweep("lqr", mp="3", gain_axes={"k_scale": "0.8:1.2:4"}, T=1.0, chunk=8, devices=2)
    compiled = programs.compile_count()
    assert programs.program_count() == 2  # simulation + eigenvalues
    # each compiled once: the slot program on each of the two devices, the eigenvalues on one
    assert compiled - before == 2 + 1
    b = text_sweep("lqr", mp="5", gain_axes={"k_scale": "0.5:1.5:3"}, T=1.0, chunk=8, devices=2)
    # the same two programs, nothing compiled for the second grid and gain set
    assert programs.program_count() == 2 and programs.compile_count() == compiled
    assert a.rms_tracking_error_m.nunique() == 4 and b.rms_tracking_error_m.nunique() == 3


def test_uncertainty_axes_change_results_without_recompiling():
    # every new axis is traced: other values of the same axes reuse the same two programs
    def run(**values):
        return text_sweep("smc", mp="3", T=0.7, chunk=8, seed=3, **values)

    first = dict(params={"R": "0.09", "d": "0.4:0.5:2"}, torque_limit="3:5:2", slew_limit="500",
                 motor_tau="0.002", delay_steps="1", sensor_noise={"theta": "0.001"},
                 sensor_bias={"theta": "0.01"}, sensor_quantum={"s": "0.001"}, theta0="0.02",
                 heading0="0.1", offset_x="0.05", offset_y="-0.05")
    second = dict(params={"R": "0.11", "d": "uniform:0.3:0.6"}, torque_limit="6", slew_limit="50:80:2",
                  motor_tau="0", delay_steps="0:3:4", sensor_noise={"theta": "0.003"},
                  sensor_bias={"theta": "-0.02"}, sensor_quantum={"s": "0.002"}, theta0="-0.05",
                  heading0="0", offset_x="0", offset_y="0.1")
    programs.clear()
    before = programs.compile_count()
    a = run(**first)
    held, compiled = programs.program_count(), programs.compile_count()
    # simulation (once on each device the sweep uses: the session's default, TWSBR_DEVICES) + eigenvalues
    assert held == 2 and compiled - before == len(local_devices()) + 1
    b = run(**second, samples=2)
    assert programs.program_count() == held and programs.compile_count() == compiled
    assert len(a) == 4 and len(b) == 2 * 2 * 4 and b["rms_tracking_error_m"].nunique() == len(b)


def test_sharded_equals_one_device():
    kw = dict(mp="uniform:1:80", samples=10, seed=1, T=SMC_T, chunk=SMC_CHUNK)
    one = text_sweep("smc", devices=1, **kw)  # test_design_product_and_monte_carlo's program
    two = text_sweep("smc", devices=2, **kw)
    pd.testing.assert_frame_equal(one, two, check_exact=False, rtol=1e-13)


def test_mc_summary_excludes_fallen_samples():
    df = pd.DataFrame({"controller": "x", "gains": "g", "fell": [False, False, True, False],
                       "rms_tracking_error_m": [1.0, 2.0, 1e9, 3.0],
                       "max_abs_theta_deg": [1.0, 1.0, 90.0, 4.0]})
    s = mc_summary(df).iloc[0]
    assert s.fall_probability == 0.25 and s.survivors == 3
    assert s.rms_tracking_error_m_mean == pytest.approx(2.0)
    assert s.rms_tracking_error_m_cvar95 == pytest.approx(3.0)
    assert cvar(np.arange(100.0), 0.9) == pytest.approx(94.5)
    assert cvar(np.arange(1000.0), 0.95) == pytest.approx(974.5)  # the worst 50, not 51


def test_axis_parsing_errors():
    for bad in ("", "a:b:c", "1:2", "uniform:2:1", "loguniform:0:3", "3:1:5", "1:5:0", "nan",
                "normal:1:-1"):
        with pytest.raises(ValueError):
            parse_axis("mp", bad, positive=True)
    with pytest.raises(ValueError, match="non-positive"):
        text_sweep("lqr", mp="normal:1:5", samples=50, T=0.1)




def test_rerun_is_byte_identical(tmp_path, reference_csv):
    # a fresh process (the reference was made in this one)
    out = tmp_path / "again.csv"
    assert run_twsbr(["sweep", *SWEEP_ARGS, "--out", str(out)]).returncode == 0
    assert out.read_bytes() == reference_csv
    assert not (tmp_path / "again.csv.parts").exists()


#: the kill of the killed_sweep fixture, whose output the tests below copy and resume
KILLED_AFTER = "after_save:3"


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory):
    """``twsbr sweep SWEEP_ARGS`` in a fresh process, killed (SIGKILL) after saving chunk 3 of 5:
    ``(its CompletedProcess, its output path)``. One kill for the tests that resume, damage or
    refuse such an output: each works on a copy of its folder (:func:`_copy_killed`)."""
    out = tmp_path_factory.mktemp("killed") / "s.csv"
    return run_twsbr(["sweep", *SWEEP_ARGS, "--out", str(out)], fault=KILLED_AFTER), out


def _copy_killed(killed_sweep, tmp_path):
    """The killed_sweep fixture's run and a copy of its output folder in ``tmp_path``:
    ``(CompletedProcess, output path)``."""
    r, out = killed_sweep
    shutil.copytree(out.parent, tmp_path, dirs_exist_ok=True)
    return r, tmp_path / out.name


@pytest.mark.parametrize("fault", ["mid_write:2", "before_rename:1", KILLED_AFTER])
def test_killed_sweep_resumes_to_the_same_rows(tmp_path, reference_csv, fault, request):
    out = tmp_path / "s.csv"
    if fault == KILLED_AFTER:  # the killed_sweep fixture's kill
        r, out = _copy_killed(request.getfixturevalue("killed_sweep"), tmp_path)
    else:
        r = run_twsbr(["sweep", *SWEEP_ARGS, "--out", str(out)], fault=fault)
    assert r.returncode == -9  # SIGKILL
    assert not out.exists()
    parts = sorted(p.name for p in (tmp_path / "s.csv.parts").iterdir())
    assert "manifest.json" in parts
    r = twsbr_here(["sweep", *SWEEP_ARGS, "--out", str(out)])  # the resume: in this process
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr
    assert out.read_bytes() == reference_csv


def test_damaged_chunk_is_recomputed(tmp_path, reference_csv, killed_sweep):
    r, out = _copy_killed(killed_sweep, tmp_path)  # chunks 0 to 3 on disk
    assert r.returncode == -9
    part0 = tmp_path / "s.csv.parts" / "part-000000.csv"
    data = part0.read_bytes()
    part0.write_bytes(data[: len(data) - 40])  # truncated
    part1 = tmp_path / "s.csv.parts" / "part-000001.csv"
    d1 = bytearray(part1.read_bytes())
    d1[-30] = ord("7") if d1[-30] != ord("7") else ord("8")  # one digit changed
    part1.write_bytes(bytes(d1))
    r = twsbr_here(["sweep", *SWEEP_ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("is damaged; recomputing") == 2, r.stderr
    assert out.read_bytes() == reference_csv


def test_resume_with_other_arguments_is_refused(tmp_path, killed_sweep):
    r, out = _copy_killed(killed_sweep, tmp_path)
    assert r.returncode == -9
    r = twsbr_here(["sweep", *SWEEP_ARGS[:-1], "5", "--out", str(out)])  # another chunk
    assert r.returncode == 2 and r.stderr.startswith("twsbr: error:") and "--fresh" in r.stderr
    i = SWEEP_ARGS.index("--disturbance") + 1
    other = [*SWEEP_ARGS[:i], "0:0.5:3", *SWEEP_ARGS[i + 1:]]  # another grid, the same chunk
    r = twsbr_here(["sweep", *other, "--out", str(out)])
    assert r.returncode == 2 and r.stderr.startswith("twsbr: error:") and "--fresh" in r.stderr
    # --fresh discards it (the chunk of SWEEP_ARGS: its compiled program, not another one)
    r = twsbr_here(["sweep", *other, "--out", str(out), "--fresh"])
    assert r.returncode == 0, r.stderr
    assert len(pd.read_csv(out, comment="#")) == 30


def test_parquet_output(tmp_path, reference_csv):
    out = tmp_path / "s.parquet"
    assert twsbr_here(["sweep", *SWEEP_ARGS, "--out", str(out)]).returncode == 0
    import io

    a = pd.read_parquet(out)
    b = pd.read_csv(io.BytesIO(reference_csv))
    pd.testing.assert_frame_equal(a, b)


def test_scheduled_lqr_holds_where_the_fixed_gain_falls():
    # the fixed gain falls at 110 kg after 5.9 s (seen); chunks of 4, SWEEP_ARGS' (the eigenvalue
    # program of the reference_csv fixture's chunks)
    kw = dict(mp="20:200:3", T=8.0, chunk=4, devices=1)
    fixed = text_sweep("lqr", gains="paper", **kw)
    sched = text_sweep("lqr", gains="scheduled", **kw)
    assert fixed.fell.tolist() == [False, True, True]
    assert not sched.fell.any() and sched.stable_linear.all() and (sched.gains == "scheduled").all()


def test_the_default_devices_follow_twsbr_devices(monkeypatch, tmp_path):
    """``TWSBR_DEVICES`` sets how many local devices a computation uses when it names none (this
    session: 1, tests/conftest.py); a count named wins; a bad value is one line, exit 2."""
    monkeypatch.setenv("TWSBR_DEVICES", "2")
    assert local_devices() == jax.local_devices()[:2]
    monkeypatch.setenv("TWSBR_DEVICES", "1")
    assert local_devices() == jax.local_devices()[:1] and len(local_devices(2)) == 2
    monkeypatch.delenv("TWSBR_DEVICES")
    assert local_devices() == jax.local_devices()
    for bad, said in (("0", "at least 1"), ("99", "between 1 and"), ("two", "integer")):
        monkeypatch.setenv("TWSBR_DEVICES", bad)
        with pytest.raises(ValueError, match=f"TWSBR_DEVICES='{bad}': .*{said}"):
            local_devices()
    done = twsbr_here(["sweep", "--controller", "lqr", "--T", "0.1", "--out", tmp_path / "o.csv"])
    assert done.returncode == 2 and "TWSBR_DEVICES='two'" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "o.csv").exists()
