"""The hardware and uncertainty model (docs/model.md §12) against an independent reference.

``tests/hardware_reference.py`` is a NumPy float64 implementation of §5 + §8 + §12 written from
the document without importing ``twsbr_jax`` (the LQR, SMC and PID with any gains, Table 2's
here; random gains and the PID in ``test_reference_gains.py``); its only
borrowing from JAX is the sample's noise key ``K_i`` (§12.2 defines it by ``jax.random``); the
draws themselves are §12.2's integer hash and float32 Box-Muller, written in NumPy. The
reference reads every per-sample value back from the sweep's own columns
(``hardware_reference.simulate_rows``), so these tests do not depend on how the sweep orders
its sample table, only on each row's values and its ``sample`` index.

Tolerances. Two float64 implementations of the same loop that sum in a different order and use
different (equivalent) forms of RK4, the reference and the kinematic law differ by round-off,
which the closed loop carries forward: perturbing the reference's ``Mp`` by 1e-13 relative moves
every metric of the cases below by at most ~3e-12 relative, and the engine agrees with the
reference to 6e-14 or better in every noiseless case below. ``RTOL = 1e-9`` leaves three orders
of margin for that and still
catches any semantic difference (one period of delay, one missed saturated period (1/5000), a
different noise draw or quantisation all change the metrics by far more than 1e-6). Counts
(``fell``, ``fell_at_s``, ``saturated_fraction``) can only change if a value lies within
round-off of a threshold, which these cases avoid.

With sensor noise the tolerance is ``RTOL_NOISE = 1e-6``: §12.2 draws the noise in float32, and
the reference rounds each float32 operation of Box-Muller correctly while the engine's float32
``log``/``sin``/``cos`` are within a few float32 eps (the draws differ by up to 1e-6 absolute, a
few 1e-7 typically). That moves the metrics by up to ~2e-8 relative (peaks, which are single
draws, the most); 1e-6 leaves a factor 50, and every semantic error tried on the reference
(delay off by one, a shifted or re-keyed noise stream, floor instead of round, the bias sign,
rates from the true speed, ...) moves some metric by far more than 1e-4.

Every sweep runs T = 5 s with ``chunk=8`` (but for the other chunkings of the noisy sweep's test)
so that the tests share compiled programs; the disturbance pulse is moved to 2 s (its default
start, 10 s, lies beyond T).

Covers: twsbr_jax.model.hardware, twsbr_jax.model.params, twsbr_jax.sim.batching,
    twsbr_jax.sim.rollout
"""

from __future__ import annotations

import math

import hardware_reference as hr
import jax
import numpy as np
import pandas as pd
import pytest
from helpers import text_sweep

import twsbr_jax as tj

T = 5.0
CHUNK = 8
PULSE = dict(disturbance_start=2.0, disturbance_duration=0.5)
RTOL = 1e-9  # engine vs reference, see the module docstring
RTOL_NOISE = 1e-6  # the same with sensor noise (float32 draws), see the module docstring
ATOL = 1e-12  # for metrics that are 0 in both (saturated_fraction, fell_at_s is NaN-compared)

#: the metric columns of §8 and §12.4 a hardware-mode row must carry
METRICS = list(hr.METRICS)


def sweep(controller="lqr", **kw):
    kw.setdefault("T", T)
    kw.setdefault("chunk", CHUNK)
    return text_sweep(controller, **kw)


def reference(df, controller="lqr", *, hardware=True, **kw):
    kw.setdefault("T", T)
    return hr.simulate_rows(df, controller, hardware=hardware, **kw)


def assert_matches_reference(df, ref, rtol=RTOL, atol=ATOL, columns=METRICS):
    missing = [c for c in columns if c not in df.columns]
    assert not missing, f"sweep lacks metric columns {missing}"
    for c in columns:
        got, want = df[c].to_numpy(), np.asarray(ref[c])
        if want.dtype == bool:
            np.testing.assert_array_equal(got.astype(bool), want, err_msg=c)
        else:
            # NaN (fell_at_s of a survivor) must be NaN in both
            np.testing.assert_allclose(got.astype(float), want, rtol=rtol, atol=atol, err_msg=c)


def assert_columns(df, cols):
    missing = [c for c in cols if c not in df.columns]
    assert not missing, f"sweep lacks columns {missing}; has {list(df.columns)}"


