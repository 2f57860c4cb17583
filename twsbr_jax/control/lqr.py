"""LQR state feedback (docs/model.md §6.1) with the paper's gain (Table 2).

``[C_theta, C_phi] = -K e`` with ``e = [s - s_d, v - v_d, theta, theta_dot, phi - phi_d,
phi_dot - w_d]``. A gain designed from weights (eqs. 21-22, ``design.py``) is just another ``K``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.control.base import Controller, Observation, no_rates, no_state
from twsbr_jax.fast.loop import lqr_output

#: Table 2's gain, rows ``C_theta`` and ``C_phi``, columns the entries of ``e``.
PAPER_K = ((-27.0, -51.0, -334.0, -23.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 10.0, 1.0))


class LQRGains(NamedTuple):
    K: jax.Array  # (2, 6) [N m per unit of each error]


def default_gains() -> LQRGains:
    return LQRGains(K=jnp.asarray(PAPER_K))


def error_vector(obs: Observation) -> jax.Array:
    """``e`` (6,): distance, speed, tilt, tilt rate, heading and yaw-rate errors."""
    x = obs.state
    return jnp.stack(
        [x.s - obs.s_d, x.v - obs.v_d, x.theta, x.theta_dot, x.phi - obs.phi_d, x.phi_dot - obs.w_d]
    )


def output(gains: LQRGains, cstate, obs: Observation):
    """``(C_theta, C_phi) = -K e`` [N m]."""
    u = -gains.K @ error_vector(obs)
    return u[0], u[1]


# The controller runs the same product written out as sums (``_fast.loop.lqr_output``, faster
# under vmap; equal to ``output`` to round-off, tests/fast/test_fastpath.py).
LQR: Controller[LQRGains] = Controller("lqr", no_state, lqr_output, no_rates, default_gains,
                                    reads_linear=False)
