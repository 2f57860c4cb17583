"""The independent reference (``tests/hardware_reference.py``) with any gains and the PID, against
the engine, and its disturbance signals ``u_d(t)`` against the paper's pulse.

Engine side: one ``simulate_batch`` per (controller, hardware) with a batch of random gains,
one sample per gain set, so each family costs one compiled program per case. Random gains are
drawn around a design that balances (Table 2's LQR and SMC, the PID's ``search`` set), widely
enough that every field matters and some samples differ by far more than the tolerance.

Tolerances, as in ``tests/model/test_hardware.py`` (its module docstring): two float64
implementations of the same loop differ by round-off, which a closed loop over T = 2 s carries
forward by far less than ``RTOL = 1e-9`` (seen on ideal hardware: 3e-15 LQR and PID, 8e-14
SMC), while any semantic difference (a gain applied to the wrong error, a sign, a filter started
at zero instead of at the first error: 1e-2, one period of delay) moves the metrics by far more.
With sensor noise the float32 draws of §12.2 differ by float32 libm round-off between the two,
hence ``RTOL_NOISE = 1e-6`` (seen under the envelope: 2e-8 LQR and PID, 3e-7 the SMC, which
rides its 5 N m limit for 85-90 % of the periods and so amplifies the draws' round-off most).
The counts (``fell``, ``fell_at_s``, ``saturated_fraction``) agree exactly because no sample
here lies within round-off of a threshold.

The signals are checked here against the pulse, which the engine tests cover (a
piecewise-constant signal equal to the pulse gives the pulse's metrics bit for bit); against the
engine's ``tj.DisturbanceSignal`` in ``tests/sim/test_disturbance_signal.py``.

Covers: twsbr_jax.control.gainsets, twsbr_jax.model.hardware, twsbr_jax.model.params,
    twsbr_jax.sim.batching, twsbr_jax.sim.rollout
"""

from __future__ import annotations

import math

import hardware_reference as hr
import numpy as np
import pytest
from helpers import engine_metrics

import twsbr_jax as tj
from twsbr_jax.control.gainsets import gains_from_dict, named_gains, save_gains

T = 2.0
N = 4  # gain sets per family and case
RTOL, RTOL_NOISE, ATOL = 1e-9, 1e-6, 1e-12  # see the module docstring
SEED = 7
PULSE = dict(disturbance=0.5, disturbance_start=1.0, disturbance_duration=0.5)
#: the hardware envelope of issue 32 (+0.5 deg bias, 1 period of delay, 5 N m per wheel) with
#: white noise on every channel (test_hardware.py's levels)
NOISE = dict(theta=0.002, theta_dot=0.02, v=0.01, s=0.003, phi=0.003, phi_dot=0.02, X=0.01,
             Y=0.01)
ENVELOPE = dict(torque_limit=5.0, delay=1, bias={"theta": math.radians(0.5)}, noise=NOISE)


def random_gains(controller, rng, n=N):
    """``n`` gain sets around a balancing design, as ``{field: (n,) + shape}``."""
    if controller == "lqr":
        K = hr.LQR_K * rng.uniform(0.7, 1.3, (n, 2, 6))
        K = K + np.where(hr.LQR_K == 0, rng.uniform(-2.0, 2.0, (n, 2, 6)), 0.0)  # full 2 x 6
        return {"K": K}
    if controller == "smc":
        g = hr.SMC_GAINS
        return {"c": np.asarray(g["c"]) * rng.uniform(0.5, 2.0, (n, 3)),
                "eta": np.asarray(g["eta"]) * rng.uniform(0.5, 2.0, (n, 3)),
                "k_v": rng.uniform(30.0, 80.0, n), "k_w": rng.uniform(0.5, 2.0, n),
                "eps": rng.uniform(0.3, 2.0, n), "sigma": np.where(np.arange(n) == 0, -1.0, 1.0)}
    base = hr.pid_search_gains()
    return {"kp": np.asarray(base["kp"]) * rng.uniform(0.85, 1.15, (n, 3)),
            "ki": np.asarray(base["ki"]) * rng.uniform(0.85, 1.15, (n, 3)),
            "kd": np.asarray(base["kd"]) * rng.uniform(0.85, 1.15, (n, 3)),
            "n_filter": rng.uniform(50.0, 200.0, n)}


def engine(controller, gains, *, hardware=None, theta0=0.0):
    """The engine's metrics for the batch ``gains`` (one sample per set), as numpy arrays."""
    return engine_metrics(controller, gains_len(gains), T, gains=gains, hardware=hardware,
                          noise_seed=SEED, theta0=theta0, **PULSE)


def gains_len(gains):
    return len(next(iter(gains.values())))


