"""Nonlinear plant: independent constrained-Lagrangian check, energy, symmetries, linearisation.

Covers: twsbr_jax.core.integrators, twsbr_jax.model.nonlinear, twsbr_jax.model.params,
    twsbr_jax.model.plant, twsbr_jax.model.state
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twsbr_jax.core.integrators import rk4
from twsbr_jax.model.nonlinear import (
    energy,
    inertias,
    linearise,
    nonlinear_dynamics,
    small_angle_coefficients,
)
from twsbr_jax.model.params import PlantParams, as_params, paper_coefficients
from twsbr_jax.model.plant import Inputs, RobotState, paper_dynamics

# Autodiff and hand-derived formulas compute the same float64 expressions in another order.
_RTOL_EXACT = 1e-12
# The 9x9 KKT solve of the constrained check loses a few digits to its conditioning.
_RTOL_KKT = 1e-10
# Energy drift of RK4 over 2 s of a full fall and swing from 0.3 rad (about 26 J change hands
# between potential and kinetic): measured 1.2e-8 J at dt = 1e-3 s, 7.5e-10 J at 5e-4 s.
_ENERGY_DRIFT_J = 2e-9  # at dt = 5e-4 s
_RK4_HALVING_RATIO = 10.0  # drift(dt) / drift(dt/2); fourth order gives 16

_P = as_params()
_ZERO_IN = Inputs(jnp.array(0.0), jnp.array(0.0), jnp.array(0.0))


def _rollout(state, inputs, params, dt, n):
    step = rk4(nonlinear_dynamics, dt)

    def body(x, _):
        x = step(x, inputs, params)
        return x, x

    return jax.lax.scan(body, state, None, length=n)[1]


_rollout_jit = jax.jit(_rollout, static_argnums=(3, 4))


def _state(**kw):
    base = dict(X=0.0, Y=0.0, s=0.0, v=0.0, theta=0.0, theta_dot=0.0, phi=0.0, phi_dot=0.0)
    base.update(kw)
    return RobotState(**{k: jnp.asarray(v, jnp.float64) for k, v in base.items()})


def _constrained_lagrangian_accel(state, inputs, p):
    """(v', theta'', phi'') from Lagrange-d'Alembert on q = (X, Y, phi, theta, psi_l, psi_r).

    Built from the kinetic energy of each body in world coordinates, with the no-slip constraints
    as multipliers: an independent check of the hand-derived equations of motion.
    """
    i = inertias(p)
    l = 0.5 * p.L

    def kinetic(q, qd):
        th = q[3]

        # theta > 0 leans backward (module docstring): CoM at -d sin(th) along the heading.
        def com(q):
            X, Y, phi, th = q[0], q[1], q[2], q[3]
            return jnp.array([X - p.d * jnp.sin(th) * jnp.cos(phi),
                              Y - p.d * jnp.sin(th) * jnp.sin(phi), p.d * jnp.cos(th)])

        def wheel(q, side):
            X, Y, phi = q[0], q[1], q[2]
            return jnp.array([X - side * l * jnp.sin(phi), Y + side * l * jnp.cos(phi)])

        vc = jax.jvp(com, (q,), (qd,))[1]
        vl = jax.jvp(lambda q: wheel(q, 1.0), (q,), (qd,))[1]
        vr = jax.jvp(lambda q: wheel(q, -1.0), (q,), (qd,))[1]
        w = qd[2]
        body = 0.5 * p.Mp * vc @ vc + 0.5 * (
            i.I_1 * (w * jnp.sin(th)) ** 2 + i.I_2 * qd[3] ** 2 + i.I_3 * (w * jnp.cos(th)) ** 2
        )
        wheels = 0.5 * p.Mw * (vl @ vl + vr @ vr) + 0.5 * i.I_a * (qd[4] ** 2 + qd[5] ** 2) \
            + i.I_d * w**2
        return body + wheels

    def potential(q):
        return p.Mp * p.g * p.d * jnp.cos(q[3])

    def constraint(q):
        c, s = jnp.cos(q[2]), jnp.sin(q[2])
        return jnp.array([[-s, c, 0.0, 0.0, 0.0, 0.0],  # no sideways slip (eq. 2)
                          [c, s, -l, 0.0, -p.R, 0.0],  # left wheel rolls (eq. 3)
                          [c, s, l, 0.0, 0.0, -p.R]])  # right wheel rolls

    q = jnp.array([state.X, state.Y, state.phi, state.theta, 0.0, 0.0])
    c, s = jnp.cos(state.phi), jnp.sin(state.phi)
    l_speed = state.v - l * state.phi_dot
    r_speed = state.v + l * state.phi_dot
    qd = jnp.array([state.v * c, state.v * s, state.phi_dot, state.theta_dot,
                    l_speed / p.R, r_speed / p.R])
    # Motor torques C (positive drives the wheel backward) act between wheel and body.
    U = inputs.c_theta + inputs.u_d
    C_l, C_r = 0.5 * U + 0.5 * inputs.c_phi, 0.5 * U - 0.5 * inputs.c_phi
    force = jnp.array([0.0, 0.0, 0.0, -U, -C_l, -C_r])

    M = jax.hessian(kinetic, argnums=1)(q, qd)
    dT_dqd = jax.grad(kinetic, argnums=1)
    rhs = force + jax.grad(kinetic, argnums=0)(q, qd) - jax.grad(potential)(q) \
        - jax.jacfwd(dT_dqd, argnums=0)(q, qd) @ qd
    Aq = constraint(q)
    Adot_qd = jax.jacfwd(lambda q: constraint(q) @ qd)(q) @ qd
    kkt = jnp.block([[M, Aq.T], [Aq, jnp.zeros((3, 3))]])
    qdd = jnp.linalg.solve(kkt, jnp.concatenate([rhs, -Adot_qd]))[:6]
    v_dot = qdd[0] * c + qdd[1] * s  # the sideways term phi' (-Xd s + Yd c) is zero
    return jnp.array([v_dot, qdd[3], qdd[2]])


def test_matches_constrained_lagrangian():
    rng = np.random.default_rng(0)
    check = jax.jit(lambda st, u: (_constrained_lagrangian_accel(st, u, _P),
                                   nonlinear_dynamics(st, u, _P)))
    for _ in range(20):
        x = rng.normal(size=8) * np.array([1, 1, 1, 1, 1.0, 3, 3, 3])
        u = rng.normal(size=3) * 5.0
        st = RobotState(*(jnp.asarray(xi) for xi in x))
        ref, d = check(st, Inputs(*(jnp.asarray(ui) for ui in u)))
        got = np.array([d.v, d.theta_dot, d.phi_dot])
        np.testing.assert_allclose(got, np.asarray(ref), rtol=_RTOL_KKT, atol=_RTOL_KKT)


def test_energy_conserved_without_input():
    x0 = _state(v=0.2, theta=0.3, phi_dot=1.0)
    E0 = float(energy(x0, _P))
    drift = {}
    for dt in (1e-3, 5e-4):
        xs = _rollout_jit(x0, _ZERO_IN, _P, dt, round(2.0 / dt))
        E = np.asarray(jax.vmap(lambda x: energy(x, _P))(xs))
        drift[dt] = np.abs(E - E0).max()
    # The body does fall: the test must have exercised large angles and fast swings.
    assert np.abs(np.asarray(xs.theta)).max() > 2.0
    assert np.abs(np.asarray(xs.theta_dot)).max() > 5.0
    assert np.abs(np.asarray(xs.phi_dot)).max() > 2.0  # the yaw inertia changes with the tilt
    assert drift[5e-4] < _ENERGY_DRIFT_J, drift
    # The drift is integration error, not a modelling one: it falls as dt^4.
    assert drift[1e-3] / drift[5e-4] > _RK4_HALVING_RATIO, drift


def test_energy_rate_equals_input_power():
    # dE/dt = sum of torque x (wheel speed relative to the body), with C > 0 driving backward and
    # wheel speeds (v -/+ l phi')/R: -U (v/R + theta') + C_phi l phi'/R.
    rng = np.random.default_rng(1)
    for _ in range(10):
        st = RobotState(*(jnp.asarray(x) for x in rng.normal(size=8)))
        u = Inputs(*(jnp.asarray(x) for x in rng.normal(size=3)))
        rate = jax.jvp(lambda x: energy(x, _P), (st,), (nonlinear_dynamics(st, u, _P),))[1]
        U = u.c_theta + u.u_d
        power = -U * (st.v / _P.R + st.theta_dot) + u.c_phi * 0.5 * _P.L * st.phi_dot / _P.R
        np.testing.assert_allclose(float(rate), float(power), rtol=1e-12, atol=1e-12)


def _torque_inputs(t_c_theta, t_c_phi):
    return Inputs(jnp.asarray(t_c_theta), jnp.asarray(t_c_phi), jnp.asarray(0.1))


def test_left_right_mirror():
    # Reflect in the vertical plane through the heading: Y, phi, phi' and C_phi change sign.
    x0 = _state(v=0.4, theta=0.2, theta_dot=-0.3, phi=0.0, phi_dot=0.8)
    u = _torque_inputs(0.3, 0.05)
    xs = _rollout_jit(x0, u, _P, 1e-3, 500)
    m0 = x0._replace(Y=-x0.Y, phi=-x0.phi, phi_dot=-x0.phi_dot)
    ms = _rollout_jit(m0, u._replace(c_phi=-u.c_phi), _P, 1e-3, 500)
    sign = RobotState(1, -1, 1, 1, 1, 1, -1, -1)
    for a, b, sgn in zip(xs, ms, sign):
        np.testing.assert_allclose(np.asarray(b), sgn * np.asarray(a), rtol=1e-12, atol=1e-12)


def test_fore_aft_mirror():
    # Reflect in the vertical plane of the axle: s, v, theta, theta', C_theta + u_d change sign,
    # and so does the planar position (the robot retraces its path backward, heading kept).
    x0 = _state(v=0.4, theta=0.2, theta_dot=-0.3, phi=0.3, phi_dot=0.8)
    u = _torque_inputs(0.3, 0.05)
    xs = _rollout_jit(x0, u, _P, 1e-3, 500)
    m0 = x0._replace(s=-x0.s, v=-x0.v, theta=-x0.theta, theta_dot=-x0.theta_dot)
    ms = _rollout_jit(m0, u._replace(c_theta=-u.c_theta, u_d=-u.u_d), _P, 1e-3, 500)
    sign = RobotState(-1, -1, -1, -1, -1, -1, 1, 1)
    for a, b, sgn in zip(xs, ms, sign):
        np.testing.assert_allclose(np.asarray(b), sgn * np.asarray(a), rtol=1e-12, atol=1e-12)


def _coeffs_from(A, B):
    return np.array([A[1, 2], A[3, 2], B[1, 0], B[3, 0], B[5, 1]])


def _structure_ok(A, B):
    # Everything outside the eq. 5 pattern must vanish at upright rest.
    mask_A = np.zeros((6, 6), bool)
    mask_A[[0, 1, 2, 3, 4], [1, 2, 3, 2, 5]] = True
    mask_B = np.zeros((6, 2), bool)
    mask_B[[1, 3, 5], [0, 0, 1]] = True
    assert np.all(A[~mask_A] == 0.0) and np.all(B[~mask_B] == 0.0)
    np.testing.assert_array_equal(A[[0, 2, 4], [1, 3, 5]], 1.0)


@pytest.mark.parametrize("Mp", [1.0, 3.0, 10.0, 50.0])
def test_jacobian_equals_small_angle_coefficients(Mp):
    p = as_params(Mp=Mp)
    A, B = (np.asarray(M) for M in jax.jit(lambda p: linearise(nonlinear_dynamics, p))(p))
    _structure_ok(A, B)
    np.testing.assert_allclose(_coeffs_from(A, B), np.array(small_angle_coefficients(p)),
                               rtol=_RTOL_EXACT)


def test_signs_match_paper():
    # The whole point of the sign conventions: controllers push in the same direction on both.
    np.testing.assert_array_equal(np.sign(np.array(small_angle_coefficients(_P))),
                                  np.sign(np.array(paper_coefficients(_P))))


def test_linearise_paper_plant():
    A, B = (np.asarray(M) for M in linearise(paper_dynamics, _P))
    _structure_ok(A, B)
    # docs/model.md §2, to the digits printed there.
    np.testing.assert_allclose(_coeffs_from(A, B), [7.35, 4.0833, -0.48889, -0.41975, 26.667],
                               rtol=1e-4)
    np.testing.assert_allclose(_coeffs_from(A, B), np.array(paper_coefficients(_P)),
                               rtol=_RTOL_EXACT)


@pytest.mark.parametrize("dynamics", [nonlinear_dynamics, paper_dynamics])
def test_linearise_vmap_over_mp_equals_loop(dynamics):
    Mps = jnp.array([1.0, 3.0, 6.0, 10.0, 50.0])
    lin = jax.jit(lambda p: linearise(dynamics, p))
    batch = as_params(Mp=Mps)
    in_axes = PlantParams(*(0 if f == "Mp" else None for f in PlantParams._fields))
    A, B = jax.vmap(lin, in_axes=(in_axes,))(batch)
    assert A.shape == (5, 6, 6) and B.shape == (5, 6, 2)
    for i, Mp in enumerate(Mps):
        Ai, Bi = lin(as_params(Mp=Mp))
        np.testing.assert_allclose(np.asarray(A[i]), np.asarray(Ai), rtol=_RTOL_EXACT, atol=0)
        np.testing.assert_allclose(np.asarray(B[i]), np.asarray(Bi), rtol=_RTOL_EXACT, atol=0)


def test_linearise_keeps_float32():
    A, B = linearise(nonlinear_dynamics, as_params(dtype=jnp.float32))
    assert A.dtype == jnp.float32 and B.dtype == jnp.float32


def test_model_document_table_and_zeros():
    """The numbers docs/model.md §10.1 states for this model against eq. 7, recomputed: the
    coefficient table (to its printed digits), the zeros of C_theta -> s and the eigenvalue the
    Table 2 LQR leaves on this plant's linearisation."""
    from helpers import ROOT

    from twsbr_jax.control.lqr import PAPER_K

    text = (ROOT / "docs" / "model.md").read_text()
    table = text[text.index("### 10.1"):text.index("## 11.")]
    ours, paper = np.array(small_angle_coefficients(_P)), np.array(paper_coefficients(_P))
    for i, name in enumerate(("A23", "A43", "B2", "B4", "B6")):
        row = next(ln.split() for ln in table.splitlines() if ln.strip().startswith(name + " "))
        nums = [float(x) for x in row if x.lstrip("-").replace(".", "").isdigit()]
        # printed with 5 significant digits, the ratio with 3
        np.testing.assert_allclose(nums[:2], [ours[i], paper[i]], rtol=5e-5, err_msg=name)
        np.testing.assert_allclose(nums[2], ours[i] / paper[i], rtol=5e-3, err_msg=name)

    def zeros_sq(k):
        a23, a43, b2, b4, _ = k
        return -(a23 * b4 - a43 * b2) / b2

    assert zeros_sq(ours) == pytest.approx(3.74 ** 2, rel=2e-3)  # real pair +-3.74 1/s
    assert zeros_sq(paper) == pytest.approx(-(1.49 ** 2), rel=5e-3)  # imaginary pair +-1.49j
    A, B = (np.asarray(M) for M in linearise(nonlinear_dynamics, _P))
    ev = np.linalg.eigvals(A - B @ np.asarray(PAPER_K))
    assert ev.real.max() == pytest.approx(1.29, abs=5e-3)
