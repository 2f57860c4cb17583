"""The state and inputs that every plant shares (docs/model.md §2), and the plants' signature."""

from __future__ import annotations

from typing import Callable, NamedTuple

from twsbr_jax.core.types import Scalar as Scalar  # a scalar for one robot, (N,) for a batch of N
from twsbr_jax.model.params import PlantParams


class RobotState(NamedTuple):
    """What evolves. Shapes: scalars for one robot, ``(N,)`` for a batch."""

    X: Scalar  # axle midpoint, world x [m]
    Y: Scalar  # axle midpoint, world y [m]
    s: Scalar  # travelled distance [m]
    v: Scalar  # forward speed [m/s]
    theta: Scalar  # body tilt from vertical [rad]
    theta_dot: Scalar  # tilt rate [rad/s]
    phi: Scalar  # heading [rad]
    phi_dot: Scalar  # yaw rate [rad/s]


class Inputs(NamedTuple):
    """Held over one control period (zero-order hold)."""

    c_theta: Scalar  # sum of the wheel torques [N m]
    c_phi: Scalar  # difference of the wheel torques [N m]
    u_d: Scalar  # disturbance, added to c_theta (eq. 6) [N m]


#: ``dynamics(state, inputs, params) -> state_dot``: the signature of every plant.
Dynamics = Callable[[RobotState, Inputs, PlantParams], RobotState]
