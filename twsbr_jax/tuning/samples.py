"""The sampled plants a tuning runs on: body mass and disturbance pulse per sample."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study.axes import Axis, Grid, LogNormal, LogUniform, Normal, TruncNormal, Uniform, parse_axis


def sample_axis(name, spec, positive: bool = False) -> Axis:
    """An axis from its text (or an axis object, checked the same way)."""
    return parse_axis(name, spec, positive=positive)


def _values(ax, n: int, key) -> np.ndarray:
    """``n`` values of ``ax`` for a tuning: a random axis as ``n`` draws from one stream of
    ``key`` (the tuning's own sampling, unchanged since its results were made), a value or grid
    as its points."""
    f64 = jnp.float64
    if isinstance(ax, Uniform):
        return np.asarray(jax.random.uniform(key, (n,), f64, ax.lo, ax.hi), np.float64)
    if isinstance(ax, LogUniform):
        return np.asarray(np.exp(jax.random.uniform(key, (n,), f64, np.log(ax.lo), np.log(ax.hi))),
                          np.float64)
    if isinstance(ax, Normal):
        return np.asarray(ax.mean + ax.std * jax.random.normal(key, (n,), f64), np.float64)
    if isinstance(ax, TruncNormal):
        a, b = (ax.lo - ax.mean) / ax.std, (ax.hi - ax.mean) / ax.std
        return np.asarray(ax.mean + ax.std * jax.random.truncated_normal(key, a, b, (n,), f64),
                          np.float64)
    if isinstance(ax, LogNormal):
        return np.asarray(ax.median * jnp.exp(ax.sigma * jax.random.normal(key, (n,), f64)), np.float64)
    return ax.points()


def _held_out(ax, n: int, key) -> np.ndarray:
    """A grid replaced by a uniform draw over its range: masses that were not tuned on."""
    return np.asarray(jax.random.uniform(key, (n,), jnp.float64, ax.lo, ax.hi))


def draw_samples(mp, disturbance, n: int, key, held_out: bool = False):
    """``n`` (Mp [kg], u_d amplitude [N m]) pairs. A grid or value axis is cycled to length
    ``n``; for the held-out set (``held_out``) a grid is replaced by a uniform draw over its
    range, so the evaluation uses masses that were not tuned on."""
    k_mp, k_ud = jax.random.split(key)
    out = []
    for ax, k in ((mp, k_mp), (disturbance, k_ud)):
        if held_out and isinstance(ax, Grid) and ax.count > 1:
            v = _held_out(ax, n, k)
        else:
            v = np.resize(_values(ax, n, k), n)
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
        if held_out and isinstance(ax, Grid) and ax.count > 1 and not spec.integer:
            v = _held_out(ax, n, k)
        else:
            v = np.resize(_values(ax, n, k), n)
        table[spec.column] = v
    return pd.DataFrame(table)
