"""Sharding the sample axis over the local JAX devices.

On a CPU the ``twsbr`` CLI starts JAX with one host device per core
(``--xla_force_host_platform_device_count``), so a batch is split across the cores; on GPUs the
same code splits it across the GPUs. Samples are independent, so each device runs the whole
per-sample program on its own shard with no communication: the vmapped function is wrapped in
``jax.shard_map`` over a 1-D mesh named ``sample``. (Leaving the partitioning to ``jit`` instead
lets XLA insert collectives around non-partitionable calls such as the eigenvalue solver, which
can stall host devices that share two cores.) After ``jax.distributed.initialize()`` the same
code sees every host's devices through ``jax.devices()``; see docs/scaling-out.md.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from twsbr_jax.core import validate
from twsbr_jax.sim.rollout import Slots, map_samples, rollout, run_slots, sample_axes

SAMPLE = PartitionSpec("sample")
SHARED = PartitionSpec()


def local_devices(n: int | None = None):
    devs = jax.local_devices()
    if n is None:
        return devs

    k = validate.integer("devices", n, minimum=1)
    if k > len(devs):
        raise ValueError(f"devices must be between 1 and {len(devs)} here, got {n!r}")
    return devs[:k]


def pad_batch(tree, n: int, multiple: int):
    """Pad the leading axis of every leaf to a multiple of ``multiple`` by repeating the last
    sample (padding rows are valid samples, computed and then dropped); a shared node
    (``rollout.is_shared``: a waypoint path) has no sample axis and is kept as it is."""
    m = -(-n // multiple) * multiple
    if m == n:
        return tree
    return map_samples(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], m - n, axis=0)]), tree)


def shard_batch(tree, devices):
    """``tree`` on ``devices``, its sample axis split over them; a shared node (a waypoint path)
    replicated on each."""
    mesh = Mesh(np.asarray(devices), ("sample",))
    return jax.device_put(tree, sample_axes(tree, NamedSharding(mesh, SAMPLE), NamedSharding(mesh, SHARED)))


def sample_specs(tree):
    """``shard_map``'s ``in_specs`` for ``tree``: its sample axis split (``SAMPLE``), a shared
    node (a waypoint path) whole on every device (``SHARED``)."""
    return sample_axes(tree, SAMPLE, SHARED)


def batched_program(one, devices):
    """``jit`` of ``vmap(one)`` over ``(gains, params, model, scenario)`` (``model`` shared),
    split over ``devices`` with ``shard_map`` when there is more than one. A shared node of the
    scenario (``rollout.is_shared``: a waypoint path) enters unbatched and whole on each device."""

    def f(g, p, m, s):
        v = jax.vmap(one, in_axes=(0, 0, None, sample_axes(s)))
        if len(devices) > 1:
            mesh = Mesh(np.asarray(devices), ("sample",))
            v = jax.shard_map(v, mesh=mesh, in_specs=(SAMPLE, SAMPLE, SHARED, sample_specs(s)),
                              out_specs=SAMPLE, check_vma=False)
        return v(g, p, m, s)

    return jax.jit(f)


def pool_program(controller, config, devices, slots: Slots):
    """``jit`` of :func:`~twsbr_jax.sim.rollout.run_slots` over ``(gains, params, model, scenario)``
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

    def share(j, d, g, p, m, s, w):  # a shared path (rollout.is_shared) whole to every device
        part = map_samples(lambda x: np.asarray(x)[j * w:(j + 1) * w], (g, p, s))
        part, md = jax.device_put((part, m), d)
        return jax.device_get(one(part[0], part[1], md, part[2]))

    def run(g, p, m, s):
        n = jax.tree_util.tree_leaves(p)[0].shape[0]
        k = len(devices)
        if n % k:
            raise ValueError(f"a pool of {n} samples does not split over {k} devices")
        # one thread per device: XLA:CPU runs a call on the calling thread, so calls dispatched
        # from one thread ran one device after the other (measured: 2.4x the time)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(k) as ex:
            outs = list(ex.map(lambda jd: share(jd[0], jd[1], g, p, m, s, n // k), enumerate(devices)))
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)

    # the compiled programs per device (jit keeps one per device the program ran on), as a
    # jitted function's _cache_size counts them: a sweep over new values must not add one (an
    # attribute set on a function, from jit's private counter: neither is in their types)
    run._cache_size = lambda: one._cache_size() // len(devices)  # type: ignore[attr-defined]
    return run


@functools.lru_cache(maxsize=64)
def _simulate_program(controller, config, devices):
    return batched_program(functools.partial(rollout, controller, config), list(devices))


def simulate_sharded(controller, config, gains, params, model, scenario, devices=None):
    """:func:`~twsbr_jax.sim.rollout.simulate_batch` with the sample axis split over ``devices``
    (default: all local devices). Same results as the one-device run (each sample's arithmetic
    is the same); the outputs are trimmed to the input batch size."""
    devices = local_devices() if devices is None else devices
    n = jax.tree_util.tree_leaves(params)[0].shape[0]
    k = len(devices)
    g, p, s = (pad_batch(t, n, k) for t in (gains, params, scenario))
    out = _simulate_program(controller, config, tuple(devices))(g, p, model, s)
    return jax.tree_util.tree_map(lambda x: x[:n], out)
