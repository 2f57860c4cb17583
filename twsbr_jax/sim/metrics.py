"""Per-sample metrics of docs/model.md §8, accumulated inside the scan (constant memory).

Accumulation covers the steps at which the sample is alive at the start of the step; after a
fall the sample is frozen and nothing more is added. Tracking error is taken before each step
(at ``t_k``), the body angle after each step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax.numpy as jnp

from twsbr_jax.core.types import BoolScalar, Scalar

if TYPE_CHECKING:
    from twsbr_jax.sim.requirements import Robustness


class MetricAcc(NamedTuple):
    """Running sums in the scan carry."""

    steps: jnp.ndarray  # steps accumulated [] (not `count`, which would shadow tuple.count)
    sum_e: jnp.ndarray  # sum of the tracking error [m]
    sum_e2: jnp.ndarray  # sum of its square [m^2]
    last_e: jnp.ndarray  # latest tracking error [m]
    max_theta: jnp.ndarray  # max |theta| after a step [rad]
    sum_ct2: jnp.ndarray  # sum of C_theta^2 [N^2 m^2]
    peak_ct: jnp.ndarray  # max |C_theta| [N m]
    sum_w2: jnp.ndarray  # sum of C_l^2 + C_r^2 [N^2 m^2]
    peak_w: jnp.ndarray  # max(|C_l|, |C_r|) [N m]
    tv_ct: jnp.ndarray  # total variation of C_theta [N m]
    prev_ct: jnp.ndarray  # C_theta of the previous step [N m]
    n_saturated: jnp.ndarray  # steps at which a wheel was at its torque limit []


class Metrics(NamedTuple):
    """Final per-sample metrics; the names are the CSV columns. Leaves: scalars for one sample
    (``simulate``), ``(n,)`` for a batch (``simulate_batch``)."""

    rms_tracking_error_m: Scalar
    max_abs_theta_deg: Scalar
    fell: BoolScalar
    fell_at_s: Scalar  # NaN when the sample did not fall
    iae_m_s: Scalar  # sum |e| dt
    ise_m2_s: Scalar  # sum e^2 dt
    rms_torque_Nm: Scalar  # RMS of the wheel torques C_l, C_r (eq. 6)
    peak_torque_Nm: Scalar  # peak |C_l|, |C_r|
    rms_c_theta_Nm: Scalar
    peak_c_theta_Nm: Scalar
    chattering_Nm_per_s: Scalar  # total variation of C_theta per second alive
    final_tracking_error_m: Scalar  # at the last step alive (t_{n-1} for a survivor)
    alive_s: Scalar  # simulated time before the fall (T for a survivor)
    saturated_fraction: Scalar  # share of the alive steps with a wheel at its torque limit
    robustness: Robustness | tuple[()] = ()  # with the program's requirements, else ()


#: The metric columns (``robustness`` has its own, ``requirements.columns``).
METRIC_NAMES: tuple[str, ...] = Metrics._fields[:-1]


def init_acc(dtype) -> MetricAcc:
    z = jnp.zeros((), dtype)
    return MetricAcc(*([z] * len(MetricAcc._fields)))


def update_acc(acc: MetricAcc, alive, first, e, theta_after, c_theta, c_l, c_r,
               saturated=None) -> MetricAcc:
    """One step. ``alive`` gates everything; non-finite inputs are replaced by neutral values so
    a sample that blows up in this step leaves finite sums behind (its fall is flagged apart).
    ``saturated`` (bool, or None without a torque model) counts a wheel at its limit."""

    def fin(x):
        return jnp.where(jnp.abs(x) <= 1e30, x, 0.0)  # also False for NaN

    ct, cl, cr, th = fin(c_theta), fin(c_l), fin(c_r), fin(jnp.abs(theta_after))
    new = MetricAcc(
        steps=acc.steps + 1.0,
        sum_e=acc.sum_e + e,
        sum_e2=acc.sum_e2 + e * e,
        last_e=e,
        max_theta=jnp.maximum(acc.max_theta, th),
        sum_ct2=acc.sum_ct2 + ct * ct,
        peak_ct=jnp.maximum(acc.peak_ct, jnp.abs(ct)),
        sum_w2=acc.sum_w2 + cl * cl + cr * cr,
        peak_w=jnp.maximum(acc.peak_w, jnp.maximum(jnp.abs(cl), jnp.abs(cr))),
        tv_ct=acc.tv_ct + jnp.where(first, 0.0, jnp.abs(ct - acc.prev_ct)),
        prev_ct=ct,
        n_saturated=acc.n_saturated if saturated is None else acc.n_saturated + saturated,
    )
    return MetricAcc(*(jnp.where(alive, a, b) for a, b in zip(new, acc)))


def finalize(acc: MetricAcc, fell, fell_at, dt) -> Metrics:
    n = jnp.maximum(acc.steps, 1.0)
    alive_s = acc.steps * dt
    return Metrics(
        rms_tracking_error_m=jnp.sqrt(acc.sum_e2 / n),
        max_abs_theta_deg=jnp.degrees(acc.max_theta),
        fell=fell,
        fell_at_s=fell_at,
        iae_m_s=acc.sum_e * dt,
        ise_m2_s=acc.sum_e2 * dt,
        rms_torque_Nm=jnp.sqrt(acc.sum_w2 / (2.0 * n)),
        peak_torque_Nm=acc.peak_w,
        rms_c_theta_Nm=jnp.sqrt(acc.sum_ct2 / n),
        peak_c_theta_Nm=acc.peak_ct,
        chattering_Nm_per_s=acc.tv_ct / jnp.maximum(alive_s, dt),
        final_tracking_error_m=acc.last_e,
        alive_s=alive_s,
        saturated_fraction=acc.n_saturated / n,
    )
