"""Sharding the sample axis over the local JAX devices.

On a CPU the ``twsbr`` CLI starts JAX with one host device per core
(``--xla_force_host_platform_device_count``), so a batch is split across the cores; on GPUs the
same code splits it across the GPUs. Samples are independent, so each device runs the whole
per-sample program on its own shard with no communication: the vmapped function is wrapped in
``jax.shard_map`` over a 1-D mesh named ``sample`` (:func:`over_samples`, the one place it is).
(Leaving the partitioning to ``jit`` instead lets XLA insert collectives around
non-partitionable calls such as the eigenvalue solver, which can stall host devices that share
two cores.) After ``jax.distributed.initialize()`` the same
code sees every host's devices through ``jax.devices()``; see docs/scaling-out.md.
"""

from __future__ import annotations

import contextvars
import functools
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from twsbr_jax.core import validate
from twsbr_jax.sim.batching import map_samples, sample_axes
from twsbr_jax.sim.programs import cached
from twsbr_jax.sim.rollout import rollout
from twsbr_jax.sim.slots import Slots, run_slots

SAMPLE = PartitionSpec("sample")
SHARED = PartitionSpec()


#: the environment variable naming how many local devices a computation uses when none are named
DEVICES_ENV = "TWSBR_DEVICES"


def local_devices(n: int | None = None):
    """The first ``n`` local devices; ``n`` None: ``TWSBR_DEVICES`` of them where that variable is
    set (e.g. one device per process where several processes share the cores: each program is
    then compiled for one device, not once per device), else all of them."""
    devs = jax.local_devices()
    if n is None:
        env = os.environ.get(DEVICES_ENV, "").strip()
        if not env:
            return devs
        try:
            return local_devices(validate.integer("devices", env, minimum=1))
        except ValueError as e:
            raise ValueError(f"{DEVICES_ENV}={env!r}: {e}") from None

    k = validate.integer("devices", n, minimum=1)
    if k > len(devs):
        raise ValueError(f"devices must be between 1 and {len(devs)} here, got {n!r}")
    return devs[:k]


