"""Pytrees with a sample axis: casting, broadcasting, and the one rule of what is shared.

Gains, parameters and scenarios enter the batched programs as pytrees whose leaves carry a
leading sample axis, but for a shared node (:func:`is_shared`: a waypoint path), which every
sample reads whole. The helpers here apply that rule: :func:`map_samples` (slice, gather or pad
the samples), :func:`sample_axes` (``vmap``'s ``in_axes``, ``shard_map``'s ``in_specs``, the
shardings of ``device_put``), :func:`broadcast_tree` and :func:`cast_tree`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.model.reference import Waypoints


def _as(x, dtype):
    """``x`` as an array of ``dtype``; unsigned integers (PRNG keys) keep their type."""
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.unsignedinteger) else x.astype(dtype)


def cast_tree(tree, dtype):
    """Every leaf of ``tree`` as an array of ``dtype`` (the trees passed here hold real numbers,
    and PRNG keys, which stay unsigned integers: gains, parameters, scenarios)."""
    return jax.tree_util.tree_map(lambda x: _as(x, dtype), tree)


def is_shared(node) -> bool:
    """Whether ``node`` (a subtree of a scenario) is shared by every sample of a batch, its leaves
    without a sample axis: a :class:`~twsbr_jax.model.reference.Waypoints` path, always (its knots
    and coefficients are the same for every sample, and a copy per sample of a long path would
    cost the batch size times its memory). Every other node is batched, a built-in path's scalar
    parameters included (they can be swept). The one rule that :func:`broadcast_tree`,
    :func:`map_samples`, :func:`sample_axes` and the batched programs apply."""
    return isinstance(node, Waypoints)


def map_samples(f, tree):
    """``tree_map(f, tree)`` over the leaves that carry the sample axis; a shared node
    (:func:`is_shared`) is kept as it is (slicing, gathering or padding the samples)."""
    return jax.tree_util.tree_map(lambda x: x if is_shared(x) else f(x), tree, is_leaf=is_shared)


def sample_axes(tree, batched: Any = 0, shared: Any = None):
    """A prefix of ``tree`` holding ``batched`` at every leaf with the sample axis and ``shared``
    at every shared node (:func:`is_shared`): ``vmap``'s ``in_axes`` (default ``0``/``None``) or,
    with ``PartitionSpec("sample")``/``PartitionSpec()``, ``shard_map``'s ``in_specs`` and the
    shardings of ``device_put``."""
    return jax.tree_util.tree_map(lambda x: shared if is_shared(x) else batched, tree,
                                  is_leaf=is_shared)


def is_concrete(tree) -> bool:
    """Whether no leaf of ``tree`` is traced (every leaf a number or an array with a value)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def _host_as(x, dtype):
    """:func:`_as` on the host: ``x`` as a numpy array of ``dtype`` (unsigned integers keep
    their type), the same value and type as ``_as`` gives, with no XLA operation."""
    a = np.asarray(x)
    return a if np.issubdtype(a.dtype, np.unsignedinteger) else a.astype(np.dtype(dtype))


def host_broadcast_tree(tree, n: int, dtype):
    """:func:`broadcast_tree` without a template, on the host for a concrete ``tree``
    (:func:`is_concrete`): every batched leaf a numpy array of ``dtype`` with a leading sample
    axis of ``n``, the values and types ``broadcast_tree`` gives (a cast and a copy, the same
    on any backend), where each of its ``jnp`` operations on a new ``n`` compiles a program of
    its own; a shared node (:func:`is_shared`) is cast as ``broadcast_tree`` casts it. A tree
    with a traced leaf takes ``broadcast_tree``'s path."""
    if not is_concrete(tree):
        return broadcast_tree(tree, n, dtype)
    return jax.tree_util.tree_map(
        lambda x: cast_tree(x, dtype) if is_shared(x) else np.broadcast_to(_host_as(x, dtype), (n,) + np.shape(x)),
        tree, is_leaf=is_shared)


def broadcast_tree(tree, n: int, dtype, template=None):
    """Every leaf of ``tree`` as an array of ``dtype`` with a leading sample axis of ``n``.

    Without ``template`` every leaf is taken as one sample's and broadcast. With ``template``
    (the same pytree for one sample, e.g. ``controller.default_gains()``), a leaf whose shape is
    ``(n,) + `` its template leaf's shape is taken as already batched and kept; one of the
    template's shape is broadcast; any other shape is a ``ValueError``. (A shape alone cannot
    tell: the SMC's ``c`` of shape ``(3,)`` and a batch of 3 scalars look the same.) A shared
    node (:func:`is_shared`: a waypoint path) is cast, not broadcast."""
    if template is None:
        return map_samples(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), cast_tree(tree, dtype))

    def b(x, t):
        x, shape = _as(x, dtype), jnp.shape(t)
        if x.shape == (n,) + shape:
            return x
        if x.shape == shape:
            return jnp.broadcast_to(x, (n,) + shape)
        raise ValueError(f"a leaf of shape {x.shape} fits neither one sample {shape} nor a "
                         f"batch of {n} {(n,) + shape}")

    return jax.tree_util.tree_map(lambda x, t: cast_tree(x, dtype) if is_shared(x) else b(x, t), tree,
                                  template, is_leaf=is_shared)
