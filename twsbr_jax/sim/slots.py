"""The slot pool, the forward engine of sweeps: a pool of samples on a fixed number of lanes.

:func:`run_slots` runs the closed loop of :mod:`twsbr_jax.sim.rollout` on ``Slots.slots`` lanes,
``Slots.block`` steps at a time; after each block a lane whose sample fell, diverged or reached
the horizon writes that sample's metrics and takes the next pending sample, and the loop ends
once no sample is left (metrics equal to :func:`~twsbr_jax.sim.rollout.rollout`'s to round-off).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.control.base import Controller, Gains
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import map_samples, sample_axes
from twsbr_jax.sim.metrics import Metrics
from twsbr_jax.sim.rollout import Scenario, SimConfig, advance, carry_metrics, initial_carry, make_loop, step


class Slots(NamedTuple):
    """How a forward batch is scheduled (``run_slots``): ``slots`` lanes per device, each taking
    the next pending sample when its own one is done; ``block`` steps between two looks at which
    lanes are done. Neither changes a sample's result (tests/sim/test_slots.py)."""

    slots: int = 256  # measured: 64 lanes cost 2-3x per sample-step of 256, 512 no gain (docs/performance.md)
    block: int = 500


#: lanes come in groups of this many: a pool smaller than ``Slots.slots`` runs on the next multiple
LANE_GROUP = 16


