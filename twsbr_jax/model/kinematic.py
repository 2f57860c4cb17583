"""Kinematic controller (paper eq. 9), read as in docs/model.md §4.

The tracked point is ``h = (X + a cos phi, Y + a sin phi)`` ahead of the axle; the paper writes
``d`` for this offset, which collides with the body's CoM distance, so here it is its own
parameter ``a`` (default 0.45 m).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.core.trig import sincos
from twsbr_jax.core.types import Value
from twsbr_jax.model.reference import RefPoint


class KinematicGains(NamedTuple):
    """Table 2 defaults."""

    kx: Value = 4.0  # [1/s]
    ky: Value = 4.0  # [1/s]
    lx: Value = 0.025  # saturation of the x correction [m/s]
    ly: Value = 0.025  # saturation of the y correction [m/s]
    a: Value = 0.45  # offset of the tracked point ahead of the axle [m]


def tracked_point(X, Y, phi, a):
    """``h`` of docs/model.md §4 [m]."""
    s, c = sincos(phi)
    return X + a * c, Y + a * s


def tracking_error(r: RefPoint, X, Y, phi, a):
    """``|(x_d, y_d) - h|`` [m], the quantity of the tracking metrics (docs/model.md §8)."""
    hx, hy = tracked_point(X, Y, phi, a)
    ex, ey = r.x - hx, r.y - hy
    # not jnp.hypot: its overflow guards cost a division and five selects per sample and step,
    # and the squares are summed into the metrics anyway (the state is bounded far below 1e19)
    return jnp.sqrt(ex * ex + ey * ey)


def kinematic_law(gains: KinematicGains, r: RefPoint, X, Y, phi):
    """Eq. 9: desired forward speed ``v_d`` [m/s] and yaw rate ``w_d`` [rad/s]."""
    hx, hy = tracked_point(X, Y, phi, gains.a)
    # the gain ratios are loop-invariant (XLA hoists them out of the time loop): a multiply per
    # step instead of a division, equal to round-off
    ux = r.xdot + gains.lx * jnp.tanh((gains.kx / gains.lx) * (r.x - hx))
    uy = r.ydot + gains.ly * jnp.tanh((gains.ky / gains.ly) * (r.y - hy))
    s, c = sincos(phi)
    return c * ux + s * uy, (-s * ux + c * uy) * (1.0 / gains.a)


def kinematic_law_and_rate(gains: KinematicGains, r: RefPoint, r_rate: RefPoint, X, Y, phi, v, phi_dot):
    """``(v_d, w_d), (v_d', w_d')``: eq. 9 and its exact time derivative along the motion.

    The rate is the chain rule (one ``jax.jvp``): the reference moves with ``r_rate`` and the
    robot with ``(v cos phi, v sin phi, phi_dot)``. Only measured kinematics enter, no plant
    model (docs/model.md §4 prefers exact derivatives to a finite difference).
    """
    f = lambda r_, X_, Y_, phi_: kinematic_law(gains, r_, X_, Y_, phi_)
    s, c = sincos(phi)
    return jax.jvp(f, (r, X, Y, phi), (r_rate, v * c, v * s, phi_dot))