def pad_batch(tree, n: int, multiple: int):
    """Pad the leading axis of every leaf to a multiple of ``multiple`` by repeating the last
    sample (padding rows are valid samples, computed and then dropped); a shared node
    (``batching.is_shared``: a waypoint path) has no sample axis and is kept as it is."""
    m = -(-n // multiple) * multiple
    if m == n:
        return tree
    return map_samples(lambda x: _pad_leaf(x, m - n), tree)


def _pad_leaf(x, k: int):
    """``x`` with its last sample repeated ``k`` times. A concrete array of a definite type is
    padded on the host (numpy: the same values, where each ``jnp`` operation on a new shape would
    compile a program of its own, three a leaf); a traced or weakly typed one by ``jnp``, which
    keeps its type."""
    if isinstance(x, (np.ndarray, jax.Array)) and not isinstance(x, jax.core.Tracer) \
            and not getattr(x, "weak_type", False):
        a = np.asarray(x)
        return np.concatenate([a, np.repeat(a[-1:], k, axis=0)])
    return jnp.concatenate([x, jnp.repeat(x[-1:], k, axis=0)])


def sample_mesh(devices) -> Mesh:
    """The 1-D mesh of ``devices`` whose one axis, ``sample``, the batches are split along."""
    return Mesh(np.asarray(devices), ("sample",))


def over_samples(f: Callable, devices: Sequence | None, in_specs: Any, out_specs: Any = SAMPLE) -> Callable:
    """``f`` split over ``devices`` along the sample axis: ``jax.shard_map`` over
    :func:`sample_mesh` with ``in_specs`` and ``out_specs`` (``SAMPLE``: split, ``SHARED``: whole
    on every device; :func:`sample_specs` of a scenario), each device running ``f`` on its own
    shard with no communication (``check_vma`` off); ``f`` itself on one device (or ``None``).
    Called where ``f`` is traced, since the specs follow the traced arguments' trees."""
    if devices is None or len(devices) <= 1:
        return f
    return jax.shard_map(f, mesh=sample_mesh(devices), in_specs=in_specs, out_specs=out_specs,
                         check_vma=False)


def shard_batch(tree, devices):
    """``tree`` on ``devices``, its sample axis split over them; a shared node (a waypoint path)
    replicated on each."""
    mesh = sample_mesh(devices)
    return jax.device_put(tree, sample_axes(tree, NamedSharding(mesh, SAMPLE), NamedSharding(mesh, SHARED)))


def replicate(tree, devices):
    """``tree`` on ``devices``, whole on each (as a program split by :func:`over_samples` returns
    its ``SHARED`` outputs)."""
    return jax.device_put(tree, NamedSharding(sample_mesh(devices), SHARED))


def sample_specs(tree):
    """``shard_map``'s ``in_specs`` for ``tree``: its sample axis split (``SAMPLE``), a shared
    node (a waypoint path) whole on every device (``SHARED``)."""
    return sample_axes(tree, SAMPLE, SHARED)


def batched_program(one, devices):
    """``jit`` of ``vmap(one)`` over ``(gains, params, model, scenario)`` (``model`` shared),
    split over ``devices`` (:func:`over_samples`). A shared node of the scenario
    (``batching.is_shared``: a waypoint path) enters unbatched and whole on each device."""

    def f(g, p, m, s):
        v = jax.vmap(one, in_axes=(0, 0, None, sample_axes(s)))
        return over_samples(v, devices, (SAMPLE, SAMPLE, SHARED, sample_specs(s)))(g, p, m, s)

    return jax.jit(f)


def pool_program(controller, config, devices, slots: Slots):
    """``jit`` of :func:`~twsbr_jax.sim.slots.run_slots` over ``(gains, params, model, scenario)``
    (``model`` shared): each device runs its share of the pool on its own ``slots.slots`` lanes,
    with early exit and refill. With several devices the pool is cut into equal contiguous
    shares (its size a multiple of the devices) and each device runs the *one-device* program on
    its share, each from its own thread so the devices compute at once; not ``shard_map``,
    whose SPMD-partitioned program XLA fuses otherwise than the one-device program, so that a
    noisy SMC sample moved by ~1e-15 between one and two devices (a one-device Dask worker
    against the two-device in-process run: docs/scaling-out.md)."""
    one = jax.jit(lambda g, p, m, s: run_slots(controller, config, g, p, m, s, slots))
    if len(devices) == 1:
        return one
    devices = list(devices)

    def share(j, d, g, p, m, s, w):  # a shared path (batching.is_shared) whole to every device
        part = map_samples(lambda x: np.asarray(x)[j * w:(j + 1) * w], (g, p, s))
        part, md = jax.device_put((part, m), d)
        return jax.device_get(one(part[0], part[1], md, part[2]))

    def run(g, p, m, s):
        n = jax.tree_util.tree_leaves(p)[0].shape[0]
        k = len(devices)
        if n % k:
            raise ValueError(f"a pool of {n} samples does not split over {k} devices")
        # one thread per device: XLA:CPU runs a call on the calling thread, so calls dispatched
        # from one thread ran one device after the other (measured: 2.4x the time); each in a
        # copy of the caller's context, so that its compilations count against the calling
        # program (twsbr_jax.sim.programs)
        with ThreadPoolExecutor(k) as ex:
            futures = [ex.submit(contextvars.copy_context().run, share, j, d, g, p, m, s, n // k)
                       for j, d in enumerate(devices)]
            outs = [f.result() for f in futures]
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)

    return run


def simulate_sharded(controller, config, gains, params, model, scenario, devices=None):
    """:func:`~twsbr_jax.sim.rollout.simulate_batch` with the sample axis split over ``devices``
    (default: all local devices). Same results as the one-device run (each sample's arithmetic
    is the same); the outputs are trimmed to the input batch size."""
    devices = local_devices() if devices is None else devices
    n = jax.tree_util.tree_leaves(params)[0].shape[0]
    k = len(devices)
    g, p, s = (pad_batch(t, n, k) for t in (gains, params, scenario))
    program = cached(("simulate", controller, config, tuple(devices)),
                     lambda: batched_program(functools.partial(rollout, controller, config), list(devices)))
    out = program(g, p, model, s)
    return jax.tree_util.tree_map(lambda x: x[:n], out)