# ---------------------------------------------------------------------------------------------
# the reference itself, against today's engine (no §12.2-12.4 option) and the §12.2 formula
# ---------------------------------------------------------------------------------------------
def test_reference_matches_engine_with_hardware_off():
    """The §5 loop of the reference (LQR, several masses, a pulse, two falls near 4.4 s) equals
    the engine's sweep without any hardware option. rtol 1e-9: see the module docstring (seen:
    4e-14 at worst)."""
    df = sweep("lqr", mp="2:150:5", disturbance="0:3:2", **PULSE)
    ref = reference(df, hardware=False, **PULSE)
    np.testing.assert_array_equal(ref["fell"], df["Mp_kg"].to_numpy() == 150.0)  # two falls
    cols = [c for c in METRICS if c != "saturated_fraction"]  # not a §5 metric
    assert_matches_reference(df, ref, columns=cols)
    if "saturated_fraction" in df.columns:  # no hardware option: nothing can saturate
        assert (df["saturated_fraction"] == 0).all()


def _mix_py(x):
    """§12.2's ``mix`` on a Python int, wrapping by hand."""
    m = 0xFFFFFFFF
    x ^= x >> 16
    x = (x * 0x7FEB352D) & m
    x ^= x >> 15
    x = (x * 0x846CA68B) & m
    return x ^ (x >> 16)


def test_reference_noise_is_the_documented_stream():
    """The reference's noise is §12.2's: the key from ``jax.random``, the NumPy uint32 hash equal
    to the formula on Python integers, Box-Muller in float32 (to float32 round-off here), and
    the draws standard normal with the tails cut at 5.8 sigma."""
    key = hr.noise_key(3, 4)
    want_key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(3), 24158), 4)
    np.testing.assert_array_equal(key, np.asarray(jax.random.key_data(want_key), np.uint32))
    n = hr.hash_normals(key, 20000)
    assert n.dtype == np.float32 and n.shape == (20000, 8)
    K0, K1 = int(key[0]), int(key[1])
    for k in (0, 1, 7, 19999):
        base = _mix_py(K0 ^ _mix_py((K1 + 0x9E3779B9 * k) & 0xFFFFFFFF))
        U = [((_mix_py((base + 0x632BE5AB * (j + 1)) & 0xFFFFFFFF) >> 8) + 1) * 2.0 ** -24
             for j in range(8)]
        for i in range(4):
            r = math.sqrt(-2.0 * math.log(U[2 * i]))
            a = 2.0 * math.pi * U[2 * i + 1]
            np.testing.assert_allclose(n[k, 2 * i:2 * i + 2], [r * math.cos(a), r * math.sin(a)],
                                       rtol=0, atol=4e-6 * max(r, 1.0))
    x = n.astype(np.float64).ravel()
    assert abs(x.mean()) < 0.01 and abs(x.std() - 1.0) < 0.01 and np.abs(x).max() < 5.8
    # independent channels and periods: no correlation between neighbours
    assert abs(np.corrcoef(n[:, 0], n[:, 1])[0, 1]) < 0.03
    assert abs(np.corrcoef(n[:-1, 2], n[1:, 2])[0, 1]) < 0.03
    # another sample or seed gives another stream
    assert not np.array_equal(n[:100], hr.hash_normals(hr.noise_key(3, 5), 100))
    assert not np.array_equal(n[:100], hr.hash_normals(hr.noise_key(4, 4), 100))


# ---------------------------------------------------------------------------------------------
# (1) torque limit
# ---------------------------------------------------------------------------------------------
def test_torque_limit_matches_reference():
    """Per-wheel limits 0.6, 1.8, 3.0 N m (all below the 6 N m start-up peak, 0.6 N m so low
    that the 9 kg robot falls at 2.36 s) with a 4 N m pulse (2 N m per wheel on top of the
    controller's torque) that drives the wheels into the 0.6 and 1.8 N m limits (up to 3 points
    more saturated time than without it, in the reference). rtol 1e-9 (module docstring):
    the saturated loop is open-loop unstable in tilt, which amplifies round-off by ~e^(2 T) at
    most, still far below 1e-9; the saturated-period count is compared to the same tolerance,
    i.e. exactly (one period more or less is 2e-4)."""
    kw = dict(mp="3:9:2", disturbance="4", torque_limit="0.6:3:3", **PULSE)
    df = sweep("lqr", **kw)
    assert_columns(df, ["torque_limit_Nm", "saturated_fraction"])
    assert len(df) == 6
    np.testing.assert_allclose(sorted(df["torque_limit_Nm"].unique()), [0.6, 1.8, 3.0])
    # a huge limit never saturates, and is the same loop as no limit
    big = sweep("lqr", **dict(kw, torque_limit="1e9"))
    both = pd.concat([df, big], ignore_index=True)
    assert_matches_reference(both, reference(both, **PULSE))  # one reference run for both
    assert (big["saturated_fraction"] == 0).all() and not big["fell"].any()
    # properties that hold whatever the reference says
    assert (df["saturated_fraction"] > 0).all()  # every limit is below the start-up demand
    assert (df["peak_torque_Nm"] <= df["torque_limit_Nm"] * (1 + 1e-15)).all()  # applied = clipped
    assert df["fell"].sum() == 1  # 9 kg at 0.6 N m
    for _, rows in df.groupby("Mp_kg"):  # the lower the limit, the longer the wheels saturate
        by_limit = rows.sort_values("torque_limit_Nm")["saturated_fraction"].to_numpy()
        assert np.all(np.diff(by_limit) < 0), by_limit


