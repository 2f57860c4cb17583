"""The LQR tuned by its design weights: ``lqr-design`` (docs/tuning.md, "LQR by its weights").

Its gains are the diagonals of the LQR's weights, ``Q = diag(q)`` (6,) on the error vector
``e = [s - s_d, v - v_d, theta, theta_dot, phi - phi_d, phi_dot - w_d]`` and ``R = diag(r)`` (2,)
on ``[C_theta, C_phi]`` (paper eqs. 21-22). Once per rollout, in ``init``, the controller solves
the CARE (``riccati.lqr_gain``) on the plant in use linearised at upright rest on the controller's
nominal model (``Observation.linear``: the same ``(A, B)`` as ``design.nominal_gains``, the
``--gains nominal`` design of the plain ``lqr``) and keeps ``K`` as its internal state (rates
zero: it does not change during the rollout); each period it applies ``u = -K e`` as the plain
LQR does. The Riccati solution has an implicit derivative, so the gradient of a rollout with
respect to ``q, r`` is exact, in forward and in reverse mode. The solve calls no LAPACK kernel
(``lapack=False``, Gaussian elimination in plain XLA operations): inside the slot program that
two host devices run at once a LAPACK kernel stalled; its ``K`` equals the LAPACK design's to
round-off.

The default weights are Bryson's (``design.bryson_weights``): with them ``K`` is the ``nominal``
design. Table 2's ``K`` is not of this form (no known weights give it). ``K`` being internal state,
the linearised closed loop (``linear.py``) counts its 12 entries as neutral modes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.control.base import Controller, Observation
from twsbr_jax.control.design import DEFAULT_U_MAX, DEFAULT_X_MAX
from twsbr_jax.control.lqr import LQRGains
from twsbr_jax.control.riccati import lqr_gain
from twsbr_jax.fast.loop import lqr_output
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import get_plant


class LQRWeights(NamedTuple):
    q: jax.Array  # (6,) diagonal of Q, per squared unit of each entry of e (positive)
    r: jax.Array  # (2,) diagonal of R [1/(N m)^2] on C_theta, C_phi (positive)


def default_gains() -> LQRWeights:
    """Bryson's rule, ``1 / x_max^2`` and ``1 / u_max^2`` (``design.bryson_weights``)."""
    return LQRWeights(q=1.0 / jnp.asarray(DEFAULT_X_MAX) ** 2, r=1.0 / jnp.asarray(DEFAULT_U_MAX) ** 2)


def designed_gain(gains: LQRWeights, obs: Observation) -> LQRGains:
    """``K`` (2, 6) of the weights on the observation's nominal linearisation ``(A, B)``."""
    A, B = obs.linear
    # no LAPACK call: the simulation program runs on two host devices at once (riccati.py)
    return LQRGains(K=lqr_gain(A, B, jnp.diag(gains.q), jnp.diag(gains.r), lapack=False))


def weights_gain(gains: LQRWeights, plant: str = "paper", model: PlantParams | None = None) -> LQRGains:
    """The ``K`` that ``lqr-design`` with weights ``gains`` designs on the nominal ``model``
    (Table 1 unless given) of ``plant``: the same solve as :func:`designed_gain` in a rollout,
    so a plain ``lqr`` with this ``K`` runs the same loop without the model (the way a design
    tuned on another nominal model is stored: ``save_gains(path, "lqr", name, K)``)."""
    model = PlantParams() if model is None else model
    A, B = linearise(get_plant(plant), jax.tree_util.tree_map(jnp.asarray, model))
    return LQRGains(K=lqr_gain(A, B, jnp.diag(jnp.asarray(gains.q)), jnp.diag(jnp.asarray(gains.r)), lapack=False))


def output(gains: LQRWeights, cstate: LQRGains, obs: Observation):
    """``-K e`` with the ``K`` designed at the start (the plain LQR's sums)."""
    return lqr_output(cstate, (), obs)


def rates(gains: LQRWeights, cstate: LQRGains, obs: Observation) -> LQRGains:
    return LQRGains(K=jnp.zeros_like(cstate.K))


LQR_DESIGN: Controller[LQRWeights] = Controller("lqr-design", designed_gain, output, rates, default_gains)
