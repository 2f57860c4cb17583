"""The disturbance torque ``u_d`` as a signal of K control points (docs/model.md §5.1) against the
project's independent reference simulator (``tests/hardware_reference.py``), and its properties
in the engine: a one-point piecewise-constant signal is the pulse bit for bit, a sweep over the
control points compiles once, gradients w.r.t. the points match central differences, and bad
input is refused in one line.

Tolerances, as ``tests/model/test_reference_gains.py`` (its module docstring): two float64
implementations of the same loop differ by round-off, which a closed loop over T = 2 s carries
forward by far less than ``RTOL = 1e-9`` (seen: 5e-15 to 1e-14 relative, LQR, SMC and PID, ideal
and under the torque limit), while a semantic difference (a control point held one
step too long or too short, an interpolation weight off) moves the metrics by far more. There is
no sensor noise here, so no float32 draws and no looser tolerance. The counts (``fell``,
``saturated_fraction``) agree exactly: no sample lies within round-off of a threshold.

Covers: twsbr_jax.model.disturbance, twsbr_jax.model.hardware, twsbr_jax.sim.rollout,
    twsbr_jax.sim.batching, twsbr_jax.sim.programs, twsbr_jax.sim.slots
"""

from __future__ import annotations

import functools

import hardware_reference as hr
import jax
import numpy as np
import pytest
from helpers import engine_metrics

import twsbr_jax as tj
from twsbr_jax.model.disturbance import DisturbanceSignal, breakpoints
from twsbr_jax.model.hardware import program_settings
from twsbr_jax.sim import programs
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.slots import run_slots

T = 2.0
N = 2  # samples (signals) per program
T0, T1 = 0.5, 1.5  # the signal's window [s]
RTOL, ATOL = 1e-9, 1e-12  # see the module docstring
LIMIT = 1.0  # the torque limit per wheel [N m], with points up to 3 N m: the clipping is active
SIGNALS = [("constant", 1), ("constant", 5), ("constant", 20), ("linear", 5), ("linear", 20)]
#: the signals each controller runs against the reference, ideal and limited: one constant and
#: one linear each, together every signal of ``SIGNALS`` (each signal's kind and K is its own
#: compiled program, ~2.5 s each; the signal enters the plant, not the controller, so what a
#: controller adds is its loop around the same u_d: every kind under every controller, ideal
#: and limited, and every signal under both, is what this covers). The LQR's two, K = 5 each, are
#: the signals of test_the_slot_pool_runs_signals_as_the_batch_program: its batch programs are
#: the LQR's ideal ones here.
SIGNALS_OF = {"lqr": [("constant", 5), ("linear", 5)], "smc": [("constant", 1), ("linear", 20)],
              "pid": [("constant", 20), ("linear", 5)]}


def gains_dict(controller):
    """The gains of both simulators: Table 2's for LQR and SMC, the PID's ``search`` set
    (Table 2's PID does not balance, §6.3)."""
    return hr.pid_search_gains() if controller == "pid" else None


def engine(controller, signal, hardware=None, **scenario):
    """The engine's metrics for a batch whose samples differ by their control points."""
    return engine_metrics(controller, np.shape(signal.values)[0], T, gains=gains_dict(controller),
                          hardware=hardware, signal=signal, **scenario)


def reference(controller, kind, values, limited):
    ud = (hr.PiecewiseConstant if kind == "constant" else hr.PiecewiseLinear)(T0, T1, values)
    hw = dict(torque_limit=LIMIT) if limited else dict(hardware=False)
    return hr.simulate(controller, gains=gains_dict(controller), T=T, ud=ud, **hw)


def assert_same(got, want):
    for c in hr.METRICS:
        if np.asarray(want[c]).dtype == bool:
            np.testing.assert_array_equal(got[c].astype(bool), want[c], err_msg=c)
        else:
            np.testing.assert_allclose(np.asarray(got[c], float), want[c], rtol=RTOL, atol=ATOL,
                                       err_msg=c)


