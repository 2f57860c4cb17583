"""A nonlinear plant: the two-wheeled inverted pendulum from its Lagrangian, and linearisation.

Same signature, state and inputs as the paper's plant (``plant.paper_dynamics``); a separate model
of the project, not a change to that one (docs/model.md §2).

Model. Two wheels roll without slipping and without sliding sideways (eqs. 2-3); the body is a
rigid pendulum of mass ``Mp`` pitching about the axle, its centre of mass at ``d`` from the axle
midpoint. Generalized speeds ``(v, theta', phi')``: forward speed of the axle midpoint, pitch rate,
yaw rate. Equations by Kane's method, equivalently Lagrange-d'Alembert with the nonholonomic
constraints (``tests/model/test_nonlinear.py`` checks them against that, built by autodiff from each
body's kinetic energy in world coordinates):

    m_v v' - b cos(th) th''   = -U/R - b sin(th) (th'^2 + phi'^2)
    -b cos(th) v' + I_th th'' = b g sin(th) + K sin(th) cos(th) phi'^2 - U
    J(th) phi''               = (L / 2R) C_phi - 2 K sin(th) cos(th) th' phi' + b sin(th) v phi'

    T = m_v v^2/2 - b cos(th) v th' + I_th th'^2/2 + J(th) phi'^2/2,    V = b g cos(th)

with ``U = C_theta + u_d`` (eq. 6), ``b = Mp d``, ``m_v = Mp + 2 Mw + 2 I_a/R^2``,
``I_th = I_2 + Mp d^2``, ``K = Mp d^2 + I_1 - I_3`` and the yaw inertia, which depends on the tilt,
``J(th) = J_0 + K sin(th)^2``, ``J_0 = I_3 + 2 Mw l^2 + 2 I_d + 2 I_a l^2/R^2``, ``l = L/2``. The
``phi'^2`` terms are centrifugal, the ``th' phi'`` term the Coriolis coupling of a changing yaw
inertia, ``b sin(th) v phi'`` the nonholonomic coupling of forward speed and yaw.

Inertia assumptions (``Inertias``):

* each wheel a uniform disc of mass ``Mw`` and radius ``R``: ``I_a = Mw R^2/2`` about the axle,
  ``I_d = Mw R^2/4`` about a diameter (``Mw`` per wheel, as eq. 7's ``B6`` reads it);
* the body a thin uniform plate of height ``2d`` and width ``L`` in the plane of the axle, centred
  on its centre of mass: ``I_2 = Mp d^2/3`` about the pitch axis (so ``4/3 Mp d^2`` about the axle,
  the rod of eq. 7), ``I_3 = Mp L^2/12`` about its long axis (the ``Mp L^2/12`` of eq. 7's ``B6``),
  ``I_1 = I_2 + I_3`` about the fore-aft axis (perpendicular-axis theorem).

Signs, chosen so that the Jacobian at upright has the signs of the paper's A and B (so that a tilt
feedback pushes the same way on both; position feedback does not, see the end): ``s``, ``v``
forward along the heading ``phi``; ``C_theta > 0`` drives the wheels backward (its reaction pitches
the body forward); ``theta > 0`` is a lean backward, toward ``-s``; ``C_phi = C_l - C_r > 0`` turns
counter-clockwise (``phi'' > 0``). Then ``A23 > 0`` (a backward lean pushes the axle forward: the
reaction of the falling body on the axle), ``A43 > 0``, ``B2 < 0``, ``B4 < 0``, ``B6 > 0``.
Measured with ``theta > 0`` leaning forward instead, a Lagrangian model has ``A23 < 0`` and
``B2 > 0``: with no wheel torque the base moves opposite to the fall.

How its small-angle coefficients compare with eq. 7's, and why position feedback needs opposite
signs on the two models (a real non-minimum-phase zero here, imaginary zeros on eq. 5): see
docs/model.md §10.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.core.types import Value
from twsbr_jax.model.params import Coefficients, PlantParams
from twsbr_jax.model.state import Inputs, RobotState


class Inertias(NamedTuple):
    """Mass properties of the model (module docstring). Units in comments."""

    I_a: Value  # one wheel about the axle [kg m^2]
    I_d: Value  # one wheel about a diameter [kg m^2]
    I_1: Value  # body about its fore-aft axis through the centre of mass [kg m^2]
    I_2: Value  # body about its pitch axis through the centre of mass [kg m^2]
    I_3: Value  # body about its long (axle-to-centre-of-mass) axis [kg m^2]


def inertias(p: PlantParams) -> Inertias:
    """Disc wheels, thin plate body ``2d`` by ``L`` (module docstring)."""
    I_2 = p.Mp * p.d**2 / 3.0
    I_3 = p.Mp * p.L**2 / 12.0
    return Inertias(
        I_a=0.5 * p.Mw * p.R**2,
        I_d=0.25 * p.Mw * p.R**2,
        I_1=I_2 + I_3,
        I_2=I_2,
        I_3=I_3,
    )


class _Lumped(NamedTuple):
    m_v: Value  # forward mass [kg]
    b: Value  # Mp d [kg m]
    I_th: Value  # pitch inertia about the axle [kg m^2]
    K: Value  # tilt dependence of the yaw inertia, J = J_0 + K sin^2 [kg m^2]
    J_0: Value  # yaw inertia upright [kg m^2]


def _lumped(p: PlantParams) -> _Lumped:
    i = inertias(p)
    l = 0.5 * p.L
    return _Lumped(
        m_v=p.Mp + 2.0 * p.Mw + 2.0 * i.I_a / p.R**2,
        b=p.Mp * p.d,
        I_th=i.I_2 + p.Mp * p.d**2,
        K=p.Mp * p.d**2 + i.I_1 - i.I_3,
        # The wheels' spin about the axle turns with the yaw too: 2 I_a (l/R)^2.
        J_0=i.I_3 + 2.0 * p.Mw * l**2 + 2.0 * i.I_d + 2.0 * i.I_a * (l / p.R) ** 2,
    )


def nonlinear_dynamics(state: RobotState, inputs: Inputs, params: PlantParams) -> RobotState:
    """Time derivative of the state (module docstring). Pure; broadcasts over batched leaves."""
    m = _lumped(params)
    U = inputs.c_theta + inputs.u_d
    sn, cs = jnp.sin(state.theta), jnp.cos(state.theta)
    w2 = state.phi_dot**2
    rhs_v = -U / params.R - m.b * sn * (state.theta_dot**2 + w2)
    rhs_th = m.b * params.g * sn + m.K * sn * cs * w2 - U
    # The 2x2 mass matrix [[m_v, -b cos], [-b cos, I_th]] solved in closed form; its determinant
    # is at least m_v I_th - b^2 > 0 (the body's own pitch inertia I_2 > 0).
    det = m.m_v * m.I_th - (m.b * cs) ** 2
    v_dot = (m.I_th * rhs_v + m.b * cs * rhs_th) / det
    theta_ddot = (m.b * cs * rhs_v + m.m_v * rhs_th) / det
    J = m.J_0 + m.K * sn**2
    phi_ddot = (
        0.5 * params.L / params.R * inputs.c_phi
        - 2.0 * m.K * sn * cs * state.theta_dot * state.phi_dot
        + m.b * sn * state.v * state.phi_dot
    ) / J
    return RobotState(
        X=state.v * jnp.cos(state.phi),
        Y=state.v * jnp.sin(state.phi),
        s=state.v,
        v=v_dot,
        theta=state.theta_dot,
        theta_dot=theta_ddot,
        phi=state.phi_dot,
        phi_dot=phi_ddot,
    )


def energy(state: RobotState, params: PlantParams):
    """Kinetic plus potential energy [J] of ``nonlinear_dynamics`` (zero: upright body at rest)."""
    m = _lumped(params)
    sn, cs = jnp.sin(state.theta), jnp.cos(state.theta)
    kinetic = 0.5 * (
        m.m_v * state.v**2
        - 2.0 * m.b * cs * state.v * state.theta_dot
        + m.I_th * state.theta_dot**2
        + (m.J_0 + m.K * sn**2) * state.phi_dot**2
    )
    return kinetic + m.b * params.g * (cs - 1.0)


def small_angle_coefficients(p: PlantParams) -> Coefficients:
    """This model's eq. 5 coefficients at upright rest, in closed form (derived by hand).

    With the plate body and disc wheels, ``m_v I_th - b^2 = Mp d^2 (Mp + 12 Mw) / 3``.
    """
    n = p.Mp + 12.0 * p.Mw
    return Coefficients(
        A23=3.0 * p.Mp * p.g / n,
        A43=3.0 * (p.Mp + 3.0 * p.Mw) * p.g / (p.d * n),
        B2=-(4.0 * p.d + 3.0 * p.R) / (p.R * p.d * n),
        B4=-3.0 * (p.R * (p.Mp + 3.0 * p.Mw) + p.Mp * p.d) / (p.R * p.Mp * p.d**2 * n),
        B6=6.0 * p.L / (p.R * ((p.Mp + 9.0 * p.Mw) * p.L**2 + 6.0 * p.Mw * p.R**2)),
    )


def linearise(dynamics: Callable, params: PlantParams):
    """``(A, B)`` of ``dynamics`` at upright rest by ``jax.jacobian``, shapes (6, 6) and (6, 2).

    ``x = [s, v, theta, theta', phi, phi']``, ``u = [c_theta, c_phi]`` (``u_d = 0``); the planar
    position ``X, Y`` is left out (it enters nothing else). Works for any plant with the
    ``dynamics(state, inputs, params)`` signature; vmap it over batched ``params``.
    """
    # The 0.0 lifts integer parameters to the default float type and keeps float32 as float32.
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(params), 0.0)
    zero = jnp.zeros((), dtype)

    def f(x, u):
        state = RobotState(zero, zero, x[0], x[1], x[2], x[3], x[4], x[5])
        d = dynamics(state, Inputs(u[0], u[1], zero), params)
        return jnp.stack([d.s, d.v, d.theta, d.theta_dot, d.phi, d.phi_dot])

    return jax.jacobian(f, argnums=(0, 1))(jnp.zeros(6, dtype), jnp.zeros(2, dtype))
