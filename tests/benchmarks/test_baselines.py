"""Tests of benchmarks/baselines.py: the three independent LQR baselines agree.

The baselines do not use ``twsbr_jax``; these tests only check them against each other
and against sanity facts of the model document (docs/model.md).
"""

import math
import subprocess
import sys

import numpy as np
import pytest
from helpers import BASELINES, load_baselines

bl = load_baselines()

FLOAT_METRICS = ("rms_tracking_error_m", "max_abs_theta_deg", "iae_m_s", "ise_m2_s")
# a pulse inside the short horizon, so the disturbance path is exercised
PULSE = dict(disturbance=0.5, disturbance_start=1.0, disturbance_duration=0.5)
# 3, 6, 10, 50 kg balance; 500 kg tips over at ~2.5 s (|theta| > 90 deg, finite);
# inf gives NaN coefficients -> non-finite state after the first step
MP_MIXED = [3.0, 6.0, 500.0, 10.0, np.inf, 50.0]


def _assert_same(a, b, rtol, atol=0.0, idx=None):
    for k in FLOAT_METRICS + ("fell_at_s",):
        x = np.asarray(a[k], dtype=np.float64)
        y = np.asarray(b[k], dtype=np.float64)
        if idx is not None:
            x, y = x[idx], y[idx]
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, equal_nan=True, err_msg=k)
    np.testing.assert_array_equal(np.asarray(a["fell"])[idx] if idx is not None else a["fell"],
                                  np.asarray(b["fell"])[idx] if idx is not None else b["fell"])


def test_plant_coefficients_match_spec():
    A23, B2, A43, B4, B6 = bl.plant_coefficients(3.0)
    np.testing.assert_allclose([A23, A43, B2, B4, B6],
                               [7.35, 4.0833, -0.48889, -0.41975, 26.667], rtol=1e-4)


def test_python_loop_equals_numpy_float64():
    Mp = [3.0, 6.0, 10.0]
    T = 3.0
    res = bl.numpy_batch(Mp, T=T, **PULSE)
    for i, m in enumerate(Mp):
        r = bl.python_loop(m, T=T, **PULSE)
        for k in FLOAT_METRICS:
            assert r[k] == pytest.approx(float(res[k][i]), rel=1e-12, abs=0.0), (m, k)
        assert r["fell"] == bool(res["fell"][i]) is False


def test_python_loop_equals_numpy_with_falls():
    T = 4.0
    res = bl.numpy_batch(MP_MIXED, T=T, **PULSE)
    for i, m in enumerate(MP_MIXED):
        r = bl.python_loop(m, T=T, **PULSE)
        for k in FLOAT_METRICS:
            assert r[k] == pytest.approx(float(res[k][i]), rel=1e-12, abs=0.0), (m, k)
        assert r["fell"] == bool(res["fell"][i])
        if r["fell"]:
            assert r["fell_at_s"] == float(res["fell_at_s"][i])
        else:
            assert math.isnan(r["fell_at_s"]) and math.isnan(res["fell_at_s"][i])


def test_numba_equals_numpy():
    pytest.importorskip("numba")
    assert bl.numba_available()
    T = 4.0
    a = bl.numpy_batch(MP_MIXED, T=T, **PULSE)
    b = bl.numba_batch(MP_MIXED, T=T, **PULSE)
    # same operations in the same order; only libm vs numpy transcendental ulps differ
    _assert_same(a, b, rtol=1e-12)
    a32 = bl.numpy_batch(MP_MIXED, T=T, dtype=np.float32, **PULSE)
    b32 = bl.numba_batch(MP_MIXED, T=T, dtype=np.float32, **PULSE)
    for k in FLOAT_METRICS:
        assert b32[k].dtype == np.float32, k
    # float32: a 1-ulp difference in sin/cos/tanh (numba's libm vs numpy's SIMD loops)
    # is ~6e-8 relative and is carried by the stable loop; measured <= 4e-7 here
    _assert_same(a32, b32, rtol=1e-5)


def test_float32_close_to_float64():
    T = 4.0
    a = bl.numpy_batch(MP_MIXED, T=T, **PULSE)
    b = bl.numpy_batch(MP_MIXED, T=T, dtype=np.float32, **PULSE)
    for k in FLOAT_METRICS:
        assert b[k].dtype == np.float32, k
    # float32 eps is 6e-8; 4000 steps of state update and of metric accumulation (sums
    # kept in float32) give a relative error of order sqrt(n)..n * eps; measured <= 5e-6
    # at T = 4 s (and <= 6e-4 at T = 150 s, where the float32 sums over 150 000 steps
    # dominate). 1e-4 leaves margin at this horizon while catching any real divergence.
    # atol: the start position rounded to float32 puts the tracked point ~4e-8 m off the
    # path, which is all the non-finite sample (one step) accumulates.
    _assert_same(a, b, rtol=1e-4, atol=1e-6)


