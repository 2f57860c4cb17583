"""Closed loop linearised at upright by autodiff, and its eigenvalues.

The loop is the regulation problem about the upright rest: references held
(``s_d = phi_d = v_d = w_d = 0`` and their rates zero, i.e. the kinematic controller of eq. 9 is
open), plant state ``z = (s, v, theta, theta', phi, phi')`` plus the controller's internal state.
Two views:

* continuous: ``z' = f(z)`` with the controller acting continuously; ``jax.jacobian`` of ``f``
  at ``z = 0``; stable when every eigenvalue has a negative real part.
* digital: the map of one control period (ZOH inputs, one RK4 step, forward-Euler controller
  state), as in the simulation; stable when every eigenvalue lies inside the unit circle. A loop
  stable in continuous time but not digitally has a pole faster than ``dt`` can follow.

Neutral modes, ``|lambda| < NEUTRAL_TOL`` in continuous time (``|lambda - 1| < NEUTRAL_TOL dt``
digitally), are counted apart and not as unstable: they are integrator states that feed nothing
(a PID loop with ``Ki = 0``) or a line of equilibria (the PID's distance and tilt integrals both
act on ``C_theta``, so a position offset can be held by a tilt-integral offset). They do not grow.

Both take batched parameters and gains under ``jax.vmap``; eigenvalues use ``jnp.linalg.eigvals``
(CPU).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from twsbr_jax.control.base import Controller, Observation
from twsbr_jax.core.integrators import rk4
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import PlantParams, paper_coefficients
from twsbr_jax.model.plant import Inputs, RobotState, get_plant

NEUTRAL_TOL = 1e-8  # [1/s]: far below any physical pole here, far above round-off at 1e-14


class LinearStability(NamedTuple):
    max_real: jnp.ndarray  # largest real part of the non-neutral continuous eigenvalues [1/s]
    stable_linear: jnp.ndarray  # max_real < 0
    spectral_radius: jnp.ndarray  # of the one-period map (digital loop)
    stable_digital: jnp.ndarray  # spectral_radius < 1
    n_neutral: jnp.ndarray  # continuous eigenvalues within NEUTRAL_TOL of zero


def loop_pieces(controller: Controller, gains, params: PlantParams, model: PlantParams, plant: str):
    dyn = get_plant(plant)
    dtype = jnp.result_type(params.Mp)
    z0 = jnp.zeros((), dtype)
    model_k = paper_coefficients(model)
    linear = linearise(dyn, model)

    def robot(x6):
        return RobotState(z0, z0, x6[0], x6[1], x6[2], x6[3], x6[4], x6[5])

    def obs(x6):
        return Observation(robot(x6), z0, z0, z0, z0, z0, z0, model_k, linear, params.Mp)

    c0 = controller.init(gains, obs(jnp.zeros(6, dtype)))
    flat_c0, unravel = ravel_pytree(c0)
    return dyn, dtype, robot, obs, flat_c0, unravel


def _split(z, nc):
    return z[:6], z[6:6 + nc]


def loop_map(controller: Controller, gains, params: PlantParams, model: PlantParams, plant: str,
              dt: float | None):
    """``(F, z0)``: the continuous closed loop ``z' = F(z)`` (``dt is None``) or the one-period
    map ``z_next = F(z)`` of the digital loop, and the upright rest ``z0``. ``F(z, w)`` adds the
    input torques ``w`` to the controller's output (the input of ``interop.closed_loop_ss``)."""
    dyn, dtype, robot, obs, flat_c0, unravel = loop_pieces(controller, gains, params, model, plant)
    nc = flat_c0.shape[0]
    plant_step = None if dt is None else rk4(dyn, dt)

    def F(z, w=None):  # w (2,): torques added to the controller's (C_theta, C_phi), held
        x6, c = _split(z, nc)
        cs = unravel(c)
        o = obs(x6)
        ct, cp = controller.output(gains, cs, o)
        if w is not None:
            ct, cp = ct + w[0], cp + w[1]
        u = Inputs(ct, cp, jnp.zeros((), dtype))
        nx = dyn(robot(x6), u, params) if plant_step is None else plant_step(robot(x6), u, params)
        dc = ravel_pytree(controller.rates(gains, cs, o))[0].reshape(nc)
        return jnp.concatenate([jnp.stack([nx.s, nx.v, nx.theta, nx.theta_dot, nx.phi, nx.phi_dot]),
                                dc if dt is None else c + dt * dc])

    return F, jnp.concatenate([jnp.zeros(6, dtype), flat_c0])


def closed_loop_matrix(controller: Controller, gains, params: PlantParams, model: PlantParams,
                       plant: str = "paper"):
    """Jacobian of the continuous closed loop at upright, shape ``(6 + n_c, 6 + n_c)``."""
    F, z0 = loop_map(controller, gains, params, model, plant, None)
    return jax.jacobian(F)(z0)


def digital_loop_matrix(controller: Controller, gains, params: PlantParams, model: PlantParams,
                        dt: float, plant: str = "paper"):
    """Jacobian of one control period of the digital loop (docs/model.md §5) at upright."""
    F, z0 = loop_map(controller, gains, params, model, plant, dt)
    return jax.jacobian(F)(z0)


def linear_stability(controller: Controller, gains, params: PlantParams, model: PlantParams,
                     dt: float, plant: str = "paper") -> LinearStability:
    """Eigenvalue summary of both views for one sample (vmap it for a batch)."""
    ev_c = jnp.linalg.eigvals(closed_loop_matrix(controller, gains, params, model, plant))
    ev_d = jnp.linalg.eigvals(digital_loop_matrix(controller, gains, params, model, dt, plant))
    neutral_c = jnp.abs(ev_c) < NEUTRAL_TOL
    neutral_d = jnp.abs(ev_d - 1.0) < NEUTRAL_TOL * dt
    max_real = jnp.max(jnp.where(neutral_c, -jnp.inf, ev_c.real))
    rho = jnp.max(jnp.where(neutral_d, 0.0, jnp.abs(ev_d)))
    return LinearStability(max_real, max_real < 0.0, rho, rho < 1.0, jnp.sum(neutral_c))
