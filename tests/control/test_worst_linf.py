"""The closed-form worst L-infinity-bounded disturbance of the linearised digital loop
(``control/worst_linf.py``) against the engine, random waveforms and scipy.

The loop the engine runs is linear in ``u_d`` when the kinematic controller is open and the
reference held (``Line(speed=0)``, ``kx = ky = 0``: ``v_d = w_d = 0``, the regulation problem of
``linear.py``) on the paper plant with ideal hardware and a linear controller (LQR, the PID).
There the engine's tilt under the worst waveform is the closed form's peak to round-off:
``RTOL = 1e-9`` (seen: 1e-13; two float64 implementations of the same loop, the engine's RK4
written out, the linearisation's by ``jax.jacobian``), while a waveform one step late changes the
peak by 4e-4 (checked), five orders more. On the figure-eight with
``kx = ky = 0`` the heading loop does not see ``u_d`` (``C_phi`` reads only ``phi, phi'`` and
``w_d``, which reads only ``phi``), so ``v_d(t)`` is an input of its own and the superposition
``y(with d) - y(without d)`` is exact for the LQR as well. The kinematic law's ``tanh`` is not
linear: with its gains on and the reference held the difference is 28 % (checked below to
differ). The SMC's ``tanh(s / eps)`` is linear only for small surfaces: at ``D = 1e-3 N m`` the
cubic term is below 1e-12 relative, so it is held to ``RTOL`` there.

Covers: twsbr_jax.control.worst_linf, twsbr_jax.control.linear
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

import twsbr_jax as tj
from twsbr_jax.control.gainsets import named_gains
from twsbr_jax.control.linear import digital_loop_matrix
from twsbr_jax.control.worst_linf import OUTPUTS, loop_matrices, worst_linf_disturbance
from twsbr_jax.model.disturbance import DisturbanceSignal
from twsbr_jax.model.kinematic import KinematicGains
from twsbr_jax.model.params import as_params, paper_coefficients
from twsbr_jax.model.reference import Line
from twsbr_jax.sim.batching import broadcast_tree

RTOL = 1e-9  # module docstring
WINDOW = (0.5, 1.5)  # [s]
HELD = tj.Scenario(trajectory=Line(speed=0.0), kinematic=KinematicGains(kx=0.0, ky=0.0))
P = as_params(np.float64)


def setup(name):
    ctrl = tj.get_controller(name)
    return ctrl, named_gains(name, "search" if name == "pid" else "paper")


def tilt(ctrl, gains, scenario, T):
    """The engine's theta at every step up to ``T`` (one robot)."""
    _, tr = tj.simulate(ctrl, gains, P, scenario=scenario, T=T, record_every=1)
    return np.asarray(tr.state.theta)


@pytest.mark.parametrize("name, D, K, t_end, rtol", [
    ("lqr", 0.5, None, 1.5, RTOL), ("lqr", 0.5, 10, None, RTOL), ("pid", 0.5, None, 1.2, RTOL),
    ("smc", 1e-3, None, 1.5, RTOL), ("smc", 0.5, None, 1.5, 1e-6)])  # SMC at 0.5 N m: seen 3e-8
def test_the_engine_reaches_the_closed_form_peak(name, D, K, t_end, rtol):
    ctrl, gains = setup(name)
    w = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, D, K=K, t_end=t_end, horizon=3.0)
    assert w.signal.K == (1000 if K is None else K)
    acting = w.t[::len(w.t) // w.signal.K] < w.t_end  # the points that act before t_end
    assert np.all(np.abs(w.signal.values[acting]) == D) and np.all(w.signal.values[~acting] == 0)
    n = round(w.t_end / 1e-3)  # the engine's horizon must hold the window
    y = tilt(ctrl, gains, HELD._replace(disturbance_signal=w.signal), max(w.t_end, WINDOW[1]))[n]
    assert y == pytest.approx(w.peak, rel=rtol)
    assert w.peak == pytest.approx(D * w.gain, rel=1e-15)
    assert w.gain <= w.l1_norm * (1 + 1e-12)
    if K is None:
        assert w.gain == pytest.approx(w.l1_norm, rel=1e-12)


def test_the_margin_of_a_tilt_bound():
    """``D* = bound / gain``: the worst waveform just above ``D*`` breaks the bound in the
    engine, any waveform at ``D*`` (the worst one) reaches it, not beyond."""
    ctrl, gains = setup("lqr")
    bound = 1e-3  # [rad]
    d_star = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, 1.0, t_end=1.5).margin(bound)
    for scale, breaks in [(1.01, True), (1.0, False)]:
        w = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, scale * d_star, t_end=1.5)
        y = tilt(ctrl, gains, HELD._replace(disturbance_signal=w.signal), 1.5)[-1]
        assert (y > bound * (1 + 1e-9)) == breaks
    assert worst_linf_disturbance(ctrl, gains, P, P, WINDOW, 0.0, t_end=1.5).margin(bound) == d_star


