"""Physical parameters of the robot (paper Table 1) and the coefficients of its linear model (eq. 7).

Every field is a scalar or an array: a batch of plants is the same pytree with arrays, so any
parameter can be traced and vmapped (docs/model.md §1-2).
"""

from __future__ import annotations

from typing import Generic, NamedTuple

import jax.numpy as jnp

from twsbr_jax.core.types import LeafT, Value


class PlantParams(NamedTuple, Generic[LeafT]):
    """Table 1. Units in comments; defaults are the paper's. Each leaf is a float or a
    ``LeafT``: an array (``PlantParams``, the default), or in a sweep's space also an axis
    (``PlantParams[Leaf]``, ``twsbr_jax.core.types``)."""

    R: float | LeafT = 0.1  # wheel radius [m] (Table 1 says "diameter"; the formulas use a radius, docs/model.md §1)
    L: float | LeafT = 0.3  # distance between the wheels [m]
    d: float | LeafT = 0.45  # axle to body centre of mass [m]
    g: float | LeafT = 9.8  # gravity [m/s^2]
    Mp: float | LeafT = 3.0  # body (pendulum) mass [kg] -- the swept parameter
    Mw: float | LeafT = 0.5  # wheel mass [kg] (M_r in eq. 7)


class Coefficients(NamedTuple):
    """Entries of A and B in eq. 5: v' = A23 th + B2 u, th'' = A43 th + B4 u, phi'' = B6 C_phi."""

    A23: Value  # [m/s^2 per rad]
    A43: Value  # [1/s^2]
    B2: Value  # [m/s^2 per N m]
    B4: Value  # [rad/s^2 per N m]
    B6: Value  # [rad/s^2 per N m]


def paper_coefficients(p: PlantParams) -> Coefficients:
    """Eq. 7 with its auxiliary Q and P, read as in docs/model.md §2."""
    Q = (1.0 / 3.0) * p.Mp * (p.Mp + 6.0 * p.Mw) * p.d / ((p.Mp + 1.5 * p.Mw) * p.R)
    P = 1.0 / p.d + p.Mp / (p.Mp + 1.5 * p.Mw)
    return Coefficients(
        A23=p.g * (1.0 - (4.0 / 3.0) * p.d * p.Mp / Q),
        A43=p.g * p.Mp / Q,
        B2=4.0 * p.d * P / (3.0 * Q) - 1.0 / (p.Mp * p.d),
        B4=-P / Q,
        B6=6.0 / ((9.0 * p.Mw + p.Mp) * p.R * p.L),
    )


def as_params(dtype=None, **overrides) -> PlantParams:
    """Table 1 defaults as arrays of ``dtype``, with ``overrides`` (scalars or arrays)."""
    base = PlantParams()._replace(**overrides)
    return PlantParams(*(jnp.asarray(x, dtype=dtype) for x in base))
