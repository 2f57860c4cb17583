"""Fixed-step integrators as higher-order functions (trajax style).

``dynamics(state, inputs, params) -> state_dot`` over any pytree state; the returned stepper has
the same signature and advances one period with the inputs held (docs/model.md §5).
"""

from __future__ import annotations

from typing import Callable

import jax


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4(dynamics: Callable, dt: float) -> Callable:
    """Classical fourth-order Runge-Kutta step of length ``dt`` with ``inputs`` held."""

    def step(state, inputs, params):
        k1 = dynamics(state, inputs, params)
        k2 = dynamics(_axpy(0.5 * dt, k1, state), inputs, params)
        k3 = dynamics(_axpy(0.5 * dt, k2, state), inputs, params)
        k4 = dynamics(_axpy(dt, k3, state), inputs, params)
        return jax.tree_util.tree_map(
            lambda x, a, b, c, d: x + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d), state, k1, k2, k3, k4
        )

    return step