def test_a_waveform_one_step_late_misses_it():
    ctrl, gains = setup("lqr")
    w = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, 0.5, t_end=1.5)
    # one point a step: moved one point later in the same window, the last one dropped (it would
    # act after t_end), it is the waveform one step late up to t_end (a window of its own would
    # be another compiled program: the window is the signal's structure, its points the values)
    late = DisturbanceSignal(*WINDOW, np.concatenate([[0.0], w.signal.values[:-1]]))
    assert w.signal.K == 1000 and w.signal.kind == late.kind
    y = tilt(ctrl, gains, HELD._replace(disturbance_signal=late), 1.5)[1500]
    assert abs(y / w.peak - 1) > 1e-4  # seen: 3.8e-4, five orders above RTOL


def test_the_pieces_are_the_engine_s_gradient():
    """``H_j`` is ``d theta(t_end) / d d_j`` through the engine (reverse mode), so one
    gradient-sign step from any start is the worst waveform."""
    ctrl, gains = setup("lqr")
    w = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, 0.5, K=10, t_end=1.5)

    def theta_end(v):
        sc = HELD._replace(disturbance_signal=DisturbanceSignal(*WINDOW, v))
        return tj.simulate(ctrl, gains, P, scenario=sc, T=1.5, record_every=1500)[1].state.theta[-1]

    grad = np.asarray(jax.jit(jax.grad(theta_end))(jnp.full(10, 0.3)))  # one compiled program
    np.testing.assert_allclose(grad, w.pieces, rtol=RTOL, atol=1e-15)
    np.testing.assert_array_equal(0.5 * np.sign(grad), w.signal.values)
    assert len(set(np.sign(grad))) == 2  # a waveform with a switch, not a constant push


def test_superposition_on_the_figure_eight():
    ctrl, gains = setup("lqr")
    w = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, 0.5, t_end=1.5)
    # "without d": the same signal with zero points (u_d + 0 is u_d: the run without it, in the
    # program of the run with it instead of one of its own)
    zero = DisturbanceSignal(w.signal.t0, w.signal.t1, np.zeros_like(w.signal.values), w.signal.kind)
    base = tj.Scenario(kinematic=KinematicGains(kx=0.0, ky=0.0))  # the heading loop sees no u_d
    dy = (tilt(ctrl, gains, base._replace(disturbance_signal=w.signal), 1.5)
          - tilt(ctrl, gains, base._replace(disturbance_signal=zero), 1.5))
    assert dy[-1] == pytest.approx(w.peak, rel=RTOL)
    held = tj.Scenario(trajectory=Line(speed=0.0))  # the kinematic law's tanh on: not linear
    dy = (tilt(ctrl, gains, held._replace(disturbance_signal=w.signal), 1.5)
          - tilt(ctrl, gains, held._replace(disturbance_signal=zero), 1.5))
    assert abs(dy[-1] / w.peak - 1) > 0.05


def engine_batch(ctrl, gains, values, T):
    """theta over time, ``(N, steps + 1)``, for a batch of piecewise-constant signals."""
    n = values.shape[0]
    scen = broadcast_tree(HELD, n, np.float64)._replace(
        disturbance_signal=DisturbanceSignal(*WINDOW, values))
    config = tj.make_config(T, record_every=1)
    _, tr = tj.simulate_batch(ctrl, config, broadcast_tree(gains, n, np.float64), broadcast_tree(P, n, np.float64),
                              P, scen)
    return np.asarray(tr.state.theta)


