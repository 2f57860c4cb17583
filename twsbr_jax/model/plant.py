"""The paper's plant (docs/model.md §2): planar kinematics (eq. 4), the linear dynamics of eq. 5
with the coefficients of eq. 7, the wheel torques of eq. 6; and the registry of plants.

The disturbance ``u_d`` enters with ``C_theta`` (eq. 6). The model is linear in ``theta``: that
is the paper's choice, kept here; the nonlinear plant (``nonlinear.py``) is a separate model.
The closed loop integrates this plant with :func:`twsbr_jax.fast.rk4.paper_rk4`, the same RK4
step written out.
"""

from __future__ import annotations

import jax.numpy as jnp

from twsbr_jax.model.nonlinear import nonlinear_dynamics
from twsbr_jax.model.params import Coefficients, PlantParams, paper_coefficients
from twsbr_jax.model.state import Dynamics as Dynamics
from twsbr_jax.model.state import Inputs as Inputs
from twsbr_jax.model.state import RobotState as RobotState
from twsbr_jax.model.state import Scalar as Scalar


def paper_dynamics(state: RobotState, inputs: Inputs, params: PlantParams) -> RobotState:
    """Time derivative of the state (eqs. 4-5). Pure; broadcasts over batched leaves."""
    k: Coefficients = paper_coefficients(params)
    u = inputs.c_theta + inputs.u_d
    return RobotState(
        X=state.v * jnp.cos(state.phi),  # eq. 4
        Y=state.v * jnp.sin(state.phi),
        s=state.v,
        v=k.A23 * state.theta + k.B2 * u,  # eq. 5
        theta=state.theta_dot,
        theta_dot=k.A43 * state.theta + k.B4 * u,
        phi=state.phi_dot,
        phi_dot=k.B6 * inputs.c_phi,
    )


def wheel_torques(inputs: Inputs):
    """Eq. 6: ``(C_l, C_r)`` in N m, the disturbance included as it acts on the wheels."""
    u = inputs.c_theta + inputs.u_d
    return 0.5 * u + 0.5 * inputs.c_phi, 0.5 * u - 0.5 * inputs.c_phi


#: The plants a simulation can run (``SimConfig.plant``).
PLANTS = ("paper", "nonlinear")


def get_plant(name: str) -> Dynamics:
    """The dynamics of plant ``name``: ``"paper"`` (this module) or ``"nonlinear"``."""
    if name == "paper":
        return paper_dynamics
    if name == "nonlinear":
        return nonlinear_dynamics
    raise ValueError(f"unknown plant {name!r}; choose from {', '.join(PLANTS)}")


def check_plant(name: str) -> str:
    """``name`` if it is a plant of :data:`PLANTS`, else a ``ValueError`` that lists them."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; choose from {', '.join(PLANTS)}")
    return name
