"""The per-sample cost of tuning and its aggregate over the batch.

**Per-sample cost** (from :class:`~twsbr_jax.sim.metrics.Metrics`; ``T`` the horizon)::

    J = w_track * ISE / T                              mean squared tracking error [m^2]
      + w_tilt  * max|theta|^2                         [rad^2]
      + w_torque * rms(C_l, C_r)^2                     [N^2 m^2]
      + w_chat  * log(1 + chattering / chat_scale)     chattering: total variation of C_theta per s
      + w_fall  * (T - alive_s) / T                    fraction of the horizon lost to a fall
      + w_excess * softplus((max|theta| - theta_soft) / theta_width)

with the weights of :class:`CostWeights`. ``alive_s`` comes from the discrete fall test and has
no gradient; it only makes a fall cost more than any survivor (``w_fall`` exceeds any tracking
cost a sample can accrue per unit of horizon, so falling early never pays). The softplus of the
max-tilt excess is the smooth surrogate: it grows as a sample approaches the fall and carries
the gradient that pushes it back. A fallen sample is frozen with finite values (``rollout.py``),
so its cost and gradient are finite.

**Aggregate** over the batch: ``mean``, or ``cvar:ALPHA``, the mean of the worst
``ceil(ALPHA n)`` sample costs (conditional value at risk).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.sim.metrics import Metrics


class CostWeights(NamedTuple):
    """Weights of the per-sample cost (module docstring)."""

    tracking: float = 1.0  # per m^2 of mean squared tracking error
    tilt: float = 1.0  # per rad^2 of the squared peak body angle (10 deg -> 0.030)
    torque: float = 1e-4  # per N^2 m^2 of squared RMS wheel torque (10 N m -> 0.01)
    chattering: float = 0.01  # times log(1 + chattering / chattering_scale)
    chattering_scale: float = 10.0  # [N m / s]
    fall: float = 10.0  # times the fraction of the horizon lost to a fall
    tilt_excess: float = 1.0  # times softplus((max|theta| - tilt_soft) / tilt_width)
    tilt_soft: float = 30.0  # [deg]
    tilt_width: float = 5.0  # [deg]


def sample_cost(m: Metrics, T: float, w: CostWeights = CostWeights()):
    """Per-sample cost ``J`` of the module docstring; works on scalars or batches."""
    theta = jnp.radians(m.max_abs_theta_deg)
    excess = (m.max_abs_theta_deg - w.tilt_soft) / w.tilt_width
    return (w.tracking * m.ise_m2_s / T
            + w.tilt * theta ** 2
            + w.torque * m.rms_torque_Nm ** 2
            + w.chattering * jnp.log1p(m.chattering_Nm_per_s / w.chattering_scale)
            + w.fall * (T - m.alive_s) / T
            + w.tilt_excess * jax.nn.softplus(excess))


def parse_objective(text) -> tuple[str, float]:
    """``"mean"`` or ``"cvar:ALPHA"`` with ``0 < ALPHA <= 1`` -> ``(kind, alpha)``."""
    t = str(text).strip()
    if t == "mean":
        return "mean", 1.0
    if t.startswith("cvar:"):
        try:
            alpha = float(t[5:])
        except ValueError:
            alpha = math.nan
        if math.isfinite(alpha) and 0.0 < alpha <= 1.0:
            return "cvar", alpha
        raise ValueError(f"objective: ALPHA in {t!r} must be a number in (0, 1]")
    raise ValueError(f"objective must be 'mean' or 'cvar:ALPHA', got {t!r}")


def aggregate(costs, objective: tuple[str, float]):
    """Batch loss from per-sample costs: the mean, or the CVaR (mean of the worst tail)."""
    kind, alpha = objective
    if kind == "mean":
        return jnp.mean(costs)
    k = max(1, int(math.ceil(alpha * costs.shape[0])))
    return jnp.mean(jax.lax.top_k(costs, k)[0])
