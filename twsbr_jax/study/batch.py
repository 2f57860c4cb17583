"""One chunk of a sweep as one batched program: its rows made into pytrees (:func:`chunk_inputs`),
the compiled programs (one per controller, configuration, devices and slots: a new grid or gain set
of the same chunk size reuses them), and the rows back with every metric (:func:`run_chunk`).
What every chunk of a sweep shares is a :class:`ChunkJob`."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from twsbr_jax.control import Controller
from twsbr_jax.control.design import scheduled_gains
from twsbr_jax.control.linear import linear_stability
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree, cast_tree, host_broadcast_tree, is_concrete
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.programs import cached
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.sim.sharding import pad_batch, pool_program
from twsbr_jax.sim.slots import Slots, pool_size
from twsbr_jax.study import uncertainty

#: the linear-stability columns of a sweep's rows (:func:`run_chunk` with ``with_linear``)
LINEAR_COLUMNS = ("max_real_eig_per_s", "stable_linear", "spectral_radius", "stable_digital", "dt_too_coarse")


class ChunkJob(NamedTuple):
    """What every chunk of one sweep shares: the controller and the program's configuration, the
    base gains and the swept gain columns (``names``), the scenario, the uncertainty axes and
    their seed, and the controllers' nominal plant ``model``. ``scheduled`` (LQR only): ``K``
    designed per sample on its true plant (``twsbr_jax.control.design``), times ``k_scale`` where
    that is swept."""

    ctrl: Controller
    config: Any
    gains: Any
    dtype: Any
    scenario: Scenario
    names: dict
    scheduled: bool = False
    axes: Any = ()
    seed: int = 0
    model: PlantParams | None = None


def _apply_gains(base, names, rows: pd.DataFrame, n: int, dtype):
    """``base`` (one sample's gains) for each of the ``n`` rows, with the swept gain columns;
    built on the host (numpy, as :func:`batch_from_rows` does) where the rows and ``base`` are concrete."""
    host = isinstance(rows, pd.DataFrame) and is_concrete(base)
    xp: Any = np if host else jnp
    g = host_broadcast_tree(base, n, dtype) if host else broadcast_tree(base, n, dtype)
    for col, (field, idx) in names.items():
        if col not in rows:
            continue
        v = xp.asarray(uncertainty.column(rows, col), np.dtype(dtype))
        cur: Any = getattr(g, field)
        if col == "k_scale":
            new = cur * v[:, None, None]
        elif idx is None:
            new = v
        elif host:
            new = np.array(cur)
            new[:, idx] = v
        else:
            new = cur.at[:, idx].set(v)
        g = g._replace(**{field: new})
    return g


def _sim_program(controller, config, devices, slots: Slots):
    """The slot program of (controller, config, devices, slots) (``run_slots``: early exit of
    fallen samples, lanes refilled), from the package's one program cache
    (``twsbr_jax.sim.programs``): a new grid or gain set of the same chunk size reuses it."""
    key = ("sim", controller, config, tuple(devices), slots)
    return cached(key, lambda: pool_program(controller, config, list(devices), slots))


def _lin_program(controller, dt: float, plant: str):
    """The eigenvalue program, ``(gains, params, model) -> LinearStability`` vmapped over the
    samples (``model`` shared), cached like the slot program. It reads only the controller, the
    control period and the plant: one program for every horizon, hardware setting and scenario
    of them (their simulations are programs of their own), traced and compiled once. It runs on
    one device: LAPACK's eigenvalue kernel was seen to stall when two host devices called it at
    once."""

    def one(gains, params, model):
        return linear_stability(controller, gains, params, model, dt, plant)

    return cached(("lin", controller, dt, plant), lambda: jax.jit(jax.vmap(one, in_axes=(0, 0, None))))


def batch_from_rows(rows: pd.DataFrame, scenario: Scenario, dtype, axes=(), seed: int = 0):
    """``(params, scenario)`` for each row: its ``Mp_kg`` and ``disturbance_Nm``, and the
    columns of the uncertainty ``axes`` (``_uncertainty.parse_axes``). A waypoint path is shared
    by the rows, not copied per row (``batching.is_shared``)."""
    n = len(rows)
    # on the host (numpy casts and copies: the same values and types, with no eager XLA
    # operation to compile for each new chunk size) where the rows and the scenario are concrete
    host = isinstance(rows, pd.DataFrame) and is_concrete(scenario)
    xp: Any = np if host else jnp
    params = PlantParams(*(xp.broadcast_to(xp.asarray(x).astype(np.dtype(dtype)), (n,))
                           for x in PlantParams(Mp=uncertainty.column(rows, "Mp_kg"))))
    scen = host_broadcast_tree(scenario, n, dtype) if host else broadcast_tree(scenario, n, dtype)
    scen = scen._replace(disturbance=xp.asarray(uncertainty.column(rows, "disturbance_Nm"), np.dtype(dtype)))
    if axes:
        params, scen = uncertainty.apply_rows(axes, rows, params, scen, dtype, seed)
    return params, scen


def chunk_inputs(job: ChunkJob, rows: pd.DataFrame, *, size: int):
    """``(gains, params, scenario, model)`` of a chunk's rows, padded to ``size`` samples, as the
    sweep's programs take them (:func:`run_chunk`, and ``twsbr replay``'s recording run); a
    waypoint path shared by the samples, with no sample axis."""
    config, gains, dtype, scenario, names = job.config, job.gains, job.dtype, job.scenario, job.names
    scheduled, axes, seed, model = job.scheduled, job.axes, job.seed, job.model
    n = len(rows)
    params, scen = batch_from_rows(rows, scenario, dtype, axes, seed)
    g = _apply_gains(gains, names, rows, n, dtype)
    if scheduled:
        K = scheduled_gains(config.plant, params).K.astype(dtype)
        if "k_scale" in rows:
            K = K * jnp.asarray(uncertainty.column(rows, "k_scale"), dtype)[:, None, None]
        g = g._replace(K=K)
    g, params, scen = (pad_batch(t, n, size) for t in (g, params, scen))
    return g, params, scen, cast_tree(PlantParams() if model is None else model, dtype)


def run_chunk(job: ChunkJob, rows: pd.DataFrame, *, chunk: int, devices, with_linear: bool = True,
              slots: Slots = Slots(), metrics: tuple[str, ...] | None = None) -> pd.DataFrame:
    """Simulate one chunk of the table (padded to ``chunk`` samples over ``devices``, or to the
    lanes a smaller chunk runs on: :func:`~twsbr_jax.sim.slots.pool_size`); returns
    its rows with every metric column (``metrics``: only these), the requirements' robustness
    and, ``with_linear``, the linear-stability columns."""
    controller, config = job.ctrl, job.config
    n = len(rows)
    # at least two samples per device: XLA compiles a batch of one as a scalar program whose
    # floating-point contractions differ, and a sample's bits would then depend on the chunking;
    # a pool that fits its lanes fills them (``pool_size``: chunks of 2 to 16 samples are one
    # program, as a search's batches of several sizes are)
    size = pool_size(max(-(-chunk // len(devices)), 2), slots) * len(devices)
    g, params, scen, model = chunk_inputs(job, rows, size=size)
    m = _sim_program(controller, config, devices, slots)(g, params, model, scen)
    lin = _lin_program(controller, config.dt, config.plant)(g, params, model) if with_linear else None
    m, lin = jax.device_get((m, lin))
    cols = {c: rows[c].to_numpy() for c in rows.columns}  # one frame built at the end: no copies
    for k in METRIC_NAMES if metrics is None else metrics:
        cols[k] = np.asarray(getattr(m, k))[:n]
    cols["fell"] = np.asarray(m.fell)[:n].astype(bool)
    if config.requirements:
        rob = m.robustness
        cols["robustness"] = np.asarray(rob.value)[:n]
        for r, v in zip(config.requirements, rob.each):
            cols[r.column] = np.asarray(v)[:n]
    if with_linear:
        cols["max_real_eig_per_s"] = np.asarray(lin.max_real)[:n]
        cols["stable_linear"] = np.asarray(lin.stable_linear)[:n].astype(bool)
        cols["spectral_radius"] = np.asarray(lin.spectral_radius)[:n]
        cols["stable_digital"] = np.asarray(lin.stable_digital)[:n].astype(bool)
        cols["dt_too_coarse"] = cols["stable_linear"] & ~cols["stable_digital"]
    return pd.DataFrame(cols)