# ---------------------------------------------------------------------------------------------
# (2) per-sample plant parameters and a changed internal model
# ---------------------------------------------------------------------------------------------
def test_params_and_model_match_reference():
    """SMC (the controller that uses its internal model) on plants with per-sample R, d, Mw (a
    Monte-Carlo axis), g and L, its model set to Mp = 4 kg, d = 0.42 m, Mw = 0.6 kg.
    rtol 1e-9 (module docstring)."""
    model = {"Mp": 4.0, "d": 0.42, "Mw": 0.6}
    df = sweep("smc", mp="5", samples=2, seed=5, model=model,
               params={"R": "0.08:0.12:2", "d": "0.35:0.55:2", "Mw": "uniform:0.3:0.9",
                       "g": "9.6", "L": "0.28"})
    assert_columns(df, ["R_m", "L_m", "d_m", "g_m_s2", "Mw_kg", "Mp_kg"])
    assert len(df) == 8
    np.testing.assert_allclose(sorted(df["R_m"].unique()), [0.08, 0.12])
    np.testing.assert_allclose(sorted(df["d_m"].unique()), [0.35, 0.55])
    assert (df["g_m_s2"] == 9.6).all() and (df["L_m"] == 0.28).all()
    assert df["Mw_kg"].between(0.3, 0.9).all() and df["Mw_kg"].nunique() > 1
    # (with the nominal model instead, the reference's rows differ by far more than RTOL: its
    # start-up peak torque is 102 N m instead of 128 N m, so a model that is ignored fails here)
    ref = reference(df, "smc", model=model)
    assert_matches_reference(df, ref)


# ---------------------------------------------------------------------------------------------
# (3) sensors: noise on every channel, bias on theta, quantum on s and phi
# ---------------------------------------------------------------------------------------------
NOISE = {"theta": "uniform:0.001:0.004", "theta_dot": "0.02", "v": "0.01", "s": "0.003",
         "phi": "0.003", "phi_dot": "0.02", "X": "0.01", "Y": "0.01"}
QUANTUM = {"s": "0.002", "phi": "0.003"}  # (6) uses the same channels, to share programs


@pytest.mark.parametrize("controller", ["lqr", "smc"])
def test_sensor_noise_bias_quantum_match_reference(controller):
    """Noise on all 8 channels (theta's std a Monte-Carlo axis), a 0.01 rad IMU bias, a 2 mm
    encoder quantum on s and 3 mrad on phi; the reference draws the same §12.2 stream from each
    row's ``seed`` and ``sample``. rtol 1e-6 (``RTOL_NOISE``, module docstring; seen 2e-8).
    A quantisation level would flip only where a measurement lies within the float32 noise
    difference (~3e-10 here) of a rounding boundary; none does in this fixed case. The SMC also
    checks that the kinematic rates use the measured v and phi' (§12.2)."""
    df = sweep(controller, mp="3:12:2", samples=3, seed=11, sensor_noise=NOISE,
               sensor_bias={"theta": "0.01"}, sensor_quantum=QUANTUM)
    noise_cols = [hr.channel_column("noise", ch) for ch in hr.CHANNELS]
    assert_columns(df, noise_cols + ["bias_theta_rad", "quantum_s_m", "quantum_phi_rad",
                                     "sample", "seed"])
    assert "noise_theta_dot_rad_s" in noise_cols and "noise_X_m" in noise_cols
    assert len(df) == 6 and (df["seed"] == 11).all()
    assert df["noise_theta_rad"].between(0.001, 0.004).all()
    ref = reference(df, controller)
    assert_matches_reference(df, ref, rtol=RTOL_NOISE)
    # each sample has its own realisation
    assert df["rms_c_theta_Nm"].nunique() == len(df)


