"""Reference trajectory: the figure-eight (lemniscate of Gerono), docs/model.md §3.

``x_d = A sin(Omega t)``, ``y_d = B sin(2 Omega t)``; derivatives are analytic, so autodiff of
:func:`reference` in ``t`` gives exact higher derivatives too (used for the rates of eq. 9).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Figure8(NamedTuple):
    A: float = 2.0  # x amplitude [m]
    B: float = 1.0  # y amplitude [m]
    Omega: float = 2.0 * 3.141592653589793 / 75.0  # [rad/s]: two loops in 150 s


class RefPoint(NamedTuple):
    x: jnp.ndarray  # [m]
    y: jnp.ndarray  # [m]
    xdot: jnp.ndarray  # [m/s]
    ydot: jnp.ndarray  # [m/s]


def reference(traj: Figure8, t) -> RefPoint:
    """Position and velocity of the reference at time ``t`` [s]."""
    w = traj.Omega
    return RefPoint(
        x=traj.A * jnp.sin(w * t),
        y=traj.B * jnp.sin(2.0 * w * t),
        xdot=traj.A * w * jnp.cos(w * t),
        ydot=2.0 * traj.B * w * jnp.cos(2.0 * w * t),
    )


def reference_and_rate(traj: Figure8, t):
    """``(r, r')``: the reference at ``t`` and its exact time derivative (accelerations in
    ``r'.xdot``, ``r'.ydot``), by one forward-mode derivative of :func:`reference`."""
    return jax.jvp(lambda t_: reference(traj, t_), (t,), (jnp.ones_like(t),))


def start_heading(traj: Figure8):
    """``phi0 = atan2(y_d'(0), x_d'(0))``: the start heads along the reference."""
    r = reference(traj, 0.0)
    return jnp.arctan2(r.ydot, r.xdot)