def assert_same(got, want, rtol):
    for c in hr.METRICS:
        if np.asarray(want[c]).dtype == bool:
            np.testing.assert_array_equal(np.asarray(got[c]).astype(bool), want[c], err_msg=c)
        else:
            np.testing.assert_allclose(np.asarray(got[c], float), want[c], rtol=rtol, atol=ATOL,
                                       err_msg=c)


def envelope_hardware():
    return tj.Hardware(torque_limit=ENVELOPE["torque_limit"], delay_steps=1.0,
                       bias=tj.Channels(theta=ENVELOPE["bias"]["theta"]),
                       noise=tj.Channels(**NOISE))


# ---------------------------------------------------------------------------------------------
# any gains, against the engine
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("controller", ["lqr", "smc", "pid"])
def test_random_gains_ideal_hardware_match_engine(controller):
    """Four random gain sets per family on the plain loop of §5 (no hardware option), a 0.5 N m
    pulse at 1 s and a 0.03 rad initial tilt (so the start is not at rest); the PID's batch also
    holds Table 2's gains, which fall. rtol 1e-9 (module docstring)."""
    gains = random_gains(controller, np.random.default_rng({"lqr": 1, "smc": 2, "pid": 3}[controller]))
    if controller == "pid":  # and Table 2's PID, which does not balance (§6.3): a fall, frozen
        gains = {k: np.concatenate([v, np.asarray(hr.PID_GAINS[k])[None]]) for k, v in gains.items()}
    got = engine(controller, gains, theta0=0.03)
    want = hr.simulate(controller, gains=gains, T=T, hardware=False, theta0=0.03, **PULSE)
    assert_same(got, want, RTOL)
    if controller == "pid":
        assert want["fell"].tolist() == [False] * N + [True]
    # the gains matter: the samples differ from each other by far more than the tolerance
    assert np.ptp(want["rms_c_theta_Nm"]) > 1e-3 * np.max(want["rms_c_theta_Nm"])


@pytest.mark.parametrize("controller", ["lqr", "smc", "pid"])
def test_random_gains_under_envelope_match_engine(controller):
    """Four random gain sets per family under the envelope (+0.5 deg tilt bias, one period of
    delay, 5 N m per wheel) with noise on every channel and the pulse. rtol 1e-6 (module
    docstring: float32 noise draws)."""
    gains = random_gains(controller, np.random.default_rng({"lqr": 4, "smc": 20, "pid": 6}[controller]))
    got = engine(controller, gains, hardware=envelope_hardware())
    want = hr.simulate(controller, gains=gains, T=T, seed=SEED, **ENVELOPE, **PULSE)
    # the case is well conditioned: a 1e-13 change of the plant's Mp moves no metric by more
    # than 1e-11 relative. (Not every gain set is: an SMC that rides its 5 N m limit for most of
    # the run, 70-98 % of the periods, can amplify that 1e-13 to 1e-3 through which periods
    # saturate, and no two float64 implementations agree there; such draws, common for the SMC
    # under this envelope, are why its seed is 20: the first whose four sets are all well
    # conditioned.)
    moved = hr.simulate(controller, gains=gains, T=T, seed=SEED, Mp=3.0 * (1 + 1e-13), **ENVELOPE,
                        **PULSE)
    assert_same(moved, want, 1e-11)
    assert_same(got, want, RTOL_NOISE)
    if controller == "smc":  # Table 2's SMC starts with torques far above 5 N m
        assert np.all(want["saturated_fraction"] > 0)


def test_default_gains_are_table_2_and_search_set(tmp_path):
    """Without ``gains`` the reference runs Table 2 (the tests of test_hardware.py); the PID's
    ``search`` set is the engine's (the same file), Table 2's PID is eq. 20 with -2, -4, -4, and
    a gains file the engine writes (``--gains``, ``twsbr tune``) reads back as the same gains."""
    for controller in ("lqr", "smc", "pid"):
        one = {k: v[0] for k, v in random_gains(controller, np.random.default_rng(0), 1).items()}
        save_gains(tmp_path / "g.json", controller, "x", gains_from_dict(controller, one))
        name, back = hr.load_gains_file(tmp_path / "g.json")
        assert name == controller and set(back) == set(hr.GAIN_SHAPES[controller])
        for k, v in one.items():
            np.testing.assert_array_equal(back[k], v)
    search = named_gains("pid", "search")
    for k, v in hr.pid_search_gains().items():
        np.testing.assert_array_equal(np.asarray(getattr(search, k)), v)
    paper = tj.get_controller("pid").default_gains()
    for k, v in hr.PID_GAINS.items():
        np.testing.assert_array_equal(np.asarray(getattr(paper, k)), v)
    with pytest.raises(ValueError, match="unknown"):
        hr.gains_of("smc", {"K": hr.LQR_K}, 1)
    with pytest.raises(ValueError, match="shape"):
        hr.gains_of("pid", {"kp": np.zeros((2, 3))}, 3)