# ---------------------------------------------------------------------------------------------
# (4) delay, slew limit, motor lag
# ---------------------------------------------------------------------------------------------
def test_delay_slew_and_lag_match_reference():
    """Delays 0..3 periods, a 150 N m/s slew limit per wheel, no lag or a 15 ms lag, a 2.5 N m
    pulse at 2 s. Without lag all survive; with it the slew-limited, lagging loop falls during
    the pulse (at ~2.1 s), so freezing with actuator state is covered too. rtol 1e-9 (module
    docstring)."""
    df = sweep("lqr", mp="5", disturbance="2.5", delay_steps="0:3:4", slew_limit="150",
               motor_tau="0:0.015:2", disturbance_start=2.0, disturbance_duration=0.3)
    assert_columns(df, ["delay_steps", "slew_limit_Nm_per_s", "motor_tau_s"])
    assert len(df) == 8
    assert sorted(np.rint(df["delay_steps"]).astype(int).unique()) == [0, 1, 2, 3]
    ref = reference(df, disturbance_start=2.0, disturbance_duration=0.3)
    assert ref["fell"].sum() == 4  # the lagging half
    assert_matches_reference(df, ref)
    # one period of delay is visible in the metrics
    no_lag = df[df["motor_tau_s"] == 0].sort_values("delay_steps")
    assert no_lag["rms_torque_Nm"].is_monotonic_increasing and no_lag["rms_torque_Nm"].nunique() == 4


# ---------------------------------------------------------------------------------------------
# (5) initial conditions
# ---------------------------------------------------------------------------------------------
def test_initial_conditions_match_reference():
    """Initial tilt -0.06 / 0.04 rad, heading error 0.35 rad, tracked-point offset (Monte-Carlo
    dx in [-0.1, 0.1] m, dy = -0.12 m). rtol 1e-9 (module docstring)."""
    df = sweep("lqr", mp="4", samples=2, seed=2, theta0="-0.06:0.04:2", heading0="0.35",
               offset_x="uniform:-0.1:0.1", offset_y="-0.12")
    assert_columns(df, ["theta0_rad", "heading0_rad", "offset_x_m", "offset_y_m"])
    assert len(df) == 4
    ref = reference(df)
    assert_matches_reference(df, ref)
    assert df["peak_torque_Nm"].max() > 10.0  # the -0.06 rad start needs a large torque


# ---------------------------------------------------------------------------------------------
# (6) properties without the reference
# ---------------------------------------------------------------------------------------------
def test_zero_noise_is_bit_identical_to_no_noise_option():
    """In hardware mode (a torque limit that saturates, a theta bias, quanta on s and phi) adding
    ``sigma = 0`` on every channel changes no bit: §12.2 says the measurement is then
    ``x + b`` exactly."""
    base = dict(mp="3:8:2", disturbance="3", torque_limit="2.5", sensor_bias={"theta": "0.004"},
                sensor_quantum=QUANTUM, **PULSE)
    a = sweep("lqr", **base)
    b = sweep("lqr", **base, sensor_noise={ch: "0" for ch in hr.CHANNELS})
    assert (a["saturated_fraction"] > 0).all()
    pd.testing.assert_frame_equal(a[METRICS], b[METRICS], check_exact=True)
    # and the noiseless bias + quantum + limit loop is the reference's (rtol 1e-9: without
    # noise only round-off separates the two, and it would have to straddle a rounding
    # boundary of s or phi to flip a quantisation level)
    assert_matches_reference(a, reference(a, **PULSE))


