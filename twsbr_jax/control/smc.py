"""Sliding-mode controller, paper eqs. 10-18 (docs/model.md §6.2).

Errors are actual minus desired (eq. 11). With the controller's model ``(A23, A43, B2, B4, B6)``
(eq. 10's ``f1, f2, g1, g2, g3``; ``f3 = 0``) the surfaces of eq. 12 and the control of eq. 18 are
implemented below; the output combination is the sentence after eq. 18, with ``sigma``:
``C_theta = k_v (T_v2 + sigma T_v1)``, ``C_phi = k_w T_w``. ``sigma = -1`` is the paper's printed
``k_v (T_v2 - T_v1)``; linearised at upright it leaves an unstable mode, so the default is
``sigma = +1`` (docs/model.md §6.2, §9). ``sw`` is ``tanh(s / eps)`` (the paper's chattering fix)
or ``sign``: a static choice.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.control.base import Controller, Observation, no_rates, no_state


class SMCGains(NamedTuple):
    c: jax.Array  # (3,) slope constants c1..c3 of the surfaces (eq. 12) [1/s]
    eta: jax.Array  # (3,) switching gains eta1..eta3 (eq. 18) [units of s-dot]
    k_v: jax.Array  # forward/tilt output gain []
    k_w: jax.Array  # yaw output gain []
    eps: jax.Array  # boundary-layer width of tanh(s / eps) [units of s]
    sigma: jax.Array  # +1 (default) or -1 (the paper's printed sign)


def default_gains() -> SMCGains:
    """Table 2's ``c, eta, k_v, k_w``; ``eps`` and ``sigma`` are this project's choices where the
    paper is silent or unstable (docs/model.md §6.2): ``eps = 1`` (the paper gives no width),
    ``sigma = +1`` (the printed ``-1`` leaves an unstable mode)."""
    return SMCGains(
        c=jnp.asarray([1.0, 10.0, 5.0]),  # Table 2
        eta=jnp.asarray([3.5, 11.0, 1.0]),  # Table 2
        k_v=jnp.asarray(50.0),  # Table 2
        k_w=jnp.asarray(1.0),  # Table 2
        eps=jnp.asarray(1.0),  # project choice
        sigma=jnp.asarray(1.0),  # project choice (paper: -1)
    )


def _make_output(switching: str):
    def sw(s, eps):
        return jnp.tanh(s / eps) if switching == "tanh" else jnp.sign(s)

    def output(gains: SMCGains, cstate, obs: Observation):
        x, m = obs.state, obs.model
        c1, c2, c3 = gains.c[0], gains.c[1], gains.c[2]
        e1, e2, e3 = gains.eta[0], gains.eta[1], gains.eta[2]
        ev = x.v - obs.v_d
        ew = x.phi_dot - obs.w_d
        # sliding surfaces, eq. 12
        s1 = c1 * (x.s - obs.s_d) + ev
        s2 = c2 * x.theta + x.theta_dot
        s3 = c3 * (x.phi - obs.phi_d) + ew
        # equivalent control plus switching term, eq. 18 (f3 = 0)
        t_v1 = (obs.v_d_dot - c1 * ev - e1 * sw(s1, gains.eps) - m.A23 * x.theta) / m.B2
        t_v2 = (-c2 * x.theta_dot - e2 * sw(s2, gains.eps) - m.A43 * x.theta) / m.B4
        t_w = (obs.w_d_dot - c3 * ew - e3 * sw(s3, gains.eps)) / m.B6
        # output combination, the text after eq. 18 (sigma = -1 is the printed sign)
        return gains.k_v * (t_v2 + gains.sigma * t_v1), gains.k_w * t_w

    return output


@functools.lru_cache(maxsize=None)
def smc(switching: str = "tanh") -> Controller[SMCGains]:
    """The SMC with ``switching`` in ``{"tanh", "sign"}``; cached so that it is one static object."""
    if switching not in ("tanh", "sign"):
        raise ValueError(f"switching must be 'tanh' or 'sign', got {switching!r}")
    name = "smc" if switching == "tanh" else "smc-sign"
    return Controller(name, no_state, _make_output(switching), no_rates, default_gains, reads_linear=False)


SMC = smc("tanh")