# ---------------------------------------------------------------------------------------------
# u_d(t) signals, against the pulse
# ---------------------------------------------------------------------------------------------
def _exact(a, b):
    for c in hr.METRICS:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)


@pytest.mark.parametrize("controller", ["lqr", "pid"])
def test_piecewise_constant_signal_is_the_pulse(controller):
    """Under a 1.5 N m limit that clips the pulse with the control (§12.4), per-sample amplitudes:
    the K = 1 and K = 5 piecewise-constant signals equal to the pulse, and a callable equal to
    it, give the pulse's metrics bit for bit; the piecewise-linear signal through constant points
    over the pulse's steps too."""
    amp = np.array([0.0, 0.8, 3.0])
    kw = dict(T=2.0, torque_limit=1.5, delay=1, gains=hr.pid_search_gains() if controller == "pid"
              else None)
    start, dur = 1.0, 0.5
    pulse = hr.simulate(controller, disturbance=amp, disturbance_start=start,
                        disturbance_duration=dur, **kw)
    assert pulse["saturated_fraction"][2] > pulse["saturated_fraction"][0]  # the pulse is clipped
    for K in (1, 5):
        sig = hr.PiecewiseConstant(start, start + dur, np.repeat(amp[:, None], K, axis=1))
        _exact(hr.simulate(controller, ud=sig, **kw), pulse)
    k0, k1 = round(start / 1e-3), round(start / 1e-3) + round(dur / 1e-3)
    _exact(hr.simulate(controller, ud=lambda t: np.where(k0 <= round(t / 1e-3) < k1, amp, 0.0),
                       **kw), pulse)
    lin = hr.PiecewiseLinear(start, start + dur - 1e-3, np.repeat(amp[:, None], 3, axis=1))
    _exact(hr.simulate(controller, ud=lin, **kw), pulse)


def test_signals_shape_and_batch():
    """A multi-level piecewise-constant signal and a piecewise-linear ramp: their samples at the
    step grid (zero outside ``[t0, t1]``), a batch of per-sample points equal to each sample run
    alone, and the ramp equal to the same ramp as a callable (to round-off)."""
    dt = 1e-3
    pwc = hr.PiecewiseConstant(0.2, 0.6, [1.0, -2.0, 3.0, 0.5]).sampler(dt)
    assert [float(pwc(k)[0]) for k in (199, 200, 299, 300, 400, 500, 599, 600)] == \
        [0.0, 1.0, 1.0, -2.0, 3.0, 0.5, 0.5, 0.0]
    pwl = hr.PiecewiseLinear(0.2, 0.6, [0.0, 2.0, -2.0]).sampler(dt)
    np.testing.assert_allclose([float(pwl(k)[0]) for k in (199, 200, 300, 400, 500, 600, 601)],
                               [0.0, 0.0, 1.0, 2.0, 0.0, -2.0, 0.0], atol=1e-12)
    pts = np.array([[0.5, -1.0, 2.0], [-1.5, 1.0, 0.0]])
    kw = dict(T=1.5, torque_limit=3.0)
    both = hr.simulate("lqr", ud=hr.PiecewiseConstant(0.3, 0.9, pts), **kw)
    for i in range(2):
        one = hr.simulate("lqr", ud=hr.PiecewiseConstant(0.3, 0.9, pts[i]), **kw)
        for c in hr.METRICS:
            np.testing.assert_array_equal(both[c][i], one[c][0], err_msg=c)
    assert both["rms_c_theta_Nm"][0] != both["rms_c_theta_Nm"][1]
    taus, vals = np.linspace(0.3, 0.9, 3), np.array([0.0, 2.0, -1.0])

    def ramp(t):
        return np.interp(t, taus, vals) if 0.3 - 1e-9 <= t <= 0.9 + 1e-9 else 0.0

    a = hr.simulate("smc", ud=hr.PiecewiseLinear(0.3, 0.9, vals), **kw)
    b = hr.simulate("smc", ud=ramp, **kw)
    assert_same(a, b, 1e-12)
    with pytest.raises(ValueError):
        hr.PiecewiseLinear(0.3, 0.9, [1.0])
    with pytest.raises(ValueError):
        hr.PiecewiseConstant(0.9, 0.3, [1.0])
    with pytest.raises(ValueError, match="not both"):
        hr.simulate("lqr", disturbance=0.5, ud=ramp, T=0.01)
