"""Reference tests of the engine (issue 2): coefficients, RK4 order, kinematic law, vmap vs
loop, float32 vs float64, LQR eigenvalues vs simulated decay, the SMC's sigma.

Covers: twsbr_jax.control.linear, twsbr_jax.control.lqr, twsbr_jax.control.pid,
    twsbr_jax.control.smc, twsbr_jax.core.integrators, twsbr_jax.model.kinematic,
    twsbr_jax.model.params, twsbr_jax.model.plant, twsbr_jax.model.reference, twsbr_jax.model.state,
    twsbr_jax.sim.batching, twsbr_jax.sim.metrics, twsbr_jax.sim.rollout
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import eq5_matrices, load_baselines

import twsbr_jax as tj
from twsbr_jax.control.linear import closed_loop_matrix
from twsbr_jax.core.integrators import rk4
from twsbr_jax.model.kinematic import KinematicGains, kinematic_law, kinematic_law_and_rate
from twsbr_jax.model.params import PlantParams, paper_coefficients
from twsbr_jax.model.plant import Inputs, RobotState, paper_dynamics
from twsbr_jax.model.reference import Figure8, reference, reference_and_rate
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.rollout import Scenario, make_config, simulate_batch

F64 = jnp.float64


def test_coefficients_at_defaults():
    k = paper_coefficients(PlantParams())
    # docs/model.md §2 prints five significant digits
    np.testing.assert_allclose([k.A23, k.A43, k.B2, k.B4, k.B6],
                               [7.35, 4.0833, -0.48889, -0.41975, 26.667], rtol=5e-5)


def test_coefficients_trace_and_vmap():
    mp = jnp.linspace(1.0, 100.0, 7)
    batched = jax.vmap(lambda m: paper_coefficients(PlantParams(Mp=m)))(mp)
    for i, m in enumerate(np.asarray(mp)):
        one = paper_coefficients(PlantParams(Mp=float(m)))
        np.testing.assert_allclose([b[i] for b in batched], list(one), rtol=1e-14)


def test_rk4_is_fourth_order():
    params = PlantParams()
    x0 = RobotState(*[jnp.asarray(v, F64) for v in (0.1, -0.2, 0.0, 0.3, 0.05, -0.1, 0.4, 0.2)])
    u = Inputs(jnp.asarray(0.3, F64), jnp.asarray(0.05, F64), jnp.asarray(0.0, F64))

    def integrate(dt, T=1.0):
        step = rk4(paper_dynamics, dt)
        x = x0
        for _ in range(int(round(T / dt))):
            x = step(x, u, params)
        return np.array(x)

    ref = integrate(1 / 640)
    errs = [np.abs(integrate(dt) - ref).max() for dt in (1 / 10, 1 / 20, 1 / 40)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # the estimated order approaches 4 as dt halves (higher-order terms still visible at 0.1 s)
    assert np.all(orders > 3.8) and np.all(orders < 4.3), orders


def test_kinematic_law_on_the_reference():
    traj, kin = Figure8(), KinematicGains()
    for t in (0.0, 7.3, 40.0):
        r = reference(traj, t)
        phi = math.atan2(float(r.ydot), float(r.xdot))
        X, Y = float(r.x) - kin.a * math.cos(phi), float(r.y) - kin.a * math.sin(phi)
        v_d, w_d = kinematic_law(kin, r, jnp.asarray(X), jnp.asarray(Y), jnp.asarray(phi))
        # exactly on the reference and heading along it: drive at the reference speed, no turn
        np.testing.assert_allclose(float(v_d), math.hypot(float(r.xdot), float(r.ydot)), rtol=1e-12)
        assert abs(float(w_d)) < 1e-12


def test_kinematic_rate_matches_finite_difference():
    traj, kin = Figure8(), KinematicGains()
    X, Y, phi, v, phid = 0.05, -0.4, 0.6, 0.2, 0.15
    t = 3.0

    def law_at(h):
        r = reference(traj, t + h)
        return np.array(kinematic_law(kin, r, jnp.asarray(X + h * v * math.cos(phi)),
                                      jnp.asarray(Y + h * v * math.sin(phi)),
                                      jnp.asarray(phi + h * phid)))

    r, rr = reference_and_rate(traj, jnp.asarray(t))
    _, rate = kinematic_law_and_rate(kin, r, rr, jnp.asarray(X), jnp.asarray(Y), jnp.asarray(phi),
                                     jnp.asarray(v), jnp.asarray(phid))
    h = 1e-5
    fd = (law_at(h) - law_at(-h)) / (2 * h)
    # central difference error ~h^2 * third derivative; the heading path is not a straight line
    # in phi-space beyond first order, so compare at 1e-6
    np.testing.assert_allclose(np.array(rate), fd, rtol=1e-6, atol=1e-8)


def _batch_inputs(n, dtype=F64):
    mps = jnp.linspace(2.0, 12.0, n)
    params = cast_tree(PlantParams(Mp=mps), dtype)
    params = PlantParams(*(jnp.broadcast_to(x, (n,)) for x in params))
    scen = broadcast_tree(Scenario(disturbance_start=0.5), n, dtype)
    scen = scen._replace(disturbance=jnp.linspace(0.0, 1.0, n).astype(dtype))
    g = broadcast_tree(tj.SMC.default_gains(), n, dtype)
    g = g._replace(c=g.c.at[:, 0].set(jnp.linspace(0.5, 2.0, n).astype(dtype)))
    return g, params, scen


def test_vmap_equals_loop():
    n, T = 5, 2.0
    g, params, scen = _batch_inputs(n)
    cfg = make_config(T, 1e-3)
    batched, _ = simulate_batch(tj.SMC, cfg, g, params, cast_tree(PlantParams(), F64), scen)
    for i in range(n):
        pick = lambda tree: jax.tree_util.tree_map(lambda x: x[i], tree)
        one, _ = tj.simulate(tj.SMC, pick(g), pick(params), scenario=pick(scen), T=T)
        for name in tj.METRIC_NAMES:
            a, b = np.asarray(getattr(batched, name)[i]), np.asarray(getattr(one, name))
            # same arithmetic per sample; vectorised vs scalar code paths differ only by round-off
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13, err_msg=name)


def test_float32_matches_float64():
    for ctrl in (tj.LQR, tj.SMC):
        m64, _ = tj.simulate(ctrl, T=10.0, dtype=jnp.float64)
        m32, _ = tj.simulate(ctrl, T=10.0, dtype=jnp.float32)
        assert m32.rms_tracking_error_m.dtype == jnp.float32
        # 10,000 steps of float32 state (eps 6e-8) and float32 running sums: relative drift of
        # order 1e-5 to 1e-4 is expected; 1e-3 leaves margin without hiding a real bug
        for name in ("rms_tracking_error_m", "max_abs_theta_deg", "ise_m2_s", "rms_torque_Nm"):
            np.testing.assert_allclose(float(getattr(m32, name)), float(getattr(m64, name)),
                                       rtol=1e-3, err_msg=f"{ctrl.name} {name}")


def _paper_AB(mp):
    return eq5_matrices(p=PlantParams(Mp=mp))


def test_linearised_lqr_loop_equals_A_minus_BK():
    K = np.asarray(tj.LQR.default_gains().K)
    for mp in (3.0, 50.0, 80.0):
        A, B = _paper_AB(mp)
        J = closed_loop_matrix(tj.LQR, tj.LQR.default_gains(), PlantParams(Mp=mp), PlantParams())
        np.testing.assert_allclose(np.asarray(J), A - B @ K, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("mp", [3.0, 80.0])
def test_lqr_eigenvalues_vs_simulated_decay(mp):
    """A short pulse excites the regulation loop (reference still, kinematic gains zero, so
    v_d = w_d = 0); the envelope of |theta| then grows or decays at the rate of the slowest
    eigenvalue of A - B K (numpy)."""
    A, B = _paper_AB(mp)
    lam = np.linalg.eigvals(A - B @ np.asarray(tj.LQR.default_gains().K)).real.max()
    scen = Scenario(trajectory=Figure8(A=0.0, B=0.0), kinematic=KinematicGains(kx=0.0, ky=0.0),
                    disturbance=0.05, disturbance_start=0.0, disturbance_duration=0.1)
    T = 40.0
    _, tr = tj.simulate(tj.LQR, params=PlantParams(Mp=mp), scenario=scen, T=T, record_every=10)
    t = np.asarray(tr.t)
    x = np.stack([np.asarray(getattr(tr.state, f)) for f in ("s", "v", "theta", "theta_dot")])
    norm = np.sqrt((x ** 2).sum(axis=0))
    # envelope: max over 5 s windows after the fast transients are gone (t > 10 s)
    edges = np.arange(10.0, T + 1e-9, 5.0)
    env_t = [0.5 * (a + b) for a, b in zip(edges[:-1], edges[1:])]
    env = [norm[(t >= a) & (t < b)].max() for a, b in zip(edges[:-1], edges[1:])]
    rate = np.polyfit(env_t, np.log(env), 1)[0]
    # the windowed envelope of an oscillating mode is a coarse estimator: 10% of |lambda|
    assert abs(rate - lam) < 0.1 * abs(lam) + 0.01, (rate, lam)


def test_smc_sigma_minus_one_drifts_sigma_plus_one_tracks():
    base = tj.SMC.default_gains()
    plus, _ = tj.simulate(tj.SMC, base, T=30.0)
    minus, _ = tj.simulate(tj.SMC, base._replace(sigma=jnp.asarray(-1.0)), T=30.0)
    # paper's printed sign: an unstable mode (+0.32 1/s) carries the robot away from the path
    assert float(minus.final_tracking_error_m) > 10.0
    assert not bool(plus.fell) and float(plus.final_tracking_error_m) < 2.0
    assert float(minus.final_tracking_error_m) > 5 * float(plus.final_tracking_error_m)


def test_fall_is_flagged_and_frozen_without_poisoning_the_batch():
    n = 3
    g, params, scen = _batch_inputs(n)
    params = params._replace(Mp=jnp.asarray([3.0, jnp.inf, 3.0]))  # the middle one: NaN model
    g = broadcast_tree(tj.PID.default_gains(), n, F64)  # Table 2 PID falls at 3 kg
    cfg = make_config(3.0, 1e-3)
    m, _ = simulate_batch(tj.PID, cfg, g, params, cast_tree(PlantParams(), F64), scen)
    assert bool(m.fell.all())
    assert np.all(np.isfinite(np.asarray(m.rms_tracking_error_m)))
    assert np.all(np.isfinite(np.asarray(m.rms_torque_Nm)))
    assert np.all(np.asarray(m.fell_at_s) < 3.0)
    # the same survivor alone and in a batch with a fallen neighbour gives the same numbers
    gs = broadcast_tree(tj.LQR.default_gains(), n, F64)
    mb, _ = simulate_batch(tj.LQR, cfg, gs, params, cast_tree(PlantParams(), F64), scen)
    assert list(np.asarray(mb.fell)) == [False, True, False]
    assert float(mb.fell_at_s[1]) == pytest.approx(1e-3)  # non-finite after the first step
    one, _ = tj.simulate(tj.LQR, params=PlantParams(Mp=3.0),
                         scenario=jax.tree_util.tree_map(lambda x: x[0], scen), T=3.0)
    np.testing.assert_allclose(float(mb.rms_tracking_error_m[0]), float(one.rms_tracking_error_m),
                               rtol=1e-12)


def test_engine_matches_independent_baseline():
    """The LQR loop against benchmarks/baselines.py, written separately from the model document (docs/model.md)."""
    bl = load_baselines("baselines")
    mps = np.array([3.0, 6.0, 70.0])
    ref = bl.numpy_batch(mps, 8.0, 1e-3, disturbance=0.5, disturbance_start=2.0)
    n = len(mps)
    params = PlantParams(*(jnp.broadcast_to(jnp.asarray(x, F64), (n,)) for x in PlantParams(Mp=mps)))
    scen = broadcast_tree(Scenario(disturbance=0.5, disturbance_start=2.0), n, F64)
    m, _ = simulate_batch(tj.LQR, make_config(8.0, 1e-3), broadcast_tree(tj.LQR.default_gains(), n, F64),
                          params, cast_tree(PlantParams(), F64), scen)
    for name in ("rms_tracking_error_m", "max_abs_theta_deg", "iae_m_s", "ise_m2_s"):
        # two float64 implementations of the same arithmetic, summed in the same order
        np.testing.assert_allclose(np.asarray(getattr(m, name)), ref[name], rtol=1e-10, err_msg=name)
