"""The sampled plants a tuning runs on: body mass and disturbance pulse per sample."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..axes import Axis, parse_axis
from ..params import PlantParams
from ..rollout import Scenario, broadcast_tree


def sample_axis(name, spec, positive: bool = False) -> Axis:
    """An AXIS string (or an already parsed :class:`~twsbr_jax.axes.Axis`)."""
    return spec if isinstance(spec, Axis) else parse_axis(name, spec, positive=positive)


def draw_samples(mp, disturbance, n: int, key, held_out: bool = False):
    """``n`` (Mp [kg], u_d amplitude [N m]) pairs. A grid or value axis is cycled to length
    ``n``; for the held-out set (``held_out``) a grid is replaced by a uniform draw over its
    range, so the evaluation uses masses that were not tuned on."""
    k_mp, k_ud = jax.random.split(key)
    out = []
    for ax, k in ((mp, k_mp), (disturbance, k_ud)):
        if held_out and ax.kind == "grid" and ax.count > 1:
            v = np.asarray(jax.random.uniform(k, (n,), jnp.float64, ax.a, ax.b))
        else:
            v = np.resize(np.asarray(ax.values(n, k), dtype=np.float64), n)
        out.append(v)
    if not np.all(np.isfinite(out[0]) & (out[0] > 0)):
        raise ValueError(f"mp: {mp.text()!r} drew {int(np.sum(~(out[0] > 0)))} non-positive "
                         "mass(es); use loguniform or a smaller spread")
    return out[0], out[1]


def sample_batch(mp, ud, dtype, scenario: Scenario | None = None):
    """Batched ``PlantParams`` and ``Scenario`` for the given masses and pulse amplitudes."""
    n = len(mp)
    base = Scenario() if scenario is None else scenario
    params = broadcast_tree(PlantParams(), n, dtype)._replace(Mp=jnp.asarray(mp, dtype))
    scen = broadcast_tree(base, n, dtype)._replace(disturbance=jnp.asarray(ud, dtype))
    return params, scen


def draw_table(mp, disturbance, axes, n: int, key, held_out: bool = False):
    """The ``n`` plants of a tuning as a sample table (``sample, Mp_kg, disturbance_Nm`` and a
    column per uncertainty axis, ``_uncertainty.parse_axes``): mass and pulse as
    :func:`draw_samples` draws them, each further axis from its own stream of ``key``, cycled or
    (held out) redrawn uniformly over a grid's range as those are; a grid of whole numbers
    (delays) is cycled in both."""
    import pandas as pd

    mp_v, ud_v = draw_samples(mp, disturbance, n, key, held_out)
    table = {"sample": np.arange(n), "Mp_kg": mp_v, "disturbance_Nm": ud_v}
    for j, (spec, ax) in enumerate(axes):
        k = jax.random.fold_in(key, 2 + j)
        if held_out and ax.kind == "grid" and ax.count > 1 and not spec.integer:
            v = np.asarray(jax.random.uniform(k, (n,), jnp.float64, ax.a, ax.b))
        else:
            v = np.resize(np.asarray(ax.values(n, k), dtype=np.float64), n)
        table[spec.column] = v
    return pd.DataFrame(table)