def lanes_for(size: int, slots: Slots) -> int:
    """The lanes a pool of ``size`` samples runs on: ``slots.slots``, or fewer for a smaller pool
    (a multiple of :data:`LANE_GROUP`, the widths whose bits were checked equal:
    tests/sim/test_slots.py), not copies of its last sample."""
    return min(slots.slots, -(-size // LANE_GROUP) * LANE_GROUP)


def pool_size(per_device: int, slots: Slots) -> int:
    """The pool a device runs for ``per_device`` samples: a pool that fits its lanes rounded up to
    all of them (:func:`lanes_for`; the padding runs on lanes that run anyway, so the work is the
    same and pools of 2 to 16 samples are one program, not one each), a larger one as it is."""
    return max(per_device, lanes_for(per_device, slots))


def _block_length(n_steps: int, target: int) -> tuple[int, bool]:
    """A block length near ``target`` that divides ``n_steps`` (every sample then ends on a block
    boundary), or ``target`` itself with a guarded step when no divisor is close."""
    target = max(1, min(target, n_steps))
    for b in range(target, max(target // 2, 1) - 1, -1):
        if n_steps % b == 0:
            return b, False
    return target, True


class LaneFunctions(NamedTuple):
    """The loop's pieces vmapped over the lanes, each on ``(gains, params, scenario)`` of the
    lanes' samples (a shared path unbatched: :func:`~twsbr_jax.sim.batching.is_shared`)."""

    start: Callable  # (g, p, s) -> the lanes' carries at their samples' start
    run_block: Callable  # (g, p, s, carry) -> the carries one block later
    metrics: Callable  # (g, p, s, carry) -> the lanes' metrics


def lane_functions(controller: Controller[Gains], config: SimConfig, model: PlantParams,
                   scenario: Scenario, block: int, guarded: bool) -> LaneFunctions:
    """:class:`LaneFunctions` of ``config`` (no trajectory, no checkpoints); with ``guarded``, a
    lane past the horizon (``config.n_steps``) stays as it is within a block."""
    n = config.n_steps
    axes = (0, 0, sample_axes(scenario))
    lanes_of = lambda f: jax.vmap(f, in_axes=axes)
    lanes_with_carry = lambda f: jax.vmap(f, in_axes=axes + (0,))

    def start(g, p, s):
        return initial_carry(make_loop(controller, config, g, p, model, s))

    def run_block(g, p, s, c):
        loop = make_loop(controller, config, g, p, model, s)
        if not guarded:
            return advance(loop, config, c, block)
        where = lambda cond, a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)
        body = lambda c, _: (where(c.k < n, step(loop, c), c), None)
        return jax.lax.scan(body, c, None, length=block)[0]

    def metrics(g, p, s, c):
        return carry_metrics(make_loop(controller, config, g, p, model, s), c)

    return LaneFunctions(lanes_of(start), lanes_with_carry(run_block), lanes_with_carry(metrics))


def _refill(fns: LaneFunctions, inputs: Callable, rows, done, st):
    """The pool state ``st`` after a block in which the lanes ``done`` finished their samples:
    their metrics written to the pool's ``rows`` (``arange(size)``), their next samples started."""
    idx, carry, nxt, out, lane_of = st
    size = rows.shape[0]
    # each pool row written by the lane that finished it, if any: a gather through lane_of,
    # O(pool) per block (a one-hot lane x pool select cost ~1 ms a block at 256 x 2048, 8% of
    # the run; XLA:CPU's multi-output fusion fails to compile the equivalent scatter here)
    lane = lane_of[:size]
    written = done[lane] & (idx[lane] == rows)
    m = fns.metrics(*inputs(idx), carry)
    out = jax.tree_util.tree_map(
        lambda o, v: jnp.where(written.reshape((-1,) + (1,) * (o.ndim - 1)), v[lane], o), out, m)
    # the r-th done lane (in lane order) takes sample nxt + r
    new_idx = jnp.where(done, nxt + jnp.cumsum(done) - 1, idx).astype(jnp.int32)
    order = jnp.argsort(~done, stable=True).astype(jnp.int32)  # done lanes first
    # rows nxt + r for r >= sum(done) get lanes that are not theirs: they have not started
    # and are rewritten when they do; rows below nxt are never touched (nxt only grows, and
    # the clamp of an offset past ``size`` only writes the padding)
    lane_of = jax.lax.dynamic_update_slice(lane_of, order, (jnp.minimum(nxt, size),))
    fresh = fns.start(*inputs(new_idx))
    carry = jax.tree_util.tree_map(
        lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), fresh, carry)
    return new_idx, carry, nxt + jnp.sum(done, dtype=jnp.int32), out, lane_of


def run_slots(controller: Controller[Gains], config: SimConfig, gains: Gains, params: PlantParams,
              model: PlantParams, scenario: Scenario, slots: Slots = Slots()) -> Metrics:
    """The metrics of a pool of samples (a leading sample axis on ``gains``, ``params`` and
    ``scenario``, but for a shared path (:func:`~twsbr_jax.sim.batching.is_shared`); ``model``
    shared) on ``slots.slots`` lanes: a ``lax.while_loop`` over blocks of ``slots.block`` steps;
    after each block a lane whose sample fell, diverged or reached the horizon writes that
    sample's metrics and starts the next pending sample from its own start (each lane has its own
    step counter); the loop ends when no sample is left. A sample's arithmetic is that of
    :func:`~twsbr_jax.sim.rollout.rollout`, on a batch of ``slots.slots`` lanes whatever the
    pool's size: its result does not depend on which lane, pool, device or worker computed it,
    nor on when its neighbours fell. Forward only (``while_loop`` has no reverse mode)."""
    n = config.n_steps
    size = jax.tree_util.tree_leaves(params)[0].shape[0]
    lanes = lanes_for(size, slots)
    block, guarded = _block_length(n, slots.block)
    plain = config._replace(checkpoint_every=0, record_every=0)
    fns = lane_functions(controller, plain, model, scenario, block, guarded)

    def inputs(idx) -> tuple[Any, Any, Any]:  # (gains, params, scenario) of the samples idx
        j = jnp.minimum(idx, size - 1)
        return map_samples(lambda x: x[j], (gains, params, scenario))  # a shared path as it is

    idx0 = jnp.arange(lanes, dtype=jnp.int32)
    carry0 = fns.start(*inputs(idx0))
    m0 = fns.metrics(*inputs(idx0), carry0)
    out0 = jax.tree_util.tree_map(lambda v: jnp.zeros((size,) + v.shape[1:], v.dtype), m0)
    rows = jnp.arange(size, dtype=jnp.int32)
    # the lane each started sample went to (padded by ``lanes``: see the refill); a row whose
    # sample has not started points at a lane that holds another sample
    lane_of0 = jnp.where(rows < lanes, rows, 0)
    lane_of0 = jnp.concatenate([lane_of0, jnp.zeros((lanes,), jnp.int32)])

    def cond(st):
        return jnp.any(st[0] < size)

    def body(st):
        idx, carry, nxt, out, lane_of = st
        carry = fns.run_block(*inputs(idx), carry)
        done = (idx < size) & ((~carry.alive) | (carry.k >= n))
        st = (idx, carry, nxt, out, lane_of)
        # most blocks of samples that do not fall finish none: skip the harvest and refill
        return jax.lax.cond(jnp.any(done), functools.partial(_refill, fns, inputs, rows, done),
                            lambda st: st, st)

    st = jax.lax.while_loop(cond, body, (idx0, carry0, jnp.asarray(lanes, jnp.int32), out0,
                                         lane_of0))
    return st[3]