@pytest.mark.parametrize("limited", [False, True], ids=["ideal", "torque-limit"])
@pytest.mark.parametrize("controller", ["lqr", "smc", "pid"])
def test_signals_match_the_reference_simulator(controller, limited):
    """K = 1, 5, 20 piecewise constant and K = 5, 20 piecewise linear (a constant and a linear
    one a controller, ``SIGNALS_OF``), two random signals each, on ideal
    hardware (the §5 loop) and under a 1 N m torque limit per wheel with points up to 3 N m
    (the limit clips u_d with the control, §12.4). rtol 1e-9 (module docstring)."""
    rng = np.random.default_rng(2 * ["lqr", "smc", "pid"].index(controller) + limited)
    amp = 3.0 if limited else 1.0
    hardware = tj.Hardware(torque_limit=LIMIT) if limited else None
    for kind, K in SIGNALS:
        values = rng.uniform(-amp, amp, (N, K))  # drawn for every signal: each its same values
        if (kind, K) not in SIGNALS_OF[controller]:
            continue
        got = engine(controller, DisturbanceSignal(T0, T1, values, kind), hardware)
        want = reference(controller, kind, values, limited)
        assert_same(got, want)
        if limited:  # the limit acts
            assert np.all(want["saturated_fraction"] > 0)
        # the signals matter: the two samples differ by far more than the tolerance
        assert abs(np.diff(want["rms_c_theta_Nm"])[0]) > 1e-4 * np.max(want["rms_c_theta_Nm"])


def test_the_reference_comparison_covers_every_signal():
    """``SIGNALS_OF`` runs every signal of ``SIGNALS``, and each controller a constant and a
    linear one."""
    assert sorted({sig for sigs in SIGNALS_OF.values() for sig in sigs}) == sorted(SIGNALS)
    assert all({kind for kind, _ in sigs} == {"constant", "linear"} for sigs in SIGNALS_OF.values())


def test_the_step_grid_of_a_constant_signal():
    """The breakpoints b_j = round(t0/dt) + round(j (t1 - t0) / (K dt)) (docs/model.md §5.1)."""
    assert breakpoints(DisturbanceSignal(0.5, 1.5, np.zeros(4)), 1e-3) == [500, 750, 1000, 1250, 1500]
    assert breakpoints(DisturbanceSignal(0.0, 0.01, np.zeros(3)), 1e-3) == [0, 3, 7, 10]


@pytest.mark.parametrize("hardware", [None, tj.Hardware(torque_limit=2.0, delay_steps=1.0)],
                         ids=["ideal", "hardware"])
def test_one_constant_point_is_the_pulse_bit_for_bit(hardware):
    """A K = 1 piecewise-constant signal over [start, start + duration] gives the pulse's metrics
    and trajectory exactly; a signal on top of a pulse adds to it."""
    hw = hardware or tj.Hardware()
    pulse = tj.Scenario(disturbance=0.75, disturbance_start=0.5, disturbance_duration=0.5, hardware=hw)
    signal = tj.Scenario(disturbance_signal=DisturbanceSignal(0.5, 1.0, [0.75]), hardware=hw)
    both = tj.Scenario(disturbance=0.5, disturbance_start=0.5, disturbance_duration=0.5, hardware=hw,
                       disturbance_signal=DisturbanceSignal(0.5, 1.0, [0.25]))
    run = functools.partial(tj.simulate, tj.SMC, T=T, record_every=25)
    (m0, tr0), (m1, tr1), (m2, tr2) = run(scenario=pulse), run(scenario=signal), run(scenario=both)
    for a, b, c in zip(jax.tree_util.tree_leaves((m0, tr0)), jax.tree_util.tree_leaves((m1, tr1)),
                       jax.tree_util.tree_leaves((m2, tr2))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    assert float(m0.max_abs_theta_deg) > 0.1  # the pulse acts


def test_a_sweep_over_control_points_compiles_once():
    """New control-point values of the same shape reuse the program (the points are a leaf; the
    window, the kind and K are its structure). The program is the LQR's ideal one of
    test_signals_match_the_reference_simulator (N samples, K = 5, piecewise linear): run after
    it, its first call here compiles nothing either (``first`` is 0, or 1 run alone)."""
    ctrl, n, dtype = tj.LQR, N, np.float64
    config = tj.make_config(T, **program_settings(tj.Hardware()))  # the ideal loop, as engine_metrics
    key = ("test_disturbance_signal", "sweep")
    program = programs.cached(key, lambda: functools.partial(tj.simulate_batch, ctrl, config))
    base = broadcast_tree(tj.Scenario(), n, dtype)
    args = (broadcast_tree(ctrl.default_gains(), n, dtype), broadcast_tree(tj.PlantParams(), n, dtype),
            cast_tree(tj.PlantParams(), dtype))
    rng = np.random.default_rng(0)
    peaks, first = [], None
    for _ in range(3):
        sig = DisturbanceSignal(T0, T1, rng.uniform(-1, 1, (n, 5)), "linear")
        m, _ = program(*args, base._replace(disturbance_signal=sig))
        peaks.append(np.asarray(m.rms_c_theta_Nm))
        first = programs.compile_count(key) if first is None else first
    assert first <= 1 and programs.compile_count(key) == first
    assert not np.array_equal(peaks[0], peaks[1])


@pytest.mark.parametrize("kind", ["constant", "linear"])
def test_gradients_wrt_control_points_match_central_differences(kind):
    """d ise / d values by jax.grad against central differences (h = 1e-4 N m). One compiled
    program, ``jit(value_and_grad)``: its gradient, and its values (the forward pass, which the
    gradient does not enter) differenced."""
    values = np.array([0.4, -0.6, 0.8, -0.2, 0.5])

    def ise(v):
        scen = tj.Scenario(disturbance_signal=DisturbanceSignal(0.3, 1.3, v, kind))
        return tj.simulate(tj.LQR, scenario=scen, T=1.5)[0].ise_m2_s

    value_and_grad = jax.jit(jax.value_and_grad(ise))
    grad = np.asarray(value_and_grad(jax.numpy.asarray(values))[1])
    h = 1e-4
    fd = np.array([(float(value_and_grad(values + h * e)[0]) - float(value_and_grad(values - h * e)[0])) / (2 * h)
                   for e in np.eye(len(values))])
    assert np.all(np.abs(grad) > 0)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-12 * np.max(np.abs(fd)))


