"""LQR gains designed from weights (paper eqs. 21-22) on either plant, and three ways to use them.

``lqr_design(plant, params, Q, R)`` solves the CARE on ``linearise(get_plant(plant), params)``,
the Jacobian at upright rest of the plant the simulation runs (``"paper"``: eq. 5 with eq. 7's
coefficients; ``"nonlinear"``: the Lagrangian model of ``nonlinear.py``). ``x = [s, v, theta,
theta', phi, phi']`` and ``u = [C_theta, C_phi]`` are ordered as the LQR controller's error vector
``e`` and output, so the gain is used as ``u = -K e`` unchanged. Pure JAX: it jits (``plant`` is
static), vmaps over batched ``params`` and is differentiable in ``params``, ``Q`` and ``R``
(implicit derivatives of the Riccati solution, ``riccati.py``).

The three LQR options (``LQR_OPTIONS``, built by ``option_gains``):

* ``"paper"``: Table 2's ``K`` (designed by the paper on eq. 7's model; it does not stabilise the
  nonlinear plant's linearisation, see ``nonlinear.py``);
* ``"nominal"``: one ``K`` designed on the nominal (Table 1, ``Mp = 3 kg``) model of the plant in
  use -- what a real controller would carry (docs/model.md §5: the controller's model is nominal);
* ``"scheduled"``: ``K(Mp)`` designed per sampled plant from its true parameters, one vmapped
  Riccati solve for the whole batch -- an oracle gain schedule, the best a fixed-structure LQR can
  do when the mass is known.

Default weights, Bryson's rule (``Q_ii = 1 / x_max_i^2``, ``R_jj = 1 / u_max_j^2``) with the
acceptable excursions of ``DEFAULT_X_MAX`` and ``DEFAULT_U_MAX``: 5 cm of distance error (the
tracking accuracy wanted), 0.2 m/s of speed error (about the reference's own speed), 0.05 rad
(2.9 deg) of tilt, 0.5 rad/s of tilt rate, 0.1 rad of heading error, 1 rad/s of yaw-rate error;
5 N m of ``C_theta``, 1 N m of ``C_phi``. So ``Q = diag(400, 25, 400, 4, 100, 1)``,
``R = diag(0.04, 1)``, the same for both plants. The gains they give and how far in ``Mp`` each
design holds are results: docs/nonlinear.md
(``experiments/nonlinear_comparison.py`` writes the nominal gains to ``results/nonlinear/``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from twsbr_jax.control.lqr import LQRGains, default_gains
from twsbr_jax.control.riccati import lqr_gain
from twsbr_jax.core import validate
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import get_plant

# Bryson's rule: acceptable excursion of each state and input (see the module docstring).
DEFAULT_X_MAX = (0.05, 0.2, 0.05, 0.5, 0.1, 1.0)  # [m, m/s, rad, rad/s, rad, rad/s]
DEFAULT_U_MAX = (5.0, 1.0)  # [N m]: C_theta, C_phi

LQR_OPTIONS = ("paper", "nominal", "scheduled")


def bryson_weights(x_max=DEFAULT_X_MAX, u_max=DEFAULT_U_MAX, dtype=None):
    """``(Q, R)``: diagonal weights ``1 / x_max^2`` (6, 6) and ``1 / u_max^2`` (2, 2)."""
    x = jnp.asarray(x_max, dtype)
    u = jnp.asarray(u_max, dtype)
    return jnp.diag(1.0 / x**2), jnp.diag(1.0 / u**2)


def _weights(Q, R, dtype):
    dq, dr = bryson_weights(dtype=dtype)
    Q = dq if Q is None else jnp.asarray(Q, dtype)
    R = dr if R is None else jnp.asarray(R, dtype)
    return Q, R


def lqr_design(plant: str, params: PlantParams, Q=None, R=None) -> LQRGains:
    """LQR gain ``K`` (2, 6) for ``u = -K e`` on ``plant`` linearised at ``params``.

    ``Q`` (6, 6) and ``R`` (2, 2) default to ``bryson_weights()``. Scalar ``params`` give one
    gain; vmap over batched ``params`` (or use :func:`scheduled_gains`). Un-jitted: jit it with
    ``plant`` static. No check that the loop is stable (the CARE needs ``(A, B)`` stabilisable;
    both plants are at every mass tested, 1 to 200 kg, ``tests/control/test_design.py``).
    """
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(params), 0.0)
    Q, R = _weights(Q, R, dtype)
    A, B = linearise(get_plant(plant), params)
    return LQRGains(K=lqr_gain(A, B, Q, R))


@functools.partial(jax.jit, static_argnames=("plant",))
def scheduled_gains(plant: str, params_batch: PlantParams, Q=None, R=None) -> LQRGains:
    """One designed ``K`` per sample (``"scheduled"``): ``params_batch`` has a leading sample axis
    on every leaf (as ``simulate_batch`` takes it);
    returns ``LQRGains`` with ``K`` of shape (n, 2, 6). One compiled program (vmapped CARE)."""
    return jax.vmap(lambda p: lqr_design(plant, p, Q, R))(params_batch)


def nominal_gains(plant: str, Q=None, R=None, nominal: PlantParams | None = None,
                  dtype=jnp.float64) -> LQRGains:
    """``K`` designed once on the nominal model (Table 1, ``Mp = 3 kg`` unless ``nominal``)."""
    dtype = validate.dtype(dtype)
    nominal = PlantParams() if nominal is None else nominal
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), nominal)
    return nominal_jit(plant, p, Q, R)


nominal_jit = jax.jit(lqr_design, static_argnames=("plant",))


def option_gains(option: str, plant: str, params_batch: PlantParams, Q=None, R=None,
                 nominal: PlantParams | None = None) -> LQRGains:
    """Gains of one of ``LQR_OPTIONS`` for every sample of ``params_batch`` (leading axis n):
    ``K`` of shape (n, 2, 6), ready for ``simulate_batch`` with ``controller = LQR``."""
    n = jax.tree_util.tree_leaves(params_batch)[0].shape[0]
    dtype = jnp.result_type(params_batch.Mp)
    if option == "paper":
        K = jnp.asarray(default_gains().K, dtype)
    elif option == "nominal":
        K = nominal_gains(plant, Q, R, nominal, dtype).K
    elif option == "scheduled":
        return scheduled_gains(plant, params_batch, Q, R)
    else:
        raise ValueError(f"unknown LQR option {option!r}; choose from {', '.join(LQR_OPTIONS)}")
    return LQRGains(K=jnp.broadcast_to(K, (n,) + K.shape))
