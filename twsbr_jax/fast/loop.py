"""Fast forms used inside the closed loop's step: the reference, the gains, the LQR product."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from twsbr_jax.core.trig import sincos
from twsbr_jax.model.reference import Figure8, RefPoint


def reference(traj: Figure8, t) -> RefPoint:
    """:func:`twsbr_jax.model.reference.reference` with the vectorisable ``sincos`` and the double
    angle from the single one (same formula, equal to round-off): under vmap the trajectory is
    batched, so these are per-sample transcendentals, and libm's are scalar calls."""
    w = traj.Omega
    s1, c1 = sincos(w * t)
    s2, c2 = 2.0 * s1 * c1, (c1 - s1) * (c1 + s1)  # sincos(2 w t), to round-off
    return RefPoint(x=traj.A * s1, y=traj.B * s2, xdot=traj.A * w * c1,
                    ydot=2.0 * traj.B * w * c2)


def reference_and_rate(traj: Figure8, t):
    """:func:`twsbr_jax.model.reference.reference_and_rate` of :func:`reference`."""
    return jax.jvp(lambda t_: reference(traj, t_), (t,), (jnp.ones_like(t),))


def split_leaves(tree):
    """Every small array leaf of ``tree`` as a nested list of its scalar entries, and a function
    that rebuilds the tree from them. Splitting happens before the loop, rebuilding inside it:
    under vmap an entry ``K[i, j]`` of a per-sample ``(2, 6)`` gain is then one contiguous
    ``(N,)`` array instead of a stride-12 gather from the ``(N, 2, 6)`` batch in every step (XLA
    folds the rebuilt stacks and the controller's indexing back into those arrays)."""
    treedef: Any  # jaxlib ships no types for PyTreeDef
    leaves, treedef = jax.tree_util.tree_flatten(tree)

    def split(x):
        x = jnp.asarray(x)
        if x.ndim == 0 or x.size == 0 or x.size > 64:
            return x
        return [split(x[i]) for i in range(x.shape[0])]

    def join(p):
        return jnp.stack([join(q) for q in p]) if isinstance(p, list) else p

    return [split(x) for x in leaves], lambda parts: treedef.unflatten([join(q) for q in parts])


def lqr_output(gains, cstate, obs):
    """:func:`twsbr_jax.control.lqr.output`, ``-K e``, written out as sums: under vmap a
    ``(2, 6) @ (6,)`` product per sample becomes a batched dot that XLA:CPU runs as its own
    (slow, unfused) kernel; these sums fuse with the rest of the step."""
    x, K = obs.state, gains.K
    e = (x.s - obs.s_d, x.v - obs.v_d, x.theta, x.theta_dot, x.phi - obs.phi_d,
         x.phi_dot - obs.w_d)

    def row(i):
        acc = K[i, 0] * e[0]
        for j in range(1, 6):
            acc = acc + K[i, j] * e[j]
        return -acc

    return row(0), row(1)