@pytest.mark.parametrize("args, match", [
    (dict(t0=0.5, t1=1.5, values=[]), "K >= 1"),
    (dict(t0=0.5, t1=1.5, values=[1.0], kind="linear"), "K >= 2"),
    (dict(t0=1.0, t1=1.0, values=[1.0]), "t0 < t1"),
    (dict(t0=1.5, t1=0.5, values=[1.0]), "t0 < t1"),
    (dict(t0=0.5, t1=1.5, values=[1.0, np.nan]), "finite"),
    (dict(t0=0.5, t1=1.5, values=[1.0, np.inf]), "finite"),
    (dict(t0=0.5, t1=1.5, values=[1.0], kind="cubic"), "kind"),
])
def test_bad_signals_are_refused_in_one_line(args, match):
    with pytest.raises(ValueError, match=match) as e:
        DisturbanceSignal(**args)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("signal, match", [
    (DisturbanceSignal(1.5, 2.5, [1.0]), "outside the horizon"),
    (DisturbanceSignal(-0.5, 0.5, [1.0]), "outside the horizon"),
    (DisturbanceSignal(0.5, 0.503, [1.0, 2.0, 3.0, 4.0]), "time steps"),
    (DisturbanceSignal(0.5, 0.502, [1.0, 2.0, 3.0, 4.0], "linear"), "time steps"),
    (DisturbanceSignal(0.5, 1.5, [[1.0, 2.0]]), "one sample's"),
])
def test_a_signal_that_does_not_fit_the_horizon_is_refused(signal, match):
    """A window outside [0, T], or more control points than time steps in it: refused when the
    program is built (tj.simulate and tj.simulate_batch alike), in one line."""
    with pytest.raises(ValueError, match=match) as e:
        tj.simulate(tj.LQR, scenario=tj.Scenario(disturbance_signal=signal), T=2.0)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("kind", ["constant", "linear"])
def test_the_slot_pool_runs_signals_as_the_batch_program(kind):
    """The sweeps' engine (run_slots, jitted as the sweeps run it) on per-sample signals: a
    piecewise-constant signal gives the batch program's metrics bit for bit; a piecewise-linear
    one to round-off (its interpolation ``a + w (b - a)`` may be fused differently in the two
    programs: 1 ulp seen). The batch program and its inputs' shapes are those of the LQR's ideal
    runs in test_signals_match_the_reference_simulator (N samples, K = 5): the same program."""
    n, dtype, ctrl = N, np.float64, tj.LQR
    config = tj.make_config(T, **program_settings(tj.Hardware()))  # the ideal loop, as engine_metrics
    values = np.random.default_rng(3).uniform(-1.0, 1.0, (n, 5))
    scen = cast_tree(broadcast_tree(tj.Scenario(), n, dtype)._replace(
        disturbance_signal=DisturbanceSignal(T0, T1, values, kind)), dtype)
    args = (broadcast_tree(ctrl.default_gains(), n, dtype), broadcast_tree(tj.PlantParams(), n, dtype),
            cast_tree(tj.PlantParams(), dtype), scen)
    pool = jax.jit(lambda *a: run_slots(ctrl, config, *a))  # as sharding.pool_program on one device
    pooled, (batch, _) = pool(*args), tj.simulate_batch(ctrl, config, *args)
    for name, a, b in zip(batch._fields, pooled, batch):
        if kind == "constant":
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
        else:
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-13,
                                       err_msg=name)
