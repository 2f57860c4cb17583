"""The paper plant's RK4 step in closed form (what it gained: benchmarks/README.md, row 6).

Equal to ``integrators.rk4(plant.paper_dynamics, dt)`` to round-off (``tests/fast/test_fastpath.py``).
"""

from __future__ import annotations

import jax.numpy as jnp

from twsbr_jax.core.trig import sincos
from twsbr_jax.model.params import PlantParams, paper_coefficients
from twsbr_jax.model.plant import Inputs, RobotState


def paper_rk4(dt: float):
    """``integrators.rk4(paper_dynamics, dt)`` for this plant in closed form (equal to round-off).

    Over one step the inputs are held, so apart from ``X``/``Y`` the plant is a linear
    time-invariant system, and RK4 applied to one is exactly its fourth-order Taylor polynomial
    ``sum_j (h^j / j!) z^(j)`` (``z`` the state with the held input appended). Written out with
    ``lambda = A23 theta + B2 u`` and ``kappa = A43 theta + B4 u`` (the first stage's slopes),
    every further coefficient is a per-sample constant that XLA hoists out of the time loop: about
    45 operations per step instead of the ~105 of the stage-by-stage form. Each new value is the
    old one plus one grouped increment, so the large accumulators (``s``, ``X``, ``Y``, ``phi``)
    are rounded once per step, as in the stage form (adding the increment's terms one by one made
    float32's error much larger). ``X``/``Y`` need the four stage speeds and headings, which are
    the same linear combinations (``p4`` is the new heading). The sin/cos of the first heading is
    shared with the kinematic controller, those of the three later stage headings are one call on
    the three stacked. Same signature as the generic stepper.
    """
    h, h2, h6 = dt, 0.5 * dt, dt / 6.0
    hh, h3, h4 = dt * dt, dt ** 3, dt ** 4

    def step(state: RobotState, inputs: Inputs, params: PlantParams) -> RobotState:
        k = paper_coefficients(params)
        A, B, al, be = k.A23, k.B2, k.A43, k.B4
        u = inputs.c_theta + inputs.u_d
        a = k.B6 * inputs.c_phi
        v, th, w, p, q = state.v, state.theta, state.theta_dot, state.phi, state.phi_dot
        lam, kap = A * th + B * u, al * th + be * u
        c_tw = h + (h3 / 6.0) * al          # theta' <- omega, omega' <- kappa
        c_tk = 0.5 * hh + (h4 / 24.0) * al  # theta' <- kappa
        c_ww = (0.5 * hh) * al + (h4 / 24.0) * (al * al)
        v2 = v + h2 * lam
        v3 = v2 + (0.25 * hh) * A * w
        v4 = v + (h * lam + ((0.5 * hh) * w + (0.25 * h3) * kap) * A)
        p2 = p + h2 * q
        p3 = p2 + (0.25 * hh) * a
        p4 = p + (h * q + (0.5 * hh) * a)
        s1, c1 = sincos(p)  # shared with the kinematic controller's (one computation after CSE)
        sn, cs = sincos(jnp.stack([p2, p3, p4]))
        return RobotState(
            X=state.X + h6 * (v * c1 + 2.0 * (v2 * cs[0] + v3 * cs[1]) + v4 * cs[2]),
            Y=state.Y + h6 * (v * s1 + 2.0 * (v2 * sn[0] + v3 * sn[1]) + v4 * sn[2]),
            s=state.s + (h * v + (0.5 * hh) * lam + ((h3 / 6.0) * w + (h4 / 24.0) * kap) * A),
            v=v + (h * lam + (c_tk * w + (h3 / 6.0) * kap) * A),
            theta=th + (c_tw * w + c_tk * kap),
            theta_dot=w + (c_tw * kap + c_ww * w),
            phi=p4,
            phi_dot=q + h * a,
        )

    return step