def test_noisy_sweep_independent_of_chunking_and_devices():
    """A noisy Monte-Carlo sweep (10 samples, noise on every channel, theta's std drawn, the
    bias and quanta of (3), a torque limit) gives identical rows in chunks of 4 and in chunks
    of 2 over two devices and in chunks of 8 on one device (each device's pool filled to its 16
    lanes either way, ``sim.slots.pool_size``: one compiled program, the samples split
    otherwise): each sample's noise comes from its own key (§12.2) and its arithmetic is the
    same. Exact equality, as §12.2 promises ("not on chunking or sharding"); the LQR sweeps
    without noise are bit-identical across these chunkings. A noise path whose rounding depends
    on where a sample lies in its chunk or on which device ran it fails here (a pool larger than
    its lanes, refilled: tests/sim/test_slots.py)."""
    # (the theta bias of (3): the one-device sweep is then (3)'s LQR program, compiled there)
    kw = dict(mp="4", disturbance="0:2:2", samples=5, seed=3, torque_limit="4",
              sensor_noise=NOISE, sensor_bias={"theta": "0.01"}, sensor_quantum=QUANTUM, **PULSE)
    a = sweep("lqr", **dict(kw, chunk=4), devices=2)
    assert len(a) == 10 and a["rms_c_theta_Nm"].nunique() == 10
    b = sweep("lqr", **dict(kw, chunk=2), devices=2)
    c = sweep("lqr", **kw, devices=1)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    pd.testing.assert_frame_equal(a, c, check_exact=True)


# ---------------------------------------------------------------------------------------------
# (7) the defaults are unchanged
# ---------------------------------------------------------------------------------------------
def test_defaults_unchanged_and_neutral_hardware_is_the_plain_loop():
    """The plain sweep (no §12 option) and the hardware-mode sweep with neutral values (a 1e9
    N m limit) agree to round-off. rtol 1e-12: the neutral steps only add round-off (``tau +
    (m - tau)`` for ``m``, ``C_l + C_r`` for ``C_theta + u_d``) in a loop that is stable at
    these masses (the reference sees 8e-14 between its two paths). ``chunk=8`` only keeps the
    compiled program small; the rows do not depend on it."""
    plain = sweep("lqr", mp="2:60:5", T=5)
    hw = sweep("lqr", mp="2:60:5", T=5, torque_limit="1e9")
    assert "torque_limit_Nm" not in plain.columns and (hw["torque_limit_Nm"] == 1e9).all()
    assert (hw["saturated_fraction"] == 0).all()
    if "saturated_fraction" in plain.columns:
        assert (plain["saturated_fraction"] == 0).all()
    shared = [c for c in plain.columns if c in hw.columns]
    assert set(METRICS) - {"saturated_fraction"} <= set(shared)
    for c in shared:
        if pd.api.types.is_numeric_dtype(plain[c]) and not pd.api.types.is_bool_dtype(plain[c]):
            np.testing.assert_allclose(hw[c].to_numpy(float), plain[c].to_numpy(float),
                                       rtol=1e-12, atol=1e-15, err_msg=c)
        else:
            assert (hw[c].to_numpy() == plain[c].to_numpy()).all(), c
    # and the plain loop is the one of §5 (the reference, hardware off)
    ref = reference(plain, hardware=False)
    assert_matches_reference(plain, ref, columns=[c for c in METRICS if c != "saturated_fraction"])


def test_static_motor_switch_is_exact():
    """``SimConfig.motor_dynamics`` (static) leaves the slew limit and the lag out of the program
    when no sample has one: set only then, and the same bits as the full actuator model (an
    infinite slew limit and a zero lag return the command itself). T = 0.5 s, two samples with
    noise, delay and a torque limit that binds."""
    from twsbr_jax.model.hardware import Channels, Hardware, noise_keys, program_settings
    from twsbr_jax.sim.batching import broadcast_tree, cast_tree
    from twsbr_jax.sim.rollout import Scenario, make_config, simulate_batch

    hw = Hardware(torque_limit=0.5, delay_steps=1.0, noise=Channels(theta=0.002, v=0.01))
    settings = program_settings(hw)
    assert settings["motor_dynamics"] is False
    assert program_settings(hw._replace(slew_limit=50.0))["motor_dynamics"] is True
    assert program_settings(hw._replace(motor_tau=0.01))["motor_dynamics"] is True
    ctrl = tj.get_controller("lqr")
    n, dtype = 2, np.float64
    scen = broadcast_tree(Scenario(hardware=hw, theta0=0.05), n, dtype)
    scen = scen._replace(hardware=scen.hardware._replace(noise_key=noise_keys(0, np.arange(n))))
    args = (broadcast_tree(ctrl.default_gains(), n, dtype), broadcast_tree(tj.PlantParams(), n, dtype),
            cast_tree(tj.PlantParams(), dtype), scen)
    out = [jax.device_get(simulate_batch(ctrl, make_config(0.5, **{**settings, "motor_dynamics": on}),
                                         *args)[0]) for on in (False, True)]
    assert np.all(np.asarray(out[0].saturated_fraction) > 0)
    for a, b in zip(out[0], out[1]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
