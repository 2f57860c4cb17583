"""Three PID loops (paper eq. 20, Table 2; docs/model.md §6.3). The paper does not draw how they
combine; this is the structure used here:

    speed loop    e_v  = v_d - v          u_v  = PID_1(e_v)
    tilt loop     e_th = 0 - theta        u_th = PID_2(e_th)
    heading loop  e_ph = phi_d - phi      u_ph = PID_3(e_ph)

    C_theta = u_v + u_th        C_phi = u_ph

Each ``PID_i(e) = Kp e + Ki integral(e) + Kd D(e)`` (parallel form, error = reference minus
measurement). ``D`` is the filtered derivative of Simulink's PID block, ``N (e - x_f)`` with
``x_f' = N (e - x_f)`` and ``N = 100 1/s`` by default; ``x_f`` starts at ``e(0)`` so the first
step has no derivative kick. The integral of the speed error is the distance error
``s_d - s`` (exact, since ``s_d' = v_d`` and ``s' = v``), so that loop needs no integrator state
of its own; the tilt and heading integrals and the filter states advance by forward Euler at the
control rate (Simulink's discrete default).

With this convention the paper's LQR is a special case (``Ki_1 = -27, Kp_1 = -51, Kp_2 = -334,
Kd_2 = -23, Kp_3 = 10, Kd_3 = 1`` up to the derivative filter), so the paper's negative signs fit
the speed and tilt loops; the paper's gain magnitudes do not stabilise the tilt loop (it needs
``Kp_2 < -A43/|B4|``, about -9.7 at 3 kg) and its heading sign is destabilising (docs/model.md
§6.3; the ``search`` set of ``experiments/pid_gain_search.py`` is one that stabilises).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.control.base import Controller, Observation


class PIDGains(NamedTuple):
    kp: jax.Array  # (3,) proportional gains of (speed, tilt, heading)
    ki: jax.Array  # (3,) integral gains
    kd: jax.Array  # (3,) derivative gains
    n_filter: jax.Array  # derivative filter coefficient N [1/s]


class PIDState(NamedTuple):
    integral: jax.Array  # (2,) integrals of the tilt and heading errors
    filt: jax.Array  # (3,) derivative-filter states


def default_gains() -> PIDGains:
    """Table 2: every loop ``Kp = -2, Ki = -4, Kd = -4``."""
    return PIDGains(
        kp=jnp.asarray([-2.0, -2.0, -2.0]),
        ki=jnp.asarray([-4.0, -4.0, -4.0]),
        kd=jnp.asarray([-4.0, -4.0, -4.0]),
        n_filter=jnp.asarray(100.0),
    )


def errors(obs: Observation):
    x = obs.state
    return jnp.stack([obs.v_d - x.v, -x.theta, obs.phi_d - x.phi])


def init(gains: PIDGains, obs: Observation) -> PIDState:
    e = errors(obs)
    return PIDState(integral=jnp.zeros_like(e[1:]), filt=e)


def output(gains: PIDGains, cstate: PIDState, obs: Observation):
    e = errors(obs)
    integral = jnp.concatenate([(obs.s_d - obs.state.s)[None], cstate.integral])
    u = gains.kp * e + gains.ki * integral + gains.kd * gains.n_filter * (e - cstate.filt)
    return u[0] + u[1], u[2]


def rates(gains: PIDGains, cstate: PIDState, obs: Observation) -> PIDState:
    e = errors(obs)
    return PIDState(integral=e[1:], filt=gains.n_filter * (e - cstate.filt))


PID: Controller[PIDGains] = Controller("pid", init, output, rates, default_gains, reads_linear=False)