def test_no_random_waveform_beats_it():
    """300 waveforms within ``|u_d| <= D`` (random signs and uniform values, one point per
    period; and 10-point ones) in one batch: neither their tilt at ``t_end`` nor their peak tilt
    over the horizon exceeds the closed form's; the worst waveform in the same batch attains it."""
    ctrl, gains = setup("lqr")
    D, horizon = 0.5, 2.5
    at = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, D, t_end=1.5)
    free = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, D, horizon=horizon)
    rng = np.random.default_rng(0)
    signs = D * rng.choice([-1.0, 1.0], (100, 1000))
    uniform = rng.uniform(-D, D, (100, 1000))
    coarse = np.repeat(D * rng.choice([-1.0, 1.0], (100, 10)), 100, axis=1)
    values = np.concatenate([signs, uniform, coarse, at.signal.values[None], free.signal.values[None]])
    theta = engine_batch(ctrl, gains, values, horizon)
    n_end, n_free = round(1.5 / 1e-3), round(free.t_end / 1e-3)
    assert np.all(np.abs(theta[:-2, n_end]) <= at.peak)
    assert np.max(np.abs(theta[:-2])) <= free.peak
    assert theta[-2, n_end] == pytest.approx(at.peak, rel=RTOL)
    assert theta[-1, n_free] == pytest.approx(free.peak, rel=RTOL)
    assert np.max(np.abs(theta[:-2, n_end])) > 0.2 * at.peak  # the draws are not all tiny


def test_scipy_impulse_response_of_the_lqr_loop():
    """scipy's exact ZOH discretisation of the paper plant's forward and tilt states, closed by
    the LQR each period, gives the same impulse response: the engine's RK4 of a linear plant
    is the 4th-order Taylor polynomial of ``expm(A dt)``, off by ``(|lambda| dt)^5 / 120``."""
    ctrl, gains = setup("lqr")
    k = paper_coefficients(P)
    Ac = np.array([[0, 1, 0, 0], [0, 0, float(k.A23), 0], [0, 0, 0, 1], [0, 0, float(k.A43), 0]])
    Bc = np.array([[0.0], [float(k.B2)], [0.0], [float(k.B4)]])
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, np.eye(4), np.zeros((4, 1))), 1e-3, "zoh")
    K0 = np.asarray(gains.K)[0, :4]
    loop = scipy.signal.dlti(Ad - Bd @ K0[None], Bd, np.array([[0, 0, 1.0, 0]]), [[0.0]], dt=1e-3)
    _, (h_scipy,) = scipy.signal.dimpulse(loop, n=1001)
    w = worst_linf_disturbance(ctrl, gains, P, P, WINDOW, 1.0, t_end=1.5)
    h = w.impulse[::-1]  # h[n - k] for k = n - 1 .. n - 1000: h[1 .. 1000]
    np.testing.assert_allclose(h, h_scipy[1:, 0], rtol=1e-8, atol=1e-12 * np.max(np.abs(h)))
    assert np.sum(np.abs(h_scipy)) == pytest.approx(w.l1_norm, rel=1e-8)


def test_the_digital_loop_is_linear_py_s():
    ctrl, gains = setup("smc")
    A, B = loop_matrices(ctrl, gains, P, P, 1e-3)
    np.testing.assert_array_equal(A, np.asarray(digital_loop_matrix(ctrl, gains, P, P, 1e-3)))
    assert B.shape == (6,) and np.all(B[4:] == 0.0) and B[3] != 0.0 and OUTPUTS[3] == "theta_dot"


@pytest.mark.parametrize("kw, msg", [(dict(output="X"), "output must be one of"),
                                     (dict(D=-1.0), "D >= 0"), (dict(K=1001), "K <= 1000"),
                                     (dict(K=0), "1 <= K"), (dict(t_end=0.4), "after t0"),
                                     (dict(window=(1.0, 0.5)), "t0 < t1")])
def test_bad_input_is_refused(kw, msg):
    ctrl, gains = setup("lqr")
    args = dict(window=WINDOW, D=0.5) | kw
    with pytest.raises(ValueError, match=msg):
        worst_linf_disturbance(ctrl, gains, P, P, **args)