def test_fallen_samples_flagged_and_frozen():
    T, dt = 5.0, 0.001
    res = bl.numpy_batch(MP_MIXED, T=T, dt=dt)
    fell = res["fell"]
    np.testing.assert_array_equal(fell, [False, False, True, False, True, False])
    # non-finite sample: NaN state after the very first step, its pre-step error only
    i_inf = 4
    assert res["fell_at_s"][i_inf] == pytest.approx(dt)
    assert res["max_abs_theta_deg"][i_inf] == 0.0          # NaN state not used
    assert res["rms_tracking_error_m"][i_inf] == 0.0       # tracked point starts on path
    # 500 kg: tips over (finite state) and the falling state counts in max theta
    i500 = 2
    t_fall = res["fell_at_s"][i500]
    assert 1.0 < t_fall < T
    assert res["max_abs_theta_deg"][i500] > 90.0
    assert np.isfinite(res["max_abs_theta_deg"][i500])
    # frozen: a longer run changes nothing for it; a run that stops exactly at the fall
    # gives identical metrics (nothing accumulated after the fall)
    longer = bl.numpy_batch([500.0], T=2 * T, dt=dt)
    cut = bl.numpy_batch([500.0], T=t_fall, dt=dt)
    for k in FLOAT_METRICS + ("fell_at_s",):
        assert longer[k][0] == res[k][i500], k
        assert cut[k][0] == res[k][i500], k
    assert cut["fell"][0]
    # the others are unaffected by the fallen samples in the batch
    alone = bl.numpy_batch([MP_MIXED[i] for i in (0, 1, 3, 5)], T=T, dt=dt)
    for k in FLOAT_METRICS:
        np.testing.assert_array_equal(res[k][[0, 1, 3, 5]], alone[k], err_msg=k)
    assert not alone["fell"].any()


def test_theta_fall_threshold_and_disturbance_window():
    # an absurd threshold: the nominal robot "falls" when |theta| first exceeds 0.5 deg
    thr = math.radians(0.5)
    r = bl.python_loop(3.0, T=2.0, theta_fall=thr)
    q = bl.numpy_batch([3.0, 3.0], T=2.0, theta_fall=thr)
    assert r["fell"] and q["fell"].all()
    assert r["fell_at_s"] == q["fell_at_s"][0] == q["fell_at_s"][1]
    assert math.radians(r["max_abs_theta_deg"]) > thr
    # a pulse of zero length, or starting after T, changes nothing; one inside T does
    base = bl.python_loop(3.0, T=2.0)
    for kw in (dict(disturbance=0.5, disturbance_duration=0.0),
               dict(disturbance=0.5, disturbance_start=2.0)):
        assert bl.python_loop(3.0, T=2.0, **kw) == base
    assert bl.python_loop(3.0, T=2.0, disturbance=0.5, disturbance_start=1.0) != base


def test_nominal_sanity_against_spec():
    # case 1 of docs/model.md §7 at the defaults (T = 150 s, dt = 1 ms); python_loop is ~0.6 s
    r = bl.python_loop(3.0)
    assert not r["fell"]
    assert r["rms_tracking_error_m"] < 0.1
    assert r["max_abs_theta_deg"] < 5.0
    # mean <= RMS (Cauchy-Schwarz): IAE <= RMS * T, ISE = RMS^2 * T
    assert 0.0 < r["iae_m_s"] <= r["rms_tracking_error_m"] * 150.0
    assert r["ise_m2_s"] == pytest.approx(r["rms_tracking_error_m"] ** 2 * 150.0, rel=1e-9)


def test_imports_without_numba():
    code = (
        "import sys, importlib.util; sys.modules['numba'] = None\n"
        f"spec = importlib.util.spec_from_file_location('b', {str(BASELINES)!r})\n"
        "b = importlib.util.module_from_spec(spec); spec.loader.exec_module(b)\n"
        "assert not b.numba_available()\n"
        "r = b.numpy_batch([3.0], T=0.05)\n"
        "assert not r['fell'][0]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
